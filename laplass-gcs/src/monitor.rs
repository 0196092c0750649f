//! Watching a flight against its plan: tracking error against the reference, distance from
//! the nominal path, how many standard deviations out of the flow tube the vehicle is,
//! clearance to each obstacle, and whether it is in the goal box. Pure. The tube is judged
//! in x-y (the plane every mission moves in); obstacles and the goal in the mission's own
//! dimension.

use crate::planning::{FlightPlan, TubeStep};
use crate::setpoint::Reference;
use laplass_problem::mission::Mission;
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::DVector;
use serde::Serialize;

/// The vehicle has left the flow tube when its Mahalanobis distance from the tube's
/// Gaussian exceeds this: sqrt of the 99 % quantile of χ² with 2 degrees of freedom.
pub const TUBE_LIMIT_SIGMA: f64 = 3.035;

/// One look at the flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Progress {
    /// Seconds since the plan started.
    pub t_s: f64,
    /// Share of the plan's duration elapsed (capped at 1).
    pub fraction: f64,
    /// Distance from where the reference is now [m, 3-D].
    pub tracking_error_m: f64,
    /// Distance from the nominal path [m, x-y].
    pub path_distance_m: f64,
    /// Mahalanobis distance from the nearest step of the flow tube.
    pub tube_sigma: f64,
    /// Smallest signed distance to any obstacle [m] (negative: inside).
    pub clearance_m: f64,
    pub in_goal: bool,
}

/// Aggregates over the flight.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FlightStats {
    pub samples: usize,
    pub max_tracking_error_m: f64,
    pub rms_tracking_error_m: f64,
    pub max_path_distance_m: f64,
    pub max_tube_sigma: f64,
    /// Per obstacle, by name: the smallest clearance seen [m].
    pub min_clearance_m: Vec<(String, f64)>,
    /// Samples inside an obstacle, those taken while holding or stopping included.
    pub collision_samples: usize,
    pub goal_reached: bool,
    /// Seconds the vehicle was watched after the flight's end until it was at rest (the hold
    /// is a manoeuvre too: clearance and collisions count it).
    pub watched_after_end_s: f64,
    /// Whether it came to rest within the watch (else the watch gave up).
    pub at_rest_after_end: Option<bool>,
}

/// See the module documentation.
pub struct Monitor {
    reference: Reference,
    /// The plan's flow tube (empty: none, never left).
    tube: Vec<TubeStep>,
    obstacles: Vec<(String, Ellipsoid)>,
    goal: (Vec<f64>, Vec<f64>),
    /// The mission's position dimension: 2 (north, east: obstacles are columns, the goal a
    /// column) or 3 (NED).
    dim: usize,
    sum_sq: f64,
    pub stats: FlightStats,
}

impl Monitor {
    pub fn new(mission: &Mission, plan: &FlightPlan) -> Self {
        let obstacles: Vec<(String, Ellipsoid)> = mission
            .obstacles
            .iter()
            .enumerate()
            .map(|(k, o)| (o.name.clone().unwrap_or_else(|| format!("obstacle {k}")), o.ellipsoid.clone()))
            .collect();
        let goal = (mission.goal.aabb.min.clone(), mission.goal.aabb.max.clone());
        let reference = plan.reference();
        Self::with(reference, plan.tube.clone(), obstacles, goal, mission.model.position_dim())
    }

    /// An identification program flown in the box `min..max` (NED): no tube and no
    /// obstacles; "in the goal" is inside the box.
    pub fn program(reference: Reference, min: [f64; 3], max: [f64; 3]) -> Self {
        Self::with(reference, Vec::new(), Vec::new(), (min.to_vec(), max.to_vec()), 3)
    }

    fn with(
        reference: Reference,
        tube: Vec<TubeStep>,
        obstacles: Vec<(String, Ellipsoid)>,
        goal: (Vec<f64>, Vec<f64>),
        dim: usize,
    ) -> Self {
        let stats = FlightStats {
            min_clearance_m: obstacles.iter().map(|(n, _)| (n.clone(), f64::INFINITY)).collect(),
            ..Default::default()
        };
        Monitor { reference, tube, obstacles, goal, dim, sum_sq: 0.0, stats }
    }

