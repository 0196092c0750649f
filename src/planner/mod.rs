//! Generate and test: a convex planner proposes a candidate, the validator tests it and,
//! while it is unsafe, returns a safety constraint that the next candidate must respect.
//!
//! The loop knows nothing of the model or the space the candidate is planned in; a
//! [`CandidateGenerator`] (real space here, the latent space for learned models) does.
//!
//! After the loop's first safe candidate, an optional post-step of ours, [`refine`], backs
//! the safety constraints off towards the risk bound (the paper stops at that candidate);
//! [`LoopSettings::refine_iterations`] `= 0` leaves the paper's loop alone.
//!
//! The loop is local in its route choice; [`generate_and_test_routes`] runs it once per
//! route past the obstacles (see [`routes`]) and keeps the cheapest safe plan.

pub mod box_qp;
pub mod latent;
pub mod margin;
pub mod qp;
pub mod real_space;
pub mod routes;
pub mod trust_region;

use crate::flow_tube::FlowTube;
use crate::model::StochasticModel;
use crate::risk::{PathRisk, RiskError};
use crate::validator::{SafetyConstraint, Validator};
use laplass_problem::settings::{SafetyConstraints, SafetyDirection};
use nalgebra::DVector;
use routes::Route;
use std::time::{Duration, Instant};

/// A candidate trajectory: controls and the nominal states the planner expects.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub controls: Vec<DVector<f64>>,
    /// Nominal states `0..=T`: what the generator expects the controls to do (the
    /// noise-free rollout in real space; for a learned model its mean rollout, decoded).
    pub states: Vec<DVector<f64>>,
    /// The states the generator's own linear model planned, where they differ from
    /// `states`: the latent generator's decoded latent plan (its `states` are the learned
    /// model's rollout of the controls).
    pub planned_states: Option<Vec<DVector<f64>>>,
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
    /// The next candidate, starting from the last one generated (or the first guess).
    fn generate(&mut self, safety: &[SafetyConstraint]) -> Result<Candidate, GenerateError>;
    /// Makes `controls` the starting point of the next [`CandidateGenerator::generate`].
    fn restart_from(&mut self, controls: &[DVector<f64>]);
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
    /// Which risky steps get a safety constraint in one iteration.
    pub safety_constraints: SafetyConstraints,
    /// Candidates the refinement post-step may try after the loop's safe plan; 0 runs
    /// the paper's loop alone. See [`refine`].
    pub refine_iterations: usize,
    /// Refinement runs only when the loop's plan costs more than this share above the
    /// loop's first candidate (see [`generate_and_test_on`]).
    pub refine_min_gain: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    Safe,
    Infeasible,
    IterationLimit,
    /// Stopped before validating a candidate that cost at least the loop's cost ceiling (in
    /// route choice, the best safe plan of another route): a safe plan of this loop could
    /// not be cheaper, since safety constraints only add to the cost.
    Dearer,
}

/// One generate-and-test iteration.
#[derive(Debug, Clone)]
pub struct Iteration {
    pub candidate: Candidate,
    pub risk: PathRisk,
    /// The constraints this iteration added (none for the last, safe one).
    pub safety_constraints: Vec<SafetyConstraint>,
}

/// Wall-clock time spent in each part of the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub generate: Duration,
    pub sample: Duration,
    pub fit: Duration,
    pub risk: Duration,
    /// The refinement post-step, all its parts together (they count in the others too).
    pub refine: Duration,
    pub total: Duration,
}

/// One candidate the refinement post-step tried.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RefineTrial {
    /// The common factor applied to every safety constraint's offset.
    pub scale: f64,
    /// Cost and validator risk of the candidate; `None` when no candidate was found.
    pub cost: Option<f64>,
    pub risk: Option<f64>,
    /// The share of the validator's samples that collide, plus two standard errors, that
    /// must confirm a flow-tube risk (see [`Validator::validate_strictly`]); absent for
    /// the `samples` estimate.
    pub sampled_risk: Option<f64>,
    pub safe: bool,
    pub qp_solves: usize,
}

/// What the refinement post-step did (see [`refine`]).
#[derive(Debug, Clone)]
pub struct Refinement {
    pub trials: Vec<RefineTrial>,
    /// The cheapest candidate the validator called safe, when cheaper than the loop's plan.
    pub plan: Option<Iteration>,
    /// The offset scale of `plan`'s safety constraints (1 when `plan` is `None`).
    pub scale: f64,
}

