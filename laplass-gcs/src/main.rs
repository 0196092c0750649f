//! `laplass-gcs --mission FILE`: plan from the vehicle's live state and fly the plan.
//! `laplass-gcs identify --box ...`: fly an identification program inside a box.
//! See the library documentation (`laplass_gcs`) for the modules.

use anyhow::Context;
use clap::Parser;
use laplass_gcs::connection::{read_signing_key, Connection};
use laplass_gcs::identify;
use laplass_gcs::link::Signing;
use laplass_gcs::planning::{Latent3d, Planner, RealSpace2d};
use laplass_gcs::report::Ending;
use laplass_gcs::session::{Operator, Session, Settings, UploadMode};
use laplass_gcs::sim;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "laplass-gcs",
    version,
    about = "LaPlaSS ground station: plans a risk-bounded trajectory from the vehicle's live state and flies it over MAVLink",
    subcommand_negates_reqs = true,
    // `./scripts/main` passes `--replan-period 0.5`; a later one of its arguments wins.
    args_override_self = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// The mission (YAML, see `laplass_problem::mission`); checked before anything connects.
    #[arg(long, value_name = "FILE", required = true)]
    mission: Option<PathBuf>,
    /// Where the vehicle is: udpin:HOST:PORT listens (where vehicles and routers send to
    /// ground stations), udpout:HOST:PORT sends, tcpout:HOST:PORT connects.
    #[arg(long, value_name = "ADDR", default_value = "udpin:0.0.0.0:14550", global = true)]
    connect: String,
    /// Start the sitl-replay vehicle in closed loop on loopback, at rest at the mission's
    /// start (at the identification box's centre), from the flight in LOG_DIR (default: the
    /// Blackbird clover flight, else a synthetic one).
    #[arg(long, value_name = "LOG_DIR", global = true)]
    sim: Option<Option<PathBuf>>,
    /// With --sim: the vehicle's process noise, a multiple of sitl-replay's gusty-indoor
    /// level (0: none), seeded with --seed.
    #[arg(long, value_name = "SCALE", default_value_t = 0.0, requires = "sim", global = true)]
    sim_noise: f64,
    /// With --sim: write the vehicle's JSON summary (what it received, when) here.
    #[arg(long, value_name = "FILE", requires = "sim", global = true)]
    sim_summary: Option<PathBuf>,
    /// Answer yes to every question (for scripts). Without it and without a terminal,
    /// nothing is armed or flown.
    #[arg(long, global = true)]
    yes: bool,
    /// Fly a new plan without asking when the vehicle leaves the flow tube.
    #[arg(long)]
    auto_replan: bool,
    /// Receding-horizon flight: while flying, plan again every S seconds (at most 0.5) from
    /// the plan's state a lead time ahead and splice the new plan in without a hold, charging
    /// each plan's flown steps to the mission's risk bound. Without it the station replans
    /// only after the vehicle leaves the flow tube.
    #[arg(long, value_name = "S", value_parser = replan_period)]
    replan_period: Option<f64>,
    /// How the plan goes to the vehicle.
    #[arg(long, value_enum, default_value_t = UploadMode::Setpoints)]
    upload: UploadMode,
    /// Setpoint stream rate [Hz].
    #[arg(long, value_name = "HZ", default_value_t = 50.0, global = true)]
    rate: f64,
    /// Write the end report as JSON here.
    #[arg(long, value_name = "FILE", global = true)]
    report: Option<PathBuf>,
    /// The telemetry log of this run (both directions). Default laplass-gcs-<unix time>.tlog.
    #[arg(long, value_name = "FILE", global = true)]
    tlog: Option<PathBuf>,
    /// The tlog's size cap in MB: a flood of frames stops the log there (the report says
    /// so), not the flight. A 60 s flight logs about 1 MB.
    #[arg(long, value_name = "MB", default_value_t = 100.0, global = true)]
    tlog_max_mb: f64,
    /// Sign outgoing frames with this MAVLink 2 key (64 hex digits or 32 bytes) and accept
    /// only frames signed with it. Without a key the link is not authenticated: anything
    /// that can send to --connect's address can pose as the vehicle.
    #[arg(long, value_name = "FILE", global = true)]
    signing_key: Option<PathBuf>,
    /// With --signing-key: also accept unsigned frames from the vehicle (badly signed ones
    /// are still refused).
    #[arg(long, requires = "signing_key", global = true)]
    accept_unsigned: bool,
    /// The vehicle's MAVLink system id: autopilots of other systems are never taken for it.
    /// Needed when several autopilots answer and there is no terminal to ask on.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=255), global = true)]
    system_id: Option<u8>,
    /// Seconds to listen for the vehicle before giving up.
    #[arg(long, value_name = "S", default_value_t = 10.0, global = true)]
    wait: f64,
    /// The vehicle's top rotor speed [rpm]: the 1.0 of SET_ACTUATOR_CONTROL_TARGET's rotor
    /// controls. Planned rotor speeds go out only with it and only to a vehicle whose
    /// AUTOPILOT_VERSION says it takes them (sitl-replay: 21000, the Blackbird's).
    #[arg(long, value_name = "RPM")]
    rotor_rpm_max: Option<f64>,
    /// Seed of the planner's sampling, or of the identification program.
    #[arg(long, default_value_t = 0, global = true)]
    seed: u64,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Fly an identification flight: a seeded program of hovers at several heights, steps,
    /// climbs and descents, yaw turns, smooth random sequences from slow flight to the speed
    /// limit and braking, every setpoint inside --box, with the same questions, abort and
    /// report as a mission; the run's tlog is the training data (`laplass train --data`).
    Identify(IdentifyArgs),
}

