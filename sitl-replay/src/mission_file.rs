//! `--mission FILE`: the obstacles and the goal box of a LaPlaSS mission file (the root
//! crate's YAML format, see `laplass::mission`), and a monitor that reports when the vehicle
//! enters and leaves each obstacle and when it reaches the goal.
//!
//! Only the keys this needs are read (`name`, `obstacles`, `goal.box`, of which only the
//! position part of a learned model's state box); every other key of the format is ignored here, since checking the planning problem is the root crate's job.
//! Obstacles are the ellipsoids `{x : (x − c)ᵀ Q (x − c) ≤ 1}` given by `center` and either
//! `semi_axes` (2-D with `angle_deg` from +x counter-clockwise; 3-D with `rotation_deg:
//! [roll, pitch, yaw]`, intrinsic Z-Y'-X'', `R = Rz(yaw) Ry(pitch) Rx(roll)`) or `matrix`
//! (Q itself). 3-D missions are in NED (x north, y east, z down); in a 2-D mission positions
//! are (north, east), so an obstacle is a vertical elliptic cylinder and the goal a column.
//! The vehicle is a point.

use nalgebra::{DMatrix, DVector, Rotation3};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Deserialize)]
struct RawMission {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    obstacles: Vec<RawObstacle>,
    goal: Option<RawGoal>,
}

#[derive(Deserialize)]
struct RawGoal {
    #[serde(rename = "box")]
    bbox: RawBox,
}

#[derive(Deserialize)]
struct RawBox {
    min: Vec<f64>,
    max: Vec<f64>,
}

#[derive(Deserialize)]
struct RawObstacle {
    name: Option<String>,
    center: Vec<f64>,
    semi_axes: Option<Vec<f64>>,
    angle_deg: Option<f64>,
    rotation_deg: Option<Vec<f64>>,
    matrix: Option<Vec<Vec<f64>>>,
}

/// One ellipsoid obstacle.
#[derive(Debug, Clone)]
pub struct Obstacle {
    pub name: String,
    pub center: DVector<f64>,
    /// Shape matrix Q (symmetric positive definite).
    pub q: DMatrix<f64>,
}

impl Obstacle {
    /// `(x − c)ᵀ Q (x − c)`: ≤ 1 inside.
    pub fn level(&self, x: &DVector<f64>) -> f64 {
        let d = x - &self.center;
        (d.transpose() * &self.q * &d)[(0, 0)]
    }

    /// How deep `x` is inside, measured along the ray from the centre through `x` to the
    /// surface [m] (0 outside).
    pub fn penetration(&self, x: &DVector<f64>) -> f64 {
        let l = self.level(x);
        if l >= 1.0 {
            return 0.0;
        }
        let r = (x - &self.center).norm();
        if l <= 0.0 {
            // At the centre: the shortest semi-axis is the depth.
            let e = self.q.clone().symmetric_eigen();
            return 1.0 / e.eigenvalues.max().sqrt();
        }
        r * (1.0 / l.sqrt() - 1.0)
    }
}

/// The parts of a mission the simulator checks.
#[derive(Debug, Clone)]
pub struct MissionGeometry {
    pub name: String,
    /// 2 or 3.
    pub dim: usize,
    pub obstacles: Vec<Obstacle>,
    /// Goal box (min, max), `dim` entries each.
    pub goal: Option<(Vec<f64>, Vec<f64>)>,
}

/// Loads `path`; errors name the file and the obstacle.
pub fn load(path: &Path) -> anyhow::Result<MissionGeometry> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("cannot read the mission file {}: {e}", path.display()))?;
    parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// Parses a mission file's text.