#[derive(Debug, Clone)]
pub struct PlanOutcome {
    pub status: PlanStatus,
    /// Why the plan is infeasible, or stopped.
    pub reason: Option<String>,
    /// The paper's generate-and-test iterations.
    pub iterations: Vec<Iteration>,
    /// The refinement post-step, when it ran (only after a safe plan).
    pub refinement: Option<Refinement>,
    /// The tube of [`PlanOutcome::plan`].
    pub tube: Option<FlowTube>,
    /// The route the plan was planned on: its route constraints, which the generator saw
    /// before the loop's safety constraints (empty for the free route).
    pub route: Vec<SafetyConstraint>,
    /// Every route [`generate_and_test_routes`] considered, in the order tried; empty for a
    /// single run.
    pub routes: Vec<RouteTrial>,
    /// Routes whose loop ran; 1 for a single run.
    pub starts: usize,
    /// Cost of the candidate planned without obstacles, when the planner planned one to
    /// choose the routes from (the learned planner does).
    pub free_cost: Option<f64>,
    /// Time of all routes together.
    pub timings: Timings,
}

/// What became of one route (see [`generate_and_test_routes`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RouteTrial {
    pub passages: Vec<routes::Passage>,
    /// Cost of the route's first candidate (its route constraints, no safety constraint):
    /// the bound it is pruned by. `None` when there was none.
    pub first_cost: Option<f64>,
    pub outcome: RouteOutcome,
    /// Cost of the route's plan, when it is safe.
    pub cost: Option<f64>,
    /// Why it is not safe, when its loop ran and failed or its first candidate failed.
    pub reason: Option<String>,
    /// The margin of its plan, when that came from inflating the obstacles after its loop
    /// failed ([`RouteOutcome::Inflated`]).
    pub margin: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RouteOutcome {
    /// Its loop ran to this status.
    Planned(PlanStatus),
    /// No first candidate: the route itself cannot be flown.
    NoCandidate,
    /// Not run: its first candidate already cost at least the best safe plan. (A later
    /// candidate that does ends the loop as [`PlanStatus::Dearer`].)
    Pruned,
    /// Its loop gave a plan the validator calls safe, refused by the caller's check (see
    /// [`generate_and_test_routes`]); the trial's reason says why.
    Refused,
    /// Its loop failed (the trial's reason says how), and its plan around the obstacles
    /// inflated by a uniform margin is one the validator calls safe (see
    /// [`crate::plan::MissionPlanner::plan`]).
    Inflated,
}

impl PlanOutcome {
    /// The last candidate of the paper's loop: its plan when `status` is `Safe`.
    pub fn last(&self) -> Option<&Iteration> {
        self.iterations.last()
    }
    /// The plan: the refined candidate when refinement found a cheaper safe one, else
    /// the last candidate of the loop.
    pub fn plan(&self) -> Option<&Iteration> {
        self.refinement.as_ref().and_then(|r| r.plan.as_ref()).or_else(|| self.last())
    }
    /// Every constraint the plan was planned under, as the generator saw them: the route
    /// constraints, then the safety constraints the loop added.
    pub fn safety_constraints(&self) -> Vec<SafetyConstraint> {
        let added = self.iterations.iter().flat_map(|i| i.safety_constraints.iter().cloned());
        self.route.iter().cloned().chain(added).collect()
    }

    /// An outcome with no candidate: the problem is infeasible before the loop starts.
    pub fn infeasible(reason: String, timings: Timings) -> Self {
        PlanOutcome {
            status: PlanStatus::Infeasible,
            reason: Some(reason),
            iterations: Vec::new(),
            refinement: None,
            tube: None,
            route: Vec::new(),
            routes: Vec::new(),
            starts: 0,
            free_cost: None,
            timings,
        }
    }
    /// QP solves of the loop and the refinement together.
    pub fn qp_solves(&self) -> usize {
        let refined = self.refinement.as_ref().map_or(0, |r| r.trials.iter().map(|t| t.qp_solves).sum());
        self.iterations.iter().map(|i| i.candidate.qp_solves).sum::<usize>() + refined
    }
    /// The offset scale of the constraints [`PlanOutcome::plan`] was planned under.
    pub fn plan_scale(&self) -> f64 {
        self.refinement.as_ref().map_or(1.0, |r| r.scale)
    }
}

/// Runs generate and test until the candidate is safe, no candidate exists, or the
/// iterations run out ([`paper_loop`]), then, when the plan is safe and
/// `settings.refine_iterations > 0`, the refinement post-step ([`refine`]).
pub fn generate_and_test<G: CandidateGenerator, M: StochasticModel>(
    generator: &mut G,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
) -> Result<PlanOutcome, RiskError> {
    generate_and_test_on(generator, validator, settings, &[], None, f64::INFINITY)
}

