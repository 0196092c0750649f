//! From a mission to a plan: builds the model, the validator and the candidate generator
//! the mission names, runs generate and test, and checks the result by an independent
//! Monte Carlo of the true model.

use crate::flow_tube::Gaussian;
use crate::mission::{Mission, ModelSpec};
use crate::model::dubins::DubinsCar;
use crate::model::{sample_seed, NominalModel, StartDistribution};
use crate::obstacle::Ellipsoid;
use crate::planner::real_space::{RealSpacePlanner, ScpSettings};
use crate::planner::{generate_and_test_from, Candidate, CandidateGenerator, GenerateError, LoopSettings, PlanOutcome, PlanStatus, RefineTrial};
use crate::risk::{RiskError, RiskMethod};
use crate::validator::{empirical_collision_rate, MonteCarloRate, RiskEstimate, SafetyDirection, Validator};
use nalgebra::DVector;
use serde::Serialize;

/// Salt that separates the Monte Carlo check's seed from the validator's.
const MC_SEED_SALT: u64 = 0x6d63_5f63_6865_636b;

/// A mission ready to plan.
pub struct MissionPlanner<'a> {
    pub mission: &'a Mission,
    /// The validator's risk method; the mission's unless changed.
    pub risk_method: RiskMethod,
    /// How safety constraints are built; the mission's unless changed.
    pub safety_direction: SafetyDirection,
    /// What the validator's path risk is computed from; the mission's unless changed.
    pub risk_estimate: RiskEstimate,
    model: DubinsCar,
    obstacles: Vec<Ellipsoid>,
    start: StartDistribution,
}

impl<'a> MissionPlanner<'a> {
    pub fn new(mission: &'a Mission) -> Self {
        let model = match &mission.model {
            ModelSpec::Dubins { dt, noise_v, noise_theta } => DubinsCar { dt: *dt, noise_v: *noise_v, noise_theta: *noise_theta },
        };
        let start = StartDistribution::Uniform {
            mean: DVector::from_column_slice(&mission.start.mean),
            halfwidth: DVector::from_column_slice(&mission.start.uniform_halfwidth),
        };
        let obstacles = mission.obstacles.iter().map(|o| o.ellipsoid.clone()).collect();
        let p = &mission.planner;
        let (risk_method, safety_direction, risk_estimate) = (p.risk_method, p.safety_direction, p.risk_estimate);
        Self { mission, risk_method, safety_direction, risk_estimate, model, obstacles, start }
    }

    /// The same problem from another start distribution (another initial condition).
    pub fn with_start(mut self, start: StartDistribution) -> Self {
        self.start = start;
        self
    }

