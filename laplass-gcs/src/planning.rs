//! The boundary between the ground station and a planner: the live state goes in
//! ([`LiveState`]), a timed plan with its flow tube and summary comes out ([`FlightPlan`]).
//!
//! [`RealSpace2d`] wraps the project's real-space generate-and-test planner for 2-D missions
//! (the Dubins model; positions are north, east). The 2-D plan is flown at the altitude the
//! vehicle has when planning starts.
//!
//! LATENT PLANNER: the planner for the quadrotor, from the learned latent model, plugs in
//! here as another [`Planner`]. It will use the full [`LiveState`] (attitude, velocity and
//! rotor speeds, which is why the ground station collects them), say so with
//! [`Planner::needs_rotor_speeds`], and return 3-D knots; nothing else in the ground station
//! changes.

use laplass::mission::Mission;
use laplass::model::StartDistribution;
use laplass::plan::{MissionPlanner, PlanReport};
use laplass::planner::PlanStatus;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// The vehicle's state when planning starts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveState {
    pub position_ned: [f64; 3],
    pub velocity_ned: [f64; 3],
    /// Body → NED, w x y z.
    pub attitude: [f64; 4],
    pub rotor_rpm: Option<[f64; 4]>,
}

/// One step of the flow tube in x-y: mean and covariance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TubeStep {
    pub mean: [f64; 2],
    pub cov: [[f64; 2]; 2],
}

impl TubeStep {
    /// Mahalanobis distance of `p` (x-y) from this step's Gaussian.
    pub fn mahalanobis(&self, p: [f64; 2]) -> f64 {
        let c = self.cov;
        let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
        let d = [p[0] - self.mean[0], p[1] - self.mean[1]];
        if det <= 0.0 {
            return if d == [0.0, 0.0] { 0.0 } else { f64::INFINITY };
        }
        let q = (c[1][1] * d[0] * d[0] - (c[0][1] + c[1][0]) * d[0] * d[1] + c[0][0] * d[1] * d[1]) / det;
        q.max(0.0).sqrt()
    }
}

/// What the operator is shown before flying.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanSummary {
    pub planner: String,
    pub status: String,
    pub risk_bound: f64,
    /// The validator's risk estimate for the plan.
    pub risk: Option<f64>,
    pub cost: Option<f64>,
    pub duration_s: f64,
    /// Smallest signed distance of the nominal path to each obstacle [m], by name.
    pub clearance: Vec<(String, f64)>,
    pub iterations: usize,
    pub plan_ms: f64,
    pub start: [f64; 2],
}

impl PlanSummary {
    /// The lines shown to the operator.
    pub fn lines(&self) -> Vec<String> {
        let mut l = vec![
            format!("planner     {} ({})", self.planner, self.status),
            format!("risk        {} estimated, bound {}", self.risk.map_or("-".into(), |r| format!("{r:.4}")), self.risk_bound),
            format!("cost        {}", self.cost.map_or("-".into(), |c| format!("{c:.3}"))),
            format!("duration    {:.2} s from ({:.2}, {:.2})", self.duration_s, self.start[0], self.start[1]),
            format!("iterations  {}, planning time {:.0} ms", self.iterations, self.plan_ms),
        ];
        l.extend(self.clearance.iter().map(|(n, c)| format!("clearance   {n}: {c:.3} m")));
        l
    }
}

/// A plan to fly.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightPlan {
    /// Positions every `dt` seconds [m, NED].
    pub knots: Vec<[f64; 3]>,
    pub dt: f64,
    /// The flow tube at the knots (x-y).
    pub tube: Vec<TubeStep>,
    /// Planned rotor speeds at the knots [rpm], one row per knot in the vehicle's rotor order
    /// (as its ESC_STATUS reports them), from a planner whose model has them (the latent
    /// quadrotor planner); None for the 2-D planner. Streamed as SET_ACTUATOR_CONTROL_TARGET
    /// where the vehicle accepts it (see [`crate::setpoint::Stream`]).
    pub rotor_rpm: Option<Vec<[f64; 4]>>,
    pub summary: PlanSummary,
}

/// Why there is no plan to fly; each says what to do.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("the vehicle is at ({x:.2}, {y:.2}) north/east, outside the mission's state bounds {min:?}..{max:?}; fly it into the mission area (or fix bounds.state)")]
    OutsideBounds { x: f64, y: f64, min: Vec<f64>, max: Vec<f64> },
    #[error("the vehicle is at ({x:.2}, {y:.2}), inside obstacle {name}; move it out before planning")]
    InsideObstacle { x: f64, y: f64, name: String },
    #[error("no safe plan: the planner ended {status}{}; try a larger risk_bound, a longer horizon or more planner.max_iterations", .reason.as_ref().map(|r| format!(" ({r})")).unwrap_or_default())]
    NotSafe { status: String, reason: Option<String> },
    #[error("the planner failed: {0}")]
    Failed(String),
}

/// Something that turns the live state into a plan.
pub trait Planner: Send {
    fn name(&self) -> &str;
    /// Whether planning needs the rotor speeds (the ground station then waits for them).
    fn needs_rotor_speeds(&self) -> bool;
    fn plan(&self, state: &LiveState) -> Result<FlightPlan, PlanError>;
}