/// [`generate_and_test`] on a route: every candidate also meets the route constraints
/// `route`, and `first`, when given, is the generator's candidate under them alone, already
/// generated. Without refinement, the loop stops as [`PlanStatus::Dearer`] at a candidate
/// that costs at least `cost_ceiling`; refinement backs constraints off and may end below a
/// candidate of the loop, so with it the ceiling is not applied.
///
/// With `settings.refine_min_gain > 0`, refinement runs only when the loop's plan costs more
/// than that share above the loop's first candidate. A refined candidate keeps the route's
/// constraints and adds the safety constraints at a reduced offset, where the first
/// candidate has the route's constraints alone; so, up to where sequential convexification
/// lands (it is local, and a later candidate can come out a little cheaper than the first),
/// the gap is the most refinement can gain, and where it is small (a plan that only had to
/// move a little) the refinement's validations would buy next to nothing. At 0 every plan
/// the loop constrained is refined.
fn generate_and_test_on<G: CandidateGenerator, M: StochasticModel>(
    generator: &mut G,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
    route: &[SafetyConstraint],
    first: Option<Candidate>,
    cost_ceiling: f64,
) -> Result<PlanOutcome, RiskError> {
    let start = Instant::now();
    let ceiling = if settings.refine_iterations > 0 { f64::INFINITY } else { cost_ceiling };
    let mut outcome = paper_loop(generator, validator, settings, route, first, ceiling)?;
    // Refinement backs the loop's safety constraints off; a first candidate that is already
    // safe has none (route constraints have no offset to back off).
    let added = outcome.iterations.iter().any(|i| !i.safety_constraints.is_empty());
    let worth_it = settings.refine_min_gain == 0.0
        || match (outcome.iterations.first(), outcome.iterations.last()) {
            (Some(first), Some(last)) => last.candidate.cost > (1.0 + settings.refine_min_gain) * first.candidate.cost,
            _ => false,
        };
    if outcome.status == PlanStatus::Safe && settings.refine_iterations > 0 && added && worth_it {
        let t = Instant::now();
        let safety = outcome.safety_constraints();
        let (refinement, tube) = refine(
            generator,
            validator,
            &safety,
            &outcome.iterations,
            settings.refine_iterations,
            &mut outcome.timings,
        )?;
        outcome.timings.refine = t.elapsed();
        outcome.timings.total = start.elapsed();
        outcome.tube = tube.or(outcome.tube);
        outcome.refinement = Some(refinement);
    }
    Ok(outcome)
}

