//! `laplass bench random`: generated missions with 1 to 8 obstacles, for the route choice
//! and the safety constraints of obstacles that bind together.
//!
//! Mission `i` of size `n` keeps a base mission's start, goal, bounds, horizon and planner,
//! and draws `n` obstacles from a seed derived from the bench seed, `n` and `i`: centres at a
//! uniform step of the base mission's obstacle-free plan (from a fifth to four fifths of its
//! steps: a learned vehicle's free path need not be straight) and up to a quarter of the
//! start-to-goal distance to either side of it, sizes uniform in a band scaled by that
//! distance (ellipses of any orientation for the Dubins car; round pillars spanning the
//! flight's heights for a learned model). A draw that holds the start spread, reaches into
//! the goal box or leaves the state bounds is drawn again.
//!
//! Every plan called safe is checked by the independent Monte Carlo of the mission's model
//! and, for a learned model, flown by the plant in closed loop. Every mission is also
//! planned by the margin reference ([`MissionPlanner::margin_reference`] over every route for
//! the Dubins car, the eight shortest for a learned model), which needs no validator: a
//! mission is *feasible* when the reference finds a plan, and the planner's cost is
//! compared with the reference's.

use super::Spread;
use crate::model::sample_seed;
use crate::plan::MissionPlanner;
use crate::planner::PlanStatus;
use crate::risk::RiskError;
use laplass_problem::mission::{Mission, ModelSpec, Obstacle};
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

/// Largest obstacle inflation the margin reference tries, as a share of the start-to-goal
/// distance.
const REFERENCE_MAX_MARGIN: f64 = 0.3;
/// Routes the margin reference searches: every choice of side for up to six obstacles.
const REFERENCE_ROUTES: usize = 64;
/// Routes the margin reference searches for a learned mission: each of its plans is a
/// sequential convex run through the learned model, and each margin's check the mission's
/// `mc_samples` of its rollouts, so the eight shortest (the planner's own two batches of
/// four).
const LEARNED_REFERENCE_ROUTES: usize = 8;
/// Closed-loop plant flights per learned plan (see [`MissionPlanner::plant_check`]).
const PLANT_RUNS: usize = 200;
/// Draws of one obstacle before the mission is given up on.
const MAX_DRAWS: usize = 1000;

/// One generated mission, planned.
#[derive(Debug, Clone, Serialize)]
pub struct RandomTrial {
    pub obstacles: usize,
    pub index: usize,
    pub status: PlanStatus,
    pub reason: Option<String>,
    pub plan_ms: f64,
    /// Routes whose loop ran, and routes considered.
    pub routes_run: usize,
    pub routes: usize,
    pub iterations: usize,
    /// Whether the refinement post-step ran on the kept plan's route (see
    /// `planner.refine_min_gain`).
    pub refined: bool,
    pub risk: Option<f64>,
    pub mc_risk: Option<f64>,
    pub mc_std_error: Option<f64>,
    /// Closed-loop plant collision rate of a learned plan called safe.
    pub plant_risk: Option<f64>,
    pub plant_std_error: Option<f64>,
    /// Whether a learned plan called safe is physically consistent (see
    /// `laplass::plan::consistency`): one that is not is not offered to fly.
    pub consistent: Option<bool>,
    pub cost: Option<f64>,
    /// The margin reference's cost: `None` when it found no plan.
    pub reference_cost: Option<f64>,
    pub obstacles_drawn: Vec<ObstacleDrawn>,
}

/// A drawn obstacle, for reproducing a mission by hand.
#[derive(Debug, Clone, Serialize)]
pub struct ObstacleDrawn {
    pub center: Vec<f64>,
    pub semi_axes: Vec<f64>,
    pub angle_deg: f64,
}

