//! The boundary between the ground station and a planner: the live state goes in
//! ([`LiveState`]), a timed plan with its flow tube and summary comes out ([`FlightPlan`]).
//!
//! [`RealSpace2d`] wraps the project's real-space generate-and-test planner for 2-D missions
//! (the Dubins model; positions are north, east). The 2-D plan is flown at the altitude the
//! vehicle has when planning starts.
//!
//! [`Latent3d`] wraps the latent-space planner for learned quadrotor missions (`kind:
//! learned`): it plans from the full live state (position, velocity, attitude and body
//! rates) and returns 3-D knots with the planned rotor speeds.

use blackbird::RotorSpeeds;
use laplass::learn::model::LearnedModel;
use laplass::model::StartDistribution;
use laplass::plan::{MissionPlanner, PlanReport};
use laplass::planner::PlanStatus;
use laplass::reference::Reference;
use laplass_problem::layout::ControlLayout;
use laplass_problem::mission::{LearnedSpec, Mission, ModelSpec};
use laplass_problem::settings::PlannerSettings;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use std::sync::Arc;

/// The vehicle's state when planning starts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveState {
    pub position_ned: [f64; 3],
    pub velocity_ned: [f64; 3],
    /// Body → NED, w x y z.
    pub attitude: [f64; 4],
    /// Body angular velocity [rad/s] (ATTITUDE_QUATERNION's or ATTITUDE's roll, pitch and
    /// yaw speeds); zero until the vehicle reports it.
    pub body_rates: [f64; 3],
    pub rotor_rpm: Option<RotorSpeeds>,
}

impl LiveState {
    /// The first channel that is not a finite number, if any: telemetry is data from the
    /// network, and a NaN start would make a NaN plan.
    pub fn non_finite(&self) -> Option<&'static str> {
        let groups: [(&'static str, &[f64]); 4] = [
            ("position", &self.position_ned),
            ("velocity", &self.velocity_ned),
            ("attitude", &self.attitude),
            ("body rates", &self.body_rates),
        ];
        let rotors = self.rotor_rpm.as_ref().map(|r| r.as_slice().iter().all(|v| v.is_finite()));
        groups
            .into_iter()
            .find(|(_, v)| v.iter().any(|x| !x.is_finite()))
            .map(|(name, _)| name)
            .or((rotors == Some(false)).then_some("rotor speeds"))
    }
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

