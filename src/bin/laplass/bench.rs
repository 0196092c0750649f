//! `laplass bench`: the paper's experiments.

use clap::{Args, Subcommand};
use laplass::bench::{BenchReport, Spread, Variant};
use laplass_problem::mission;
use laplass_problem::settings::{RiskEstimate, RiskMethod, SafetyDirection};
use std::path::PathBuf;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    experiment: Experiment,
}

#[derive(Subcommand)]
enum Experiment {
    /// The Dubins benchmark: many initial conditions, exact and LTZ validators side by side.
    Dubins(DubinsArgs),
    /// The validator's sampling of a learned model, against the machine's matmul rate.
    Sampler(crate::bench_sampler::SamplerArgs),
    /// Planning a learned mission in the latent space: end-to-end time and its breakdown.
    Latent(LatentArgs),
    /// Generated missions with 1 to 8 obstacles: route choice and obstacles that bind
    /// together, checked by Monte Carlo and against a margin reference.
    Random(RandomArgs),
}

#[derive(Args)]
struct RandomArgs {
    /// The mission whose start, goal, bounds and planner the generated missions keep
    /// (Dubins or learned); its obstacles are replaced.
    #[arg(long, default_value = "missions/dubins.yaml")]
    mission: PathBuf,
    /// Obstacle counts to generate.
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [1, 2, 3, 4, 5, 6, 7, 8])]
    obstacles: Vec<usize>,
    /// Missions per obstacle count.
    #[arg(long, default_value_t = 10)]
    missions: usize,
    #[command(flatten)]
    route_args: crate::plan::RouteArgs,
    #[command(flatten)]
    tail: crate::plan::TailArgs,
    /// The risk bound (default: the mission's).
    #[arg(long)]
    delta: Option<f64>,
    /// Independent Monte Carlo rollouts per plan (default: the mission's `planner.mc_samples`).
    #[arg(long)]
    mc_samples: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the full report (summaries and every mission) as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct LatentArgs {
    /// The learned mission to plan.
    #[arg(long, default_value = "missions/avoid.yaml")]
    mission: PathBuf,
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Safety-constraint encodings to compare (default: both, side by side).
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',')]
    constraint_encoding: Vec<laplass_problem::settings::ConstraintEncoding>,
    /// Independent Monte Carlo rollouts per plan (0: no check).
    #[arg(long, default_value_t = 20_000)]
    mc_samples: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    tail: crate::plan::TailArgs,
    /// Print the full report (summaries and every trial) as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct DubinsArgs {
    /// The mission to repeat.
    #[arg(long, default_value = "missions/dubins.yaml")]
    mission: PathBuf,
    #[arg(long, default_value_t = 100)]
    trials: usize,
    /// Validators to compare: `exact` and `ltz` assess the flow tube (the paper's
    /// method), `samples` counts colliding samples (default: all three side by side).
    #[arg(long, value_parser = ["exact", "ltz", "samples"], num_args = 1.., value_delimiter = ',')]
    risk: Vec<String>,
    /// Safety-constraint rules to compare (default: the paper's `largest-axis` and
    /// `most-likely-collision`, side by side).
    #[arg(long, value_enum, num_args = 1.., value_delimiter = ',')]
    safety_direction: Vec<SafetyDirection>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop at the paper's loop's first safe plan (the mission's `planner.refine: false`).
    #[arg(long)]
    no_refine: bool,
    #[command(flatten)]
    route_args: crate::plan::RouteArgs,
    /// Print the full report (summaries and every trial) as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.experiment {
        Experiment::Dubins(a) => dubins(a),
        Experiment::Sampler(a) => crate::bench_sampler::run(a),
        Experiment::Latent(a) => latent(a),
        Experiment::Random(a) => random(a),
    }
}

