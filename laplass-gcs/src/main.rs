//! `laplass-gcs --mission FILE`: plan from the vehicle's live state and fly the plan.
//! See the library documentation (`laplass_gcs`) for the modules.

use anyhow::Context;
use clap::Parser;
use laplass_gcs::connection::{read_signing_key, Connection};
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
    about = "LaPlaSS ground station: plans a risk-bounded trajectory from the vehicle's live state and flies it over MAVLink"
)]
struct Cli {
    /// The mission (YAML, see `laplass_problem::mission`); checked before anything connects.
    #[arg(long, value_name = "FILE")]
    mission: PathBuf,
    /// Where the vehicle is: udpin:HOST:PORT listens (where vehicles and routers send to
    /// ground stations), udpout:HOST:PORT sends, tcpout:HOST:PORT connects.
    #[arg(long, value_name = "ADDR", default_value = "udpin:0.0.0.0:14550")]
    connect: String,
    /// Start the sitl-replay vehicle in closed loop on loopback, at rest at the mission's
    /// start, from the flight in LOG_DIR (default: the Blackbird clover flight, else a
    /// synthetic one).
    #[arg(long, value_name = "LOG_DIR")]
    sim: Option<Option<PathBuf>>,
    /// With --sim: write the vehicle's JSON summary (what it received, when) here.
    #[arg(long, value_name = "FILE", requires = "sim")]
    sim_summary: Option<PathBuf>,
    /// Answer yes to every question (for scripts). Without it and without a terminal,
    /// nothing is armed or flown.
    #[arg(long)]
    yes: bool,
    /// Fly a new plan without asking when the vehicle leaves the flow tube.
    #[arg(long)]
    auto_replan: bool,
    /// How the plan goes to the vehicle.
    #[arg(long, value_enum, default_value_t = UploadMode::Setpoints)]
    upload: UploadMode,
    /// Setpoint stream rate [Hz].
    #[arg(long, value_name = "HZ", default_value_t = 50.0)]
    rate: f64,
    /// Write the end report as JSON here.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// The telemetry log of this run (both directions). Default laplass-gcs-<unix time>.tlog.
    #[arg(long, value_name = "FILE")]
    tlog: Option<PathBuf>,
    /// The tlog's size cap in MB: a flood of frames stops the log there (the report says
    /// so), not the flight. A 60 s flight logs about 1 MB.
    #[arg(long, value_name = "MB", default_value_t = 100.0)]
    tlog_max_mb: f64,
    /// Sign outgoing frames with this MAVLink 2 key (64 hex digits or 32 bytes) and accept
    /// only frames signed with it. Without a key the link is not authenticated: anything
    /// that can send to --connect's address can pose as the vehicle.
    #[arg(long, value_name = "FILE")]
    signing_key: Option<PathBuf>,
    /// With --signing-key: also accept unsigned frames from the vehicle (badly signed ones
    /// are still refused).
    #[arg(long, requires = "signing_key")]
    accept_unsigned: bool,
    /// The vehicle's MAVLink system id: autopilots of other systems are never taken for it.
    /// Needed when several autopilots answer and there is no terminal to ask on.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=255))]
    system_id: Option<u8>,
    /// Seconds to listen for the vehicle before giving up.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    wait: f64,
    /// The vehicle's top rotor speed [rpm]: the 1.0 of SET_ACTUATOR_CONTROL_TARGET's rotor
    /// controls. Planned rotor speeds go out only with it and only to a vehicle whose
    /// AUTOPILOT_VERSION says it takes them (sitl-replay: 21000, the Blackbird's).
    #[arg(long, value_name = "RPM")]
    rotor_rpm_max: Option<f64>,
    /// Seed of the planner's sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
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

fn run(cli: Cli) -> anyhow::Result<i32> {
    // Everything that can be wrong with the input is found before anything connects.
    let mission = laplass_problem::mission::load(&cli.mission)?;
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
    let planner: Arc<dyn Planner + Sync> = match &mission.model {
        laplass_problem::mission::ModelSpec::Dubins { .. } => {
            Arc::new(RealSpace2d { mission: mission.clone(), seed: cli.seed })
        }
        laplass_problem::mission::ModelSpec::Learned(_) => Arc::new(Latent3d::new(mission.clone(), cli.seed)?),
    };

    // --sim: a vehicle on loopback, placed at the mission's start: at rest (1.5 m up for a
    // 2-D mission), or for a learned model in flight in the start state.
    let scratch = tempfile_dir()?;
    let (address, vehicle) = match &cli.sim {
        Some(dir) => {
            let bin = sim::sitl_replay_binary()?;
            let log = sim::flight_dir(dir.as_deref(), &scratch)?;
            let port = sim::free_port()?;
            let s = &mission.start.mean;
            let place = match &mission.model {
                // A learned model plans from states like those it was trained on, in flight.
                laplass_problem::mission::ModelSpec::Learned(spec)
                    if spec.region.layout == laplass_problem::layout::StateLayout::Full =>
                {
                    s.clone()
                }
                _ if mission.model.position_dim() == 3 => s[..3].to_vec(),
                _ => vec![s[0], s[1], -1.5],
            };
            let v = sim::start(
                &bin,
                &log,
                port,
                &place,
                &cli.mission,
                cli.sim_summary.as_deref(),
                cli.signing_key.as_deref(),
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
            address: address.clone(),
            // The simulated vehicle is sitl-replay's Blackbird.
            rotor_rpm_max: cli
                .rotor_rpm_max
                .or(cli.sim.is_some().then_some(blackbird::quadrotor::params::QuadrotorParams::blackbird().rpm_max)),
            signing,
            system_id: cli.system_id,
        };
        Session::new(conn, settings).run(&mission, planner).await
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