/// What one size of mission gave.
#[derive(Debug, Clone, Serialize)]
pub struct SizeSummary {
    pub obstacles: usize,
    pub missions: usize,
    pub planned_safe: f64,
    /// Of the plans called safe, the share whose Monte Carlo rate is within delta plus three
    /// standard errors.
    pub mc_safe_within_3se: f64,
    /// Of the learned plans called safe, the share the plant flies within delta plus three
    /// standard errors (`None` for Dubins).
    pub plant_safe_within_3se: Option<f64>,
    /// Of all missions, the share planned safe whose plan is also physically consistent and
    /// flown by the plant within delta plus three standard errors: what a ground station
    /// offers to fly (`None` for Dubins).
    pub flyable: Option<f64>,
    pub infeasible: f64,
    pub iteration_limit: f64,
    /// Missions the reference found a plan for.
    pub feasible: usize,
    /// Of those, the share the planner did not call safe.
    pub feasible_not_safe: f64,
    pub plan_ms: Option<Spread>,
    pub routes_run: Option<Spread>,
    /// Of the plans called safe, the share whose route ran the refinement post-step.
    pub refined: f64,
    pub cost_over_reference: Option<Spread>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RandomReport {
    pub base_mission: String,
    pub model: &'static str,
    pub risk_bound: f64,
    pub samples: usize,
    pub mc_samples: usize,
    pub routes: usize,
    pub safety_constraints: laplass_problem::settings::SafetyConstraints,
    pub safety_form: laplass_problem::settings::SafetyForm,
    pub seed: u64,
    pub summaries: Vec<SizeSummary>,
    pub trials: Vec<RandomTrial>,
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum RandomBenchError {
    #[error(transparent)]
    Model(#[from] laplass_problem::trained::ModelError),
    #[error("assessing the risk of a candidate: {0}")]
    Risk(#[from] RiskError),
    #[error("{0}")]
    Draw(String),
}

/// Plans `per_size` generated missions of each size in `sizes` from `base`.
pub fn random(
    base: &Mission,
    sizes: &[usize],
    per_size: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<RandomReport, RandomBenchError> {
    let model = match &base.model {
        ModelSpec::Dubins { .. } => None,
        ModelSpec::Learned(spec) => Some(std::sync::Arc::new(crate::learn::model::LearnedModel::load(&spec.dir)?)),
    };
    let free = MissionPlanner::with_model(base, model.clone())
        .plan_without_obstacles()
        .map_err(|e| {
            RandomBenchError::Draw(format!("{}: no plan without obstacles to draw them along: {e}", base.origin))
        })?
        .positions;
    let mut trials = Vec::new();
    let total = sizes.len() * per_size;
    for &n in sizes {
        for i in 0..per_size {
            let mut rng = Pcg64Mcg::seed_from_u64(sample_seed(sample_seed(seed, n as u64), i as u64));
            let (mission, drawn) = draw(base, &free, n, &mut rng)?;
            let planner = MissionPlanner::with_model(&mission, model.clone());
            let plan_seed = sample_seed(seed ^ 0x7261_6e64, (n * 1000 + i) as u64);
            let outcome = planner.plan(plan_seed)?;
            let plan = outcome.plan().filter(|_| outcome.status == PlanStatus::Safe);
            let mc = plan.map(|p| planner.monte_carlo(&p.candidate.controls, plan_seed));
            let plant_risk = plan.and_then(|p| {
                let c = &p.candidate;
                planner.plant_check(
                    &planner.reference(&c.states, &c.controls)?,
                    &c.controls,
                    None,
                    PLANT_RUNS,
                    plan_seed,
                )
            });
            // the margin's scale: the start-to-goal distance, in position coordinates (the
            // car's whole state, a learned state's first three)
            let (routes, dim) = match &mission.model {
                ModelSpec::Dubins { .. } => (REFERENCE_ROUTES, mission.start.mean.len()),
                ModelSpec::Learned(_) => (LEARNED_REFERENCE_ROUTES, 3),
            };
            let scale =
                (goal_centre(&mission).rows(0, dim) - DVector::from_column_slice(&mission.start.mean[..dim])).norm();
            let reference_cost =
                planner.margin_reference(plan_seed, REFERENCE_MAX_MARGIN * scale, routes).map(|(_, c)| c.cost);
            trials.push(RandomTrial {
                obstacles: n,
                index: i,
                status: outcome.status,
                reason: outcome.reason.clone(),
                plan_ms: outcome.timings.total.as_secs_f64() * 1e3,
                routes_run: outcome.starts,
                routes: outcome.routes.len().max(1),
                iterations: outcome.iterations.len(),
                refined: outcome.refinement.is_some(),
                risk: plan.map(|p| p.risk.total),
                mc_risk: mc.map(|r| r.rate),
                mc_std_error: mc.map(|r| r.std_error()),
                plant_risk: plant_risk.as_ref().map(|c| c.collision_rate),
                plant_std_error: plant_risk.as_ref().map(|c| c.collision_std_error),
                consistent: plan
                    .and_then(|p| planner.consistency(&p.candidate.states, &p.candidate.controls))
                    .map(|c| c.consistent()),
                cost: plan.map(|p| p.candidate.cost),
                reference_cost,
                obstacles_drawn: drawn,
            });
            progress(trials.len(), total);
        }
    }
    let delta = base.risk_bound;
    let learned = matches!(base.model, ModelSpec::Learned(_));
    let summaries = sizes.iter().map(|&n| summarise(n, delta, &trials, learned)).collect();
    Ok(RandomReport {
        base_mission: base.name.clone(),
        model: base.model.kind(),
        risk_bound: delta,
        samples: base.planner.samples,
        mc_samples: base.planner.mc_samples,
        routes: base.planner.routes,
        safety_constraints: base.planner.safety_constraints,
        safety_form: base.planner.safety_form,
        seed,
        summaries,
        trials,
    })
}

/// `base` with `n` drawn obstacles instead of its own, along its obstacle-free path `free`
/// (positions `0..=T`; see the module docs).
fn draw(
    base: &Mission,
    free: &[DVector<f64>],
    n: usize,
    rng: &mut Pcg64Mcg,
) -> Result<(Mission, Vec<ObstacleDrawn>), RandomBenchError> {
    let dim = base.model.position_indices().len();
    let start = DVector::from_column_slice(&base.start.mean[..dim]);
    let goal = goal_centre(base).rows(0, dim).into_owned();
    let length = (&goal - &start).norm();
    let steps = free.len() - 1;
    let spread = (0..dim).map(|k| base.start.uniform_halfwidth[k]).fold(0.0, f64::max) * 3f64.sqrt();
    let g = &base.goal.aabb;
    let b = &base.state_bounds;
    let mut obstacles = Vec::with_capacity(n);
    let mut drawn = Vec::with_capacity(n);
    for k in 0..n {
        let (ellipsoid, record) = (0..MAX_DRAWS)
            .find_map(|_| {
                let t = ((rng.random_range(0.2..0.8) * steps as f64).round() as usize).clamp(1, steps.max(1));
                let side = rng.random_range(-0.25..0.25);
                let heading = &free[(t + 1).min(steps)] - &free[t - 1];
                let across = {
                    let mut a = DVector::zeros(dim);
                    a[0] = -heading[1];
                    a[1] = heading[0];
                    a / heading[0].hypot(heading[1]).max(1e-12)
                };
                let mut center = &free[t] + &across * (side * length);
                let (axes, angle): (Vec<f64>, f64) = if dim == 2 {
                    let axes = vec![rng.random_range(0.04..0.12) * length, rng.random_range(0.04..0.12) * length];
                    (axes, rng.random_range(0.0..180.0))
                } else {
                    // A pillar spanning the flight's heights.
                    let r = rng.random_range(0.04..0.08) * length;
                    center[2] = 0.5 * (b.min[2] + b.max[2]);
                    (vec![r, r, 0.5 * (b.max[2] - b.min[2])], 0.0)
                };
                let rotation = if dim == 2 {
                    let a = angle.to_radians();
                    DMatrix::from_row_slice(2, 2, &[a.cos(), -a.sin(), a.sin(), a.cos()])
                } else {
                    DMatrix::identity(3, 3)
                };
                let e = Ellipsoid::from_semi_axes(center.clone(), &axes, &rotation);
                let holds_start = e.signed_distance(&start) < spread;
                // The goal box's point nearest the centre.
                let in_goal = e.contains(&DVector::from_fn(dim, |j, _| e.center[j].clamp(g.min[j], g.max[j])));
                let in_bounds = (0..dim).all(|j| e.center[j] > b.min[j] && e.center[j] < b.max[j]);
                (!holds_start && !in_goal && in_bounds).then(|| {
                    let record =
                        ObstacleDrawn { center: center.iter().copied().collect(), semi_axes: axes, angle_deg: angle };
                    (e, record)
                })
            })
            .ok_or_else(|| {
                RandomBenchError::Draw(format!("no room for obstacle {k} of {n} after {MAX_DRAWS} draws"))
            })?;
        obstacles.push(Obstacle { name: Some(format!("o{k}")), ellipsoid });
        drawn.push(record);
    }
    let mission = Mission { name: format!("{}-random-{n}", base.name), obstacles, ..base.clone() };
    Ok((mission, drawn))
}

/// The centre of the goal box, every state coordinate.
fn goal_centre(m: &Mission) -> DVector<f64> {
    let g = &m.goal.aabb;
    DVector::from_iterator(g.min.len(), g.min.iter().zip(&g.max).map(|(a, b)| 0.5 * (a + b)))
}

fn summarise(n: usize, delta: f64, all: &[RandomTrial], learned: bool) -> SizeSummary {
    let trials: Vec<&RandomTrial> = all.iter().filter(|t| t.obstacles == n).collect();
    let share = |k: usize, d: usize| if d == 0 { 0.0 } else { k as f64 / d as f64 };
    let safe: Vec<&&RandomTrial> = trials.iter().filter(|t| t.status == PlanStatus::Safe).collect();
    let within = |r: Option<f64>, se: f64| r.is_some_and(|r| r <= delta + 3.0 * se);
    let mc_ok = safe.iter().filter(|t| within(t.mc_risk, t.mc_std_error.unwrap_or(0.0))).count();
    let plant_ok = safe.iter().filter(|t| within(t.plant_risk, t.plant_std_error.unwrap_or(0.0))).count();
    let flyable = safe
        .iter()
        .filter(|t| t.consistent == Some(true) && within(t.plant_risk, t.plant_std_error.unwrap_or(0.0)))
        .count();
    let feasible: Vec<&&RandomTrial> = trials.iter().filter(|t| t.reference_cost.is_some()).collect();
    let status = |s: PlanStatus| share(trials.iter().filter(|t| t.status == s).count(), trials.len());
    SizeSummary {
        obstacles: n,
        missions: trials.len(),
        planned_safe: share(safe.len(), trials.len()),
        mc_safe_within_3se: share(mc_ok, safe.len()),
        plant_safe_within_3se: learned.then(|| share(plant_ok, safe.len())),
        flyable: learned.then(|| share(flyable, trials.len())),
        infeasible: status(PlanStatus::Infeasible),
        iteration_limit: status(PlanStatus::IterationLimit),
        feasible: feasible.len(),
        feasible_not_safe: share(feasible.iter().filter(|t| t.status != PlanStatus::Safe).count(), feasible.len()),
        plan_ms: Spread::of(trials.iter().map(|t| t.plan_ms).collect()),
        routes_run: Spread::of(trials.iter().map(|t| t.routes_run as f64).collect()),
        refined: share(safe.iter().filter(|t| t.refined).count(), safe.len()),
        cost_over_reference: Spread::of(safe.iter().filter_map(|t| Some(t.cost? / t.reference_cost?)).collect()),
    }
}
