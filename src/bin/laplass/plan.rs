//! `laplass plan`: plan one mission and report it.

use anyhow::Context;
use clap::Args;
use laplass::plan::{LatentReport, MissionPlanner, PlanReport};
use laplass::planner::PlanStatus;
use laplass_problem::mission;
use laplass_problem::settings::RiskMethod;
use std::path::PathBuf;

#[derive(Args)]
pub struct PlanArgs {
    /// The mission file (YAML).
    #[arg(long)]
    mission: PathBuf,
    /// Print the full report as JSON instead of a summary.
    #[arg(long)]
    json: bool,
    /// Also write a plot of the plan (obstacles, goal, tube, paths, safety constraints).
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
    /// Seed of the validator's sampling (default: the mission's `planner.seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// Risk method of the validator (default: the mission's `planner.settings.risk_method`).
    #[arg(long, value_parser = ["exact", "ltz"])]
    risk: Option<String>,
    /// What the validator's path risk is computed from (default: the mission's
    /// `planner.settings.risk_estimate`).
    #[arg(long, value_enum)]
    risk_estimate: Option<laplass_problem::settings::RiskEstimate>,
    /// How safety constraints are built (default: the mission's `planner.settings.safety_direction`).
    #[arg(long, value_enum)]
    safety_direction: Option<laplass_problem::settings::SafetyDirection>,
    #[command(flatten)]
    route_args: RouteArgs,
    #[command(flatten)]
    tail: TailArgs,
    /// The risk bound delta (default: the mission's `risk_bound`).
    #[arg(long)]
    delta: Option<f64>,
    /// Learned missions: how safety constraints enter the latent space (default: the
    /// mission's `planner.settings.constraint_encoding`).
    #[arg(long, value_enum)]
    constraint_encoding: Option<laplass_problem::settings::ConstraintEncoding>,
    /// Learned missions: open-loop flights of the plan in the quadrotor physics, with
    /// process noise (0: none).
    #[arg(long, default_value_t = 1000)]
    physics_runs: usize,
    /// Learned missions: closed-loop flights of the plan's positions by the plant (its own
    /// controller tracking the reference the ground station streams), with process noise
    /// (0: none).
    #[arg(long, default_value_t = 1000)]
    plant_runs: usize,
}

/// The stopping-tail option of `plan`, `bench latent` and `bench random`.
#[derive(clap::Args)]
pub struct TailArgs {
    /// Learned missions of position targets: steps of the stopping tail after the horizon,
    /// held at the plan's last target (default: the mission's `planner.stopping_tail`; 0:
    /// none, as before the tail, to compare).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=mission::limits::HORIZON as u64))]
    stopping_tail: Option<u64>,
}

impl TailArgs {
    /// Sets the mission's tail, where the option is given and its model can be told to hold.
    pub fn apply(&self, mission: &mut mission::Mission) -> anyhow::Result<()> {
        let Some(steps) = self.stopping_tail else { return Ok(()) };
        anyhow::ensure!(
            steps == 0 || mission.model.holds(),
            "--stopping-tail {steps}: {} is not a learned model of position targets, which alone can be told to hold",
            mission.origin
        );
        let positions = mission.planner.samples as u128 * (mission.horizon as u128 + steps as u128 + 1);
        anyhow::ensure!(
            positions <= mission::limits::SAMPLE_STEPS as u128,
            "--stopping-tail {steps}: a validation would hold {positions} sampled positions, at most {}",
            mission::limits::SAMPLE_STEPS
        );
        mission.planner.stopping_tail = steps as usize;
        Ok(())
    }
}

/// The route-choice options of `plan` and the benchmarks.
#[derive(clap::Args)]
pub struct RouteArgs {
    /// Routes past the obstacles per batch (default: the mission's `planner.routes`; 1 is
    /// the paper's single start).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=mission::limits::ROUTES as u64))]
    routes: Option<u64>,
    /// Which risky steps get a safety constraint per iteration (default: the mission's
    /// `planner.safety_constraints`; `riskiest` is the paper's).
    #[arg(long, value_enum)]
    safety_constraints: Option<laplass_problem::settings::SafetyConstraints>,
    /// What a safety constraint asks of a Dubins plan's nominal path (default: the mission's
    /// `planner.safety_form`; `half-space` is the paper's).
    #[arg(long, value_enum)]
    safety_form: Option<laplass_problem::settings::SafetyForm>,
    /// Leave a Dubins route whose loop fails failed, as the paper's loop does (the mission's
    /// `planner.margin_fallback: false`).
    #[arg(long)]
    no_margin_fallback: bool,
}