pub fn parse(text: &str) -> anyhow::Result<MissionGeometry> {
    let raw: RawMission = serde_saphyr::from_str(text).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut goal = raw.goal.map(|g| (g.bbox.min, g.bbox.max));
    let dim = raw.obstacles.first().map(|o| o.center.len()).or_else(|| goal.as_ref().map(|g| g.0.len())).unwrap_or(3);
    anyhow::ensure!(dim == 2 || dim == 3, "positions must have 2 (north, east) or 3 (NED) coordinates, got {dim}");
    if let Some((lo, hi)) = &mut goal {
        // A learned model's goal box is on its whole state, which starts with the position.
        if dim == 3 && lo.len() > 3 && lo.len() == hi.len() {
            lo.truncate(3);
            hi.truncate(3);
        }
        anyhow::ensure!(
            lo.len() == dim && hi.len() == dim,
            "goal.box.min and max need {dim} entries each (or, for a learned model's state box, the position first)"
        );
        anyhow::ensure!(lo.iter().zip(hi).all(|(a, b)| a <= b), "goal.box: every min must be <= its max");
    }
    let mut obstacles = Vec::new();
    for (i, o) in raw.obstacles.into_iter().enumerate() {
        let field = format!("obstacles[{i}]");
        anyhow::ensure!(
            o.center.len() == dim,
            "{field}.center has {} entries; this mission is {dim}-D",
            o.center.len()
        );
        let q = match (o.semi_axes, o.matrix) {
            (Some(a), None) => {
                anyhow::ensure!(
                    a.len() == dim && a.iter().all(|v| *v > 0.0),
                    "{field}.semi_axes needs {dim} lengths > 0"
                );
                let r = if dim == 2 {
                    let t = o.angle_deg.unwrap_or(0.0).to_radians();
                    DMatrix::from_row_slice(2, 2, &[t.cos(), -t.sin(), t.sin(), t.cos()])
                } else {
                    let rpy = o.rotation_deg.unwrap_or_else(|| vec![0.0; 3]);
                    anyhow::ensure!(rpy.len() == 3, "{field}.rotation_deg is [roll, pitch, yaw] in degrees");
                    let r = Rotation3::from_euler_angles(rpy[0].to_radians(), rpy[1].to_radians(), rpy[2].to_radians());
                    DMatrix::from_iterator(3, 3, r.matrix().iter().copied())
                };
                let d = DMatrix::from_diagonal(&DVector::from_iterator(dim, a.iter().map(|v| 1.0 / (v * v))));
                &r * d * r.transpose()
            }
            (None, Some(m)) => {
                anyhow::ensure!(
                    m.len() == dim && m.iter().all(|r| r.len() == dim),
                    "{field}.matrix must be {dim}x{dim}"
                );
                let q = DMatrix::from_row_iterator(dim, dim, m.into_iter().flatten());
                anyhow::ensure!((&q - q.transpose()).abs().max() < 1e-9, "{field}.matrix must be symmetric");
                anyhow::ensure!(
                    q.clone().symmetric_eigen().eigenvalues.min() > 0.0,
                    "{field}.matrix must be positive definite"
                );
                q
            }
            _ => anyhow::bail!("{field}: give exactly one of semi_axes (with angle_deg or rotation_deg) or matrix"),
        };
        obstacles.push(Obstacle {
            name: o.name.unwrap_or_else(|| field.clone()),
            center: DVector::from_vec(o.center),
            q,
        });
    }
    Ok(MissionGeometry { name: raw.name.unwrap_or_default(), dim, obstacles, goal })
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
    /// Deepest penetration during the stay [m] (see [`Obstacle::penetration`]).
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
            let depth = o.penetration(&x);
            let inside = o.level(&x) <= 1.0;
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

    #[test]
    fn reads_the_root_crates_format_and_ignores_other_keys() {
        let g = parse(include_str!("../../missions/dubins.yaml")).unwrap();
        assert_eq!((g.dim, g.obstacles.len()), (2, 2));
        assert_eq!(g.goal.as_ref().unwrap().0, vec![0.95, 0.45]);
        // The first obstacle, rotated 26.57°: its long axis points along (2, 1).
        let o = &g.obstacles[0];
        let along = DVector::from_vec(vec![0.5 + 0.12 * 0.8944, 0.25 + 0.12 * 0.4472]);
        assert!((o.level(&along) - 1.0).abs() < 1e-3, "{}", o.level(&along));
    }

    #[test]
    fn reads_the_position_part_of_a_learned_missions_state_box() {
        let g = parse(include_str!("../../missions/avoid.yaml")).unwrap();
        assert_eq!((g.dim, g.obstacles.len()), (3, 1));
        assert_eq!(g.goal.as_ref().unwrap().0, vec![-3.5, 0.85, -1.8]);
        assert_eq!(g.goal.as_ref().unwrap().1, vec![-2.7, 1.65, -1.2]);
    }

    #[test]
    fn rotation_and_collisions_in_3d() {
        let text = "name: t\nobstacles:\n  - {name: post, center: [2.0, 0.0, -1.0], semi_axes: [1.0, 0.25, 0.25], rotation_deg: [0.0, 0.0, 90.0]}\ngoal: {box: {min: [4.0, -0.5, -1.5], max: [5.0, 0.5, -0.5]}}\nhorizon: 3\n";
        let g = parse(text).unwrap();
        let o = &g.obstacles[0];
        // Yawed 90°: the 1 m axis points east.
        assert!(o.level(&DVector::from_vec(vec![2.0, 0.9, -1.0])) < 1.0);
        assert!(o.level(&DVector::from_vec(vec![2.5, 0.0, -1.0])) > 1.0);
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
        assert!(parse("obstacles:\n  - {center: [0, 0, 0]}\n").is_err());
    }
}
