//! `laplass bench latent`: end-to-end planning time of a learned mission in the latent space,
//! with its breakdown (encoding, linearisation, QP, rollouts, sampling, flow-tube fit, risk) and the number of
//! iterations, for each constraint encoding side by side. Trial `i` plans the mission
//! as it is with its own validator seed, so the spread is that of the sampling, and checks the
//! plan by the independent Monte Carlo of the learned model.

use super::Spread;
use crate::model::sample_seed;
use crate::plan::MissionPlanner;
use crate::planner::PlanStatus;
use crate::risk::RiskError;
use laplass_problem::mission::Mission;
use laplass_problem::settings::ConstraintEncoding;
use serde::Serialize;

/// One planning run.
#[derive(Debug, Clone, Serialize)]
pub struct LatentTrial {
    pub trial: usize,
    pub constraint_encoding: ConstraintEncoding,
    pub status: PlanStatus,
    pub reason: Option<String>,
    pub iterations: usize,
    pub risk: Option<f64>,
    pub mc_risk: Option<f64>,
    pub mc_std_error: Option<f64>,
    /// End to end, the problem's encoding included [ms].
    pub plan_ms: f64,
    pub encode_ms: f64,
    pub qp_ms: f64,
    pub linearise_ms: f64,
    pub rollout_ms: f64,
    /// QP solves of the loop (sequential convexification counts each).
    pub qp_solves: usize,
    pub sample_ms: f64,
    pub fit_ms: f64,
    pub risk_ms: f64,
    /// The learned model's rollout against the decoded latent plan, at the last step [m].
    pub final_position_gap: Option<f64>,
}

/// Medians (and 90th percentiles) over the trials of one encoding.
#[derive(Debug, Clone, Serialize)]
pub struct LatentSummary {
    pub constraint_encoding: ConstraintEncoding,
    pub trials: usize,
    pub reported_safe: f64,
    /// Share of the trials reported safe whose Monte Carlo risk is within delta + 3 se.
    pub mc_safe_within_3se: f64,
    pub plan_ms: Option<Spread>,
    pub encode_ms: Option<Spread>,
    pub qp_ms: Option<Spread>,
    pub linearise_ms: Option<Spread>,
    pub rollout_ms: Option<Spread>,
    pub qp_solves: Option<Spread>,
    pub sample_ms: Option<Spread>,
    pub fit_ms: Option<Spread>,
    pub risk_ms: Option<Spread>,
    pub iterations: Option<Spread>,
    pub risk: Option<Spread>,
    pub mc_risk: Option<Spread>,
    pub final_position_gap: Option<Spread>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LatentBenchReport {
    pub mission: String,
    pub risk_bound: f64,
    pub samples: usize,
    pub mc_samples: usize,
    pub threads: usize,
    pub torch_threads: i32,
    pub summaries: Vec<LatentSummary>,
    pub trials: Vec<LatentTrial>,
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum LatentBenchError {
    #[error(transparent)]
    Model(#[from] laplass_problem::trained::ModelError),
    #[error("assessing the risk of a candidate: {0}")]
    Risk(#[from] RiskError),
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Plans `mission` `trials` times per encoding; `mc_samples` rollouts check each plan (0: none).
pub fn latent(
    mission: &Mission,
    trials: usize,
    encodings: &[ConstraintEncoding],
    seed: u64,
    mc_samples: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<LatentBenchReport, LatentBenchError> {
    let mut m = mission.clone();
    m.planner.mc_samples = mc_samples.max(1);
    let mut planner = MissionPlanner::new(&m)?;
    let mut out = Vec::new();
    let run =
        |planner: &MissionPlanner<'_>, i: usize, encoding: ConstraintEncoding| -> Result<LatentTrial, RiskError> {
            let trial_seed = sample_seed(seed, i as u64);
            let (outcome, details) = planner.plan_with_details(trial_seed)?;
            let last = outcome.plan();
            let mc = last.filter(|_| mc_samples > 0).map(|it| planner.monte_carlo(&it.candidate.controls, trial_seed));
            let t = &outcome.timings;
            let lt = details.as_ref().map(|d| d.timings).unwrap_or_default();
            let gap = details
                .as_ref()
                .and_then(|d| crate::plan::LatentReport::new(planner, d, &outcome))
                .and_then(|r| r.position_gap.last().copied());
            Ok(LatentTrial {
                trial: i,
                constraint_encoding: encoding,
                status: outcome.status,
                reason: outcome.reason.clone(),
                iterations: outcome.iterations.len(),
                risk: last.map(|it| it.risk.total),
                mc_risk: mc.map(|r| r.rate),
                mc_std_error: mc.map(|r| r.std_error()),
                plan_ms: ms(t.total),
                encode_ms: ms(lt.encode),
                qp_ms: ms(lt.qp),
                linearise_ms: ms(lt.linearise),
                rollout_ms: ms(lt.rollout),
                qp_solves: outcome.qp_solves(),
                sample_ms: ms(t.sample),
                fit_ms: ms(t.fit),
                risk_ms: ms(t.risk),
                final_position_gap: gap,
            })
        };
    let total = trials * encodings.len();
    for i in 0..trials {
        for &e in encodings {
            planner.settings.constraint_encoding = e;
            out.push(run(&planner, i, e)?);
            progress(out.len(), total);
        }
    }
    let summaries = encodings.iter().map(|&e| summarise(e, m.risk_bound, &out)).collect();
    Ok(LatentBenchReport {
        mission: m.name.clone(),
        risk_bound: m.risk_bound,
        samples: m.planner.samples,
        mc_samples,
        threads: rayon::current_num_threads(),
        torch_threads: tch::get_num_threads(),
        summaries,
        trials: out,
    })
}

fn summarise(encoding: ConstraintEncoding, delta: f64, all: &[LatentTrial]) -> LatentSummary {
    let trials: Vec<&LatentTrial> = all.iter().filter(|t| t.constraint_encoding == encoding).collect();
    let safe: Vec<&&LatentTrial> = trials.iter().filter(|t| t.status == PlanStatus::Safe).collect();
    let share = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    let mc_ok = safe
        .iter()
        .filter(|t| matches!((t.mc_risk, t.mc_std_error), (Some(r), Some(se)) if r <= delta + 3.0 * se))
        .count();
    let over_all = |f: &dyn Fn(&LatentTrial) -> f64| Spread::of(trials.iter().map(|t| f(t)).collect());
    let over_safe = |f: &dyn Fn(&LatentTrial) -> Option<f64>| Spread::of(safe.iter().filter_map(|t| f(t)).collect());
    LatentSummary {
        constraint_encoding: encoding,
        trials: trials.len(),
        reported_safe: share(safe.len(), trials.len()),
        mc_safe_within_3se: share(mc_ok, safe.len()),
        plan_ms: over_all(&|t| t.plan_ms),
        encode_ms: over_all(&|t| t.encode_ms),
        qp_ms: over_all(&|t| t.qp_ms),
        linearise_ms: over_all(&|t| t.linearise_ms),
        rollout_ms: over_all(&|t| t.rollout_ms),
        qp_solves: over_all(&|t| t.qp_solves as f64),
        sample_ms: over_all(&|t| t.sample_ms),
        fit_ms: over_all(&|t| t.fit_ms),
        risk_ms: over_all(&|t| t.risk_ms),
        iterations: over_all(&|t| t.iterations as f64),
        risk: over_safe(&|t| t.risk),
        mc_risk: over_safe(&|t| t.mc_risk),
        final_position_gap: over_safe(&|t| t.final_position_gap),
    }
}