    /// Mahalanobis distance of `p` from the tube between this step and `next`: from the
    /// Gaussian interpolated (mean and covariance, linearly) at the point of the segment
    /// between their means nearest to `p`. The vehicle flies between the steps, and a tube
    /// whose ellipses are narrower than the steps are long (centimetres against 25 cm at
    /// 2.5 m/s) would otherwise put a vehicle exactly on the path between two of them out.
    pub fn mahalanobis_between(&self, next: &TubeStep, p: [f64; 2]) -> f64 {
        let (a, b) = (self.mean, next.mean);
        let ab = [b[0] - a[0], b[1] - a[1]];
        let len2 = ab[0] * ab[0] + ab[1] * ab[1];
        let s = if len2 > 0.0 { (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let mix = |u: f64, v: f64| (1.0 - s) * u + s * v;
        let c = |i: usize, j: usize| mix(self.cov[i][j], next.cov[i][j]);
        TubeStep { mean: [mix(a[0], b[0]), mix(a[1], b[1])], cov: [[c(0, 0), c(0, 1)], [c(1, 0), c(1, 1)]] }
            .mahalanobis(p)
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
    /// The stopping tail's length [s], part of `duration_s`, where the plan has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stopping_tail_s: Option<f64>,
}

impl PlanSummary {
    /// The summary of `report`, a plan of `knots` knots `dt` apart from `start` (x-y).
    fn of(
        planner: &str,
        status: String,
        m: &Mission,
        report: &PlanReport,
        knots: usize,
        dt: f64,
        start: [f64; 2],
    ) -> Self {
        PlanSummary {
            planner: planner.to_owned(),
            status,
            risk_bound: m.risk_bound,
            risk: report.risk,
            cost: report.cost,
            duration_s: knots.saturating_sub(1) as f64 * dt,
            clearance: report.clearance.iter().enumerate().map(|(k, c)| (obstacle_name(m, k), *c)).collect(),
            iterations: report.iterations,
            plan_ms: report.plan_ms,
            start,
            stopping_tail_s: report.stopping_tail.as_ref().map(|t| t.steps as f64 * dt),
        }
    }

    /// The lines shown to the operator.
    pub fn lines(&self) -> Vec<String> {
        let mut l = vec![
            format!("planner     {} ({})", self.planner, self.status),
            format!(
                "risk        {} estimated, bound {}",
                self.risk.map_or("-".into(), |r| format!("{r:.4}")),
                self.risk_bound
            ),
            format!("cost        {}", self.cost.map_or("-".into(), |c| format!("{c:.3}"))),
            format!("duration    {:.2} s from ({:.2}, {:.2})", self.duration_s, self.start[0], self.start[1]),
            format!("iterations  {}, planning time {:.0} ms", self.iterations, self.plan_ms),
        ];
        if let Some(t) = self.stopping_tail_s {
            l.push(format!(
                "stop        held at the last target for the last {t:.1} s, at rest in the goal: validated with the plan"
            ));
        }
        l.extend(self.clearance.iter().map(|(n, c)| format!("clearance   {n}: {c:.3} m")));
        l
    }
}

/// What a plan is asked for besides its start: how many steps, the risk bound it must meet,
/// and whether it may refine. The first plan of a flight gets the mission's ([`PlanBudget::of`]); a replan in flight
/// the steps left of the flight and the part of the bound its flown steps have not spent
/// ([`crate::receding`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlanBudget {
    pub horizon: usize,
    pub risk_bound: f64,
    /// The least spread of the start in north and east [m, one standard deviation]: a replan
    /// in flight starts from a prediction, as uncertain as the flown plan's flow tube there;
    /// zero for a start the vehicle reports (the mission's start spread then stands alone).
    pub start_sigma_ne: [f64; 2],
    /// Whether the mission's refinement (`planner.refine`) may run. Not for a replan in
    /// flight: its plan is due by the hand-over, a replan period (0.5 s) or so away, and
    /// refinement's validations take a second or more, for a few per cent of cost that the
    /// next replan can take up. The first plan and one after a stop have no such deadline.
    pub refine: bool,
}

impl PlanBudget {
    /// The mission's own horizon and risk bound.
    pub fn of(m: &Mission) -> Self {
        PlanBudget { horizon: m.horizon, risk_bound: m.risk_bound, start_sigma_ne: [0.0; 2], refine: true }
    }

    /// The start distribution's half-widths: the mission's, widened in north and east to the
    /// uniform spread of [`Self::start_sigma_ne`] (`sqrt(3) sigma`).
    fn start_halfwidth(&self, m: &Mission) -> DVector<f64> {
        let mut h = DVector::from_column_slice(&m.start.uniform_halfwidth);
        for (k, s) in self.start_sigma_ne.iter().enumerate() {
            h[k] = h[k].max(3f64.sqrt() * s);
        }
        h
    }

    /// `m` with this horizon and risk bound, refined only where this budget lets it.
    fn applied_to(self, m: &Mission) -> Mission {
        let planner = PlannerSettings { refine: m.planner.refine && self.refine, ..m.planner };
        Mission { horizon: self.horizon, risk_bound: self.risk_bound, planner, ..m.clone() }
    }
}

/// A plan to fly.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightPlan {
    /// Positions every `dt` seconds [m, NED].
    pub knots: Vec<[f64; 3]>,
    /// The knot at the plan's horizon, where it reaches the goal; the knots after it are its
    /// stopping tail (`laplass::planner::latent`), validated with it. A replan in flight is
    /// for the steps to this knot, and carries a tail of its own.
    pub goal_knot: usize,
    pub dt: f64,
    /// The vehicle's velocity at the first knot [m/s, NED]: zero for a plan from rest.
    pub start_velocity: [f64; 3],
    /// A plan of position targets' velocity targets at the knots [m/s, NED], streamed as the
    /// velocity setpoint (see `laplass::reference::Reference::of_targets`); None for a path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity_targets: Option<Vec<[f64; 3]>>,
    /// The flow tube at the knots (x-y).
    pub tube: Vec<TubeStep>,
    /// Planned rotor speeds at the knots [rpm], one row per knot in the vehicle's rotor order
    /// (as its ESC_STATUS reports them), from a planner whose model has them (the latent
    /// quadrotor planner); None for the 2-D planner. Streamed as SET_ACTUATOR_CONTROL_TARGET
    /// where the vehicle accepts it (see [`crate::setpoint::Stream`]).
    pub rotor_rpm: Option<Vec<RotorSpeeds>>,
    /// The nominal state at each knot, as the vehicle would report it: where a replan in
    /// flight starts from ([`crate::receding`]). A 2-D plan's has the position only.
    pub states: Vec<LiveState>,
    /// `risk_by_step[k][s]`: the risk of entering obstacle `k` by knot `s + 1`, by the
    /// validator's account (`laplass::plan::PlanReport::risk_by_step`); for a spliced plan,
    /// the pieces' risks added up ([`FlightPlan::splice`]).
    pub risk_by_step: Vec<Vec<f64>>,
    pub summary: PlanSummary,
}

impl FlightPlan {
    /// What the vehicle is told to track: the path through the knots (with the velocity
    /// targets of a plan of targets).
    pub fn reference(&self) -> Reference {
        Reference::with_velocity_targets(
            self.knots.clone(),
            self.dt,
            self.start_velocity,
            self.velocity_targets.clone(),
        )
    }

