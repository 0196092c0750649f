//! From a mission to a plan: builds the model, the validator and the candidate generator
//! the mission names (real space for the Dubins car, the latent space for a learned model),
//! runs generate and test, and checks the result by an independent Monte Carlo of the true
//! model.

use crate::flow_tube::Gaussian;
use crate::learn::model::{Dynamics, LearnedModel, ModelError};
use crate::mission::{LearnedSpec, Mission, ModelSpec};
use crate::model::dubins::DubinsCar;
use crate::model::{sample_seed, StartDistribution, StochasticModel};
use crate::obstacle::Ellipsoid;
use crate::physics::PhysicsCheck;
use crate::planner::latent::{ConstraintEncoding, LatentPlanner, LatentTimings};
use crate::planner::real_space::{RealSpacePlanner, ScpSettings};
use crate::planner::{
    generate_and_test, generate_and_test_from, Candidate, CandidateGenerator, GenerateError, LoopSettings, PlanOutcome,
    PlanStatus, RefineTrial,
};
use crate::risk::{RiskError, RiskMethod};
use crate::validator::{empirical_collision_rate, MonteCarloRate, RiskEstimate, SafetyDirection, Validator};
use nalgebra::DVector;
use serde::Serialize;

/// Salt that separates the Monte Carlo check's seed from the validator's.
const MC_SEED_SALT: u64 = 0x6d63_5f63_6865_636b;

/// The model a mission plans with.
pub enum Vehicle {
    Dubins(DubinsCar),
    Learned(std::sync::Arc<LearnedModel>),
}

/// A mission ready to plan.
pub struct MissionPlanner<'a> {
    pub mission: &'a Mission,
    /// The validator's risk method; the mission's unless changed.
    pub risk_method: RiskMethod,
    /// How safety constraints are built; the mission's unless changed.
    pub safety_direction: SafetyDirection,
    /// What the validator's path risk is computed from; the mission's unless changed.
    pub risk_estimate: RiskEstimate,
    /// How a learned model's safety constraints enter the latent space; the mission's unless
    /// changed.
    pub constraint_encoding: ConstraintEncoding,
    vehicle: Vehicle,
    obstacles: Vec<Ellipsoid>,
    start: StartDistribution,
}

/// What the latent generator adds to a plan's outcome.
#[derive(Debug, Clone)]
pub struct LatentDetails {
    pub trim_rpm: f64,
    pub timings: LatentTimings,
    /// See [`LatentPlanner::constant_map_gap`].
    pub constant_map_gap: Vec<f64>,
    /// See [`LatentPlanner::start_decoding_gap`].
    pub start_decoding_gap: f64,
}

impl<'a> MissionPlanner<'a> {
    /// Builds the mission's model (for a learned model: loads its weights).
    pub fn new(mission: &'a Mission) -> Result<Self, ModelError> {
        let model = match &mission.model {
            ModelSpec::Dubins { .. } => None,
            ModelSpec::Learned(spec) => Some(std::sync::Arc::new(LearnedModel::load(&spec.dir)?)),
        };
        Ok(Self::with_model(mission, model))
    }

    /// As [`Self::new`], with a learned mission's model already loaded (`None` for a Dubins
    /// mission): a ground station plans many times with one model.
    ///
    /// # Panics
    /// When `model` is `None` for a learned mission.
    pub fn with_model(mission: &'a Mission, model: Option<std::sync::Arc<LearnedModel>>) -> Self {
        let vehicle = match (&mission.model, model) {
            (ModelSpec::Dubins { dt, noise_v, noise_theta }, _) => {
                Vehicle::Dubins(DubinsCar { dt: *dt, noise_v: *noise_v, noise_theta: *noise_theta })
            }
            (ModelSpec::Learned(_), Some(m)) => Vehicle::Learned(m),
            (ModelSpec::Learned(spec), None) => {
                panic!("{}: a learned mission needs its model ({})", mission.origin, spec.dir.display())
            }
        };
        let start = StartDistribution::Uniform {
            mean: DVector::from_column_slice(&mission.start.mean),
            halfwidth: DVector::from_column_slice(&mission.start.uniform_halfwidth),
        };
        let obstacles = mission.obstacles.iter().map(|o| o.ellipsoid.clone()).collect();
        let p = &mission.planner;
        let (risk_method, safety_direction, risk_estimate) = (p.risk_method, p.safety_direction, p.risk_estimate);
        Self {
            mission,
            risk_method,
            safety_direction,
            risk_estimate,
            constraint_encoding: p.constraint_encoding,
            vehicle,
            obstacles,
            start,
        }
    }