impl RouteArgs {
    /// Overrides the settings the options give.
    pub fn apply(&self, settings: &mut laplass_problem::settings::PlannerSettings) {
        if let Some(r) = self.routes {
            settings.routes = r as usize;
        }
        if let Some(c) = self.safety_constraints {
            settings.safety_constraints = c;
        }
        if let Some(f) = self.safety_form {
            settings.safety_form = f;
        }
        if self.no_margin_fallback {
            settings.margin_fallback = false;
        }
    }
}

/// Exit status when the planner ran but found no safe plan, or one that is not safe to fly
/// ([`PlanReport::physical_refusal`]).
pub const NOT_SAFE: u8 = 2;

pub fn run(args: PlanArgs) -> anyhow::Result<std::process::ExitCode> {
    let mut mission = mission::load(&args.mission)?;
    args.tail.apply(&mut mission)?;
    if let Some(d) = args.delta {
        anyhow::ensure!(d > 0.0 && d < 1.0, "--delta {d}: the risk bound must lie in (0, 1)");
        mission.risk_bound = d;
    }
    let mut planner = MissionPlanner::new(&mission)?;
    args.route_args.apply(&mut planner.settings);
    let seed = args.seed.unwrap_or(mission.planner.seed);
    match args.risk.as_deref() {
        Some("ltz") => planner.settings.risk_method = RiskMethod::Ltz,
        Some(_) => planner.settings.risk_method = RiskMethod::Exact,
        None => {}
    }
    if let Some(e) = args.risk_estimate {
        planner.settings.risk_estimate = e;
    }
    if let Some(d) = args.safety_direction {
        planner.settings.safety_direction = d;
    }
    if let Some(e) = args.constraint_encoding {
        planner.settings.constraint_encoding = e;
    }
    let (outcome, latent) = planner.plan_with_details(seed).context("assessing the risk of a candidate")?;
    let mc = outcome.plan().map(|i| planner.monte_carlo(&i.candidate.controls, seed));
    let mut report = PlanReport::new(&planner, &outcome, seed, mc);
    if let Some(details) = &latent {
        report.latent = LatentReport::new(&planner, details, &outcome);
        if args.physics_runs > 0 {
            report.physics =
                outcome.plan().and_then(|i| planner.physics_check(&i.candidate.controls, args.physics_runs, seed));
        }
        if args.plant_runs > 0 {
            report.plant = outcome.plan().and_then(|i| {
                let c = &i.candidate;
                let reference = planner.reference(&c.states, &c.controls)?;
                planner.plant_check(&reference, &c.controls, outcome.tube.as_ref(), args.plant_runs, seed)
            });
        }
    }

    if let Some(path) = &args.svg {
        let svg =
            laplass::svg::render(&report.scenes(&mission)).map_err(|e| anyhow::anyhow!("drawing the plot: {e}"))?;
        write_whole(path, svg.as_bytes())?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_summary(&report, &planner.settings);
    }
    let refused = report.physical_refusal();
    if let Some(why) = &refused {
        eprintln!("not safe to fly: {why}");
    }
    Ok(if report.status == PlanStatus::Safe && refused.is_none() {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::from(NOT_SAFE)
    })
}

