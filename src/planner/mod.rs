//! Generate and test: a convex planner proposes a candidate, the validator tests it and,
//! while it is unsafe, returns a safety constraint that the next candidate must respect.
//!
//! The loop knows nothing of the model or the space the candidate is planned in; a
//! [`CandidateGenerator`] (real space here, the latent space for learned models) does.

pub mod latent;
pub mod qp;
pub mod real_space;

use crate::flow_tube::FlowTube;
use crate::model::StochasticModel;
use crate::risk::{PathRisk, RiskError};
use crate::validator::{SafetyConstraint, SafetyDirection, Validator};
use nalgebra::DVector;
use std::time::{Duration, Instant};

/// A candidate trajectory: controls and the nominal states the planner expects.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub controls: Vec<DVector<f64>>,
    /// Nominal states `0..=T`: what the generator expects the controls to do (the
    /// noise-free rollout in real space, the decoded latent plan in the latent space).
    pub states: Vec<DVector<f64>>,
    /// The position part of `states`, the space the validator's safety constraints live in.
    pub positions: Vec<DVector<f64>>,
    pub cost: f64,
    /// QP solves it took (sequential convexification counts each).
    pub qp_solves: usize,
}

/// Why no candidate could be produced.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GenerateError {
    #[error("infeasible: {0}")]
    Infeasible(String),
    #[error("QP solver failed: {0}")]
    Solver(String),
}

/// Proposes candidates under a growing list of safety constraints.
pub trait CandidateGenerator {
    fn generate(&mut self, safety: &[SafetyConstraint]) -> Result<Candidate, GenerateError>;
}

/// Settings of the outer loop (the mission's `planner` section).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    pub max_iterations: usize,
    /// Initial `beta` (4.6: the 90 % confidence ellipse in 2-D).
    pub beta0: f64,
    /// Factor applied to `beta` each time a new candidate is still unsafe.
    pub beta_growth: f64,
    pub safety_direction: SafetyDirection,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    Safe,
    Infeasible,
    IterationLimit,
}

/// One generate-and-test iteration.
#[derive(Debug, Clone)]
pub struct Iteration {
    pub candidate: Candidate,
    pub risk: PathRisk,
    /// The constraint this iteration added (none for the last, safe one).
    pub safety_constraint: Option<SafetyConstraint>,
}

/// Wall-clock time spent in each part of the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub generate: Duration,
    pub sample: Duration,
    pub fit: Duration,
    pub risk: Duration,
    pub total: Duration,
}

#[derive(Debug, Clone)]
pub struct PlanOutcome {
    pub status: PlanStatus,
    /// Why the plan is infeasible, or stopped.
    pub reason: Option<String>,
    pub iterations: Vec<Iteration>,
    /// The tube of the last validated candidate.
    pub tube: Option<FlowTube>,
    /// First guesses tried (see [`generate_and_test_from`]); 1 for a single run.
    pub starts: usize,
    /// Time of all starts together.
    pub timings: Timings,
}

impl PlanOutcome {
    /// The last validated candidate: the plan when `status` is `Safe`.
    pub fn last(&self) -> Option<&Iteration> {
        self.iterations.last()
    }
    pub fn safety_constraints(&self) -> Vec<SafetyConstraint> {
        self.iterations.iter().filter_map(|i| i.safety_constraint.clone()).collect()
    }
}

/// Runs generate and test until the candidate is safe, no candidate exists, or the
/// iterations run out.
pub fn generate_and_test<G: CandidateGenerator, M: StochasticModel>(
    generator: &mut G,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
) -> Result<PlanOutcome, RiskError> {
    let start = Instant::now();
    let mut timings = Timings::default();
    let mut iterations: Vec<Iteration> = Vec::new();
    let mut safety: Vec<SafetyConstraint> = Vec::new();
    let mut tube = None;
    let mut beta = settings.beta0;
    let finish = |status, reason, iterations, tube, mut timings: Timings| {
        timings.total = start.elapsed();
        Ok(PlanOutcome { status, reason, iterations, tube, starts: 1, timings })
    };

    for i in 0..settings.max_iterations {
        let t = Instant::now();
        let candidate = match generator.generate(&safety) {
            Ok(c) => c,
            Err(e) => {
                timings.generate += t.elapsed();
                return finish(PlanStatus::Infeasible, Some(e.to_string()), iterations, tube, timings);
            }
        };
        timings.generate += t.elapsed();

        let validation = validator.validate(&candidate.controls)?;
        timings.sample += validation.sample_time;
        timings.fit += validation.fit_time;
        timings.risk += validation.risk_time;
        if validation.safe {
            iterations.push(Iteration { candidate, risk: validation.risk, safety_constraint: None });
            return finish(PlanStatus::Safe, None, iterations, Some(validation.tube), timings);
        }
        // The paper grows beta each time a constrained candidate is still unsafe.
        if i > 0 {
            beta *= settings.beta_growth;
        }
        let constraint = validation.riskiest().map(|(k, m)| {
            SafetyConstraint::compute(m, k, &validation.tube.steps[m], &validator.obstacles[k], beta, settings.safety_direction)
        });
        if let Some(c) = &constraint {
            safety.push(c.clone());
        }
        iterations.push(Iteration { candidate, risk: validation.risk, safety_constraint: constraint });
        tube = Some(validation.tube);
    }
    let reason = format!("still unsafe after {} iterations", settings.max_iterations);
    finish(PlanStatus::IterationLimit, Some(reason), iterations, tube, timings)
}

/// Generate and test from each generator (each with its own first guess) in turn until
/// one gives a safe plan. Sequential convexification is local: from one first guess it can
/// settle in a gap between obstacles too narrow for the flow tube, and a safety constraint
/// at one step cannot move the path to the other side of an obstacle, so the loop ends
/// infeasible there. When no start is safe the first start's outcome is returned.
pub fn generate_and_test_from<G: CandidateGenerator, M: StochasticModel>(
    generators: impl IntoIterator<Item = G>,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
) -> Result<PlanOutcome, RiskError> {
    let mut first: Option<PlanOutcome> = None;
    let mut total = Timings::default();
    let mut starts = 0;
    for mut generator in generators {
        let outcome = generate_and_test(&mut generator, validator, settings)?;
        starts += 1;
        let t = &outcome.timings;
        total.generate += t.generate;
        total.sample += t.sample;
        total.fit += t.fit;
        total.risk += t.risk;
        total.total += t.total;
        if outcome.status == PlanStatus::Safe {
            return Ok(PlanOutcome { starts, timings: total, ..outcome });
        }
        first.get_or_insert(outcome);
    }
    let mut outcome = first.expect("at least one generator");
    if starts > 1 {
        outcome.reason = outcome.reason.map(|r| format!("{r} (and no safe plan from {} other first guesses)", starts - 1));
    }
    Ok(PlanOutcome { starts, timings: total, ..outcome })
}
