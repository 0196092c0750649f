//! The vehicle's collision and goal monitor: when the simulated vehicle enters and leaves
//! each obstacle of a mission, how deep it went, and when it reached the goal box.
//!
//! The mission is read by the planning problem's own reader (`laplass_problem::mission`), so
//! the collisions counted here are against exactly the obstacles the planner avoided.
//! Positions are NED; in a 2-D mission they are (north, east), so an obstacle is a vertical
//! elliptic cylinder and the goal a column. The vehicle is a point.

use laplass_problem::mission::{Mission, MissionError};
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::DVector;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One named obstacle.
#[derive(Debug, Clone)]
pub struct Obstacle {
    pub name: String,
    pub ellipsoid: Ellipsoid,
}

/// The parts of a mission the vehicle checks.
#[derive(Debug, Clone)]
pub struct MissionGeometry {
    pub name: String,
    /// 2 or 3.
    pub dim: usize,
    pub obstacles: Vec<Obstacle>,
    /// The position part of the goal box (min, max), `dim` entries each.
    pub goal: Option<(Vec<f64>, Vec<f64>)>,
}

impl MissionGeometry {
    /// The obstacles and goal of a checked mission; an obstacle without a name is called
    /// `obstacles[i]`, as the mission's error messages call it.
    pub fn of(mission: &Mission) -> MissionGeometry {
        let positions = mission.model.position_indices();
        let pick = |v: &[f64]| positions.iter().map(|&i| v[i]).collect::<Vec<_>>();
        let goal = &mission.goal.aabb;
        MissionGeometry {
            name: mission.name.clone(),
            dim: positions.len(),
            obstacles: mission
                .obstacles
                .iter()
                .enumerate()
                .map(|(i, o)| Obstacle {
                    name: o.name.clone().unwrap_or_else(|| format!("obstacles[{i}]")),
                    ellipsoid: o.ellipsoid.clone(),
                })
                .collect(),
            goal: Some((pick(&goal.min), pick(&goal.max))),
        }
    }

    /// Loads and checks the mission file at `path`.
    pub fn load(path: &Path) -> Result<MissionGeometry, MissionError> {
        laplass_problem::mission::load(path).map(|m| MissionGeometry::of(&m))
    }
}

/// How deep `x` is inside `e`, measured along the ray from the centre through `x` to the
/// surface [m] (0 outside; the shortest semi-axis at the centre).
pub fn penetration(e: &Ellipsoid, x: &DVector<f64>) -> f64 {
    let l = e.level(x);
    if l >= 1.0 {
        return 0.0;
    }
    if l <= 0.0 {
        return e.axes().0.min();
    }
    (x - &e.center).norm() * (1.0 / l.sqrt() - 1.0)
}

/// One stay inside an obstacle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Collision {
    pub obstacle: String,
    pub index: usize,
    /// Vehicle time of entry and exit [s] (exit None: still inside at the end).
    pub entered_s: f64,
    pub exited_s: Option<f64>,
    /// Deepest penetration during the stay [m] (see [`penetration`]).
    pub max_penetration_m: f64,
}

/// Goal status.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GoalReport {
    pub reached: bool,
    /// First time inside the box [s].
    pub reached_s: Option<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

/// What happened, as the monitor saw it.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorEvent {
    Entered { index: usize, name: String },
    Exited { index: usize, name: String, max_penetration_m: f64 },
    GoalReached,
}

/// Watches the vehicle's position against the mission.
pub struct Monitor {
    geometry: MissionGeometry,
    inside: Vec<Option<usize>>,
    pub collisions: Vec<Collision>,
    goal_reached_s: Option<f64>,
}

impl Monitor {
    pub fn new(geometry: MissionGeometry) -> Self {
        Monitor { inside: vec![None; geometry.obstacles.len()], geometry, collisions: Vec::new(), goal_reached_s: None }
    }

    pub fn geometry(&self) -> &MissionGeometry {
        &self.geometry
    }

