//! The paper's Dubins experiment ("Planning Algorithm Performance"): plan the same
//! problem from many initial conditions, with the exact and the Liu-Tang-Zhang validator
//! side by side, and check every plan by an independent Monte Carlo of the true model.
//!
//! Trial `i` moves the centre of the start distribution to a point drawn uniformly from
//! the mission's start box (the paper varies the initial condition but does not say how);
//! the start distribution keeps its half-width around the new centre. Each trial's
//! validator seed is derived from the bench seed and `i`, identical for every method, so
//! the methods see the same samples.

pub mod latent;
pub mod random;

use crate::model::{sample_seed, StartDistribution};
use crate::plan::MissionPlanner;
use crate::planner::PlanStatus;
use crate::risk::RiskError;
use laplass_problem::mission::Mission;
use laplass_problem::settings::{RiskEstimate, RiskMethod, SafetyDirection};
use nalgebra::DVector;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    pub trial: usize,
    pub method: String,
    pub start: Vec<f64>,
    pub status: PlanStatus,
    pub plan_ms: f64,
    /// Of which the refinement post-step.
    pub refine_ms: f64,
    /// Iterations of the paper's loop.
    pub iterations: usize,
    /// Candidates the refinement post-step tried (0 when it did not run).
    pub refine_iterations: usize,
    /// Routes whose loop ran (see `laplass::planner::routes`).
    pub starts: usize,
    pub qp_solves: usize,
    pub risk: Option<f64>,
    pub mc_risk: Option<f64>,
    pub mc_std_error: Option<f64>,
    pub cost: Option<f64>,
    /// Cost of the loop's plan, before refinement.
    pub unrefined_cost: Option<f64>,
    /// Cost of the first candidate: nominal obstacle avoidance, no risk margin.
    pub first_cost: Option<f64>,
    /// Cost of the same problem with the obstacles removed.
    pub floor_cost: Option<f64>,
    /// Cost of the cheapest plan around uniformly inflated obstacles that Monte Carlo
    /// finds within the bound (see `MissionPlanner::margin_reference`).
    pub reference_cost: Option<f64>,
    pub reference_margin: Option<f64>,
}

/// Median and 90th percentile (nearest rank).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Spread {
    pub median: f64,
    pub p90: f64,
}

impl Spread {
    fn of(mut v: Vec<f64>) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Spread { median: rank(0.5), p90: rank(0.9) })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    pub method: String,
    pub trials: usize,
    /// Share of trials the planner reported `safe`.
    pub reported_safe: f64,
    /// Share of the trials reported safe whose Monte Carlo risk is at most delta.
    pub mc_safe: f64,
    /// The same, allowing three Monte Carlo standard errors.
    pub mc_safe_within_3se: f64,
    pub plan_ms: Option<Spread>,
    pub refine_ms: Option<Spread>,
    pub iterations: Option<Spread>,
    pub refine_iterations: Option<Spread>,
    pub starts: Option<Spread>,
    pub qp_solves: Option<Spread>,
    pub risk: Option<Spread>,
    pub mc_risk: Option<Spread>,
    pub mc_risk_max: Option<f64>,
    pub cost: Option<Spread>,
    /// Cost of the same problem with the obstacles removed: the floor.
    pub floor_cost: Option<Spread>,
    /// Cost of the Monte-Carlo-tuned margin reference.
    pub reference_cost: Option<Spread>,
    /// Median of cost / cost without obstacles, per trial.
    pub cost_over_floor: Option<Spread>,
    /// Cost over the loop's plan's cost (what refinement saved), per trial.
    pub cost_over_unrefined: Option<Spread>,
    /// Median of cost / cost of the first (margin-free) candidate, per trial.
    pub cost_over_first: Option<Spread>,
    /// Cost over the Monte-Carlo-tuned margin reference, per trial.
    pub cost_over_reference: Option<Spread>,
    pub reference_margin: Option<Spread>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub mission: String,
    pub risk_bound: f64,
    pub samples: usize,
    pub mc_samples: usize,
    /// Candidates refinement may try after the loop's plan (0: refinement off).
    pub refine_iterations: usize,
    /// The label of the variant the mission's own planner settings give.
    pub mission_method: String,
    pub seed: u64,
    pub threads: usize,
    pub summaries: Vec<MethodSummary>,
    pub trials: Vec<Trial>,
}

/// Largest obstacle inflation the margin reference tries, in position units.
const REFERENCE_MAX_MARGIN: f64 = 0.3;
/// Routes the margin reference searches, at most: every choice of side for up to six
/// obstacles near the path.
const REFERENCE_ROUTES: usize = 64;

/// One validator configuration under test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variant {
    pub risk_estimate: RiskEstimate,
    /// Used by the flow-tube estimate only.
    pub risk_method: RiskMethod,
    pub safety_direction: SafetyDirection,
}

impl Variant {
    /// `exact`, `ltz` (flow-tube estimates) or `samples`, with `+mlc` when safety
    /// constraints use the most likely collision point instead of the paper's largest axis.
    pub fn label(&self) -> String {
        let risk = match self.risk_estimate {
            RiskEstimate::FlowTube => self.risk_method.name(),
            RiskEstimate::Samples => "samples",
        };
        match self.safety_direction {
            SafetyDirection::LargestAxis => risk.to_string(),
            SafetyDirection::MostLikelyCollision => format!("{risk}+mlc"),
        }
    }
}