    /// Whether the plan ends in a stopping tail after its goal knot.
    pub fn has_stopping_tail(&self) -> bool {
        self.goal_knot + 1 < self.knots.len()
    }

    /// The risk of entering any obstacle in the first `steps` steps of this plan, summed over
    /// the obstacles as the validator sums a whole plan's. A replan from knot `steps` that
    /// meets the bound less this keeps the flight within the bound: the flight collides only
    /// if it collides in the first steps or in the replan (a union bound).
    pub fn risk_of_first(&self, steps: usize) -> f64 {
        match steps {
            0 => 0.0,
            n => self.risk_by_step.iter().filter(|r| !r.is_empty()).map(|r| r[(n - 1).min(r.len() - 1)]).sum(),
        }
    }

    /// This plan flown to knot `at`, then `next`, which starts there (its first knot replaces
    /// knot `at`): one plan from this one's start, so that the stream, the monitor and the
    /// rotor speeds carry on without a restart. The summary stays this plan's.
    ///
    /// # Panics
    /// When `at` is not a knot of this plan, or the plans' steps or obstacles differ.
    pub fn splice(&self, at: usize, next: &FlightPlan) -> FlightPlan {
        assert!(at < self.knots.len(), "splice at knot {at} of {}", self.knots.len());
        assert!((self.dt - next.dt).abs() < 1e-12, "spliced plans share their step");
        assert_eq!(self.risk_by_step.len(), next.risk_by_step.len(), "spliced plans share their obstacles");
        fn joined<T: Clone>(a: &[T], b: &[T], at: usize) -> Vec<T> {
            a[..at].iter().chain(b).cloned().collect()
        }
        let rotor_rpm = match (&self.rotor_rpm, &next.rotor_rpm) {
            (Some(a), Some(b)) => Some(joined(a, b, at)),
            (None, None) => None,
            _ => panic!("spliced plans both have rotor speeds or neither has"),
        };
        let velocity_targets = match (&self.velocity_targets, &next.velocity_targets) {
            (Some(a), Some(b)) => Some(joined(a, b, at)),
            (None, None) => None,
            _ => panic!("spliced plans both have velocity targets or neither has"),
        };
        FlightPlan {
            knots: joined(&self.knots, &next.knots, at),
            goal_knot: at + next.goal_knot,
            dt: self.dt,
            start_velocity: self.start_velocity,
            velocity_targets,
            tube: joined(&self.tube, &next.tube, at),
            rotor_rpm,
            states: joined(&self.states, &next.states, at),
            // By a knot of `next`: this plan's risk by knot `at`, plus `next`'s by that knot.
            risk_by_step: self
                .risk_by_step
                .iter()
                .zip(&next.risk_by_step)
                .map(|(a, b)| {
                    let before = if at == 0 { 0.0 } else { a[at - 1] };
                    a[..at].iter().copied().chain(b.iter().map(|r| before + r)).collect()
                })
                .collect(),
            summary: self.summary.clone(),
        }
    }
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
    #[error("the vehicle's {channel} is {value:.3}, outside the region the model was trained on ([{lo:.3}, {hi:.3}] plus a margin); its predictions cannot be trusted there: bring the vehicle into a state like those in the training flights, or retrain on flights that cover this one")]
    OutsideTrainedRegion { channel: String, value: f64, lo: f64, hi: f64 },
    #[error("the vehicle's state is not one the model knows: {0}")]
    UnknownState(laplass_problem::trained::KnownError),
    #[error("the vehicle reports a non-finite {0}; no plan starts from it: check the vehicle's estimator")]
    NonFiniteState(&'static str),
    /// The planner called a plan safe that the station will not fly: its risk is not a
    /// number, its nominal path enters an obstacle (a damaged model can do both), its
    /// states are not physical, or the plant collides flying it.
    #[error(
        "the plan was refused: {0}; check the model with `laplass eval-model` (and its plans with `laplass plan`)"
    )]
    Refused(String),
    #[error("the planner failed: {0}")]
    Failed(String),
    /// A replan after a hold: the plans flown so far have taken the whole risk bound.
    #[error("the steps flown so far have taken the flight's whole risk bound {bound}; no plan is left that keeps the flight within it")]
    BudgetSpent { bound: f64 },
}