    /// The Dubins car of a Dubins mission.
    ///
    /// # Panics
    /// On a learned mission: the real-space helpers that call this exist for the Dubins
    /// benchmark only.
    pub fn dubins(&self) -> &DubinsCar {
        match &self.vehicle {
            Vehicle::Dubins(m) => m,
            Vehicle::Learned(_) => {
                panic!("{}: the real-space planner applies to `kind: dubins` missions only", self.mission.origin)
            }
        }
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The learned model and its spec, for a learned mission.
    pub fn learned(&self) -> Option<(&LearnedModel, &LearnedSpec)> {
        match (&self.vehicle, &self.mission.model) {
            (Vehicle::Learned(m), ModelSpec::Learned(s)) => Some((m, s)),
            _ => None,
        }
    }

    /// The same problem from another start distribution (another initial condition).
    pub fn with_start(mut self, start: StartDistribution) -> Self {
        self.start = start;
        self
    }

    pub fn stochastic_model(&self) -> &DubinsCar {
        self.dubins()
    }

    pub fn start_distribution(&self) -> &StartDistribution {
        &self.start
    }

    pub fn obstacles(&self) -> &[Ellipsoid] {
        &self.obstacles
    }

    fn goal_centre(&self) -> DVector<f64> {
        let goal = &self.mission.goal.aabb;
        DVector::from_iterator(goal.min.len(), goal.min.iter().zip(&goal.max).map(|(a, b)| 0.5 * (a + b)))
    }

    /// The real-space generator, starting from the straight line to the goal's centre.
    pub fn generator(&self) -> RealSpacePlanner<'_, DubinsCar> {
        let guess = self.dubins().straight_line_guess(self.start.mean(), &self.goal_centre(), self.mission.horizon);
        self.generator_from(guess)
    }

    /// First guesses, shortest first: the straight line to the goal, then detours past
    /// either side of each obstacle through a waypoint beside it, clear of it by three
    /// standard deviations of the start spread (a point that lies in an obstacle or
    /// outside the state bounds is skipped).
    pub fn first_guesses(&self) -> Vec<Vec<DVector<f64>>> {
        let m = self.mission;
        let (x0, target) = (self.start.mean().clone(), self.goal_centre());
        let line = &target - &x0;
        let side = DVector::from_vec(vec![-line[1], line[0]]).normalize();
        let StartDistribution::Uniform { halfwidth, .. } = &self.start;
        let spread = 3.0 * halfwidth.amax() / 3f64.sqrt();
        let mut routes: Vec<(f64, Vec<DVector<f64>>)> = vec![(line.norm(), vec![x0.clone(), target.clone()])];
        for o in &self.obstacles {
            let (len, _) = o.axes();
            for s in [1.0, -1.0] {
                let via = &o.center + &side * (s * (len[0] + spread));
                let blocked =
                    self.obstacles.iter().any(|q| q.contains(&via)) || !m.state_bounds.contains(via.as_slice());
                if !blocked {
                    routes.push(((&via - &x0).norm() + (&target - &via).norm(), vec![x0.clone(), via, target.clone()]));
                }
            }
        }
        routes.sort_by(|a, b| a.0.total_cmp(&b.0));
        routes.into_iter().map(|(_, points)| self.dubins().polyline_guess(&points, m.horizon)).collect()
    }