fn random(a: RandomArgs) -> anyhow::Result<()> {
    use laplass::bench::random::SizeSummary;
    let mut mission = mission::load(&a.mission)?;
    a.route_args.apply(&mut mission.planner);
    a.tail.apply(&mut mission)?;
    if let Some(d) = a.delta {
        anyhow::ensure!(d > 0.0 && d < 1.0, "--delta must lie in (0, 1)");
        mission.risk_bound = d;
    }
    if let Some(n) = a.mc_samples {
        anyhow::ensure!(
            (1..=mission::limits::MC_SAMPLES).contains(&n),
            "--mc-samples must be between 1 and {}",
            mission::limits::MC_SAMPLES
        );
        mission.planner.mc_samples = n;
    }
    anyhow::ensure!(
        a.obstacles.iter().all(|&n| (1..=mission::limits::OBSTACLES).contains(&n)),
        "--obstacles: each count must be between 1 and {}",
        mission::limits::OBSTACLES
    );
    let bar = progress_bar(a.obstacles.len() * a.missions, "missions");
    let report = laplass::bench::random::random(&mission, &a.obstacles, a.missions, a.seed, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{} ({}): {} generated missions per obstacle count, delta {}, {} samples per validation, {} Monte Carlo rollouts per plan, {} routes per batch, safety constraints: {}, safety form: {}",
        report.base_mission,
        report.model,
        a.missions,
        report.risk_bound,
        report.samples,
        report.mc_samples,
        report.routes,
        serde_json::to_value(report.safety_constraints)?.as_str().unwrap_or("?"),
        serde_json::to_value(report.safety_form)?.as_str().unwrap_or("?")
    );
    println!("(median / 90th percentile; safety shares over the plans called safe; feasible: the margin reference found a plan)");
    let pct = |v: f64| format!("{:.0} %", 100.0 * v);
    let rows: Vec<Row<SizeSummary>> = vec![
        ("missions", Box::new(|s| s.missions.to_string())),
        ("planned safe", Box::new(move |s| pct(s.planned_safe))),
        ("safe under MC (<= delta + 3 se)", Box::new(move |s| pct(s.mc_safe_within_3se))),
        ("safe in the plant (<= delta + 3 se)", Box::new(move |s| s.plant_safe_within_3se.map_or("-".into(), pct))),
        ("flyable (safe, physical, plant safe)", Box::new(move |s| s.flyable.map_or("-".into(), pct))),
        ("infeasible", Box::new(move |s| pct(s.infeasible))),
        ("iteration limit", Box::new(move |s| pct(s.iteration_limit))),
        ("feasible (reference)", Box::new(|s| s.feasible.to_string())),
        ("feasible, not planned safe", Box::new(move |s| pct(s.feasible_not_safe))),
        ("plan time [ms]", Box::new(|s| spread(s.plan_ms, 0))),
        ("routes run", Box::new(|s| spread(s.routes_run, 0))),
        ("refined", Box::new(move |s| pct(s.refined))),
        ("cost / reference", Box::new(|s| spread(s.cost_over_reference, 3))),
    ];
    let headers: Vec<String> = report.summaries.iter().map(|s| format!("{} obst.", s.obstacles)).collect();
    print_columns(&headers, &rows, &report.summaries, 38, 14);
    Ok(())
}