    /// Follows a new plan (a replan), keeping the flight's figures so far.
    pub fn replace_plan(&mut self, plan: &FlightPlan) {
        self.reference = plan.reference();
        self.tube = plan.tube.clone();
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Whether `p` is in the goal box (its x-y column for a 2-D mission).
    pub fn in_goal(&self, p: [f64; 3]) -> bool {
        (0..self.dim).all(|i| p[i] >= self.goal.0[i] && p[i] <= self.goal.1[i])
    }

    /// The smallest signed distance from `p` to an obstacle (not counted in the figures: a
    /// prediction, not a position of the vehicle).
    pub fn clearance_of(&self, p: [f64; 3]) -> f64 {
        let here = DVector::from_column_slice(&p[..self.dim]);
        self.obstacles.iter().map(|(_, e)| e.signed_distance(&here)).fold(f64::INFINITY, f64::min)
    }

    /// Clearance at `p` (finite), counted in the flight's minimum clearances and collisions:
    /// every position the vehicle reports goes through here, while it flies a plan and while
    /// it holds, replans or stops.
    pub fn clearance(&mut self, p: [f64; 3]) -> f64 {
        let here = DVector::from_column_slice(&p[..self.dim]);
        let mut clearance = f64::INFINITY;
        for (j, (_, e)) in self.obstacles.iter().enumerate() {
            let c = e.signed_distance(&here);
            clearance = clearance.min(c);
            let m = &mut self.stats.min_clearance_m[j].1;
            *m = m.min(c);
        }
        self.stats.collision_samples += usize::from(clearance < 0.0);
        clearance
    }

    /// Takes the vehicle's position `t_s` seconds after the plan started (finite: a
    /// non-finite position is the caller's fault to handle, see [`crate::flight`]).
    pub fn update(&mut self, t_s: f64, p: [f64; 3]) -> Progress {
        let r = self.reference.at(t_s);
        let tracking = (0..3).map(|i| (p[i] - r.p[i]).powi(2)).sum::<f64>().sqrt();
        let path = self.reference.distance_xy(p);
        // Inside the tube means inside the ellipse of some step or between two, not of the
        // step the clock says: a quadrotor cannot jump to the Dubins model's speed at once
        // and lags behind the timed reference by a few tenths of a second, while collision
        // risk depends on where it is. The lag shows in the tracking error instead.
        let xy = [p[0], p[1]];
        let tube_sigma = self
            .tube
            .iter()
            .map(|s| s.mahalanobis(xy))
            .chain(self.tube.windows(2).map(|w| w[0].mahalanobis_between(&w[1], xy)))
            .fold(f64::INFINITY, f64::min);
        let tube_sigma = if tube_sigma.is_finite() { tube_sigma } else { 0.0 };
        let clearance = self.clearance(p);
        let in_goal = self.in_goal(p);
        let s = &mut self.stats;
        s.samples += 1;
        self.sum_sq += tracking * tracking;
        s.rms_tracking_error_m = (self.sum_sq / s.samples as f64).sqrt();
        s.max_tracking_error_m = s.max_tracking_error_m.max(tracking);
        s.max_path_distance_m = s.max_path_distance_m.max(path);
        s.max_tube_sigma = s.max_tube_sigma.max(tube_sigma);
        s.goal_reached |= in_goal;
        let d = self.reference.duration_s();
        Progress {
            t_s,
            fraction: if d > 0.0 { (t_s / d).clamp(0.0, 1.0) } else { 1.0 },
            tracking_error_m: tracking,
            path_distance_m: path,
            tube_sigma,
            clearance_m: clearance,
            in_goal,
        }
    }
}

/// Whether a look says the vehicle has left the tube (time for a replan).
pub fn left_tube(p: &Progress) -> bool {
    p.tube_sigma > TUBE_LIMIT_SIGMA
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::{LiveState, Planner, RealSpace2d};

    #[test]
    fn on_the_plan_is_in_the_tube_and_off_it_is_not() {
        let m = laplass_problem::mission::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../missions/dubins.yaml"
        )))
        .unwrap();
        let plan = RealSpace2d { mission: m.clone(), seed: 0 }
            .plan(
                &LiveState {
                    position_ned: [0.0, 0.0, -1.5],
                    velocity_ned: [0.0; 3],
                    attitude: [1.0, 0.0, 0.0, 0.0],
                    body_rates: [0.0; 3],
                    rotor_rpm: None,
                },
                crate::planning::PlanBudget::of(&m),
            )
            .unwrap();
        let mut mon = Monitor::new(&m, &plan);
        for k in 0..=20 {
            let t = k as f64 * 0.1;
            let p = mon.reference().at(t).p;
            let g = mon.update(t, p);
            assert!(g.tracking_error_m < 1e-12 && g.path_distance_m < 1e-9 && !left_tube(&g), "{g:?}");
        }
        assert!(mon.stats.goal_reached && mon.stats.collision_samples == 0);
        let planned_min = plan.summary.clearance.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
        let seen_min = mon.stats.min_clearance_m.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
        assert!((seen_min - planned_min).abs() < 0.05, "{seen_min} vs {planned_min}");
        // 30 cm off to the side halfway is far outside a tube a few centimetres wide.
        let mut p = mon.reference().at(1.0).p;
        p[1] += 0.3;
        let g = mon.update(1.0, p);
        assert!(left_tube(&g) && (g.path_distance_m - 0.3).abs() < 0.1, "{g:?}");
        // Lagging along the path stays inside the tube (but shows as tracking error).
        let behind = mon.reference().at(0.5).p;
        let g = mon.update(1.0, behind);
        assert!(!left_tube(&g) && g.tracking_error_m > 0.1, "{g:?}");
        // Inside the first obstacle.
        let g = mon.update(1.0, [0.5, 0.25, -1.5]);
        assert!(g.clearance_m < 0.0 && mon.stats.collision_samples == 1);
    }
}
