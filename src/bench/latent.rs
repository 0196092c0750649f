//! `laplass bench latent`: end-to-end planning time of a learned mission in the latent space,
//! with its breakdown (encoding, QP, decoding, sampling, flow-tube fit, risk) and the number of
//! iterations, for each safety-constraint encoding side by side. Trial `i` plans the mission
//! as it is with its own validator seed, so the spread is that of the sampling, and checks the
//! plan by the independent Monte Carlo of the learned model.

use super::Spread;
use crate::mission::Mission;
use crate::model::sample_seed;
use crate::plan::MissionPlanner;
use crate::planner::latent::SafetyEncoding;
use crate::planner::PlanStatus;
use crate::risk::RiskError;
use serde::Serialize;

/// One planning run.
#[derive(Debug, Clone, Serialize)]
pub struct LatentTrial {
    pub trial: usize,
    pub safety_encoding: SafetyEncoding,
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
    pub decode_ms: f64,
    pub sample_ms: f64,
    pub fit_ms: f64,
    pub risk_ms: f64,
    /// Decoded latent plan against the model's rollout, at the last step [m].
    pub final_position_gap: Option<f64>,
}

/// Medians (and 90th percentiles) over the trials of one encoding.
#[derive(Debug, Clone, Serialize)]
pub struct LatentSummary {
    pub safety_encoding: SafetyEncoding,
    pub trials: usize,
    pub reported_safe: f64,
    /// Share of the trials reported safe whose Monte Carlo risk is within delta + 3 se.
    pub mc_safe_within_3se: f64,
    pub plan_ms: Option<Spread>,
    pub encode_ms: Option<Spread>,
    pub qp_ms: Option<Spread>,
    pub decode_ms: Option<Spread>,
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
    Model(#[from] crate::learn::model::ModelError),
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
    encodings: &[SafetyEncoding],
    seed: u64,
    mc_samples: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<LatentBenchReport, LatentBenchError> {
    let mut m = mission.clone();
    m.planner.mc_samples = mc_samples.max(1);
    let mut planner = MissionPlanner::new(&m)?;
    let mut out = Vec::new();
    let run = |planner: &MissionPlanner<'_>, i: usize, encoding: SafetyEncoding| -> Result<LatentTrial, RiskError> {
        let trial_seed = sample_seed(seed, i as u64);
        let (outcome, details) = planner.plan_with_details(trial_seed)?;
        let last = outcome.last();
        let mc = last.filter(|_| mc_samples > 0).map(|it| planner.monte_carlo(&it.candidate.controls, trial_seed));
        let t = &outcome.timings;
        let lt = details.as_ref().map(|d| d.timings).unwrap_or_default();
        let gap = details
            .as_ref()
            .and_then(|d| crate::plan::LatentReport::new(planner, d, &outcome))
            .and_then(|r| r.position_gap.last().copied());
        Ok(LatentTrial {
            trial: i,
            safety_encoding: encoding,
            status: outcome.status,
            reason: outcome.reason.clone(),
            iterations: outcome.iterations.len(),
            risk: last.map(|it| it.risk.total),
            mc_risk: mc.map(|r| r.rate),
            mc_std_error: mc.map(|r| r.std_error()),
            plan_ms: ms(t.total),
            encode_ms: ms(lt.encode),
            qp_ms: ms(lt.qp),
            decode_ms: ms(lt.decode),
            sample_ms: ms(t.sample),
            fit_ms: ms(t.fit),
            risk_ms: ms(t.risk),
            final_position_gap: gap,
        })
    };
    let total = trials * encodings.len();
    for i in 0..trials {
        for &e in encodings {
            planner.safety_encoding = e;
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

fn summarise(encoding: SafetyEncoding, delta: f64, all: &[LatentTrial]) -> LatentSummary {
    let trials: Vec<&LatentTrial> = all.iter().filter(|t| t.safety_encoding == encoding).collect();
    let safe: Vec<&&LatentTrial> = trials.iter().filter(|t| t.status == PlanStatus::Safe).collect();
    let share = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
    let mc_ok = safe.iter().filter(|t| matches!((t.mc_risk, t.mc_std_error), (Some(r), Some(se)) if r <= delta + 3.0 * se)).count();
    let over_all = |f: &dyn Fn(&LatentTrial) -> f64| Spread::of(trials.iter().map(|t| f(t)).collect());
    let over_safe = |f: &dyn Fn(&LatentTrial) -> Option<f64>| Spread::of(safe.iter().filter_map(|t| f(t)).collect());
    LatentSummary {
        safety_encoding: encoding,
        trials: trials.len(),
        reported_safe: share(safe.len(), trials.len()),
        mc_safe_within_3se: share(mc_ok, safe.len()),
        plan_ms: over_all(&|t| t.plan_ms),
        encode_ms: over_all(&|t| t.encode_ms),
        qp_ms: over_all(&|t| t.qp_ms),
        decode_ms: over_all(&|t| t.decode_ms),
        sample_ms: over_all(&|t| t.sample_ms),
        fit_ms: over_all(&|t| t.fit_ms),
        risk_ms: over_all(&|t| t.risk_ms),
        iterations: over_all(&|t| t.iterations as f64),
        risk: over_safe(&|t| t.risk),
        mc_risk: over_safe(&|t| t.mc_risk),
        final_position_gap: over_safe(&|t| t.final_position_gap),
    }
}