/// The report of a plan the station may offer: safe, with a finite risk, a finite nominal
/// path, and every obstacle's nominal clearance positive. Returns the report and its status.
fn offerable(
    planner: &MissionPlanner<'_>,
    outcome: &laplass::planner::PlanOutcome,
    seed: u64,
) -> Result<(PlanReport, String), PlanError> {
    let report = PlanReport::new(planner, outcome, seed, None);
    let status =
        serde_json::to_value(outcome.status).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default();
    if outcome.status != PlanStatus::Safe {
        return Err(PlanError::NotSafe { status, reason: outcome.reason.clone() });
    }
    if !report.risk.is_some_and(f64::is_finite) {
        return Err(PlanError::Refused(format!("its risk is {:?}", report.risk)));
    }
    if report.states.iter().flatten().chain(report.controls.iter().flatten()).any(|v| !v.is_finite()) {
        return Err(PlanError::Refused("its nominal states or controls are not all finite".into()));
    }
    if let Some(why) = report.physical_refusal() {
        return Err(PlanError::Refused(why));
    }
    if let Some((k, c)) = report.clearance.iter().enumerate().find(|(_, c)| !(c.is_finite() && **c > 0.0)) {
        return Err(PlanError::Refused(format!(
            "its nominal path comes {c:.3} m from {} (inside it)",
            obstacle_name(planner.mission, k)
        )));
    }
    Ok((report, status))
}

/// Something that turns the live state into a plan.
pub trait Planner: Send {
    fn name(&self) -> &str;
    /// Whether planning needs the rotor speeds (the ground station then waits for them).
    fn needs_rotor_speeds(&self) -> bool;
    /// Whether the planner's model starts from rest (the ground station then waits for the
    /// vehicle to stop before planning).
    fn starts_from_rest(&self) -> bool;
    /// A plan from `state` for `budget`'s horizon and risk bound.
    fn plan(&self, state: &LiveState, budget: PlanBudget) -> Result<FlightPlan, PlanError>;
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

    fn starts_from_rest(&self) -> bool {
        true
    }

    fn plan(&self, state: &LiveState, budget: PlanBudget) -> Result<FlightPlan, PlanError> {
        let m = &budget.applied_to(&self.mission);
        if let Some(channel) = state.non_finite() {
            return Err(PlanError::NonFiniteState(channel));
        }
        let [x, y, z] = state.position_ned;
        if !m.state_bounds.contains(&[x, y]) {
            return Err(PlanError::OutsideBounds {
                x,
                y,
                min: m.state_bounds.min.clone(),
                max: m.state_bounds.max.clone(),
            });
        }
        let here = DVector::from_vec(vec![x, y]);
        if let Some(k) = m.obstacles.iter().position(|o| o.ellipsoid.contains(&here)) {
            return Err(PlanError::InsideObstacle { x, y, name: obstacle_name(m, k) });
        }
        // The mission's start spread stays: it stands for where the vehicle may really be.
        let start = StartDistribution::Uniform { mean: here, halfwidth: budget.start_halfwidth(m) };
        let planner = MissionPlanner::new(m).map_err(|e| PlanError::Failed(e.to_string()))?.with_start(start);
        let outcome = planner.plan(self.seed).map_err(|e| PlanError::Failed(e.to_string()))?;
        let (report, status) = offerable(&planner, &outcome, self.seed)?;
        let dt = m.model.dt();
        let knots: Vec<[f64; 3]> = report.states.iter().map(|s| [s[0], s[1], z]).collect();
        let tube = tube_xy(&report);
        let summary = PlanSummary::of(self.name(), status, m, &report, knots.len(), dt, [x, y]);
        // The car's state is its position; the velocity is the path's.
        let states = (0..knots.len())
            .map(|k| LiveState {
                position_ned: knots[k],
                velocity_ned: velocity_at(&knots, k, dt),
                rotor_rpm: None,
                ..state.clone()
            })
            .collect();
        Ok(FlightPlan {
            goal_knot: knots.len() - 1,
            knots,
            dt,
            start_velocity: [0.0; 3],
            velocity_targets: None,
            tube,
            rotor_rpm: None,
            states,
            risk_by_step: report.risk_by_step,
            summary,
        })
    }
}

