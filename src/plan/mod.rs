//! From a mission to a plan: builds the model, the validator and the candidate generator
//! the mission names (real space for the Dubins car, the latent space for a learned model),
//! runs generate and test, and checks the result by an independent Monte Carlo of the true
//! model.

use crate::flow_tube::{FlowTube, Gaussian};
use crate::learn::model::{Dynamics, LearnedModel};
use crate::model::dubins::DubinsCar;
use crate::model::{sample_seed, NominalModel, StartDistribution, StochasticModel};
use crate::physics::{PhysicsCheck, PlantCheck};
use crate::planner::latent::{LatentPlanner, LatentTimings};
use crate::planner::margin::{smallest_safe_margin, MarginSearch};
use crate::planner::real_space::{RealSpacePlanner, ScpSettings};
use crate::planner::routes::{Route, RouteSettings};
use crate::planner::{
    generate_and_test_routes, Candidate, CandidateGenerator, GenerateError, Iteration, LoopSettings, PlanOutcome,
    PlanStatus, RefineTrial, RouteOutcome, RouteTrial, Timings, ROUTE_BATCHES,
};
use crate::reference::Reference;
use crate::risk::RiskError;
use crate::validator::{empirical_collision_rate, MonteCarloRate, Validator};
use blackbird::RotorSpeeds;
use consistency::Consistency;
use laplass_problem::layout::{ControlLayout, StateLayout};
use laplass_problem::mission::{LearnedSpec, Mission, ModelSpec};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::{ConstraintEncoding, PlannerSettings, RiskEstimate, SafetyDirection};
use laplass_problem::trained::ModelError;
use nalgebra::DVector;
use serde::Serialize;

pub mod consistency;
mod report;
mod scene;

pub use report::*;

/// Salt that separates the Monte Carlo check's seed from the validator's.
const MC_SEED_SALT: u64 = 0x6d63_5f63_6865_636b;

/// Rounds of [`MissionPlanner::latent_around`]: plans, each with the tangent half-spaces of
/// the last one's positions inside an obstacle added, before the route is given up on.
const REFERENCE_ROUNDS: usize = 8;

/// One route of the margin reference: its plan around the obstacles inflated by a margin.
type ReferencePlanner<'a> = Box<dyn Fn(f64) -> Option<Candidate> + 'a>;

/// The largest margin [`MissionPlanner::inflate_failed_routes`] tries, as a share of the
/// distance from the start to the goal (the margin reference's in `laplass bench random`):
/// beyond it a route is a detour round the whole scene.
const FALLBACK_MAX_MARGIN: f64 = 0.3;
/// Rungs of its ladder (see [`MarginSearch::rungs`]).
const FALLBACK_RUNGS: i32 = 4;
/// It tries a failed route only where the route's first candidate costs this share less
/// than the plan found: a margin plan costs more than its route's first candidate (the 15
/// found by `laplass plan --json` on the 30 missions of `laplass bench random --obstacles
/// 4 --missions 30`, seed 0, cost 0.98 times it at the least and 1.24 times at the
/// median), so a smaller gap is rarely a gain, and the searches are dear (on `laplass
/// bench dubins` they took the median plan from 197 ms to 300 ms).
const FALLBACK_MIN_GAIN: f64 = 0.1;

/// The model a mission plans with.
pub enum Vehicle {
    Dubins(DubinsCar),
    Learned(std::sync::Arc<LearnedModel>),
}

/// A mission ready to plan.
pub struct MissionPlanner<'a> {
    pub mission: &'a Mission,
    /// The planner's settings: the mission's `planner` section unless changed (a command-line
    /// override, a benchmark variant). The one source of every setting the planning reads.
    pub settings: PlannerSettings,
    vehicle: Vehicle,
    obstacles: Vec<Ellipsoid>,
    start: StartDistribution,
}