    pub fn stochastic_model(&self) -> &DubinsCar {
        &self.model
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
        let guess = self.model.straight_line_guess(self.start.mean(), &self.goal_centre(), self.mission.horizon);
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
                let blocked = self.obstacles.iter().any(|q| q.contains(&via)) || !m.state_bounds.contains(via.as_slice());
                if !blocked {
                    routes.push(((&via - &x0).norm() + (&target - &via).norm(), vec![x0.clone(), via, target.clone()]));
                }
            }
        }
        routes.sort_by(|a, b| a.0.total_cmp(&b.0));
        routes.into_iter().map(|(_, points)| self.model.polyline_guess(&points, m.horizon)).collect()
    }

    /// The real-space generator from the first guess `guess`.
    pub fn generator_from(&self, guess: Vec<DVector<f64>>) -> RealSpacePlanner<'_, DubinsCar> {
        let m = self.mission;
        RealSpacePlanner {
            model: &self.model,
            guess,
            x0: self.start.mean().clone(),
            goal: m.goal.region.clone(),
            state_bounds: (DVector::from_column_slice(&m.state_bounds.min), DVector::from_column_slice(&m.state_bounds.max)),
            control_bounds: (DVector::from_column_slice(&m.control_bounds.min), DVector::from_column_slice(&m.control_bounds.max)),
            control_weights: DVector::from_column_slice(&m.control_weights),
            obstacles: &self.obstacles,
            settings: ScpSettings::default(),
        }
    }

    /// Generate and test with the validator seeded by `seed`.
    pub fn plan(&self, seed: u64) -> Result<PlanOutcome, RiskError> {
        let p = &self.mission.planner;
        let validator = Validator {
            model: &self.model,
            start: self.start.clone(),
            obstacles: &self.obstacles,
            risk_bound: self.mission.risk_bound,
            samples: p.samples,
            risk_method: self.risk_method,
            risk_estimate: self.risk_estimate,
            seed,
        };
        let settings = LoopSettings {
            max_iterations: p.max_iterations,
            beta0: p.beta0,
            beta_growth: p.beta_growth,
            safety_direction: self.safety_direction,
            refine_iterations: if p.refine { p.refine_iterations } else { 0 },
        };
        generate_and_test_from(self.first_guesses().into_iter().map(|g| self.generator_from(g)), &validator, &settings)
    }

    /// The cheapest nominal plan when the obstacles are removed: a floor for the cost.
    pub fn plan_without_obstacles(&self) -> Result<Candidate, GenerateError> {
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
        empirical_collision_rate(&self.model, &self.start, controls, &self.obstacles, samples, Self::mc_seed(seed))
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
        TubeStep { mean: g.mean.iter().copied().collect(), cov: g.cov.row_iter().map(|r| r.iter().copied().collect()).collect() }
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
        let states = last.map(|i| planner.model.rollout(planner.start.mean(), &i.candidate.controls)).unwrap_or_default();
        let clearance = planner
            .obstacles
            .iter()
            .map(|o| states.iter().skip(1).map(|x| o.signed_distance(x)).fold(f64::INFINITY, f64::min))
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
            floor_cost: planner.plan_without_obstacles().ok().map(|c| c.cost),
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
                    i.safety_constraint.as_ref().map(|c| c.scaled(outcome.plan_scale())).map(|c| SafetyConstraintReport {
                        iteration: k,
                        step: c.step,
                        obstacle: c.obstacle,
                        normal: c.normal.iter().copied().collect(),
                        point: c.point.iter().copied().collect(),
                        boundary_point: c.boundary_point.iter().copied().collect(),
                        beta: c.beta,
                        construction: format!("{:?}", c.construction).to_lowercase(),
                    })
                })
                .collect(),
            history: outcome
                .iterations
                .iter()
                .map(|i| IterationReport { cost: i.candidate.cost, risk: i.risk.total, positions: rows(&i.candidate.positions) })
                .collect(),
        }
    }
}

impl PlanReport {
    /// The plot of this plan: one top view for a planar mission.
    pub fn scenes(&self, mission: &Mission) -> Vec<crate::svg::Scene> {
        use crate::svg::{HalfPlane, Scene};
        let xy = |v: &[f64]| [v[0], v[1]];
        let names = &self.state_names;
        let goal = &mission.goal.aabb;
        let scene = Scene {
            title: format!(
                "{}: {} (risk {:.3} / bound {}, {} iterations)",
                self.mission,
                serde_json::to_value(self.status).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
                self.risk.unwrap_or(f64::NAN),
                self.risk_bound,
                self.iterations
            ),
            axis_labels: (names[0].clone(), names[1].clone()),
            window: (xy(&mission.state_bounds.min), xy(&mission.state_bounds.max)),
            obstacles: mission
                .obstacles
                .iter()
                .enumerate()
                .map(|(k, o)| (o.name.clone().unwrap_or_else(|| format!("obstacle {k}")), o.ellipsoid.clone()))
                .collect(),
            goal_box: Some((xy(&goal.min), xy(&goal.max))),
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
                .map(|t| Gaussian {
                    mean: DVector::from_column_slice(&t.mean),
                    cov: nalgebra::DMatrix::from_row_iterator(t.cov.len(), t.cov.len(), t.cov.iter().flatten().copied()),
                })
                .collect(),
            safety: self
                .safety_constraints
                .iter()
                .map(|c| HalfPlane {
                    label: format!("#{} t={} β={:.1}", c.iteration + 1, c.step, c.beta),
                    normal: xy(&c.normal),
                    point: xy(&c.point),
                    anchor: xy(&c.boundary_point),
                })
                .collect(),
        };
        vec![scene]
    }
}