/// Runs `trials` trials for every variant.
pub fn dubins(
    mission: &Mission,
    trials: usize,
    variants: &[Variant],
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Result<BenchReport, RiskError> {
    let mut out = Vec::new();
    let total = trials * variants.len();
    for i in 0..trials {
        let mut rng = Pcg64Mcg::seed_from_u64(sample_seed(seed, i as u64));
        let m = &mission.start;
        let mean: Vec<f64> = m
            .mean
            .iter()
            .zip(&m.uniform_halfwidth)
            .map(|(c, h)| if *h > 0.0 { c + rng.random_range(-h..*h) } else { *c })
            .collect();
        let start = StartDistribution::Uniform {
            mean: DVector::from_column_slice(&mean),
            halfwidth: DVector::from_column_slice(&m.uniform_halfwidth),
        };
        let mut planner =
            MissionPlanner::new(mission).expect("a Dubins mission needs no model files").with_start(start);
        let floor_cost = planner.plan_without_obstacles().ok().map(|c| c.cost);
        let reference = planner.margin_reference(sample_seed(seed, i as u64), REFERENCE_MAX_MARGIN, REFERENCE_ROUTES);
        let trial_seed = sample_seed(seed ^ 0x7472_6961_6c73, i as u64);
        for v in variants {
            planner.settings.risk_method = v.risk_method;
            planner.settings.risk_estimate = v.risk_estimate;
            planner.settings.safety_direction = v.safety_direction;
            let outcome = planner.plan(trial_seed)?;
            let last = outcome.plan();
            let mc = last.map(|it| planner.monte_carlo(&it.candidate.controls, trial_seed));
            out.push(Trial {
                trial: i,
                method: v.label(),
                start: mean.clone(),
                status: outcome.status,
                plan_ms: outcome.timings.total.as_secs_f64() * 1e3,
                refine_ms: outcome.timings.refine.as_secs_f64() * 1e3,
                iterations: outcome.iterations.len(),
                refine_iterations: outcome.refinement.as_ref().map_or(0, |r| r.trials.len()),
                starts: outcome.starts,
                qp_solves: outcome.qp_solves(),
                risk: last.map(|it| it.risk.total),
                mc_risk: mc.map(|r| r.rate),
                mc_std_error: mc.map(|r| r.std_error()),
                cost: last.map(|it| it.candidate.cost),
                unrefined_cost: outcome.last().map(|it| it.candidate.cost),
                first_cost: outcome.iterations.first().map(|it| it.candidate.cost),
                floor_cost,
                reference_cost: reference.as_ref().map(|r| r.1.cost),
                reference_margin: reference.as_ref().map(|r| r.0),
            });
            progress(out.len(), total);
        }
    }
    let summaries = variants.iter().map(|v| summarise(&v.label(), mission.risk_bound, &out)).collect();
    Ok(BenchReport {
        mission: mission.name.clone(),
        risk_bound: mission.risk_bound,
        samples: mission.planner.samples,
        mc_samples: mission.planner.mc_samples,
        refine_iterations: if mission.planner.refine { mission.planner.refine_iterations } else { 0 },
        mission_method: Variant {
            risk_estimate: mission.planner.risk_estimate,
            risk_method: mission.planner.risk_method,
            safety_direction: mission.planner.safety_direction,
        }
        .label(),
        seed,
        threads: rayon::current_num_threads(),
        summaries,
        trials: out,
    })
}

fn summarise(method: &str, delta: f64, all: &[Trial]) -> MethodSummary {
    let trials: Vec<&Trial> = all.iter().filter(|t| t.method == method).collect();
    let safe: Vec<&&Trial> = trials.iter().filter(|t| t.status == PlanStatus::Safe).collect();
    let share = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    let mc_ok = safe.iter().filter(|t| t.mc_risk.is_some_and(|r| r <= delta)).count();
    let mc_ok_3se = safe
        .iter()
        .filter(|t| matches!((t.mc_risk, t.mc_std_error), (Some(r), Some(se)) if r <= delta + 3.0 * se))
        .count();
    let collect = |f: &dyn Fn(&Trial) -> Option<f64>| Spread::of(safe.iter().filter_map(|t| f(t)).collect());
    MethodSummary {
        method: method.to_string(),
        trials: trials.len(),
        reported_safe: share(safe.len(), trials.len()),
        mc_safe: share(mc_ok, safe.len()),
        mc_safe_within_3se: share(mc_ok_3se, safe.len()),
        plan_ms: Spread::of(trials.iter().map(|t| t.plan_ms).collect()),
        refine_ms: Spread::of(trials.iter().map(|t| t.refine_ms).collect()),
        iterations: collect(&|t| Some(t.iterations as f64)),
        refine_iterations: collect(&|t| Some(t.refine_iterations as f64)),
        starts: collect(&|t| Some(t.starts as f64)),
        qp_solves: collect(&|t| Some(t.qp_solves as f64)),
        risk: collect(&|t| t.risk),
        mc_risk: collect(&|t| t.mc_risk),
        mc_risk_max: safe.iter().filter_map(|t| t.mc_risk).fold(None, |m, r| Some(m.map_or(r, |m: f64| m.max(r)))),
        cost: collect(&|t| t.cost),
        floor_cost: collect(&|t| t.floor_cost),
        reference_cost: collect(&|t| t.reference_cost),
        cost_over_unrefined: collect(&|t| Some(t.cost? / t.unrefined_cost?)),
        cost_over_floor: collect(&|t| Some(t.cost? / t.floor_cost?)),
        cost_over_first: collect(&|t| Some(t.cost? / t.first_cost?)),
        cost_over_reference: collect(&|t| Some(t.cost? / t.reference_cost?)),
        reference_margin: collect(&|t| t.reference_margin),
    }
}