/// What the latent generator adds to a plan's outcome.
#[derive(Debug, Clone)]
pub struct LatentDetails {
    /// See [`LatentPlanner::trim`].
    pub trim: Vec<f64>,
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
        Self { mission, settings: mission.planner, vehicle, obstacles, start }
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
        self.generator_from(self.straight_line_guess())
    }

    /// Dubins controls that drive the straight line from the start's mean to the goal's centre.
    fn straight_line_guess(&self) -> Vec<DVector<f64>> {
        self.dubins().straight_line_guess(self.start.mean(), &self.goal_centre(), self.mission.horizon)
    }

    /// The routes past the obstacles (see [`crate::planner::routes`]), best first, at most
    /// `max_routes`, from the obstacle-free nominal positions `free` (`0..=T`).
    pub fn routes(&self, free: &[DVector<f64>], max_routes: usize) -> Vec<Route> {
        let dim = free.first().map_or(0, |p| p.len());
        let b = &self.mission.state_bounds;
        let settings = RouteSettings { max_routes, clearance: self.settings.route_clearance };
        crate::planner::routes::routes(free, &self.obstacles, (&b.min[..dim], &b.max[..dim]), &settings)
    }

    /// Routes [`Self::plan`] may try: `planner.routes` per batch, [`ROUTE_BATCHES`] batches;
    /// `planner.routes: 1` is the paper's single start, the free route alone.
    fn route_cap(&self) -> usize {
        match self.settings.routes {
            1 => 1,
            n => n * ROUTE_BATCHES,
        }
    }

    /// The Dubins routes (at most `max_routes`), from the straight line to the goal's
    /// centre, each with its first guess: the polyline through the route's waypoints. Where
    /// there is a choice, the free route (no route constraint: the paper's single start)
    /// leads them. A route constraint holds the path beside its obstacle at the one step
    /// where the free path comes nearest, and the loop from the free route can settle on a
    /// way past that passes at other steps, which no route allows (on one generated mission
    /// of 4 obstacles the free route planned at 10.57 where the cheapest route gave 18.49).
    /// Learned missions do not take it: their routes were measured without it, and their
    /// plans checked in the plant, which was not done again.
    pub fn dubins_routes(&self, max_routes: usize) -> Vec<(Route, Vec<DVector<f64>>)> {
        let car = self.dubins();
        let free = car.rollout(self.start.mean(), &self.straight_line_guess());
        let mut routes = self.routes(&free, max_routes);
        if routes.iter().any(|r| !r.passages.is_empty()) {
            routes.insert(0, Route::free(&free));
            routes.truncate(max_routes);
        }
        routes
            .into_iter()
            .map(|r| {
                let guess = car.polyline_guess(&r.waypoints, self.mission.horizon);
                (r, guess)
            })
            .collect()
    }

    /// The real-space generator of a Dubins route, from its first guess `guess` (its
    /// waypoints') and from the straight line, the cheaper (see
    /// [`RealSpacePlanner::other_guesses`]); the free route's own guess is the straight line.
    fn route_generator(&self, route: &Route, guess: Vec<DVector<f64>>) -> RealSpacePlanner<'_, DubinsCar> {
        let mut g = self.generator_from(guess);
        if !route.passages.is_empty() {
            g.other_guesses = vec![self.straight_line_guess()];
        }
        g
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
            settings: ScpSettings { safety_form: self.settings.safety_form, ..ScpSettings::default() },
            other_guesses: Vec::new(),
        }
    }

    fn validator<'m, M: StochasticModel>(&'m self, model: &'m M, seed: u64) -> Validator<'m, M> {
        let p = &self.settings;
        Validator {
            model,
            start: self.start.clone(),
            obstacles: &self.obstacles,
            risk_bound: self.mission.risk_bound,
            samples: p.samples,
            screening_samples: p.screening_samples,
            risk_method: self.settings.risk_method,
            risk_estimate: self.settings.risk_estimate,
            seed,
        }
    }

    fn loop_settings(&self) -> LoopSettings {
        let p = &self.settings;
        LoopSettings {
            max_iterations: p.max_iterations,
            beta0: p.beta0,
            beta_growth: p.beta_growth,
            safety_direction: self.settings.safety_direction,
            safety_constraints: self.settings.safety_constraints,
            refine_iterations: if p.refine { p.refine_iterations } else { 0 },
            refine_min_gain: p.refine_min_gain,
        }
    }

    /// Generate and test on each route (see [`generate_and_test_routes`]), with the
    /// validator seeded by `seed`. For the Dubins car, with `planner.margin_fallback`, the
    /// routes whose loop failed are then planned around the obstacles inflated by a uniform
    /// margin ([`Self::inflate_failed_routes`]).
    pub fn plan(&self, seed: u64) -> Result<PlanOutcome, RiskError> {
        self.plan_with_details(seed).map(|(outcome, _)| outcome)
    }

    /// [`Self::plan`], with what the latent generator adds for a learned mission.
    pub fn plan_with_details(&self, seed: u64) -> Result<(PlanOutcome, Option<LatentDetails>), RiskError> {
        match &self.vehicle {
            Vehicle::Dubins(model) => {
                let routes = self.dubins_routes(self.route_cap());
                let starts =
                    routes.iter().map(|(r, guess)| (self.route_generator(r, guess.clone()), r.clone())).collect();
                let validator = self.validator(model, seed);
                let (mut outcome, _) =
                    generate_and_test_routes(starts, self.settings.routes, &validator, &self.loop_settings(), &|_| {
                        None
                    })?;
                if self.settings.margin_fallback {
                    self.inflate_failed_routes(&mut outcome, &routes, &validator)?;
                }
                Ok((outcome, None))
            }
            Vehicle::Learned(model) => {
                let t = std::time::Instant::now();
                let mut base = self.latent_generator().expect("a learned mission");
                // The obstacle-free plan, which the routes are chosen from and each route's
                // generator starts from.
                let free = base.generate(&[]);
                let setup = t.elapsed();
                let details = |g: &LatentPlanner<'_>, timings| LatentDetails {
                    trim: g.trim.clone(),
                    timings,
                    constant_map_gap: g.constant_map_gap.clone().unwrap_or_default(),
                    start_decoding_gap: g.start_decoding_gap,
                };
                let free = match free {
                    Ok(c) => c,
                    Err(e) => {
                        let timings = Timings { generate: setup, total: setup, ..Timings::default() };
                        return Ok((
                            PlanOutcome::infeasible(e.to_string(), timings),
                            Some(details(&base, base.timings)),
                        ));
                    }
                };
                let starts =
                    self.routes(&free.positions, self.route_cap()).into_iter().map(|r| (base.fork(), r)).collect();
                // A route whose safe plan is not physical is not the plan while another
                // route may give one that is.
                let refuse = |c: &Candidate| {
                    self.consistency(&c.states, &c.controls)
                        .filter(|k| !k.consistent())
                        .map(|k| format!("not physical: {}", k.failures.join("; ")))
                };
                let (mut outcome, generators) = generate_and_test_routes(
                    starts,
                    self.settings.routes,
                    &self.validator(model.as_ref(), seed),
                    &self.loop_settings(),
                    &refuse,
                )?;
                outcome.free_cost = Some(free.cost);
                // The problem is encoded and the free plan found before the routes start;
                // both are part of planning.
                outcome.timings.generate += setup;
                outcome.timings.total += setup;
                let mut timings = base.timings;
                for g in &generators {
                    timings += g.timings;
                }
                Ok((outcome, Some(details(&base, timings))))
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
            self.settings.stopping_tail,
            &m.control_weights,
            self.settings.constraint_encoding,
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
    /// around obstacles inflated by a uniform margin, with the margin found as the smallest
    /// whose plan the Monte Carlo check finds within the bound ([`smallest_safe_margin`]),
    /// searched on every route (the Dubins car's [`Self::dubins_routes`], a learned model's
    /// [`Self::routes`]) with `routes` routes at most (a route is given up once its plans
    /// cost at least the best found). No validator is involved, so this measures what the
    /// validator's conservatism, and the planner's own route cap, cost. For the Dubins car the real-space generator keeps the path out of the
    /// inflated obstacles itself; for a learned mission see [`Self::latent_around`]. Returns
    /// the margin and the plan, or `None` when no margin up to `max_margin` is safe on any
    /// route.
    pub fn margin_reference(&self, seed: u64, max_margin: f64, routes: usize) -> Option<(f64, Candidate)> {
        let delta = self.mission.risk_bound;
        let mut safe = |c: &Candidate| (self.monte_carlo(&c.controls, seed).rate <= delta).then_some(());
        let mut best: Option<(f64, Candidate)> = None;
        for plan in self.reference_routes(routes) {
            let ceiling = best.as_ref().map_or(f64::INFINITY, |b| b.1.cost);
            // 1 mm is far below what the start spread (centimetres) resolves.
            let search = MarginSearch { max_margin, rungs: 6, tolerance: 1e-3, ceiling, zero_fails: false };
            if let Some(found) = smallest_safe_margin(&plan, &mut safe, &search) {
                best = Some((found.margin, found.candidate));
            }
        }
        best
    }

    /// The Dubins planner's fallback for the routes whose loop failed (`planner.margin_fallback`):
    /// each, cheapest first, is planned around every obstacle inflated by the smallest uniform
    /// margin the validator calls safe ([`smallest_safe_margin`]), and such a plan replaces
    /// `outcome`'s when it is cheaper or `outcome` has none. Among several obstacles the
    /// loop's safety constraints, each at its own step, can cycle without settling: a
    /// tube that passes an obstacle over many steps needs a constraint at each, and grown
    /// ones close the gaps beside it (`laplass bench random --obstacles 4 --missions 30`
    /// before this fallback: 12 of 29 safe plans were over 15 % dearer than the margin
    /// reference, which plans those routes; 3 of 30 after). A margin at every step is what
    /// that reference does, judged here by the validator in place of the Monte Carlo check,
    /// so the plan is as safe as any other.
    fn inflate_failed_routes<M: StochasticModel>(
        &self,
        outcome: &mut PlanOutcome,
        routes: &[(Route, Vec<DVector<f64>>)],
        validator: &Validator<'_, M>,
    ) -> Result<(), RiskError> {
        let start = std::time::Instant::now();
        let (mut judging, mut error) = (Timings::default(), None);
        let mut failed: Vec<usize> = (0..outcome.routes.len())
            .filter(|&i| {
                matches!(
                    outcome.routes[i].outcome,
                    RouteOutcome::Planned(PlanStatus::Infeasible | PlanStatus::IterationLimit)
                )
            })
            .collect();
        failed.sort_by(|&a, &b| {
            let first = |i: usize| outcome.routes[i].first_cost.unwrap_or(f64::INFINITY);
            first(a).total_cmp(&first(b))
        });
        let max_margin = FALLBACK_MAX_MARGIN * (self.goal_centre() - self.start.mean()).norm();
        for i in failed {
            let Some((route, guess)) = routes.iter().find(|(r, _)| r.passages == outcome.routes[i].passages) else {
                continue;
            };
            let ceiling = match outcome.status {
                PlanStatus::Safe => outcome.plan().map_or(f64::INFINITY, |p| p.candidate.cost),
                _ => f64::INFINITY,
            };
            if outcome.routes[i].first_cost.is_none_or(|c| c >= (1.0 - FALLBACK_MIN_GAIN) * ceiling) {
                continue;
            }
            let plan = self.dubins_margin_plan(route, guess.clone());
            let mut judge = |c: &Candidate| match validator.validate(&c.controls) {
                Ok(v) => {
                    judging.sample += v.sample_time;
                    judging.fit += v.fit_time;
                    judging.risk += v.risk_time;
                    v.safe.then_some(v)
                }
                Err(e) => {
                    error.get_or_insert(e);
                    None
                }
            };
            // The route's first candidate, its plan without a margin, is the first its loop
            // found unsafe. Each margin tried costs a plan and a validation, so the ladder
            // starts at an eighth of the largest and bisection stops at a 64th of it (4.2 cm
            // and 5 mm for `missions/dubins.yaml`'s start and goal); the reference searches
            // finer.
            let search = MarginSearch {
                max_margin,
                rungs: FALLBACK_RUNGS,
                tolerance: max_margin / 64.0,
                ceiling,
                zero_fails: true,
            };
            let found = smallest_safe_margin(&plan, &mut judge, &search);
            if let Some(e) = error.take() {
                return Err(e);
            }
            let Some(found) = found else { continue };
            let trial = &mut outcome.routes[i];
            trial.outcome = RouteOutcome::Inflated;
            trial.cost = Some(found.candidate.cost);
            trial.margin = Some(found.margin);
            let validation = found.verdict;
            outcome.status = PlanStatus::Safe;
            outcome.reason = None;
            outcome.iterations =
                vec![Iteration { candidate: found.candidate, risk: validation.risk, safety_constraints: Vec::new() }];
            outcome.refinement = None;
            outcome.tube = Some(validation.tube);
            outcome.route = route.constraints.clone();
        }
        let elapsed = start.elapsed();
        let t = &mut outcome.timings;
        t.sample += judging.sample;
        t.fit += judging.fit;
        t.risk += judging.risk;
        t.generate += elapsed.saturating_sub(judging.sample + judging.fit + judging.risk);
        t.total += elapsed;
        Ok(())
    }

    /// A Dubins route's plan around the obstacles inflated by a margin, from the planner's
    /// first guesses for the route; `None` where the inflated obstacles close it. (Planning
    /// from the plan of the nearest margin tried before was tried for the fallback: no
    /// faster, and on two of the 30 missions of 4 obstacles sequential convexification from
    /// there failed where from the first guesses it found the plan.)
    fn dubins_margin_plan(&self, route: &Route, guess: Vec<DVector<f64>>) -> ReferencePlanner<'_> {
        let route = route.clone();
        Box::new(move |margin: f64| {
            let inflated: Vec<Ellipsoid> = self.obstacles.iter().map(|o| o.inflated(margin)).collect();
            let mut g = self.route_generator(&route, guess.clone());
            g.obstacles = &inflated;
            g.generate(&route.constraints).ok()
        })
    }

    /// The margin reference's routes, at most `routes`, each as its planner: the cheapest
    /// nominal plan on the route around the obstacles inflated by a margin, if any.
    fn reference_routes(&self, routes: usize) -> Vec<ReferencePlanner<'_>> {
        match &self.vehicle {
            Vehicle::Dubins(_) => self
                .dubins_routes(routes)
                .into_iter()
                .map(|(route, guess)| self.dubins_margin_plan(&route, guess))
                .collect(),
            Vehicle::Learned(_) => {
                let Some(mut base) = self.latent_generator() else { return Vec::new() };
                let Ok(free) = base.generate(&[]) else { return Vec::new() };
                self.routes(&free.positions, routes)
                    .into_iter()
                    .map(|route| {
                        let base = base.fork();
                        Box::new(move |margin: f64| self.latent_around(base.fork(), &route.constraints, margin))
                            as ReferencePlanner<'_>
                    })
                    .collect()
            }
        }
    }

    /// The latent generator's plan on a route (its `route` constraints) that keeps the
    /// nominal path out of the obstacles inflated by `margin`. The latent generator knows
    /// obstacles only through constraints, so they are added as the plans meet them, as the
    /// real-space generator's separation rows are: wherever a plan's position (the stopping
    /// tail's included) is inside an inflated obstacle, the half-space tangent to it at the
    /// position's radial projection, for that step; then planned again, up to
    /// [`REFERENCE_ROUNDS`] times. Each half-space holds the whole obstacle out, so the plan
    /// is a feasible one, if not always the cheapest, around the inflated obstacles. `None`
    /// when the generator finds none.
    fn latent_around(
        &self,
        mut g: LatentPlanner<'_>,
        route: &[crate::validator::SafetyConstraint],
        margin: f64,
    ) -> Option<Candidate> {
        use crate::validator::{Construction, SafetyConstraint};
        let inflated: Vec<Ellipsoid> = self.obstacles.iter().map(|o| o.inflated(margin)).collect();
        let mut constraints = route.to_vec();
        for _ in 0..REFERENCE_ROUNDS {
            let c = g.generate(&constraints).ok()?;
            let before = constraints.len();
            for (step, p) in c.positions.iter().enumerate().skip(1) {
                for (obstacle, o) in inflated.iter().enumerate() {
                    // a plan meets its rows to the solver's tolerance: a point on the
                    // boundary is out; at the very centre no side is nearer, and the route is
                    // given up on rather than a side guessed
                    if o.level(p) < 1.0 - 1e-3 {
                        if (p - &o.center).norm() <= 1e-9 {
                            return None;
                        }
                        let (point, normal) = o.radial_boundary_point(p);
                        constraints.push(SafetyConstraint {
                            step,
                            obstacle,
                            normal,
                            boundary_point: point.clone(),
                            point,
                            beta: 0.0,
                            construction: Construction::Route,
                        });
                    }
                }
            }
            if constraints.len() == before {
                return Some(c);
            }
        }
        None
    }

    /// The independent Monte Carlo check, with a seed derived apart from the validator's.
    pub fn monte_carlo(&self, controls: &[DVector<f64>], seed: u64) -> MonteCarloRate {
        let samples = self.settings.mc_samples;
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
    /// Dubins mission, and for a model of position targets, whose plan has no rotor speeds
    /// (its open-loop truth test is [`Self::plant_check`]: the targets flown as planned,
    /// without the ground station's replanning).
    pub fn physics_check(&self, controls: &[DVector<f64>], runs: usize, seed: u64) -> Option<PhysicsCheck> {
        let (model, spec) = self.learned()?;
        if spec.region.control != ControlLayout::RotorSpeeds {
            return None;
        }
        let m = self.mission;
        let reference: Vec<[f64; 3]> =
            self.model_rollout(model, controls).iter().map(|x| spec.region.layout.position(x)).collect();
        let StartDistribution::Uniform { mean, halfwidth } = &self.start;
        Some(crate::physics::fly_open_loop(
            spec.region.layout,
            mean.as_slice(),
            halfwidth.as_slice(),
            controls,
            spec.region.dt_s,
            &self.obstacles,
            &m.goal.aabb,
            &reference,
            runs,
            seed,
        ))
    }

    /// A learned plan's physical consistency (see [`consistency`]): its nominal `states`
    /// `0..=T` and controls `controls` (the thrust is judged for rotor speeds only); `None`
    /// for a Dubins mission or the 6-D pose, which has no velocities.
    pub fn consistency(&self, states: &[DVector<f64>], controls: &[DVector<f64>]) -> Option<Consistency> {
        let (model, spec) = self.learned()?;
        if spec.region.layout != StateLayout::Full {
            return None;
        }
        let rows = |v: &[DVector<f64>]| v.iter().map(|x| x.iter().copied().collect()).collect::<Vec<Vec<f64>>>();
        consistency::check(
            &rows(states),
            &rows(controls),
            spec.region.dt_s,
            model
                .meta
                .thrust
                .as_ref()
                .filter(|_| spec.region.control == ControlLayout::RotorSpeeds)
                .map(|t| t.per_rpm2),
        )
    }

    /// What the vehicle is told to track for a learned plan with nominal states `states`
    /// (`0..=T`) and controls `controls`: the nominal positions, for a model of rotor
    /// speeds; the planned targets, for a model of position targets, each (position and
    /// velocity) its offset from the nominal state of its step (see
    /// [`Reference::of_targets`]). `None` for a Dubins mission.
    pub fn reference(&self, states: &[DVector<f64>], controls: &[DVector<f64>]) -> Option<Reference> {
        let (_, spec) = self.learned()?;
        let layout = spec.region.layout;
        let dt = spec.region.dt_s;
        Some(match spec.region.control {
            ControlLayout::RotorSpeeds => {
                let knots = states.iter().map(|x| layout.position(x.as_slice())).collect();
                let start_velocity = layout.velocity_channels().map_or([0.0; 3], |v| v.map(|k| states[0][k]));
                Reference::new(knots, dt, start_velocity)
            }
            ControlLayout::PositionTarget => {
                // A target is relative to the state of its step: the nominal one, which is
                // what the station knows when it sends it.
                let v = layout.velocity_channels().expect("a model of position targets has the full state");
                let targets: Vec<[f64; 3]> = controls
                    .iter()
                    .zip(states)
                    .map(|(u, x)| {
                        let p = layout.position(x.as_slice());
                        std::array::from_fn(|i| p[i] + u[i])
                    })
                    .collect();
                let velocity_targets: Vec<[f64; 3]> =
                    controls.iter().zip(states).map(|(u, x)| std::array::from_fn(|i| x[v[i]] + u[3 + i])).collect();
                Reference::of_targets(&targets, &velocity_targets, dt)
            }
        })
    }

    /// The plan's `reference` (see [`Self::reference`]) flown `runs` times in closed loop by
    /// the plant (see [`crate::physics::fly_closed_loop`]), counted against the plan's flow
    /// `tube` where given; `None` for a Dubins mission.
    pub fn plant_check(
        &self,
        reference: &Reference,
        controls: &[DVector<f64>],
        tube: Option<&FlowTube>,
        runs: usize,
        seed: u64,
    ) -> Option<PlantCheck> {
        let (_, spec) = self.learned()?;
        let StartDistribution::Uniform { mean, halfwidth } = &self.start;
        // Rotors spun up to the first planned speeds, or to hover for a target model (the
        // plant's own).
        let first = match spec.region.control {
            ControlLayout::RotorSpeeds => RotorSpeeds::sequence(controls).first().copied(),
            ControlLayout::PositionTarget => None,
        };
        Some(crate::physics::fly_closed_loop(
            spec.region.layout,
            mean.as_slice(),
            halfwidth.as_slice(),
            first,
            reference,
            tube,
            &self.obstacles,
            &self.mission.goal.aabb,
            runs,
            seed,
        ))
    }

    /// The learned model's mean (accurate) rollout of `controls` from the start, `0..=T`.
    fn model_rollout(&self, model: &LearnedModel, controls: &[DVector<f64>]) -> Vec<Vec<f64>> {
        let x0: Vec<f64> = self.start.mean().iter().copied().collect();
        let us: Vec<&[f64]> = controls.iter().map(|u| u.as_slice()).collect();
        let mut states = vec![x0.clone()];
        states.extend(model.predict(&[&x0], &[&us], Dynamics::Accurate).remove(0));
        states
    }

    pub fn mc_seed(seed: u64) -> u64 {
        sample_seed(seed, MC_SEED_SALT)
    }
}