    /// The real-space generator from the first guess `guess`.
    pub fn generator_from(&self, guess: Vec<DVector<f64>>) -> RealSpacePlanner<'_, DubinsCar> {
        let m = self.mission;
        RealSpacePlanner {
            model: self.dubins(),
            guess,
            x0: self.start.mean().clone(),
            goal: m.goal.region.clone(),
            state_bounds: (
                DVector::from_column_slice(&m.state_bounds.min),
                DVector::from_column_slice(&m.state_bounds.max),
            ),
            control_bounds: (
                DVector::from_column_slice(&m.control_bounds.min),
                DVector::from_column_slice(&m.control_bounds.max),
            ),
            control_weights: DVector::from_column_slice(&m.control_weights),
            obstacles: &self.obstacles,
            settings: ScpSettings::default(),
        }
    }

    fn validator<'m, M: StochasticModel>(&'m self, model: &'m M, seed: u64) -> Validator<'m, M> {
        let p = &self.mission.planner;
        Validator {
            model,
            start: self.start.clone(),
            obstacles: &self.obstacles,
            risk_bound: self.mission.risk_bound,
            samples: p.samples,
            screening_samples: p.screening_samples,
            risk_method: self.risk_method,
            risk_estimate: self.risk_estimate,
            seed,
        }
    }

    fn loop_settings(&self) -> LoopSettings {
        let p = &self.mission.planner;
        LoopSettings {
            max_iterations: p.max_iterations,
            beta0: p.beta0,
            beta_growth: p.beta_growth,
            safety_direction: self.safety_direction,
            refine_iterations: if p.refine { p.refine_iterations } else { 0 },
        }
    }

    /// Generate and test with the validator seeded by `seed`.
    pub fn plan(&self, seed: u64) -> Result<PlanOutcome, RiskError> {
        self.plan_with_details(seed).map(|(outcome, _)| outcome)
    }

    /// [`Self::plan`], with what the latent generator adds for a learned mission.
    pub fn plan_with_details(&self, seed: u64) -> Result<(PlanOutcome, Option<LatentDetails>), RiskError> {
        match &self.vehicle {
            Vehicle::Dubins(model) => {
                let generators = self.first_guesses().into_iter().map(|g| self.generator_from(g));
                Ok((generate_and_test_from(generators, &self.validator(model, seed), &self.loop_settings())?, None))
            }
            Vehicle::Learned(model) => {
                let t = std::time::Instant::now();
                let mut generator = self.latent_generator().expect("a learned mission");
                let setup = t.elapsed();
                let mut outcome =
                    generate_and_test(&mut generator, &self.validator(model.as_ref(), seed), &self.loop_settings())?;
                // The problem is encoded before the loop starts; it is part of planning.
                outcome.timings.generate += setup;
                outcome.timings.total += setup;
                let details = LatentDetails {
                    trim_rpm: generator.trim_rpm,
                    timings: generator.timings,
                    constant_map_gap: generator.constant_map_gap.clone().unwrap_or_default(),
                    start_decoding_gap: generator.start_decoding_gap,
                };
                Ok((outcome, Some(details)))
            }
        }
    }

    /// The latent generator of a learned mission, the problem encoded.
    pub fn latent_generator(&self) -> Option<LatentPlanner<'_>> {
        let (model, spec) = self.learned()?;
        let m = self.mission;
        Some(LatentPlanner::new(
            model,
            spec,
            self.start.mean().iter().copied().collect(),
            m.goal.aabb.clone(),
            m.state_bounds.clone(),
            m.control_bounds.clone(),
            m.horizon,
            &m.control_weights,
            self.constraint_encoding,
        ))
    }

    /// The cheapest nominal plan when the obstacles are removed: a floor for the cost.
    /// (The latent generator knows obstacles only through safety constraints, so its
    /// first candidate is that plan.)
    pub fn plan_without_obstacles(&self) -> Result<Candidate, GenerateError> {
        if let Some(mut g) = self.latent_generator() {
            return g.generate(&[]);
        }
        let mut g = self.generator();
        g.obstacles = &[];
        g.generate(&[])
    }

    /// A reference for the cost the risk bound really forces: the cheapest nominal plan
    /// around obstacles inflated by a uniform margin, with the margin found by bisection as
    /// the smallest whose plan the Monte Carlo check finds within the bound. No validator
    /// is involved, so this measures what the validator's conservatism costs. Returns the
    /// margin and the plan, or `None` when no margin up to `max_margin` is safe.
    pub fn margin_reference(&self, seed: u64, max_margin: f64) -> Option<(f64, Candidate)> {
        let delta = self.mission.risk_bound;
        let plan = |margin: f64| -> Option<Candidate> {
            let inflated: Vec<Ellipsoid> = self.obstacles.iter().map(|o| o.inflated(margin)).collect();
            self.first_guesses().into_iter().find_map(|guess| {
                let mut g = self.generator_from(guess);
                g.obstacles = &inflated;
                g.generate(&[]).ok()
            })
        };
        let safe = |c: &Candidate| self.monte_carlo(&c.controls, seed).rate <= delta;
        let mut best = plan(max_margin).filter(|c| safe(c)).map(|c| (max_margin, c))?;
        if let Some(c) = plan(0.0).filter(|c| safe(c)) {
            return Some((0.0, c));
        }
        let (mut lo, mut hi) = (0.0, max_margin);
        // 1 mm is far below what the start spread (centimetres) resolves.
        while hi - lo > 1e-3 {
            let mid = 0.5 * (lo + hi);
            match plan(mid).filter(|c| safe(c)) {
                Some(c) => {
                    hi = mid;
                    best = (mid, c);
                }
                None => lo = mid,
            }
        }
        Some(best)
    }

    /// The independent Monte Carlo check, with a seed derived apart from the validator's.
    pub fn monte_carlo(&self, controls: &[DVector<f64>], seed: u64) -> MonteCarloRate {
        let samples = self.mission.planner.mc_samples;
        let seed = Self::mc_seed(seed);
        match &self.vehicle {
            Vehicle::Dubins(m) => empirical_collision_rate(m, &self.start, controls, &self.obstacles, samples, seed),
            Vehicle::Learned(m) => {
                empirical_collision_rate(m.as_ref(), &self.start, controls, &self.obstacles, samples, seed)
            }
        }
    }

    /// The plan's rotor speeds flown open loop `runs` times in the quadrotor physics (see
    /// [`crate::physics`]), compared with the learned model's mean rollout; `None` for a
    /// Dubins mission.
    pub fn physics_check(&self, controls: &[DVector<f64>], runs: usize, seed: u64) -> Option<PhysicsCheck> {
        let (model, spec) = self.learned()?;
        let m = self.mission;
        let reference: Vec<[f64; 3]> =
            self.model_rollout(model, controls).iter().map(|x| spec.layout.position(x)).collect();
        let StartDistribution::Uniform { mean, halfwidth } = &self.start;
        Some(crate::physics::fly_open_loop(
            spec.layout,
            mean.as_slice(),
            halfwidth.as_slice(),
            controls,
            spec.dt,
            &self.obstacles,
            &m.goal.aabb,
            &reference,
            runs,
            seed,
        ))
    }

    /// The learned model's mean (accurate) rollout of `controls` from the start, `0..=T`.
    fn model_rollout(&self, model: &LearnedModel, controls: &[DVector<f64>]) -> Vec<Vec<f64>> {
        let x0: Vec<f64> = self.start.mean().iter().copied().collect();
        let us: Vec<[f64; 4]> = controls.iter().map(|u| [u[0], u[1], u[2], u[3]]).collect();
        let mut states = vec![x0.clone()];
        states.extend(model.predict(&[&x0], &[&us], Dynamics::Accurate).remove(0));
        states
    }

    pub fn mc_seed(seed: u64) -> u64 {
        sample_seed(seed, MC_SEED_SALT)
    }
}