#[derive(clap::Args, Debug)]
struct IdentifyArgs {
    /// The box to fly in [m, local NED: north, east, down], smaller corner first. Required
    /// unless --sim, whose vehicle flies in -3,-3,-3.5,3,3,-0.5 by default.
    #[arg(
        long = "box",
        value_name = "MIN_N,MIN_E,MIN_D,MAX_N,MAX_E,MAX_D",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    bounds: Option<Vec<f64>>,
    /// The vehicle's speed limit [m/s]: the fastest moves reach it. Required unless --sim
    /// (default there 3).
    #[arg(long, value_name = "M/S")]
    speed_max: Option<f64>,
    /// The fastest climb or descent [m/s].
    #[arg(long, value_name = "M/S", default_value_t = 1.0)]
    climb_rate_max: f64,
    /// How long the program runs before it returns to the box's centre [s].
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    duration: f64,
    /// Distance the program's moves keep from the box's walls [m].
    #[arg(long, value_name = "M", default_value_t = 0.5)]
    margin: f64,
}

/// The --sim vehicle's box and speed limit: the simulated Blackbird's room.
const SIM_BOX: [f64; 6] = [-3.0, -3.0, -3.5, 3.0, 3.0, -0.5];
const SIM_SPEED_MAX: f64 = 3.0;

impl IdentifyArgs {
    /// The checked spec (seeded with `seed`); `sim` gives the defaults of --sim.
    fn spec(&self, sim: bool, seed: u64) -> anyhow::Result<identify::Spec> {
        let b = match (&self.bounds, sim) {
            (Some(b), _) => b.clone(),
            (None, true) => SIM_BOX.to_vec(),
            (None, false) => anyhow::bail!(
                "--box is required: the box the vehicle may fly in, MIN_N,MIN_E,MIN_D,MAX_N,MAX_E,MAX_D [m, local NED]"
            ),
        };
        anyhow::ensure!(b.len() == 6, "--box takes 6 numbers MIN_N,MIN_E,MIN_D,MAX_N,MAX_E,MAX_D, got {}", b.len());
        let speed_max = match (self.speed_max, sim) {
            (Some(v), _) => v,
            (None, true) => SIM_SPEED_MAX,
            (None, false) => anyhow::bail!("--speed-max is required: the vehicle's speed limit [m/s]"),
        };
        let spec = identify::Spec {
            min: [b[0], b[1], b[2]],
            max: [b[3], b[4], b[5]],
            margin_m: self.margin,
            speed_max,
            climb_rate_max: self.climb_rate_max,
            duration_s: self.duration,
            seed,
        };
        spec.check().map_err(anyhow::Error::msg)?;
        Ok(spec)
    }
}