/// The velocity at knot `k` of `knots` by central differences (one-sided at the ends).
fn velocity_at(knots: &[[f64; 3]], k: usize, dt: f64) -> [f64; 3] {
    let (a, b) = (k.saturating_sub(1), (k + 1).min(knots.len() - 1));
    let span = (b - a).max(1) as f64 * dt;
    [0, 1, 2].map(|i| (knots[b][i] - knots[a][i]) / span)
}

/// The plan's flow tube in x-y: the marginal of each step's Gaussian.
fn tube_xy(report: &PlanReport) -> Vec<TubeStep> {
    report
        .flow_tube
        .iter()
        .map(|t| {
            let n = t.cov.len();
            let c = DMatrix::from_row_iterator(n, n, t.cov.iter().flatten().copied());
            TubeStep { mean: [t.mean[0], t.mean[1]], cov: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]] }
        })
        .collect()
}

/// The latent-space planner for learned quadrotor missions.
pub struct Latent3d {
    pub mission: Mission,
    pub seed: u64,
    /// Closed-loop flights of each plan by the plant before it is offered (0: none). The
    /// plant is the embedded simulated vehicle: the check is of the vehicle flown with
    /// `--sim`, and only a sanity check of any other.
    pub plant_runs: usize,
    model: Arc<LearnedModel>,
}

/// The closed-loop plant flights of each learned plan against `--sim`: a rate of 0.05 is
/// then resolved to about ±0.015, for 0.12-0.15 s more plan time here (`laplass plan
/// --plant-runs 200` against `--plant-runs 0` on `missions/avoid.yaml`).
pub const PLANT_RUNS: usize = 200;

impl Latent3d {
    /// Loads the mission's model once: every plan (and replan) reuses it, so that loading
    /// is not part of the time from the vehicle's state to its first setpoint.
    pub fn new(mission: Mission, seed: u64) -> Result<Self, laplass_problem::trained::ModelError> {
        let ModelSpec::Learned(spec) = &mission.model else {
            panic!("{}: Latent3d plans `kind: learned` missions", mission.origin);
        };
        let model = Arc::new(LearnedModel::load(&spec.dir)?);
        Ok(Latent3d { mission, seed, plant_runs: 0, model })
    }

    fn spec(&self) -> &LearnedSpec {
        match &self.mission.model {
            ModelSpec::Learned(spec) => spec,
            ModelSpec::Dubins { .. } => unreachable!("checked by Latent3d::new"),
        }
    }

    /// The model's state vector of the live state.
    fn model_state(&self, s: &LiveState) -> Vec<f64> {
        let [w, x, y, z] = s.attitude;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let (roll, pitch, yaw) = q.euler_angles();
        let sample = laplass::learn::dataset::Sample {
            t_us: 0,
            position_ned: s.position_ned,
            velocity_ned: s.velocity_ned,
            quaternion: [q.w, q.i, q.j, q.k],
            euler: [roll, pitch, yaw],
            yaw_unwrapped: yaw,
            body_rates: s.body_rates,
            rpm: s.rotor_rpm.unwrap_or_default(),
            // Only the state is read.
            target: None,
        };
        let spec = self.spec();
        spec.region.with_trained_quaternion_sign(&sample.state(spec.region.layout))
    }
}

impl Planner for Latent3d {
    fn name(&self) -> &str {
        "latent-space (learned quadrotor model)"
    }

    /// The model's state has no rotor speeds, but a vehicle that reports none is not the
    /// rotor-speed-driven quadrotor the model was learned from.
    fn needs_rotor_speeds(&self) -> bool {
        true
    }

    /// The learned model plans from the vehicle's state in flight, as it was trained.
    fn starts_from_rest(&self) -> bool {
        false
    }