/// What `laplass plan --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    pub mission: String,
    pub status: PlanStatus,
    pub reason: Option<String>,
    pub risk_bound: f64,
    pub risk_method: String,
    pub safety_direction: SafetyDirection,
    pub risk_estimate: RiskEstimate,
    /// Trajectories the validator samples per candidate.
    pub samples: usize,
    /// The validator's estimate for the final candidate.
    pub risk: Option<f64>,
    pub risk_per_obstacle: Vec<f64>,
    /// Independent Monte Carlo collision rate of the final candidate.
    pub mc_risk: Option<f64>,
    pub mc_std_error: Option<f64>,
    pub mc_samples: usize,
    pub mc_seed: u64,
    pub seed: u64,
    pub cost: Option<f64>,
    /// Cost of the same problem with the obstacles removed: a floor for `cost`.
    pub floor_cost: Option<f64>,
    /// Iterations of the paper's generate-and-test loop.
    pub iterations: usize,
    /// Candidates the refinement post-step tried after the loop (0 when it did not run).
    pub refine_iterations: usize,
    /// The refinement post-step, when it ran.
    pub refinement: Option<RefinementReport>,
    /// First guesses the planner started from before this plan (see `first_guesses`).
    pub starts: usize,
    /// QP solves of the loop and the refinement.
    pub qp_solves: usize,
    pub plan_ms: f64,
    pub timings_ms: TimingsMs,
    /// Whether the nominal final state is in the goal region.
    pub goal_reached: Option<bool>,
    /// Smallest signed distance of the nominal path (steps 1..=T) to each obstacle.
    pub clearance: Vec<f64>,
    pub state_names: Vec<String>,
    pub control_names: Vec<String>,
    /// One row per step `0..T`.
    pub controls: Vec<Vec<f64>>,
    /// Nominal states `0..=T`.
    pub states: Vec<Vec<f64>>,
    pub flow_tube: Vec<TubeStep>,
    /// The safety constraints as the plan was planned under them: as the loop added them,
    /// with their offsets scaled by the refinement's `scale` (and `beta` by its square).
    pub safety_constraints: Vec<SafetyConstraintReport>,
    /// The loop's candidates.
    pub history: Vec<IterationReport>,
    /// A learned mission's latent plan: see [`LatentReport`].
    pub latent: Option<LatentReport>,
    /// A learned mission's rotor speeds flown open loop in the quadrotor physics.
    pub physics: Option<PhysicsCheck>,
}