/// What the run flies.
enum Job {
    Mission(Box<laplass_problem::mission::Mission>),
    Identify(identify::Spec),
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    laplass_gcs::last_resort::install();
    let code = match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    };
    std::process::exit(code);
}

/// `--replan-period`: seconds in (0, 0.5].
fn replan_period(s: &str) -> Result<f64, String> {
    let max = laplass_gcs::receding::MAX_PERIOD_S;
    match s.parse::<f64>() {
        Ok(p) if p > 0.0 && p <= max => Ok(p),
        Ok(p) => Err(format!("{p} s is not a replan period: give one above 0 and at most {max} s")),
        Err(e) => Err(format!("{s:?} is not a number of seconds ({e})")),
    }
}

fn run(cli: Cli) -> anyhow::Result<i32> {
    // Everything that can be wrong with the input is found before anything connects.
    let job = match (&cli.command, &cli.mission) {
        (Some(Command::Identify(a)), None) => {
            anyhow::ensure!(
                !cli.auto_replan
                    && cli.replan_period.is_none()
                    && cli.upload == UploadMode::Setpoints
                    && cli.rotor_rpm_max.is_none(),
                "--auto-replan, --replan-period, --upload and --rotor-rpm-max are for missions; an identification program is streamed as positions and headings"
            );
            Job::Identify(a.spec(cli.sim.is_some(), cli.seed)?)
        }
        (None, Some(path)) => Job::Mission(Box::new(laplass_problem::mission::load(path)?)),
        (Some(_), Some(_)) => anyhow::bail!("give either --mission FILE or `identify`, not both"),
        (None, None) => anyhow::bail!("--mission FILE is required (or `identify`)"),
    };
    anyhow::ensure!(
        cli.sim_noise.is_finite() && cli.sim_noise >= 0.0,
        "--sim-noise must be a scale >= 0 (1: sitl-replay's gusty-indoor level), got {}",
        cli.sim_noise
    );
    anyhow::ensure!(
        cli.rate > 20.0 && cli.rate <= 500.0,
        "--rate must be above 20 Hz (PX4 and ArduPilot need a steady stream) and at most 500, got {}",
        cli.rate
    );
    if let Some(r) = cli.rotor_rpm_max {
        anyhow::ensure!(r > 0.0 && r.is_finite(), "--rotor-rpm-max must be a positive rotor speed in rpm, got {r}");
    }
    anyhow::ensure!(
        cli.wait > 0.0 && cli.wait.is_finite(),
        "--wait must be a positive number of seconds, got {}",
        cli.wait
    );
    anyhow::ensure!(
        cli.tlog_max_mb >= 0.01 && cli.tlog_max_mb.is_finite(),
        "--tlog-max-mb must be at least 0.01 MB, got {}",
        cli.tlog_max_mb
    );
    let key = cli.signing_key.as_deref().map(read_signing_key).transpose()?;
    let tlog = cli.tlog.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        PathBuf::from(format!("laplass-gcs-{t}.tlog"))
    });
    let planner: Option<Arc<dyn Planner + Sync>> = match &job {
        Job::Mission(mission) => Some(match &mission.model {
            laplass_problem::mission::ModelSpec::Dubins { .. } => {
                Arc::new(RealSpace2d { mission: (**mission).clone(), seed: cli.seed })
            }
            laplass_problem::mission::ModelSpec::Learned(_) => {
                let mut p = Latent3d::new((**mission).clone(), cli.seed)?;
                // Against the embedded vehicle, every plan is flown by it in closed loop first.
                if cli.sim.is_some() {
                    p.plant_runs = laplass_gcs::planning::PLANT_RUNS;
                }
                Arc::new(p)
            }
        }),
        Job::Identify(_) => None,
    };

    // --sim: a vehicle on loopback, placed at the mission's start: at rest (1.5 m up for a
    // 2-D mission), or for a learned model in flight in the start state; for an
    // identification flight at rest at the box's centre.
    let scratch = tempfile_dir()?;
    let (address, vehicle) = match &cli.sim {
        Some(dir) => {
            let bin = sim::sitl_replay_binary()?;
            let log = sim::flight_dir(dir.as_deref(), &scratch)?;
            let port = sim::free_port()?;
            let place = match &job {
                Job::Mission(mission) => {
                    let s = &mission.start.mean;
                    match &mission.model {
                        // A learned model plans from states like those it was trained on, in flight.
                        laplass_problem::mission::ModelSpec::Learned(spec)
                            if spec.region.layout == laplass_problem::layout::StateLayout::Full =>
                        {
                            s.clone()
                        }
                        _ if mission.model.position_dim() == 3 => s[..3].to_vec(),
                        _ => vec![s[0], s[1], -1.5],
                    }
                }
                Job::Identify(spec) => (0..3).map(|i| 0.5 * (spec.min[i] + spec.max[i])).collect(),
            };
            let v = sim::start(
                &bin,
                &log,
                port,
                &place,
                cli.mission.as_deref(),
                cli.sim_summary.as_deref(),
                cli.signing_key.as_deref(),
                cli.sim_noise,
                cli.seed,
                &scratch,
            )?;
            (format!("udpin:127.0.0.1:{port}"), Some(v))
        }
        None => (cli.connect.clone(), None),
    };

    let rt =
        tokio::runtime::Builder::new_current_thread().enable_all().build().context("cannot start the async runtime")?;
    let report = rt.block_on(async {
        let conn = Connection::open(&address, &tlog, (cli.tlog_max_mb * 1e6) as u64, key).await?;
        let signing = match (key.is_some(), cli.accept_unsigned) {
            (false, _) => Signing::Off,
            (true, false) => Signing::Required,
            (true, true) => Signing::AcceptUnsigned,
        };
        let settings = Settings {
            operator: Operator::detect(cli.yes),
            auto_replan: cli.auto_replan,
            upload: cli.upload,
            rate_hz: cli.rate,
            discover_timeout: Duration::from_secs_f64(cli.wait),
            recovery_timeout: Duration::from_secs(15),
            takeoff_height_m: 1.0,
            max_replans: 3,
            replan_period_s: cli.replan_period,
            address: address.clone(),
            // The simulated vehicle is sitl-replay's Blackbird.
            rotor_rpm_max: cli
                .rotor_rpm_max
                .or(cli.sim.is_some().then_some(blackbird::quadrotor::params::QuadrotorParams::blackbird().rpm_max)),
            signing,
            system_id: cli.system_id,
        };
        let session = Session::new(conn, settings);
        match (&job, planner) {
            (Job::Mission(mission), Some(planner)) => session.run(mission, planner).await,
            (Job::Identify(spec), _) => session.identify(spec).await,
            (Job::Mission(_), None) => unreachable!("a mission has its planner"),
        }
    });
    // A prompt's blocking read of the terminal cannot be cancelled (after Ctrl-C at a
    // question); dropping the runtime would wait for it, so leave it behind.
    rt.shutdown_background();
    let report = report?;
    print!("{}", report.text());
    if let Some(p) = &cli.report {
        let json = serde_json::to_string_pretty(&report)?;
        std::fs::write(p, json + "\n").with_context(|| format!("cannot write the report {}", p.display()))?;
    }
    if report.ending == Ending::Failed {
        eprintln!("error: {}", report.reason);
    }
    drop(vehicle);
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(report.ending.exit_code())
}

/// A private scratch directory for --sim (the synthetic flight, the vehicle's tlog).
fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("laplass-gcs-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flag_given_twice_takes_the_last_value() {
        let cli = Cli::try_parse_from([
            "laplass-gcs",
            "--mission",
            "m.yaml",
            "--replan-period",
            "0.5",
            "--replan-period",
            "0.25",
        ])
        .unwrap();
        assert_eq!(cli.replan_period, Some(0.25));
        // The range is still checked on each.
        let err = Cli::try_parse_from(["laplass-gcs", "--mission", "m.yaml", "--replan-period", "0.9"]).unwrap_err();
        assert!(err.to_string().contains("--replan-period"), "{err}");
    }
}
