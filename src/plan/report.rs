//! What `laplass plan --json` prints: the plan, how it was found and how it was checked.

use super::*;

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
    /// `risk_by_step[k][s]`: the validator's risk of entering obstacle `k` by step `s + 1`,
    /// counted as `risk_per_obstacle` is (which it ends at). A ground station that replans in
    /// flight charges the steps flown of each plan to the risk bound with it.
    pub risk_by_step: Vec<Vec<f64>>,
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
    /// Routes whose generate-and-test loop ran (the others were pruned by cost or had no
    /// candidate).
    pub starts: usize,
    /// QP solves of the loop and the refinement.
    pub qp_solves: usize,
    pub plan_ms: f64,
    pub timings_ms: TimingsMs,
    /// Whether the nominal state at the horizon `T` is in the goal region.
    pub goal_reached: Option<bool>,
    /// The plan's stopping tail, where it has one (see `laplass::planner::latent`).
    pub stopping_tail: Option<StoppingTailReport>,
    /// Smallest signed distance of the nominal path (steps 1..=T) to each obstacle.
    pub clearance: Vec<f64>,
    pub state_names: Vec<String>,
    pub control_names: Vec<String>,
    /// One row per step `0..T + K` (`K` the stopping tail's steps, 0 without one).
    pub controls: Vec<Vec<f64>>,
    /// Nominal states `0..=T + K`.
    pub states: Vec<Vec<f64>>,
    pub flow_tube: Vec<TubeStep>,
    /// The constraints the plan was planned under: its route's, then the safety constraints
    /// as the loop added them, with their offsets scaled by the refinement's `scale` (and
    /// `beta` by its square).
    pub safety_constraints: Vec<SafetyConstraintReport>,
    /// The routes past the obstacles the planner considered, in the order tried (see
    /// `laplass::planner::routes`); empty with `planner.routes: 1`.
    pub routes: Vec<RouteTrial>,
    /// The loop's candidates.
    pub history: Vec<IterationReport>,
    /// A learned mission's latent plan: see [`LatentReport`].
    pub latent: Option<LatentReport>,
    /// A learned mission's rotor speeds flown open loop in the quadrotor physics.
    pub physics: Option<PhysicsCheck>,
    /// A learned mission's plan: whether its states and rotor speeds are physical.
    pub consistency: Option<Consistency>,
    /// A learned mission's planned positions flown in closed loop by the plant.
    pub plant: Option<PlantCheck>,
}