/// The paper's generate-and-test loop, as the paper describes it: it stops at the first
/// candidate the validator calls safe. Every candidate meets the route constraints `route`
/// besides the safety constraints the loop adds; `first`, when given, is the first
/// candidate, already generated under `route` alone. A candidate that costs at least
/// `cost_ceiling` ends the loop unvalidated ([`PlanStatus::Dearer`]; `f64::INFINITY` for
/// the paper's loop).
///
/// Each unsafe candidate adds safety constraints at the validator's risky steps: the
/// paper's one, at the riskiest, with a `beta` that grows every iteration after the first;
/// or one per obstacle that binds and step that is nearly as risky
/// ([`SafetyConstraints::EveryRisky`], see [`crate::validator::Validation::risky`]), each
/// obstacle with its own `beta`, grown when it is risky again after a constraint of its own.
pub fn paper_loop<G: CandidateGenerator, M: StochasticModel>(
    generator: &mut G,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
    route: &[SafetyConstraint],
    mut first: Option<Candidate>,
    cost_ceiling: f64,
) -> Result<PlanOutcome, RiskError> {
    let start = Instant::now();
    let mut timings = Timings::default();
    let mut iterations: Vec<Iteration> = Vec::new();
    let mut safety: Vec<SafetyConstraint> = route.to_vec();
    let mut tube = None;
    // Per obstacle; the paper's rule grows them all together.
    let mut beta = vec![settings.beta0; validator.obstacles.len()];
    let mut constrained = vec![false; validator.obstacles.len()];
    let finish = |status, reason, iterations, tube, mut timings: Timings| {
        timings.total = start.elapsed();
        Ok(PlanOutcome {
            status,
            reason,
            iterations,
            refinement: None,
            tube,
            route: route.to_vec(),
            routes: Vec::new(),
            starts: 1,
            free_cost: None,
            timings,
        })
    };

    for i in 0..settings.max_iterations {
        let t = Instant::now();
        let mut generated = match first.take() {
            Some(c) => Ok(c),
            None => generator.generate(&safety),
        };
        // The last iteration's constraints may have closed a gap the risk bound leaves open:
        // their offsets, `sqrt(beta)` tube spreads, are a rule of thumb. Before giving up,
        // try them once at half their offsets (a quarter of `beta`); the validator judges
        // the candidate as any other, so this never makes an unsafe plan safe.
        if generated.is_err() && settings.safety_constraints == SafetyConstraints::EveryRisky {
            if let Some(last) = iterations.last_mut().filter(|l| !l.safety_constraints.is_empty()) {
                let kept = safety.len() - last.safety_constraints.len();
                let halved: Vec<SafetyConstraint> = last.safety_constraints.iter().map(|c| c.scaled(0.5)).collect();
                let mut retry = safety[..kept].to_vec();
                retry.extend(halved.iter().cloned());
                generator.restart_from(&last.candidate.controls);
                if let Ok(c) = generator.generate(&retry) {
                    for c in &halved {
                        beta[c.obstacle] = beta[c.obstacle].min(c.beta);
                    }
                    safety = retry;
                    last.safety_constraints = halved;
                    generated = Ok(c);
                }
            }
        }
        timings.generate += t.elapsed();
        let candidate = match generated {
            Ok(c) => c,
            Err(e) => return finish(PlanStatus::Infeasible, Some(e.to_string()), iterations, tube, timings),
        };
        if candidate.cost >= cost_ceiling {
            let reason = format!(
                "candidate {} costs {:.4}, at least the cheapest safe plan so far ({cost_ceiling:.4})",
                i + 1,
                candidate.cost
            );
            return finish(PlanStatus::Dearer, Some(reason), iterations, tube, timings);
        }

        let validation = validator.validate(&candidate.controls)?;
        timings.sample += validation.sample_time;
        timings.fit += validation.fit_time;
        timings.risk += validation.risk_time;
        if validation.safe {
            iterations.push(Iteration { candidate, risk: validation.risk, safety_constraints: Vec::new() });
            return finish(PlanStatus::Safe, None, iterations, Some(validation.tube), timings);
        }
        let risky = match settings.safety_constraints {
            SafetyConstraints::Riskiest => {
                // The paper grows beta each time a constrained candidate is still unsafe.
                if i > 0 {
                    beta.iter_mut().for_each(|b| *b *= settings.beta_growth);
                }
                validation.riskiest().into_iter().collect()
            }
            SafetyConstraints::EveryRisky => {
                // Each obstacle's beta grows when it is still risky after a constraint of its
                // own: with the paper's global rule every obstacle that binds pays for the
                // others' iterations, and several constraints grown that way close the gaps
                // between obstacles that the risk bound leaves open.
                let risky = validation.risky(validator.risk_bound);
                let mut grown = vec![false; beta.len()];
                for &(k, _) in &risky {
                    if constrained[k] && !grown[k] {
                        beta[k] *= settings.beta_growth;
                        grown[k] = true;
                    }
                }
                risky
            }
        };
        let added: Vec<SafetyConstraint> = risky
            .into_iter()
            .map(|(k, m)| {
                constrained[k] = true;
                SafetyConstraint::compute(
                    m,
                    k,
                    &validation.tube.steps[m],
                    &validator.obstacles[k],
                    beta[k],
                    settings.safety_direction,
                )
            })
            .collect();
        safety.extend(added.iter().cloned());
        iterations.push(Iteration { candidate, risk: validation.risk, safety_constraints: added });
        tube = Some(validation.tube);
    }
    let reason = format!("still unsafe after {} iterations", settings.max_iterations);
    finish(PlanStatus::IterationLimit, Some(reason), iterations, tube, timings)
}

/// Refinement stops once a safe candidate's validator risk is at least this share of
/// `delta`: the last few per cent of risk buy well under one per cent of cost.
const REFINE_ACCEPT: f64 = 0.9;
/// The share of `delta` each refinement step aims at, inside the accepted band.
const REFINE_AIM: f64 = 0.95;

/// A candidate of the refinement's bracket: its scale, controls and risk.
struct Bracket {
    scale: f64,
    risk: f64,
    controls: Vec<DVector<f64>>,
}