    fn plan(&self, state: &LiveState, budget: PlanBudget) -> Result<FlightPlan, PlanError> {
        let m = &budget.applied_to(&self.mission);
        if let Some(channel) = state.non_finite() {
            return Err(PlanError::NonFiniteState(channel));
        }
        let spec = self.spec();
        let x0 = self.model_state(state);
        let [x, y, _] = state.position_ned;
        let position = DVector::from_column_slice(&state.position_ned);
        if (0..3).any(|k| position[k] < m.state_bounds.min[k] || position[k] > m.state_bounds.max[k]) {
            return Err(PlanError::OutsideBounds {
                x,
                y,
                min: m.state_bounds.min[..3].to_vec(),
                max: m.state_bounds.max[..3].to_vec(),
            });
        }
        if let Some(k) = m.obstacles.iter().position(|o| o.ellipsoid.contains(&position)) {
            return Err(PlanError::InsideObstacle { x, y, name: obstacle_name(m, k) });
        }
        if let Some(k) = spec.region.outside_trained_region(&x0) {
            return Err(PlanError::OutsideTrainedRegion {
                channel: spec.region.layout.channel_names()[k].to_owned(),
                value: x0[k],
                lo: spec.region.state_min[k],
                hi: spec.region.state_max[k],
            });
        }
        spec.region.judge_known(&x0).map_err(PlanError::UnknownState)?;
        let start = StartDistribution::Uniform { mean: DVector::from_vec(x0), halfwidth: budget.start_halfwidth(m) };
        let planner = MissionPlanner::with_model(m, Some(self.model.clone())).with_start(start);
        let outcome = planner.plan(self.seed).map_err(|e| PlanError::Failed(e.to_string()))?;
        let (mut report, status) = offerable(&planner, &outcome, self.seed)?;
        let rows = |v: &[Vec<f64>]| v.iter().map(|x| DVector::from_column_slice(x)).collect::<Vec<_>>();
        let (states, controls) = (rows(&report.states), rows(&report.controls));
        let reference = planner.reference(&states, &controls).expect("a learned mission");
        if self.plant_runs > 0 {
            report.plant =
                planner.plant_check(&reference, &controls, outcome.tube.as_ref(), self.plant_runs, self.seed);
            if let Some(why) = report.physical_refusal() {
                return Err(PlanError::Refused(why));
            }
        }
        let knots = reference.knots().to_vec();
        // A plan of rotor speeds has one row per knot: the last knot keeps the last planned
        // speeds. A plan of position targets has none: they are in the reference.
        let targets = spec.region.control == ControlLayout::PositionTarget;
        let rotor_rpm: Option<Vec<RotorSpeeds>> = (!targets).then(|| {
            let mut rpm: Vec<RotorSpeeds> = report.controls.iter().map(|u| RotorSpeeds::from_slice(u)).collect();
            rpm.extend(rpm.last().copied());
            rpm
        });
        let summary = PlanSummary::of(self.name(), status, m, &report, knots.len(), spec.region.dt_s, [x, y]);
        let layout = spec.region.layout;
        let nominal: Vec<[f64; 3]> = report.states.iter().map(|x| layout.position(x)).collect();
        let states = report
            .states
            .iter()
            .enumerate()
            .map(|(k, x)| LiveState {
                position_ned: layout.position(x),
                velocity_ned: match layout.velocity_channels() {
                    Some(c) => c.map(|i| x[i]),
                    None => velocity_at(&nominal, k, spec.region.dt_s),
                },
                attitude: layout.attitude(x),
                body_rates: layout.body_rate_channels().map_or([0.0; 3], |c| c.map(|i| x[i])),
                rotor_rpm: rotor_rpm.as_ref().map(|r| r[k]),
            })
            .collect();
        Ok(FlightPlan {
            knots,
            goal_knot: m.horizon,
            dt: spec.region.dt_s,
            start_velocity: reference.start_velocity(),
            velocity_targets: reference.velocity_targets().map(<[_]>::to_vec),
            tube: tube_xy(&report),
            rotor_rpm,
            states,
            risk_by_step: report.risk_by_step,
            summary,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dubins() -> Mission {
        laplass_problem::mission::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../missions/dubins.yaml"
        )))
        .unwrap()
    }

    fn at(x: f64, y: f64) -> LiveState {
        LiveState {
            position_ned: [x, y, -1.5],
            velocity_ned: [0.0; 3],
            attitude: [1.0, 0.0, 0.0, 0.0],
            body_rates: [0.0; 3],
            rotor_rpm: None,
        }
    }

    #[test]
    fn no_plan_from_a_non_finite_state() {
        let p = RealSpace2d { mission: dubins(), seed: 0 };
        let mut s = at(0.02, f64::NAN);
        assert!(matches!(p.plan(&s, PlanBudget::of(&p.mission)), Err(PlanError::NonFiniteState("position"))));
        s = LiveState { velocity_ned: [0.0, f64::INFINITY, 0.0], ..at(0.0, 0.0) };
        assert!(matches!(p.plan(&s, PlanBudget::of(&p.mission)), Err(PlanError::NonFiniteState("velocity"))));
        s = LiveState { rotor_rpm: Some(RotorSpeeds([1.0, f64::NAN, 1.0, 1.0])), ..at(0.0, 0.0) };
        assert_eq!(s.non_finite(), Some("rotor speeds"));
    }