/// What planning in the latent space adds to the report. The report's `controls` are the
/// planned rotor speeds [rpm] and its `states` the learned model's mean rollout of them from
/// the start (the nominal states the validator's tube is about).
#[derive(Debug, Clone, Serialize)]
pub struct LatentReport {
    pub model_dir: String,
    pub constraint_encoding: ConstraintEncoding,
    /// The control the cost is centred on: equal rotor speeds at which the model holds the
    /// start's altitude [rpm], or the target that holds the start (see
    /// `laplass::planner::latent::trim_control`).
    pub trim: Vec<f64>,
    pub timings_ms: LatentTimingsMs,
    /// Control entries the decoder put outside `bounds.control`, clamped onto it.
    pub clamped_controls: usize,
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
    /// [`LatentPlanner::start_decoding_gap`]), which the predicted positions do not carry.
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
        // A decoded control lands exactly on a limit only when it was clamped there.
        let clamped = plan.map_or(0, |c| {
            c.controls
                .iter()
                .flat_map(|u| (0..u.len()).map(move |k| (u[k], k)))
                .filter(|&(v, k)| v == b.min[k] || v == b.max[k])
                .count()
        });
        Some(LatentReport {
            model_dir: spec.dir.display().to_string(),
            constraint_encoding: planner.settings.constraint_encoding,
            trim: details.trim.clone(),
            timings_ms: LatentTimingsMs {
                encode: ms(details.timings.encode),
                linearise: ms(details.timings.linearise),
                qp: ms(details.timings.qp),
                rollout: ms(details.timings.rollout),
            },
            clamped_controls: clamped,
            position_gap: gap([0, 1, 2]),
            velocity_gap: spec.region.layout.velocity_channels().map(gap).unwrap_or_default(),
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
    /// The iteration (0-based) whose validation produced it; `None` for a route constraint
    /// (the side of an obstacle the plan's route passes it on).
    pub iteration: Option<usize>,
    pub step: usize,
    pub obstacle: usize,
    pub normal: Vec<f64>,
    pub point: Vec<f64>,
    pub boundary_point: Vec<f64>,
    pub beta: f64,
    pub construction: String,
}

/// The stopping tail after a plan's horizon: the vehicle held at the plan's last target,
/// sampled by the validator with the plan.
#[derive(Debug, Clone, Serialize)]
pub struct StoppingTailReport {
    pub steps: usize,
    /// The nominal speed at the tail's end [m/s]: what the vehicle still has to shed when the
    /// ground station holds it there.
    pub end_speed_mps: f64,
    /// The validator's risk of the steps to the horizon alone, all obstacles; `risk` is the
    /// plan's with the tail.
    pub risk_to_horizon: f64,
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
    /// Why a plan the validator calls safe is still not one to fly: its states and rotor
    /// speeds are not physical, or the plant, flying it in closed loop, collides more often
    /// than the bound allows (the one-sided 95 % bound of its rate above `risk_bound`).
    pub fn physical_refusal(&self) -> Option<String> {
        if let Some(c) = self.consistency.as_ref().filter(|c| !c.consistent()) {
            return Some(format!("the plan is not physical: {}", c.failures.join("; ")));
        }
        let p = self.plant.as_ref()?;
        (p.collision_rate - 1.645 * p.collision_std_error > self.risk_bound).then(|| {
            format!(
                "the plant, flying the plan in closed loop {} times, collided in {:.1} % of the flights (bound {:.1} %)",
                p.runs,
                100.0 * p.collision_rate,
                100.0 * self.risk_bound
            )
        })
    }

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
            risk_method: planner.settings.risk_method.name().to_string(),
            safety_direction: planner.settings.safety_direction,
            risk_estimate: planner.settings.risk_estimate,
            samples: planner.settings.samples,
            risk: last.map(|i| i.risk.total),
            risk_per_obstacle: last.map(|i| i.risk.per_obstacle.clone()).unwrap_or_default(),
            risk_by_step: last.map(|i| i.risk.by_step.clone()).unwrap_or_default(),
            mc_risk: mc.map(|r| r.rate),
            mc_std_error: mc.map(|r| r.std_error()),
            mc_samples: mc.map_or(0, |r| r.count),
            mc_seed: MissionPlanner::mc_seed(seed),
            seed,
            cost: last.map(|i| i.candidate.cost),
            // The latent planner chose its routes from the plan without obstacles, so it
            // costs no second plan.
            floor_cost: match planner.vehicle() {
                Vehicle::Learned(_) => outcome.free_cost,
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
            // a decoded quaternion need not have unit norm: judge the attitude it stands for
            goal_reached: states.get(m.horizon).map(|x| match planner.learned() {
                Some((_, spec)) => {
                    m.goal.region.contains(&DVector::from_vec(spec.region.layout.with_unit_attitude(x.as_slice())))
                }
                None => m.goal.region.contains(x),
            }),
            stopping_tail: last.filter(|_| planner.settings.stopping_tail > 0).map(|i| {
                let end = &i.candidate.states[i.candidate.states.len() - 1];
                let v = planner.learned().and_then(|(_, spec)| spec.region.layout.velocity_channels());
                StoppingTailReport {
                    steps: planner.settings.stopping_tail,
                    end_speed_mps: v.map_or(f64::NAN, |v| v.iter().map(|&k| end[k] * end[k]).sum::<f64>().sqrt()),
                    risk_to_horizon: i.risk.by_step.iter().filter_map(|r| r.get(m.horizon - 1)).sum(),
                }
            }),
            clearance,
            state_names: m.model.state_names().iter().map(|s| s.to_string()).collect(),
            control_names: m.model.control_names().iter().map(|s| s.to_string()).collect(),
            controls: last.map(|i| rows(&i.candidate.controls)).unwrap_or_default(),
            states: rows(&states),
            flow_tube: outcome.tube.as_ref().map(|t| t.steps.iter().map(TubeStep::from).collect()).unwrap_or_default(),
            safety_constraints: outcome
                .route
                .iter()
                .map(|c| (None, c))
                .chain(
                    outcome
                        .iterations
                        .iter()
                        .enumerate()
                        .flat_map(|(k, i)| i.safety_constraints.iter().map(move |c| (Some(k), c))),
                )
                .map(|(iteration, c)| {
                    let c = c.scaled(outcome.plan_scale());
                    SafetyConstraintReport {
                        iteration,
                        step: c.step,
                        obstacle: c.obstacle,
                        normal: c.normal.iter().copied().collect(),
                        point: c.point.iter().copied().collect(),
                        boundary_point: c.boundary_point.iter().copied().collect(),
                        beta: c.beta,
                        construction: format!("{:?}", c.construction).to_lowercase(),
                    }
                })
                .collect(),
            routes: outcome.routes.clone(),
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
            consistency: planner
                .consistency(&states, last.map(|i| i.candidate.controls.as_slice()).unwrap_or_default()),
            plant: None,
        }
    }
}