    /// Checks position `p` [NED] at vehicle time `t_s`; returns what changed.
    pub fn update(&mut self, t_s: f64, p: [f64; 3]) -> Vec<MonitorEvent> {
        let x = DVector::from_iterator(self.geometry.dim, p.iter().copied().take(self.geometry.dim));
        let mut ev = Vec::new();
        for (i, o) in self.geometry.obstacles.iter().enumerate() {
            let depth = penetration(&o.ellipsoid, &x);
            let inside = o.ellipsoid.contains(&x);
            match (self.inside[i], inside) {
                (None, true) => {
                    self.inside[i] = Some(self.collisions.len());
                    self.collisions.push(Collision {
                        obstacle: o.name.clone(),
                        index: i,
                        entered_s: t_s,
                        exited_s: None,
                        max_penetration_m: depth,
                    });
                    ev.push(MonitorEvent::Entered { index: i, name: o.name.clone() });
                }
                (Some(k), true) => {
                    let c = &mut self.collisions[k];
                    c.max_penetration_m = c.max_penetration_m.max(depth);
                }
                (Some(k), false) => {
                    self.inside[i] = None;
                    let c = &mut self.collisions[k];
                    c.exited_s = Some(t_s);
                    ev.push(MonitorEvent::Exited {
                        index: i,
                        name: o.name.clone(),
                        max_penetration_m: c.max_penetration_m,
                    });
                }
                (None, false) => {}
            }
        }
        if self.goal_reached_s.is_none() {
            if let Some((lo, hi)) = &self.geometry.goal {
                if x.iter().zip(lo.iter().zip(hi)).all(|(v, (a, b))| (*a..=*b).contains(v)) {
                    self.goal_reached_s = Some(t_s);
                    ev.push(MonitorEvent::GoalReached);
                }
            }
        }
        ev
    }

    pub fn goal(&self) -> Option<GoalReport> {
        self.geometry.goal.as_ref().map(|(lo, hi)| GoalReport {
            reached: self.goal_reached_s.is_some(),
            reached_s: self.goal_reached_s,
            min: lo.clone(),
            max: hi.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission(name: &str) -> MissionGeometry {
        MissionGeometry::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../missions").join(name)).unwrap()
    }

    #[test]
    fn reads_the_planners_dubins_mission() {
        let g = mission("dubins.yaml");
        assert_eq!((g.dim, g.obstacles.len()), (2, 2));
        assert_eq!(g.goal.as_ref().unwrap().0, vec![0.95, 0.45]);
        // The first obstacle, rotated 26.57°: its long axis points along (2, 1).
        let o = &g.obstacles[0].ellipsoid;
        let along = DVector::from_vec(vec![0.5 + 0.12 * 0.8944, 0.25 + 0.12 * 0.4472]);
        assert!((o.level(&along) - 1.0).abs() < 1e-3, "{}", o.level(&along));
    }

    #[test]
    fn reads_the_position_part_of_a_learned_missions_state_box() {
        let g = mission("avoid.yaml");
        assert_eq!((g.dim, g.obstacles.len()), (3, 1));
        assert_eq!(g.goal.as_ref().unwrap().0, vec![-3.5, 0.85, -1.8]);
        assert_eq!(g.goal.as_ref().unwrap().1, vec![-2.7, 1.65, -1.2]);
        assert_eq!(mission("avoid2.yaml").obstacles.len(), 2);
    }

    #[test]
    fn collisions_and_goal_in_3d_with_a_rotated_obstacle() {
        // Yawed 90° (R = Rz(90°)): the 1 m axis points east.
        let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 90f64.to_radians());
        let r = nalgebra::DMatrix::from_iterator(3, 3, r.matrix().iter().copied());
        let post = Ellipsoid::from_semi_axes(DVector::from_vec(vec![2.0, 0.0, -1.0]), &[1.0, 0.25, 0.25], &r);
        assert!(post.level(&DVector::from_vec(vec![2.0, 0.9, -1.0])) < 1.0);
        assert!(post.level(&DVector::from_vec(vec![2.5, 0.0, -1.0])) > 1.0);
        let g = MissionGeometry {
            name: "t".into(),
            dim: 3,
            obstacles: vec![Obstacle { name: "post".into(), ellipsoid: post }],
            goal: Some((vec![4.0, -0.5, -1.5], vec![5.0, 0.5, -0.5])),
        };
        let mut m = Monitor::new(g);
        let mut events = Vec::new();
        for k in 0..=50 {
            let x = k as f64 * 0.1; // fly north along y = 0 at z = -1
            events.extend(m.update(k as f64 * 0.1, [x, 0.0, -1.0]));
        }
        assert_eq!(m.collisions.len(), 1);
        let c = &m.collisions[0];
        assert!((c.entered_s - 1.8).abs() < 1e-9 && (c.exited_s.unwrap() - 2.3).abs() < 1e-9, "{c:?}");
        assert!((c.max_penetration_m - 0.25).abs() < 1e-9, "through the centre: the 0.25 m semi-axis");
        assert!(m.goal().unwrap().reached);
        assert_eq!(events.last(), Some(&MonitorEvent::GoalReached));
    }

    #[test]
    fn a_mission_the_planner_refuses_is_refused_here_too() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.yaml");
        std::fs::write(&path, "name: t\nobstacles:\n  - {center: [0, 0, 0]}\n").unwrap();
        let e = MissionGeometry::load(&path).unwrap_err().to_string();
        assert!(e.contains("bad.yaml"), "{e}");
    }
}