/// What planning in the latent space adds to the report. The report's `controls` are the
/// planned rotor speeds [rpm] and its `states` the learned model's mean rollout of them from
/// the start (the nominal states the validator's tube is about).
#[derive(Debug, Clone, Serialize)]
pub struct LatentReport {
    pub model_dir: String,
    pub constraint_encoding: ConstraintEncoding,
    /// Equal rotor speed at which the model holds the start's altitude, the centre of the
    /// cost [rpm].
    pub trim_rpm: f64,
    pub timings_ms: LatentTimingsMs,
    /// Rotor-speed entries the decoder put outside `bounds.control`, clamped onto it.
    pub clamped_rotor_speeds: usize,
    /// The latent plan (the last QP's latent states), decoded, `0..=T`.
    pub planned_states: Vec<Vec<f64>>,
    /// Per step, how far the learned model's rollout lands from the decoded latent plan:
    /// the price of the approximately linear latent space [m, and m/s].
    pub position_gap: Vec<f64>,
    pub velocity_gap: Vec<f64>,
    /// The same position gap for the paper's plan (the constant linear map, the first
    /// guess of sequential convexification) [m].
    pub constant_map_gap: Vec<f64>,
    /// The state VAE's reconstruction error at the start [m] (see
    /// [`LatentPlanner::start_decoding_gap`]): the decoded plan's first step is this far off
    /// where the start's own motion would take it, a jump a vehicle tracking it must absorb.
    pub start_decoding_gap: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LatentTimingsMs {
    pub encode: f64,
    pub linearise: f64,
    pub qp: f64,
    pub rollout: f64,
}

impl LatentReport {
    pub fn new(planner: &MissionPlanner<'_>, details: &LatentDetails, outcome: &PlanOutcome) -> Option<Self> {
        let (_, spec) = planner.learned()?;
        let plan = outcome.plan().map(|i| &i.candidate);
        let rows = |states: Option<&Vec<DVector<f64>>>| -> Vec<Vec<f64>> {
            states.map(|s| s.iter().map(|x| x.iter().copied().collect()).collect()).unwrap_or_default()
        };
        let states = rows(plan.map(|c| &c.states));
        let planned_states = rows(plan.and_then(|c| c.planned_states.as_ref()));
        let gap = |channels: [usize; 3]| -> Vec<f64> {
            states
                .iter()
                .zip(&planned_states)
                .map(|(a, b)| channels.iter().map(|&k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt())
                .collect()
        };
        let b = &planner.mission.control_bounds;
        // A decoded rotor speed lands exactly on a limit only when it was clamped there.
        let clamped = plan.map_or(0, |c| {
            c.controls
                .iter()
                .flat_map(|u| (0..4).map(move |k| (u[k], k)))
                .filter(|&(v, k)| v == b.min[k] || v == b.max[k])
                .count()
        });
        Some(LatentReport {
            model_dir: spec.dir.display().to_string(),
            constraint_encoding: planner.constraint_encoding,
            trim_rpm: details.trim_rpm,
            timings_ms: LatentTimingsMs {
                encode: ms(details.timings.encode),
                linearise: ms(details.timings.linearise),
                qp: ms(details.timings.qp),
                rollout: ms(details.timings.rollout),
            },
            clamped_rotor_speeds: clamped,
            position_gap: gap([0, 1, 2]),
            velocity_gap: spec.layout.velocity_channels().map(gap).unwrap_or_default(),
            constant_map_gap: details.constant_map_gap.clone(),
            start_decoding_gap: details.start_decoding_gap,
            planned_states,
        })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct RefinementReport {
    /// The common scale of the safety constraints' offsets of the plan (1: the loop's plan).
    pub scale: f64,
    /// Cost and validator risk of the loop's plan, before refinement.
    pub unrefined_cost: f64,
    pub unrefined_risk: f64,
    pub trials: Vec<RefineTrial>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TimingsMs {
    pub generate: f64,
    pub sample: f64,
    pub fit: f64,
    pub risk: f64,
    /// The refinement post-step (its parts are counted in the others too).
    pub refine: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TubeStep {
    pub mean: Vec<f64>,
    pub cov: Vec<Vec<f64>>,
}

impl From<&Gaussian> for TubeStep {
    fn from(g: &Gaussian) -> Self {
        TubeStep {
            mean: g.mean.iter().copied().collect(),
            cov: g.cov.row_iter().map(|r| r.iter().copied().collect()).collect(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SafetyConstraintReport {
    /// The iteration (0-based) whose validation produced it.
    pub iteration: usize,
    pub step: usize,
    pub obstacle: usize,
    pub normal: Vec<f64>,
    pub point: Vec<f64>,
    pub boundary_point: Vec<f64>,
    pub beta: f64,
    pub construction: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct IterationReport {
    pub cost: f64,
    pub risk: f64,
    pub positions: Vec<Vec<f64>>,
}

fn rows(v: &[DVector<f64>]) -> Vec<Vec<f64>> {
    v.iter().map(|x| x.iter().copied().collect()).collect()
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl PlanReport {
    pub fn new(planner: &MissionPlanner<'_>, outcome: &PlanOutcome, seed: u64, mc: Option<MonteCarloRate>) -> Self {
        let m = planner.mission;
        let last = outcome.plan();
        let states = last.map(|i| i.candidate.states.clone()).unwrap_or_default();
        let positions = last.map(|i| i.candidate.positions.clone()).unwrap_or_default();
        let clearance = planner
            .obstacles
            .iter()
            .map(|o| positions.iter().skip(1).map(|p| o.signed_distance(p)).fold(f64::INFINITY, f64::min))
            .collect();
        PlanReport {
            mission: m.name.clone(),
            status: outcome.status,
            reason: outcome.reason.clone(),
            risk_bound: m.risk_bound,
            risk_method: planner.risk_method.name().to_string(),
            safety_direction: planner.safety_direction,
            risk_estimate: planner.risk_estimate,
            samples: m.planner.samples,
            risk: last.map(|i| i.risk.total),
            risk_per_obstacle: last.map(|i| i.risk.per_obstacle.clone()).unwrap_or_default(),
            mc_risk: mc.map(|r| r.rate),
            mc_std_error: mc.map(|r| r.std_error()),
            mc_samples: mc.map_or(0, |r| r.count),
            mc_seed: MissionPlanner::mc_seed(seed),
            seed,
            cost: last.map(|i| i.candidate.cost),
            // The latent generator sees obstacles only through safety constraints, so the
            // loop's first candidate is the plan without obstacles (and costs no second plan).
            floor_cost: match planner.vehicle() {
                Vehicle::Learned(_) => outcome.iterations.first().map(|i| i.candidate.cost),
                Vehicle::Dubins(_) => planner.plan_without_obstacles().ok().map(|c| c.cost),
            },
            iterations: outcome.iterations.len(),
            refine_iterations: outcome.refinement.as_ref().map_or(0, |r| r.trials.len()),
            refinement: outcome.refinement.as_ref().zip(outcome.last()).map(|(r, loop_plan)| RefinementReport {
                scale: r.scale,
                unrefined_cost: loop_plan.candidate.cost,
                unrefined_risk: loop_plan.risk.total,
                trials: r.trials.clone(),
            }),
            starts: outcome.starts,
            qp_solves: outcome.qp_solves(),
            plan_ms: ms(outcome.timings.total),
            timings_ms: TimingsMs {
                generate: ms(outcome.timings.generate),
                sample: ms(outcome.timings.sample),
                fit: ms(outcome.timings.fit),
                risk: ms(outcome.timings.risk),
                refine: ms(outcome.timings.refine),
            },
            goal_reached: states.last().map(|x| m.goal.region.contains(x)),
            clearance,
            state_names: m.model.state_names().iter().map(|s| s.to_string()).collect(),
            control_names: m.model.control_names().iter().map(|s| s.to_string()).collect(),
            controls: last.map(|i| rows(&i.candidate.controls)).unwrap_or_default(),
            states: rows(&states),
            flow_tube: outcome.tube.as_ref().map(|t| t.steps.iter().map(TubeStep::from).collect()).unwrap_or_default(),
            safety_constraints: outcome
                .iterations
                .iter()
                .enumerate()
                .filter_map(|(k, i)| {
                    i.safety_constraint.as_ref().map(|c| c.scaled(outcome.plan_scale())).map(|c| {
                        SafetyConstraintReport {
                            iteration: k,
                            step: c.step,
                            obstacle: c.obstacle,
                            normal: c.normal.iter().copied().collect(),
                            point: c.point.iter().copied().collect(),
                            boundary_point: c.boundary_point.iter().copied().collect(),
                            beta: c.beta,
                            construction: format!("{:?}", c.construction).to_lowercase(),
                        }
                    })
                })
                .collect(),
            history: outcome
                .iterations
                .iter()
                .map(|i| IterationReport {
                    cost: i.candidate.cost,
                    risk: i.risk.total,
                    positions: rows(&i.candidate.positions),
                })
                .collect(),
            latent: None,
            physics: None,
        }
    }
}

/// A view of a plan: a name, axis labels and the linear map `P` (2 x position dimension)
/// from positions to the plot's coordinates.
struct View {
    name: &'static str,
    axes: (String, String),
    projection: nalgebra::DMatrix<f64>,
}

impl View {
    fn point(&self, v: &[f64]) -> [f64; 2] {
        let p = &self.projection * DVector::from_column_slice(v);
        [p[0], p[1]]
    }

    /// `N(P mu, P S P^T)`: the marginal of a Gaussian in the view.
    fn gaussian(&self, g: &Gaussian) -> Gaussian {
        Gaussian { mean: &self.projection * &g.mean, cov: &self.projection * &g.cov * self.projection.transpose() }
    }

    /// The shadow of an ellipsoid `{(x - c)^T Q (x - c) <= 1}`: the ellipse of shape
    /// `(P Q^-1 P^T)^-1` about `P c`.
    fn ellipsoid(&self, o: &Ellipsoid) -> Ellipsoid {
        let inv = o.shape.clone().try_inverse().expect("an obstacle's shape is positive definite");
        let shape =
            (&self.projection * inv * self.projection.transpose()).try_inverse().expect("a projection of full rank");
        Ellipsoid::from_matrix(&self.projection * &o.center, shape)
    }

    /// The views of a mission: the plane itself in 2-D; for NED positions in 3-D a top view
    /// (east right, north up) and a side view (north right, altitude `-z` up).
    fn of(mission: &Mission) -> Vec<View> {
        let names = mission.model.state_names();
        if mission.model.position_dim() == 2 {
            return vec![View {
                name: "",
                axes: (names[0].to_string(), names[1].to_string()),
                projection: nalgebra::DMatrix::identity(2, 2),
            }];
        }
        vec![
            View {
                name: "top view",
                axes: ("east y [m]".to_string(), "north x [m]".to_string()),
                projection: nalgebra::DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
            },
            View {
                name: "side view",
                axes: ("north x [m]".to_string(), "altitude -z [m]".to_string()),
                projection: nalgebra::DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, -1.0]),
            },
        ]
    }
}

impl PlanReport {
    /// The plot of this plan: one top view for a planar mission, top and side views for a
    /// 3-D one.
    pub fn scenes(&self, mission: &Mission) -> Vec<crate::svg::Scene> {
        use crate::svg::{HalfPlane, Scene};
        let dim = mission.model.position_dim();
        let goal = &mission.goal.aabb;
        let bounds = &mission.state_bounds;
        View::of(mission)
            .into_iter()
            .map(|view| {
                let xy = |v: &[f64]| view.point(&v[..dim]);
                // The window and the goal box are the projections of the boxes' corners.
                let corners = |lo: &[f64], hi: &[f64]| -> ([f64; 2], [f64; 2]) {
                    let mut min = [f64::INFINITY; 2];
                    let mut max = [f64::NEG_INFINITY; 2];
                    for mask in 0..1usize << dim {
                        let c: Vec<f64> = (0..dim).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect();
                        let p = view.point(&c);
                        for k in 0..2 {
                            min[k] = min[k].min(p[k]);
                            max[k] = max[k].max(p[k]);
                        }
                    }
                    (min, max)
                };
                let status = serde_json::to_value(self.status)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                let title = format!(
                    "{}{}{}: {} (risk {:.3} / bound {}, {} iterations)",
                    self.mission,
                    if view.name.is_empty() { "" } else { ", " },
                    view.name,
                    status,
                    self.risk.unwrap_or(f64::NAN),
                    self.risk_bound,
                    self.iterations
                );
                Scene {
                    title,
                    axis_labels: view.axes.clone(),
                    window: corners(&bounds.min[..dim], &bounds.max[..dim]),
                    obstacles: mission
                        .obstacles
                        .iter()
                        .enumerate()
                        .map(|(k, o)| {
                            (o.name.clone().unwrap_or_else(|| format!("obstacle {k}")), view.ellipsoid(&o.ellipsoid))
                        })
                        .collect(),
                    goal_box: Some(corners(&goal.min[..dim], &goal.max[..dim])),
                    start: self.states.first().map(|s| xy(s)),
                    // The loop's last candidate is the plan unless refinement replaced it.
                    earlier_paths: {
                        let replaced = self.refinement.as_ref().is_some_and(|r| r.scale != 1.0);
                        let shown = if replaced { self.history.len() } else { self.history.len().saturating_sub(1) };
                        self.history[..shown].iter().map(|h| h.positions.iter().map(|p| xy(p)).collect()).collect()
                    },
                    path: self.states.iter().map(|s| xy(s)).collect(),
                    tube: self
                        .flow_tube
                        .iter()
                        .skip(1)
                        .map(|t| {
                            view.gaussian(&Gaussian {
                                mean: DVector::from_column_slice(&t.mean),
                                cov: nalgebra::DMatrix::from_row_iterator(
                                    t.cov.len(),
                                    t.cov.len(),
                                    t.cov.iter().flatten().copied(),
                                ),
                            })
                        })
                        .collect(),
                    safety: self
                        .safety_constraints
                        .iter()
                        .filter_map(|c| {
                            // A plane seen edge-on only where its normal lies in the view.
                            let n = view.point(&c.normal);
                            let len = (n[0] * n[0] + n[1] * n[1]).sqrt();
                            (len > 0.3).then(|| HalfPlane {
                                label: format!("#{} t={} β={:.1}", c.iteration + 1, c.step, c.beta),
                                normal: [n[0] / len, n[1] / len],
                                point: xy(&c.point),
                                anchor: xy(&c.boundary_point),
                            })
                        })
                        .collect(),
                }
            })
            .collect()
    }
}