/// The real-space planner for 2-D missions.
pub struct RealSpace2d {
    pub mission: Mission,
    pub seed: u64,
}

fn obstacle_name(m: &Mission, k: usize) -> String {
    m.obstacles[k].name.clone().unwrap_or_else(|| format!("obstacle {k}"))
}

impl Planner for RealSpace2d {
    fn name(&self) -> &str {
        "real-space 2-D (Dubins)"
    }

    fn needs_rotor_speeds(&self) -> bool {
        false
    }

    fn plan(&self, state: &LiveState) -> Result<FlightPlan, PlanError> {
        let m = &self.mission;
        let [x, y, z] = state.position_ned;
        if !m.state_bounds.contains(&[x, y]) {
            return Err(PlanError::OutsideBounds { x, y, min: m.state_bounds.min.clone(), max: m.state_bounds.max.clone() });
        }
        let here = DVector::from_vec(vec![x, y]);
        if let Some(k) = m.obstacles.iter().position(|o| o.ellipsoid.contains(&here)) {
            return Err(PlanError::InsideObstacle { x, y, name: obstacle_name(m, k) });
        }
        // The mission's start spread stays: it stands for where the vehicle may really be.
        let start = StartDistribution::Uniform { mean: here, halfwidth: DVector::from_column_slice(&m.start.uniform_halfwidth) };
        let planner = MissionPlanner::new(m).map_err(|e| PlanError::Failed(e.to_string()))?.with_start(start);
        let outcome = planner.plan(self.seed).map_err(|e| PlanError::Failed(e.to_string()))?;
        let report = PlanReport::new(&planner, &outcome, self.seed, None);
        let status = serde_json::to_value(outcome.status).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default();
        if outcome.status != PlanStatus::Safe {
            return Err(PlanError::NotSafe { status, reason: outcome.reason.clone() });
        }
        let dt = m.model.dt();
        let knots: Vec<[f64; 3]> = report.states.iter().map(|s| [s[0], s[1], z]).collect();
        let tube = report
            .flow_tube
            .iter()
            .map(|t| {
                let c = DMatrix::from_row_iterator(2, 2, t.cov.iter().flatten().copied());
                TubeStep { mean: [t.mean[0], t.mean[1]], cov: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]] }
            })
            .collect();
        let summary = PlanSummary {
            planner: self.name().to_owned(),
            status,
            risk_bound: m.risk_bound,
            risk: report.risk,
            cost: report.cost,
            duration_s: (knots.len().saturating_sub(1)) as f64 * dt,
            clearance: report.clearance.iter().enumerate().map(|(k, c)| (obstacle_name(m, k), *c)).collect(),
            iterations: report.iterations,
            plan_ms: report.plan_ms,
            start: [x, y],
        };
        Ok(FlightPlan { knots, dt, tube, rotor_rpm: None, summary })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dubins() -> Mission {
        laplass::mission::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../missions/dubins.yaml"))).unwrap()
    }

    fn at(x: f64, y: f64) -> LiveState {
        LiveState { position_ned: [x, y, -1.5], velocity_ned: [0.0; 3], attitude: [1.0, 0.0, 0.0, 0.0], rotor_rpm: None }
    }

    #[test]
    fn plans_the_dubins_mission_from_the_live_position_at_its_altitude() {
        let p = RealSpace2d { mission: dubins(), seed: 0 };
        let plan = p.plan(&at(0.02, -0.03)).unwrap();
        assert_eq!(plan.knots[0], [0.02, -0.03, -1.5]);
        assert_eq!(plan.knots.len(), 21);
        assert!(plan.knots.iter().all(|k| k[2] == -1.5));
        let last = plan.knots.last().unwrap();
        assert!((0.95..=1.05).contains(&last[0]) && (0.45..=0.55).contains(&last[1]), "{last:?}");
        let s = &plan.summary;
        assert_eq!(s.status, "safe");
        assert!(s.risk.unwrap() <= s.risk_bound && s.clearance.len() == 2 && s.clearance.iter().all(|c| c.1 > 0.0), "{s:?}");
        assert!((s.duration_s - 2.0).abs() < 1e-12);
        assert_eq!(plan.tube.len(), 21);
        assert!(plan.tube[5].mahalanobis(plan.tube[5].mean) == 0.0);
    }

    #[test]
    fn refuses_to_plan_from_outside_or_inside_an_obstacle() {
        let p = RealSpace2d { mission: dubins(), seed: 0 };
        let e = p.plan(&at(-0.68, 2.31)).unwrap_err();
        assert!(matches!(e, PlanError::OutsideBounds { .. }) && e.to_string().contains("fly it into the mission area"), "{e}");
        let e = p.plan(&at(0.5, 0.25)).unwrap_err();
        assert!(e.to_string().contains("inside obstacle obstacle 0"), "{e}");
    }

    #[test]
    fn mahalanobis_of_a_tube_step() {
        let t = TubeStep { mean: [1.0, 0.0], cov: [[4.0, 0.0], [0.0, 1.0]] };
        assert!((t.mahalanobis([3.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((t.mahalanobis([1.0, 2.0]) - 2.0).abs() < 1e-12);
    }
}