fn latent(a: LatentArgs) -> anyhow::Result<()> {
    use laplass_problem::settings::ConstraintEncoding;
    let mut mission = mission::load(&a.mission)?;
    a.tail.apply(&mut mission)?;
    if !matches!(mission.model, laplass_problem::mission::ModelSpec::Learned(_)) {
        anyhow::bail!(
            "{}: `bench latent` plans learned missions (`model.kind: learned`); this one is `{}`",
            a.mission.display(),
            mission.model.kind()
        );
    }
    let encodings = if a.constraint_encoding.is_empty() {
        vec![ConstraintEncoding::DecoderJacobian, ConstraintEncoding::BoundingBox]
    } else {
        a.constraint_encoding.clone()
    };
    let bar = progress_bar(a.trials * encodings.len(), "plans");
    let report = laplass::bench::latent::latent(&mission, a.trials, &encodings, a.seed, a.mc_samples, |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{}: {} trials per encoding, delta {}, {} samples per validation, {} Monte Carlo rollouts per plan, {} rayon / {} torch threads",
        report.mission,
        a.trials,
        report.risk_bound,
        report.samples,
        report.mc_samples,
        report.threads,
        report.torch_threads
    );
    println!("(median / 90th percentile; times over all trials, risks over the trials reported safe)");
    let rows: Vec<Row<laplass::bench::latent::LatentSummary>> = vec![
        ("reported safe", Box::new(|s| format!("{:.0} %", 100.0 * s.reported_safe))),
        ("safe under MC (<= delta + 3 se)", Box::new(|s| format!("{:.0} %", 100.0 * s.mc_safe_within_3se))),
        ("plan time, end to end [ms]", Box::new(|s| spread(s.plan_ms, 1))),
        ("  encode [ms]", Box::new(|s| spread(s.encode_ms, 1))),
        ("  linearise [ms]", Box::new(|s| spread(s.linearise_ms, 1))),
        ("  QP [ms]", Box::new(|s| spread(s.qp_ms, 1))),
        ("  rollouts [ms]", Box::new(|s| spread(s.rollout_ms, 1))),
        ("  sampling [ms]", Box::new(|s| spread(s.sample_ms, 1))),
        ("  flow-tube fit [ms]", Box::new(|s| spread(s.fit_ms, 1))),
        ("  risk [ms]", Box::new(|s| spread(s.risk_ms, 1))),
        ("iterations", Box::new(|s| spread(s.iterations, 0))),
        ("QP solves", Box::new(|s| spread(s.qp_solves, 0))),
        ("validator risk", Box::new(|s| spread(s.risk, 4))),
        ("Monte Carlo risk", Box::new(|s| spread(s.mc_risk, 4))),
        ("final gap, latent plan to model [m]", Box::new(|s| spread(s.final_position_gap, 3))),
    ];
    let headers = report
        .summaries
        .iter()
        .map(|s| Ok(serde_json::to_value(s.constraint_encoding)?.as_str().unwrap_or("?").to_owned()))
        .collect::<anyhow::Result<Vec<String>>>()?;
    print_columns(&headers, &rows, &report.summaries, 38, 20);
    let mut reasons: Vec<(String, &str)> = report
        .trials
        .iter()
        .filter_map(|t| t.reason.as_deref().map(|r| (format!("{:?}", t.constraint_encoding), r)))
        .collect();
    reasons.dedup();
    for (e, r) in reasons.iter().take(6) {
        println!("not safe ({e}): {r}");
    }
    Ok(())
}