    #[test]
    fn plans_the_dubins_mission_from_the_live_position_at_its_altitude() {
        let p = RealSpace2d { mission: dubins(), seed: 0 };
        let plan = p.plan(&at(0.02, -0.03), PlanBudget::of(&p.mission)).unwrap();
        assert_eq!(plan.knots[0], [0.02, -0.03, -1.5]);
        assert_eq!(plan.knots.len(), 21);
        assert!(plan.knots.iter().all(|k| k[2] == -1.5));
        let last = plan.knots.last().unwrap();
        assert!((0.95..=1.05).contains(&last[0]) && (0.45..=0.55).contains(&last[1]), "{last:?}");
        let s = &plan.summary;
        assert_eq!(s.status, "safe");
        assert!(
            s.risk.unwrap() <= s.risk_bound && s.clearance.len() == 2 && s.clearance.iter().all(|c| c.1 > 0.0),
            "{s:?}"
        );
        assert!((s.duration_s - 2.0).abs() < 1e-12);
        assert_eq!(plan.tube.len(), 21);
        assert!(plan.tube[5].mahalanobis(plan.tube[5].mean) == 0.0);
    }

    #[test]
    fn refuses_to_plan_from_outside_or_inside_an_obstacle() {
        let p = RealSpace2d { mission: dubins(), seed: 0 };
        let e = p.plan(&at(-0.68, 2.31), PlanBudget::of(&p.mission)).unwrap_err();
        assert!(
            matches!(e, PlanError::OutsideBounds { .. }) && e.to_string().contains("fly it into the mission area"),
            "{e}"
        );
        let e = p.plan(&at(0.5, 0.25), PlanBudget::of(&p.mission)).unwrap_err();
        assert!(e.to_string().contains("inside obstacle obstacle 0"), "{e}");
    }