/// Refinement, a post-step of ours after the paper's loop (the paper stops at the first
/// safe candidate). The loop is conservative: `beta` only grows and every constraint
/// stays, so its safe plan usually has a risk well below `delta` and costs more than the
/// bound forces. Refinement backs all safety constraints off together: the offset of
/// each from its boundary point is multiplied by a common scale `s` (`s = 1` is the
/// loop's plan; `s^2 beta` replaces `beta`), the candidate for `s` is planned and
/// validated as in the loop, and `s` is searched between the largest scale known unsafe
/// and the smallest known safe, for at most `max_iterations` candidates, until the
/// validator's risk lies in `[REFINE_ACCEPT delta, delta]`. The cheapest candidate called
/// safe is kept, and only when it is cheaper than the loop's plan.
///
/// Safe here means safe by [`Validator::validate_strictly`]: driving the risk to the bound
/// also drives it to where the flow tube's Gaussian approximation errs either way, so a
/// flow-tube estimate must be confirmed by the share of its own samples that collide.
///
/// `iterations` is the loop's history (the last entry is its safe plan); `safety` its
/// constraints. Returns what was tried and the tube of the refined plan, if any.
pub fn refine<G: CandidateGenerator, M: StochasticModel>(
    generator: &mut G,
    validator: &Validator<'_, M>,
    safety: &[SafetyConstraint],
    iterations: &[Iteration],
    max_iterations: usize,
    timings: &mut Timings,
) -> Result<(Refinement, Option<FlowTube>), RiskError> {
    let delta = validator.risk_bound;
    let safe = iterations.last().expect("refinement starts from a safe plan");
    let mut refinement = Refinement { trials: Vec::new(), plan: None, scale: 1.0 };
    let mut tube = None;
    if safety.is_empty() {
        return Ok((refinement, tube));
    }
    let mut best_cost = safe.candidate.cost;
    // Scale 0 puts every constraint through its boundary point, which the obstacle
    // separation already keeps the nominal path behind: its candidate is about the
    // loop's first, which stands in for it.
    let first = &iterations[0];
    let mut lo = Bracket { scale: 0.0, risk: first.risk.total, controls: first.candidate.controls.clone() };
    let mut hi = Bracket { scale: 1.0, risk: safe.risk.total, controls: safe.candidate.controls.clone() };
    // Every `(scale, risk)` known, for the search.
    let mut known = vec![(lo.scale, lo.risk), (hi.scale, hi.risk)];
    for _ in 0..max_iterations {
        if hi.risk >= REFINE_ACCEPT * delta {
            break;
        }
        let scale = next_scale(&known, lo.scale, hi.scale, REFINE_AIM * delta);
        let scaled: Vec<SafetyConstraint> = safety.iter().map(|c| c.scaled(scale)).collect();
        // Start from the bracket's candidates blended at `scale`, near the candidate
        // sought. Started from the safe plan, whose constraints the trial only loosens,
        // sequential convexification stalls: the active goal row makes each step's true
        // rollout miss the goal by a second-order amount that the exact penalty prices
        // above the small gain, and the safe plan comes back unchanged.
        let w = (scale - lo.scale) / (hi.scale - lo.scale);
        let blend: Vec<DVector<f64>> =
            lo.controls.iter().zip(&hi.controls).map(|(a, b)| a * (1.0 - w) + b * w).collect();
        let t = Instant::now();
        generator.restart_from(&blend);
        let generated = generator.generate(&scaled);
        timings.generate += t.elapsed();
        let Ok(candidate) = generated else {
            // No candidate this close to the obstacles: search nearer the safe scale.
            refinement.trials.push(RefineTrial {
                scale,
                cost: None,
                risk: None,
                sampled_risk: None,
                safe: false,
                qp_solves: 0,
            });
            lo = Bracket { scale, controls: blend, ..lo };
            continue;
        };
        let validation = validator.validate_strictly(&candidate.controls)?;
        timings.sample += validation.sample_time;
        timings.fit += validation.fit_time;
        timings.risk += validation.risk_time;
        refinement.trials.push(RefineTrial {
            scale,
            cost: Some(candidate.cost),
            risk: Some(validation.risk.total),
            sampled_risk: validation.sampled_risk,
            safe: validation.safe,
            qp_solves: candidate.qp_solves,
        });
        // The risk the search steers by: the larger estimate when the samples confirm.
        let risk = validation.sampled_risk.map_or(validation.risk.total, |r| r.max(validation.risk.total));
        known.push((scale, risk));
        let bracket = Bracket { scale, risk, controls: candidate.controls.clone() };
        if !validation.safe {
            lo = bracket;
            continue;
        }
        hi = bracket;
        if candidate.cost < best_cost {
            best_cost = candidate.cost;
            refinement.scale = scale;
            refinement.plan = Some(Iteration { candidate, risk: validation.risk, safety_constraints: Vec::new() });
            tube = Some(validation.tube);
        }
    }
    Ok((refinement, tube))
}