/// Writes through a temporary file and a rename, so a failed run leaves no half file.
pub fn write_whole(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

fn print_summary(r: &PlanReport, settings: &laplass_problem::settings::PlannerSettings) {
    let status = serde_json::to_value(r.status).unwrap();
    println!("mission     {}", r.mission);
    println!(
        "status      {}{}",
        status.as_str().unwrap_or("?"),
        r.reason.as_ref().map(|s| format!(" ({s})")).unwrap_or_default()
    );
    if let Some(risk) = r.risk {
        let how = match r.risk_estimate {
            laplass_problem::settings::RiskEstimate::FlowTube => format!("flow tube, {} risk", r.risk_method),
            laplass_problem::settings::RiskEstimate::Samples => "share of colliding samples + 2 se".to_string(),
        };
        println!("risk        {risk:.4} ({how}; {} samples per candidate) against bound {}", r.samples, r.risk_bound);
    }
    if let (Some(mc), Some(se)) = (r.mc_risk, r.mc_std_error) {
        println!("mc risk     {mc:.4} ± {se:.4} ({} rollouts of the true model, seed {})", r.mc_samples, r.mc_seed);
    }
    if let Some(cost) = r.cost {
        let floor = r.floor_cost.map_or(String::new(), |f| format!(" (without obstacles: {f:.4})"));
        println!("cost        {cost:.4}{floor}");
    }
    println!("iterations  {} ({} QP solves)", r.iterations, r.qp_solves);
    for t in &r.routes {
        use laplass::planner::RouteOutcome;
        let side = |p: &laplass::planner::routes::Passage| {
            format!(
                "{} of obstacle {}",
                if p.side == laplass::planner::routes::Side::Left { "left" } else { "right" },
                p.obstacle
            )
        };
        let what = match t.outcome {
            RouteOutcome::Planned(s) => serde_json::to_value(s).unwrap().as_str().unwrap_or("?").to_owned(),
            RouteOutcome::NoCandidate => "no candidate".into(),
            RouteOutcome::Pruned => "pruned".into(),
            RouteOutcome::Refused => format!("safe, refused ({})", t.reason.as_deref().unwrap_or("?")),
            RouteOutcome::Inflated => format!(
                "safe around the obstacles inflated by {:.4} (the loop: {})",
                t.margin.unwrap_or(f64::NAN),
                t.reason.as_deref().unwrap_or("?")
            ),
        };
        let cost = t.cost.map_or(String::new(), |c| format!(", cost {c:.4}"));
        let first = t.first_cost.map_or(String::new(), |c| format!(" (first candidate {c:.4})"));
        let passages = match &t.passages[..] {
            [] => "free (no side chosen)".to_owned(),
            p => p.iter().map(side).collect::<Vec<_>>().join(", "),
        };
        println!("route       {passages}: {what}{cost}{first}");
    }
    if let Some(f) = &r.refinement {
        println!(
            "refinement  {} candidates; safety offsets scaled by {:.3} (loop's plan: cost {:.4}, risk {:.4})",
            r.refine_iterations, f.scale, f.unrefined_cost, f.unrefined_risk
        );
    } else if let (true, PlanStatus::Safe, [first, .., last]) =
        (settings.refine && settings.refine_min_gain > 0.0, r.status, &r.history[..])
    {
        // Refinement was due but gated off: say what was at stake (see `planner.refine_min_gain`).
        println!(
            "refinement  not run: the loop's plan costs {:.1} % more than its first candidate, at most planner.refine_min_gain ({:.1} %)",
            100.0 * (last.cost / first.cost - 1.0),
            100.0 * settings.refine_min_gain
        );
    }
    println!(
        "plan time   {:.1} ms (generate {:.1}, sample {:.1}, fit {:.1}, risk {:.1}; refinement {:.1} of it all)",
        r.plan_ms, r.timings_ms.generate, r.timings_ms.sample, r.timings_ms.fit, r.timings_ms.risk, r.timings_ms.refine
    );
    if let Some(g) = r.goal_reached {
        println!("goal        {}", if g { "reached by the nominal path" } else { "NOT reached by the nominal path" });
    }
    if let Some(t) = &r.stopping_tail {
        println!(
            "stop        a tail of {} steps held at the last target, validated with the plan: ends at {:.2} m/s; risk {:.4} to the horizon, {} with the tail",
            t.steps,
            t.end_speed_mps,
            t.risk_to_horizon,
            r.risk.map_or("-".into(), |x| format!("{x:.4}"))
        );
    }
    for (k, c) in r.clearance.iter().enumerate() {
        println!("clearance   obstacle {k}: {c:.4}");
    }
    if let Some(l) = &r.latent {
        let t = &l.timings_ms;
        let trim = l.trim.iter().map(|u| format!("{u:.4}")).collect::<Vec<_>>().join(", ");
        let trim = format!("[{trim}]");
        println!(
            "latent      encode {:.1} ms, linearise {:.1} ms, QP {:.1} ms, rollouts {:.1} ms; trim {}; {} controls clamped to bounds.control",
            t.encode, t.linearise, t.qp, t.rollout, trim, l.clamped_controls
        );
        let max = l.position_gap.iter().copied().fold(0.0, f64::max);
        let last = l.position_gap.last().copied().unwrap_or(f64::NAN);
        if !l.position_gap.is_empty() {
            println!("model gap   the learned model's rollout of the controls lands {last:.3} m from the latent plan at the end (at most {max:.3} m)");
        }
        println!("start gap   the state VAE decodes the start {:.3} m from where it is (the predicted positions are integrated from the start, not decoded)", l.start_decoding_gap);
        let first = l.constant_map_gap.iter().copied().fold(0.0, f64::max);
        println!("            (the paper's plan, with the constant linear map, landed up to {first:.3} m from the model's rollout of its controls)");
    }
    if let Some(c) = &r.consistency {
        println!(
            "physical    {}: velocities {:.2} m/s RMS from the positions' differences, quaternion norms within {:.3} of 1 (components up to {:.2}), thrust axis {:.1} deg RMS from the force the motion needs, planned thrust {} of the needed (median){}",
            if c.consistent() { "consistent" } else { "NOT CONSISTENT" },
            c.velocity_gap_rms_mps,
            c.quaternion_norm_error_max,
            c.quaternion_component_max,
            c.thrust_direction_rms_deg,
            c.thrust_ratio_median.map_or("not judged (no rotor speeds in the plan, or no thrust fit)".to_owned(), |m| format!("{m:.2} times")),
            c.thrust_outside_share.map_or(String::new(), |s| format!(", {:.0} % of steps outside the band", 100.0 * s))
        );
        for f in &c.failures {
            println!("            {f}");
        }
    }
    if let Some(p) = &r.plant {
        println!(
            "plant       {} closed-loop flights of the plan's reference with noise: collision rate {:.4} ± {:.4}, goal reached by {:.1} %, tracking error {:.3} m (median of the runs' largest; largest {:.3} m)",
            p.runs,
            p.collision_rate,
            p.collision_std_error,
            100.0 * p.goal_rate,
            p.tracking_error_median_m,
            p.tracking_error_max_m
        );
        if let (Some(first), Some(median)) = (p.inside_tube_first_second(), p.inside_tube_median()) {
            println!(
                "            inside the flow tube's 90 % region: {:.1} % of the runs over the first second, {:.1} % at the median step",
                100.0 * first,
                100.0 * median
            );
        }
        // The tube beside the plant's runs at a few steps, where they are told apart most:
        // 0.3 s (the start's spread being pulled back), 1 s and the horizon.
        let at = |t_s: f64| ((t_s / p.step_s).round() as usize).clamp(1, p.spread_by_step.len().max(1));
        let mut shown = Vec::new();
        for k in [at(0.3), at(1.0), p.spread_by_step.len()] {
            if shown.contains(&k) || k == 0 {
                continue;
            }
            shown.push(k);
            if let (Some(plant), Some(mean), Some(tube)) =
                (p.spread_by_step.get(k - 1), p.mean_by_step.get(k - 1), r.flow_tube.get(k))
            {
                let sigma = |i: usize| tube.cov[i][i].max(0.0).sqrt();
                let bias = [0, 1, 2].map(|i| mean[i] - tube.mean[i]);
                println!(
                    "            at {:.1} s, x y z: tube one sigma {:.3} {:.3} {:.3} m, plant's {:.3} {:.3} {:.3} m; plant's mean less the tube's {:+.3} {:+.3} {:+.3} m",
                    k as f64 * p.step_s,
                    sigma(0),
                    sigma(1),
                    sigma(2),
                    plant[0],
                    plant[1],
                    plant[2],
                    bias[0],
                    bias[1],
                    bias[2]
                );
            }
        }
    }
    if let Some(p) = &r.physics {
        let last = p.gap_to_reference.last().copied().unwrap_or(f64::NAN);
        println!(
            "physics     {} open-loop runs with noise: collision rate {:.4} ± {:.4}, goal reached by {:.1} %; mean position {last:.3} m from the model's rollout at the end, mean tilt {:.1} deg",
            p.runs,
            p.collision_rate,
            p.collision_std_error,
            100.0 * p.goal_rate,
            p.mean_tilt_deg.last().copied().unwrap_or(f64::NAN)
        );
    }
}