    fn avoid() -> Mission {
        laplass_problem::mission::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../missions/avoid.yaml"
        )))
        .unwrap()
    }

    /// The live state a vehicle in the mission's start state reports.
    fn at_start(m: &Mission) -> LiveState {
        let s = &m.start.mean;
        LiveState {
            position_ned: [s[0], s[1], s[2]],
            velocity_ned: [s[3], s[4], s[5]],
            attitude: [s[6], s[7], s[8], s[9]],
            body_rates: [s[10], s[11], s[12]],
            rotor_rpm: Some(RotorSpeeds([10_500.0; 4])),
        }
    }

    #[test]
    fn a_replan_in_flight_does_not_refine_and_a_first_plan_refines_as_the_mission_says() {
        let m = laplass_problem::mission::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../missions/hover.yaml"
        )))
        .unwrap();
        assert!(m.planner.refine);
        assert!(PlanBudget::of(&m).applied_to(&m).planner.refine);
        assert!(!PlanBudget { refine: false, ..PlanBudget::of(&m) }.applied_to(&m).planner.refine);
        // The paper's case study stops at the loop's plan, as the paper does.
        let paper = avoid();
        assert!(!PlanBudget::of(&paper).applied_to(&paper).planner.refine);
    }

    #[test]
    fn plans_the_learned_mission_from_the_live_state_in_flight() {
        let m = avoid();
        let p = Latent3d::new(m.clone(), 0).unwrap();
        assert!(p.needs_rotor_speeds() && !p.starts_from_rest());
        let plan = p.plan(&at_start(&m), PlanBudget::of(&p.mission)).unwrap();
        assert_eq!(plan.knots.len(), m.horizon + 1);
        assert_eq!(plan.knots[0], [m.start.mean[0], m.start.mean[1], m.start.mean[2]]);
        assert!((plan.dt - 0.1).abs() < 1e-12);
        let rpm = plan.rotor_rpm.as_ref().unwrap();
        assert_eq!(rpm.len(), plan.knots.len());
        let b = &m.control_bounds;
        assert!(rpm.iter().all(|u| (0..4).all(|k| b.min[k] <= u[k] && u[k] <= b.max[k])));
        let s = &plan.summary;
        assert_eq!(s.status, "safe");
        assert!(s.risk.unwrap() <= s.risk_bound && s.clearance.iter().all(|c| c.1 > 0.0), "{s:?}");
        let end = plan.knots.last().unwrap();
        let g = &m.goal.aabb;
        assert!((0..3).all(|k| g.min[k] <= end[k] && end[k] <= g.max[k]), "{end:?}");
    }

    /// Receding-horizon flight replans from a knot of the flown plan, for the steps and the
    /// risk that are left; the new plan starts at that knot and the spliced plan stays within
    /// the mission's bound. A knot whose state the model does not know (the Blackbird model
    /// does not know the bank its own plans take round the pillar) is refused by name, as any
    /// start is, and the station flies on.
    #[test]
    fn replans_the_learned_mission_from_a_knot_of_its_own_plan() {
        let m = avoid();
        let p = Latent3d::new(m.clone(), 0).unwrap();
        let plan = p.plan(&at_start(&m), PlanBudget::of(&m)).unwrap();
        let known: Vec<bool> =
            plan.states.iter().map(|s| p.spec().region.judge_known(&p.model_state(s)).is_ok()).collect();
        eprintln!("knots the model knows: {known:?}");
        let budget_at = |k: usize| PlanBudget {
            horizon: m.horizon - k,
            risk_bound: m.risk_bound - plan.risk_of_first(k),
            start_sigma_ne: [0.0; 2],
            refine: false,
        };
        // The first knot in flight whose replan is offered: the Blackbird model's plans from
        // its own predicted states are mostly refused as not physical (`laplass plan` shows
        // why: velocities that disagree with the positions), each refused by name.
        let (k, next) = (5..m.horizon - 5)
            .filter(|&k| known[k])
            .find_map(|k| match p.plan(&plan.states[k], budget_at(k)) {
                Ok(next) => Some((k, next)),
                Err(e @ (PlanError::Refused(_) | PlanError::NotSafe { .. })) => {
                    eprintln!("knot {k}: {e}");
                    None
                }
                Err(e) => panic!("knot {k}: {e}"),
            })
            .expect("a replan from a knot in flight");
        let budget = budget_at(k);
        assert_eq!(next.knots.len(), m.horizon - k + 1);
        assert_eq!(next.knots[0], plan.knots[k]);
        assert!(next.summary.risk.unwrap() <= budget.risk_bound, "{:?} over {budget:?}", next.summary.risk);
        let spliced = plan.splice(k, &next);
        assert_eq!(spliced.knots.len(), plan.knots.len());
        assert_eq!(spliced.rotor_rpm.as_ref().unwrap().len(), plan.knots.len());
        let whole = spliced.risk_of_first(m.horizon);
        assert!(whole <= m.risk_bound + 1e-12, "the spliced plan takes {whole}");
        let end = spliced.knots.last().unwrap();
        let g = &m.goal.aabb;
        assert!((0..3).all(|i| g.min[i] <= end[i] && end[i] <= g.max[i]), "{end:?}");
        if let Some(u) = (1..m.horizon - 5).find(|&k| !known[k]) {
            let e = p.plan(&plan.states[u], budget_at(u)).unwrap_err();
            assert!(matches!(e, PlanError::UnknownState(_)), "knot {u}: {e}");
        }
    }

    #[test]
    fn refuses_a_live_state_the_model_never_saw() {
        let m = avoid();
        let p = Latent3d::new(m.clone(), 0).unwrap();
        let mut s = at_start(&m);
        s.body_rates[2] = -9.0;
        let e = p.plan(&s, PlanBudget::of(&p.mission)).unwrap_err();
        assert!(matches!(e, PlanError::OutsideTrainedRegion { .. }) && e.to_string().contains("r_radps"), "{e}");
        let mut s = at_start(&m);
        let pillar = &m.obstacles[0].ellipsoid.center;
        s.position_ned = [pillar[0], pillar[1], pillar[2]];
        assert!(p.plan(&s, PlanBudget::of(&p.mission)).unwrap_err().to_string().contains("inside obstacle pillar"));
    }

    #[test]
    fn mahalanobis_of_a_tube_step() {
        let t = TubeStep { mean: [1.0, 0.0], cov: [[4.0, 0.0], [0.0, 1.0]] };
        assert!((t.mahalanobis([3.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((t.mahalanobis([1.0, 2.0]) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn between_two_narrow_steps_on_the_path_is_inside_the_tube() {
        let cov = [[1e-4, 0.0], [0.0, 1e-4]]; // 1 cm, steps 25 cm apart
        let (a, b) = (TubeStep { mean: [0.0, 0.0], cov }, TubeStep { mean: [0.25, 0.0], cov });
        // halfway: 12.5 sigma from either step, on the tube between them
        assert!(a.mahalanobis([0.125, 0.0]) > 12.0 && b.mahalanobis([0.125, 0.0]) > 12.0);
        assert!(a.mahalanobis_between(&b, [0.125, 0.0]) < 1e-12);
        // 2 cm beside the path there: 2 sigma
        assert!((a.mahalanobis_between(&b, [0.125, 0.02]) - 2.0).abs() < 1e-9);
        // beyond the end: the end step's distance
        assert!((a.mahalanobis_between(&b, [0.30, 0.0]) - b.mahalanobis([0.30, 0.0])).abs() < 1e-9);
    }
}