/// The next scale to try inside the bracket `(lo, hi)`, aiming at risk `aim`, from the
/// `(scale, risk)` pairs `known`: the secant in `(s^2, ln risk)` through the two known
/// risks nearest the aim. The risk of a Gaussian beyond a hyperplane offset by `s`
/// standard deviations falls like `exp(-s^2 / 2)`, hence the variables; the curve is not
/// that straight, and the nearest pair is where the secant is best. The step is kept a
/// tenth of the bracket away from either end, so that the bracket shrinks even where the
/// secant is poor.
fn next_scale(known: &[(f64, f64)], lo: f64, hi: f64, aim: f64) -> f64 {
    let ln = |r: f64| r.max(1e-12).ln();
    let mut nearest: Vec<(f64, f64)> = known.iter().map(|&(s, r)| (s * s, ln(r))).collect();
    nearest.sort_by(|a, b| (a.1 - ln(aim)).abs().total_cmp(&(b.1 - ln(aim)).abs()));
    let margin = 0.1 * (hi - lo);
    let secant = match nearest[..] {
        [(u0, l0), (u1, l1), ..] if l0 != l1 && u0 != u1 => {
            Some((u0 + (ln(aim) - l0) * (u1 - u0) / (l1 - l0)).max(0.0).sqrt())
        }
        _ => None,
    };
    // A secant rising with the scale says nothing: bisect.
    let s = secant
        .filter(|_| (nearest[1].1 - nearest[0].1) * (nearest[1].0 - nearest[0].0) < 0.0)
        .unwrap_or(0.5 * (lo + hi));
    s.clamp(lo + margin, hi - margin)
}

/// Batches of routes [`generate_and_test_routes`] tries at most: when no route of a batch
/// gives a safe plan, the next as many routes are tried.
pub const ROUTE_BATCHES: usize = 4;