fn dubins(a: DubinsArgs) -> anyhow::Result<()> {
    let mut mission = mission::load(&a.mission)?;
    if !matches!(mission.model, laplass_problem::mission::ModelSpec::Dubins { .. }) {
        anyhow::bail!(
            "{}: `bench dubins` repeats Dubins missions (`model.kind: dubins`); for a learned one use `bench latent`",
            a.mission.display()
        );
    }
    if a.no_refine {
        mission.planner.refine = false;
    }
    a.route_args.apply(&mut mission.planner);
    let risks =
        if a.risk.is_empty() { vec!["exact".to_string(), "ltz".into(), "samples".into()] } else { a.risk.clone() };
    let methods: Vec<(RiskEstimate, RiskMethod)> = risks
        .iter()
        .map(|r| match r.as_str() {
            "ltz" => (RiskEstimate::FlowTube, RiskMethod::Ltz),
            "samples" => (RiskEstimate::Samples, RiskMethod::Exact),
            _ => (RiskEstimate::FlowTube, RiskMethod::Exact),
        })
        .collect();
    let directions = if a.safety_direction.is_empty() {
        vec![SafetyDirection::LargestAxis, SafetyDirection::MostLikelyCollision]
    } else {
        a.safety_direction.clone()
    };
    let variants: Vec<Variant> = directions
        .iter()
        .flat_map(|&safety_direction| {
            methods.iter().map(move |&(risk_estimate, risk_method)| Variant {
                risk_estimate,
                risk_method,
                safety_direction,
            })
        })
        .collect();
    let bar = progress_bar(a.trials * variants.len(), "plans");
    let report =
        laplass::bench::dubins(&mission, a.trials, &variants, a.seed, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

/// A progress bar over `len` items called `unit`.
fn progress_bar(len: usize, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    let template = format!("{{bar:40}} {{pos}}/{{len}} {unit}, {{eta}} left");
    bar.set_style(indicatif::ProgressStyle::with_template(&template).expect("valid template"));
    bar
}

fn spread(s: Option<Spread>, digits: usize) -> String {
    s.map_or("-".into(), |s| format!("{:.*} / {:.*}", digits, s.median, digits, s.p90))
}

/// A table row: its label and how to print a variant's value.
type Row<S> = (&'static str, Box<dyn Fn(&S) -> String>);

/// Prints one column per variant (`headers`, `items`) and one line per row, labels
/// `label_width` wide and values `width` wide.
fn print_columns<S>(headers: &[String], rows: &[Row<S>], items: &[S], label_width: usize, width: usize) {
    print!("{:<label_width$}", "");
    for h in headers {
        print!("{h:>width$}");
    }
    println!();
    for (name, f) in rows {
        print!("{name:<label_width$}");
        for s in items {
            print!("{:>width$}", f(s));
        }
        println!();
    }
}

fn print_table(r: &BenchReport) {
    println!(
        "{}: {} trials per validator, delta {}, {} samples per validation, {} Monte Carlo rollouts per plan, {} threads",
        r.mission,
        r.summaries.first().map_or(0, |s| s.trials),
        r.risk_bound,
        r.samples,
        r.mc_samples,
        r.threads
    );
    println!(
        "the mission's planner settings are `{}`; the paper's are `exact` (or `ltz`) without refinement",
        r.mission_method
    );
    match r.refine_iterations {
        0 => println!("refinement off: each plan is the paper's loop's first safe candidate"),
        n => println!(
            "refinement on: up to {n} candidates after the loop's safe plan, safety offsets scaled towards delta"
        ),
    }
    println!("(median / 90th percentile over the trials reported safe; plan time over all trials;");
    println!(
        " `samples`: path risk counted on the sampled trajectories instead of the paper's flow tube;
 `+mlc`: safety constraints at the most likely collision point instead of the paper's largest axis)"
    );
    let rows: Vec<Row<laplass::bench::MethodSummary>> = vec![
        ("reported safe", Box::new(|s| format!("{:.0} %", 100.0 * s.reported_safe))),
        ("safe under MC (<= delta)", Box::new(|s| format!("{:.0} %", 100.0 * s.mc_safe))),
        ("safe under MC (<= delta + 3 se)", Box::new(|s| format!("{:.0} %", 100.0 * s.mc_safe_within_3se))),
        ("plan time [ms]", Box::new(|s| spread(s.plan_ms, 1))),
        ("  of which refinement [ms]", Box::new(|s| spread(s.refine_ms, 1))),
        ("iterations", Box::new(|s| spread(s.iterations, 0))),
        ("QP solves", Box::new(|s| spread(s.qp_solves, 0))),
        ("refinement candidates", Box::new(|s| spread(s.refine_iterations, 0))),
        ("routes run", Box::new(|s| spread(s.starts, 0))),
        ("QP solves (last start)", Box::new(|s| spread(s.qp_solves, 0))),
        ("validator risk", Box::new(|s| spread(s.risk, 4))),
        ("Monte Carlo risk", Box::new(|s| spread(s.mc_risk, 4))),
        ("Monte Carlo risk, max", Box::new(|s| s.mc_risk_max.map_or("-".into(), |v| format!("{v:.4}")))),
        ("cost", Box::new(|s| spread(s.cost, 3))),
        ("cost without obstacles (floor)", Box::new(|s| spread(s.floor_cost, 3))),
        ("MC-tuned margin reference cost", Box::new(|s| spread(s.reference_cost, 3))),
        ("cost / cost without obstacles", Box::new(|s| spread(s.cost_over_floor, 3))),
        ("cost / first candidate's cost", Box::new(|s| spread(s.cost_over_first, 3))),
        ("cost / loop's cost (unrefined)", Box::new(|s| spread(s.cost_over_unrefined, 3))),
        ("cost / MC-tuned margin reference", Box::new(|s| spread(s.cost_over_reference, 3))),
        ("reference margin", Box::new(|s| spread(s.reference_margin, 3))),
    ];
    let headers: Vec<String> = r.summaries.iter().map(|s| s.method.to_string()).collect();
    print_columns(&headers, &rows, &r.summaries, 34, 17);
}