/// Generate and test on each route, keeping the cheapest plan the validator calls safe.
///
/// Each start is a generator and the route it plans on, best route first. The starts are
/// taken in batches of `batch`: first every route's first candidate (its route constraints
/// alone) is generated, in parallel; the batch's routes are then run in the order of those
/// candidates' costs, and a route whose first candidate already costs at least the best safe
/// plan found is pruned: safety constraints only add to a candidate's cost (exactly for a
/// convex problem; sequential convexification is local, so this is the usual case rather
/// than a guarantee). For the same reason, without refinement, a route's loop stops at the
/// first later candidate that costs that much, before validating it ([`PlanStatus::Dearer`]):
/// on the learned missions most of a losing route's work was validating candidates dearer
/// than the plan already found. The next batch is taken only when no route so far gave a
/// safe plan, and at most [`ROUTE_BATCHES`] batches are: at most `ROUTE_BATCHES * batch`
/// loops run, however many obstacles there are. With one start this is [`generate_and_test`].
///
/// When no route gives a safe plan, the outcome of the first route run is returned, its
/// reason naming how many others failed. Returns the generators too (their own timings).
///
/// `refuse` judges a plan the validator calls safe beyond the validator (for a learned model,
/// its physical consistency): a refused plan does not count as the route's safe plan, so the
/// other routes are tried; when every safe plan is refused, the cheapest refused one is
/// returned, for the caller's own checks to report.
pub fn generate_and_test_routes<G: CandidateGenerator + Send, M: StochasticModel>(
    starts: Vec<(G, Route)>,
    batch: usize,
    validator: &Validator<'_, M>,
    settings: &LoopSettings,
    refuse: &dyn Fn(&Candidate) -> Option<String>,
) -> Result<(PlanOutcome, Vec<G>), RiskError> {
    use rayon::prelude::*;
    let start = Instant::now();
    let mut total = Timings::default();
    let mut trials = Vec::new();
    let mut best: Option<PlanOutcome> = None;
    let mut refused: Option<PlanOutcome> = None;
    let mut first_run: Option<PlanOutcome> = None;
    let mut first_failure: Option<String> = None;
    let mut generators = Vec::new();
    let mut runs = 0;
    let mut pending = starts.into_iter();
    for _ in 0..ROUTE_BATCHES {
        let this: Vec<(G, Route)> = pending.by_ref().take(batch.max(1)).collect();
        if this.is_empty() || best.is_some() {
            break;
        }
        let t = Instant::now();
        let mut firsts: Vec<(G, Route, Result<Candidate, GenerateError>)> = this
            .into_par_iter()
            .map(|(mut g, route)| {
                let first = g.generate(&route.constraints);
                (g, route, first)
            })
            .collect();
        total.generate += t.elapsed();
        let cost = |c: &Result<Candidate, GenerateError>| c.as_ref().map_or(f64::INFINITY, |c| c.cost);
        firsts.sort_by(|a, b| cost(&a.2).total_cmp(&cost(&b.2)));
        for (mut g, route, first) in firsts {
            let passages = route.passages.clone();
            let first = match first {
                Ok(c) => c,
                Err(e) => {
                    first_failure.get_or_insert_with(|| e.to_string());
                    trials.push(RouteTrial {
                        passages,
                        first_cost: None,
                        outcome: RouteOutcome::NoCandidate,
                        cost: None,
                        reason: Some(e.to_string()),
                        margin: None,
                    });
                    generators.push(g);
                    continue;
                }
            };
            let first_cost = Some(first.cost);
            let best_cost = best.as_ref().and_then(|b| b.plan()).map_or(f64::INFINITY, |p| p.candidate.cost);
            if first.cost >= best_cost {
                trials.push(RouteTrial {
                    passages,
                    first_cost,
                    outcome: RouteOutcome::Pruned,
                    cost: None,
                    reason: None,
                    margin: None,
                });
                generators.push(g);
                continue;
            }
            let outcome =
                generate_and_test_on(&mut g, validator, settings, &route.constraints, Some(first), best_cost)?;
            generators.push(g);
            runs += 1;
            let t = &outcome.timings;
            total.generate += t.generate;
            total.sample += t.sample;
            total.fit += t.fit;
            total.risk += t.risk;
            total.refine += t.refine;
            let safe = outcome.status == PlanStatus::Safe;
            let plan_cost = outcome.plan().map(|p| p.candidate.cost).filter(|_| safe);
            let refusal = outcome.plan().filter(|_| safe).and_then(|p| refuse(&p.candidate));
            trials.push(RouteTrial {
                passages,
                first_cost,
                outcome: match refusal {
                    Some(_) => RouteOutcome::Refused,
                    None => RouteOutcome::Planned(outcome.status),
                },
                cost: plan_cost,
                reason: refusal.clone().or(outcome.reason.clone()),
                margin: None,
            });
            if refusal.is_some() {
                let cheaper =
                    |r: &PlanOutcome| r.plan().is_some_and(|p| plan_cost.is_some_and(|c| c < p.candidate.cost));
                if refused.as_ref().is_none_or(cheaper) {
                    refused = Some(outcome);
                }
            } else if plan_cost.is_some_and(|c| c < best_cost) {
                best = Some(outcome);
            } else if first_run.is_none() && !safe && outcome.status != PlanStatus::Dearer {
                first_run = Some(outcome);
            }
        }
    }
    total.total = start.elapsed();
    let failed = trials.iter().filter(|t| t.cost.is_none() && t.outcome != RouteOutcome::Pruned).count();
    let mut outcome = match (best.or(refused), first_run) {
        (Some(b), _) => b,
        (None, Some(mut f)) => {
            if failed > 1 {
                f.reason = f.reason.map(|r| format!("{r} (and no safe plan on {} other routes)", failed - 1));
            }
            f
        }
        (None, None) => {
            PlanOutcome::infeasible(first_failure.unwrap_or_else(|| "no route to plan on".into()), Timings::default())
        }
    };
    outcome.routes = trials;
    outcome.starts = runs;
    outcome.timings = total;
    Ok((outcome, generators))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::StartDistribution;
    use laplass_problem::obstacle::Ellipsoid;
    use laplass_problem::settings::{RiskEstimate, RiskMethod};

    /// Drives a Dubins car 2 m east past a disc at (1, 0), each call's detour wider than the
    /// last (heading out by 0.25 rad per call, then back): cost is the detour's heading.
    struct WideningDetour {
        calls: usize,
    }

    impl CandidateGenerator for WideningDetour {
        fn generate(&mut self, _: &[SafetyConstraint]) -> Result<Candidate, GenerateError> {
            let theta = 0.25 * self.calls as f64;
            self.calls += 1;
            let controls = (0..20).map(|t| DVector::from_vec(vec![1.0, if t < 10 { theta } else { -theta }])).collect();
            Ok(Candidate {
                controls,
                states: vec![],
                planned_states: None,
                positions: vec![],
                cost: 1.0 + theta,
                qp_solves: 1,
            })
        }
        fn restart_from(&mut self, _: &[DVector<f64>]) {}
    }

    /// `f` with a validator of an obstacle on [`WideningDetour`]'s straight path, and loop
    /// settings without refinement.
    fn on_the_detour<T>(f: impl FnOnce(&Validator<'_, crate::model::dubins::DubinsCar>, LoopSettings) -> T) -> T {
        let car = crate::model::dubins::DubinsCar { dt: 0.1, noise_v: (-0.2, 0.2), noise_theta: (-0.1, 0.1) };
        let obstacles = [Ellipsoid::planar([1.0, 0.0], [0.3, 0.3], 0.0)];
        let validator = Validator {
            model: &car,
            start: StartDistribution::Uniform { mean: DVector::zeros(2), halfwidth: DVector::from_element(2, 0.02) },
            obstacles: &obstacles,
            risk_bound: 0.05,
            samples: 2000,
            screening_samples: 0,
            risk_method: RiskMethod::Exact,
            risk_estimate: RiskEstimate::Samples,
            seed: 3,
        };
        let settings = LoopSettings {
            max_iterations: 20,
            beta0: 4.6,
            beta_growth: 1.5,
            safety_direction: SafetyDirection::LargestAxis,
            safety_constraints: SafetyConstraints::EveryRisky,
            refine_iterations: 0,
            refine_min_gain: 0.0,
        };
        f(&validator, settings)
    }

    #[test]
    fn a_candidate_at_the_cost_ceiling_ends_the_loop_before_it_is_validated() {
        on_the_detour(|validator, settings| {
            let run = |ceiling| paper_loop(&mut WideningDetour { calls: 0 }, validator, &settings, &[], None, ceiling);
            let free = run(f64::INFINITY).unwrap();
            assert_eq!(free.status, PlanStatus::Safe);
            let k = free.iterations.len();
            assert!(k >= 2, "the straight path must be unsafe");
            let cost = free.plan().unwrap().candidate.cost;
            // A ceiling at the safe plan's cost stops the loop at that candidate, unvalidated.
            let capped = run(cost).unwrap();
            assert_eq!(capped.status, PlanStatus::Dearer);
            assert_eq!(capped.iterations.len(), k - 1);
            assert!(capped.reason.unwrap().contains(&format!("candidate {k} costs")));
            // Above it, the same plan.
            let above = run(cost + 1e-9).unwrap();
            assert_eq!((above.status, above.iterations.len()), (PlanStatus::Safe, k));
            // Refinement may end below a candidate of the loop, so it lifts the ceiling.
            let refined = LoopSettings { refine_iterations: 2, ..settings };
            let mut g = WideningDetour { calls: 0 };
            let outcome = generate_and_test_on(&mut g, validator, &refined, &[], None, cost).unwrap();
            assert_ne!(outcome.status, PlanStatus::Dearer);
        })
    }

    #[test]
    fn refinement_runs_only_where_the_loop_plan_costs_more_than_its_minimum_gain_above_the_first_candidate() {
        let run = |refine_min_gain| {
            on_the_detour(|validator, settings| {
                let settings = LoopSettings { refine_iterations: 2, refine_min_gain, ..settings };
                generate_and_test(&mut WideningDetour { calls: 0 }, validator, &settings).unwrap()
            })
        };
        let always = run(0.0);
        assert_eq!(always.status, PlanStatus::Safe);
        let (first, last) = (always.iterations[0].candidate.cost, always.plan().unwrap().candidate.cost);
        let gap = last / first - 1.0;
        assert!(gap > 0.2, "the detour must cost more than its first candidate: {first} -> {last}");
        assert!(always.refinement.is_some());
        assert!(run(0.9 * gap).refinement.is_some());
        let skipped = run(gap);
        assert!(skipped.refinement.is_none());
        assert_eq!(skipped.plan().unwrap().candidate.cost, last);
    }

    #[test]
    fn next_scale_hits_the_aim_when_ln_risk_is_linear_in_the_squared_scale() {
        // ln r(s) = ln 0.8 - 5 s^2: r(0) = 0.8, r(1) = 0.8 e^-5 ≈ 0.0054.
        let r = |s: f64| 0.8 * (-5.0 * s * s).exp();
        let s = next_scale(&[(0.0, r(0.0)), (1.0, r(1.0))], 0.0, 1.0, 0.097);
        assert!((r(s) - 0.097).abs() < 1e-12, "r({s}) = {}", r(s));
        // From any two points of the curve; the pair nearest the aim is used.
        let known = [(0.0, r(0.0)), (0.4, r(0.4)), (0.9, r(0.9)), (1.0, r(1.0))];
        assert!((next_scale(&known, 0.4, 0.9, 0.097) - s).abs() < 1e-12);
        // Extrapolating from one side of the aim is fine too.
        let known = [(0.0, r(0.0)), (0.5, r(0.5)), (0.55, r(0.55)), (1.0, r(1.0))];
        assert!((next_scale(&known, 0.55, 1.0, 0.097) - s).abs() < 1e-12);
    }

    #[test]
    fn next_scale_stays_inside_the_bracket() {
        // An aim beyond either end is clamped a tenth of the bracket inside it.
        assert!((next_scale(&[(0.2, 0.5), (0.7, 0.01)], 0.2, 0.7, 0.9) - 0.25).abs() < 1e-12);
        assert!((next_scale(&[(0.2, 0.5), (0.7, 0.01)], 0.2, 0.7, 1e-6) - 0.65).abs() < 1e-12);
        // Risk rising with the scale (the model says nothing): the midpoint.
        assert!((next_scale(&[(0.2, 0.01), (0.7, 0.02)], 0.2, 0.7, 0.05) - 0.45).abs() < 1e-12);
        // A zero risk is no trouble.
        let s = next_scale(&[(0.0, 0.9), (1.0, 0.0)], 0.0, 1.0, 0.097);
        assert!(s > 0.1 && s < 0.9, "{s}");
    }
}
