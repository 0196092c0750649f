//! `sitl-replay`: a fake vehicle for ground-station tests.
//!
//! `sitl-replay --log DIR --connect ADDR` replays a Blackbird flight (official layout) as
//! MAVLink 2 telemetry over UDP, timed by the log, and answers the ground station like a PX4
//! autopilot (`sitl_replay::autopilot`); see `sitl_replay::replay` for what is sent at which
//! rate. With `--sim` the vehicle is a quadrotor simulation started from the log at
//! `--start-at` that flies the received setpoints. `sitl-replay info DIR` prints what a flight
//! directory holds; `sitl-replay synth --out DIR` writes a synthetic flight.

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use sitl_replay::link::FaultConfig;
use sitl_replay::monitor::MissionGeometry;
use sitl_replay::replay::{ReplayConfig, Schedule};
use sitl_replay::runner::{self, FaultDirection, RunConfig, Source};
use sitl_replay::simvehicle::SimVehicle;
use sitl_replay::summary::{FlightInfo, ReplayInfo, Summary, SCHEMA_VERSION};
use std::path::{Path, PathBuf};
use tracing::info;

#[derive(Parser, Debug)]
#[command(
    name = "sitl-replay",
    version,
    about = "Replays Blackbird flight logs as MAVLink 2 telemetry over UDP: a fake vehicle for ground-station tests",
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    replay: ReplayArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print what a flight directory holds (streams, rows, time span) and check that it parses.
    Info {
        /// A flight directory (<traj>/<yaw>/maxSpeedXpY) or a directory above flights.
        dir: PathBuf,
    },
    /// Write a synthetic flight (simulated, Blackbird layout and rates) for machines without
    /// the real logs; prints the flight directory to pass to --log.
    Synth {
        /// Directory to write under (the flight goes to DIR/<traj>/<yaw>/maxSpeedXpY).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Seed of the process and sensor noise (same seed, same flight).
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Args, Debug)]
struct ReplayArgs {
    /// Flight to replay: the flight directory (official layout <traj>/<yaw>/maxSpeedXpY with
    /// groundTruthPoses.csv) or a directory holding exactly one flight.
    #[arg(long, value_name = "DIR", required = true)]
    log: Option<PathBuf>,
    /// Where to send telemetry: udpout:HOST:PORT (or HOST:PORT) sends there; udpin:HOST:PORT
    /// listens and answers the last sender.
    #[arg(long, value_name = "ADDR", required = true)]
    connect: Option<String>,
    /// Playback speed (1 = real time). Rates and time stamps follow log time, so at 10 every
    /// stream is sent ten times as often per wall second.
    #[arg(long, default_value_t = 1.0, value_name = "F")]
    speed: f64,
    /// Start again from --start-at after the end of the log instead of exiting.
    #[arg(long = "loop")]
    looping: bool,
    /// Skip this many log seconds from the first pose.
    #[arg(long, default_value_t = 0.0, value_name = "SECONDS")]
    start_at: f64,
    /// Replay only this many log seconds after --start-at (with --sim: stop after this many
    /// simulated seconds; without it the simulation runs until interrupted).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Closed loop: simulate the quadrotor from the logged state at --start-at and fly the
    /// setpoints received; telemetry comes from the simulation.
    #[arg(long)]
    sim: bool,
    /// With --sim: process noise as a multiple of the default gusty-indoor level (0 = none).
    #[arg(long, default_value_t = 0.0, value_name = "SCALE")]
    noise: f64,
    /// With --sim: floor height (NED z, m). Default: the flight's lowest logged point.
    #[arg(long, value_name = "Z")]
    ground_z: Option<f64>,
    /// A LaPlaSS mission file (YAML): report collisions with its obstacles and when its goal
    /// box is reached (summary and STATUSTEXT).
    #[arg(long, value_name = "FILE")]
    mission: Option<PathBuf>,
    /// Subtract the flight's flightNormalizationOffset.csv from positions (no effect when the
    /// flight has none). By default positions are sent exactly as logged.
    #[arg(long)]
    subtract_offset: bool,
    /// Probability of dropping a frame.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    loss: f64,
    /// Probability of sending a frame twice.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    dup: f64,
    /// Probability of holding a frame back behind the next one.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    reorder: f64,
    /// Fixed delay on every frame, milliseconds.
    #[arg(long, default_value_t = 0.0, value_name = "D")]
    delay_ms: f64,
    /// Probability of flipping one bit of a frame.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    corrupt: f64,
    /// Seed for the link faults and the --sim process noise (same seed, same run).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Cut the link completely (both directions) this many seconds after the vehicle first
    /// enters offboard, for --cut-for seconds.
    #[arg(long, value_name = "SECONDS", requires = "cut_for")]
    cut_after_offboard: Option<f64>,
    /// How long the --cut-after-offboard cut lasts.
    #[arg(long, value_name = "SECONDS", requires = "cut_after_offboard")]
    cut_for: Option<f64>,
    /// Refuse every arming command (MAV_RESULT_DENIED, STATUSTEXT with REASON), as a vehicle
    /// failing its pre-arm checks does.
    #[arg(long, value_name = "REASON", conflicts_with = "false_arm_ack")]
    deny_arming: Option<String>,
    /// Answer arming commands with ACCEPTED but stay disarmed: what a spoofed or stale
    /// COMMAND_ACK looks like to a ground station (which must check the heartbeat).
    #[arg(long)]
    false_arm_ack: bool,
    /// Switch to HOLD on its own this many seconds after first entering offboard, with a
    /// STATUSTEXT, as PX4's failsafes do: a ground station must notice and stop streaming.
    #[arg(long, value_name = "SECONDS")]
    hold_after_offboard: Option<f64>,
    /// Sign every frame sent with this MAVLink 2 key (64 hex digits or a 32-byte file, as
    /// laplass-gcs --signing-key reads it) and take only frames signed with it (needs
    /// --mavlink 2).
    #[arg(long, value_name = "FILE")]
    signing_key: Option<PathBuf>,
    /// Neither take SET_ACTUATOR_CONTROL_TARGET (rotor-speed feed-forward, controls 0-3 =
    /// rpm / 21000) nor advertise it in AUTOPILOT_VERSION, as PX4 and ArduPilot; by default
    /// both.
    #[arg(long)]
    no_actuator_target: bool,
    /// With --sim: start at rest, level, at this NED position (metres, N,E,D) instead of the
    /// logged one, keeping only the log's heading; or, with 13 numbers
    /// (x,y,z,vx,vy,vz,qw,qx,qy,qz,p,q,r: a learned mission's start state), in flight in that
    /// state.
    #[arg(long, value_name = "N,E,D", value_delimiter = ',', allow_negative_numbers = true, requires = "sim")]
    place: Option<Vec<f64>>,
    /// With --sim: the vehicle stays in the state it starts in (flying, at its velocity) until
    /// the ground station first switches it to offboard, and flies from there: a vehicle
    /// caught in flight, without the drift a real one would have while the ground station
    /// plans (a planner that plans from a moving state must predict it; this one does not).
    #[arg(long, requires = "sim")]
    pause_until_offboard: bool,
    /// Which frames the faults hit.
    #[arg(long, value_enum, default_value_t = FaultDirection::Both)]
    fault_direction: FaultDirection,
    /// Write every frame received from the ground station to this .tlog. Default:
    /// sitl-replay-<unix time>-<pid>.tlog next to --summary, or else in the system's
    /// temporary directory (never the current one).
    #[arg(long, value_name = "FILE")]
    tlog: Option<PathBuf>,
    /// Write a JSON summary of the run here on exit.
    #[arg(long, value_name = "FILE")]
    summary: Option<PathBuf>,
    /// Our MAVLink system id.
    #[arg(long, default_value_t = 1)]
    system_id: u8,
    /// Our MAVLink component id (1 = autopilot).
    #[arg(long, default_value_t = 1)]
    component_id: u8,
    /// MAVLink version of the frames we send. 1 is what older autopilots and radios speak:
    /// messages with ids above 255 (ODOMETRY, ESC_STATUS) do not exist there and are not
    /// sent, and extension fields are left off. Frames of either version are read.
    #[arg(long, value_name = "1|2", default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=2))]
    mavlink: u8,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        // Colour codes only on a terminal; logs captured by tests and CI stay plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Info { dir }) => info_cmd(&dir),
        Some(Command::Synth { out, seed }) => {
            let dir = blackbird::synth::write_synthetic_flight(&out, seed)
                .with_context(|| format!("cannot write the synthetic flight under {}", out.display()))?;
            println!("{}", dir.display());
            Ok(())
        }
        None => replay_cmd(cli.replay),
    }
}

/// Where the tlog goes without --tlog: beside the summary when it names a directory, else
/// in the system's temporary directory, so runs leave no files in the current directory
/// (a checkout, typically). The name carries the time and the process id, so runs started
/// in the same second do not overwrite each other.
fn default_tlog(summary: Option<&Path>) -> anyhow::Result<PathBuf> {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let name = format!("sitl-replay-{t}-{}.tlog", std::process::id());
    if let Some(dir) = summary.and_then(Path::parent).filter(|d| !d.as_os_str().is_empty()) {
        return Ok(dir.join(name));
    }
    let dir = std::env::temp_dir().join("sitl-replay");
    std::fs::create_dir_all(&dir).with_context(|| {
        format!("cannot create {} for the run's tlog; pass --tlog FILE in a writable directory", dir.display())
    })?;
    Ok(dir.join(name))
}

fn info_cmd(dir: &Path) -> anyhow::Result<()> {
    let dirs = blackbird::list_flight_dirs(dir)?;
    if dirs.is_empty() {
        return Err(blackbird::LoadError::NotFound { dir: dir.to_owned() }.into());
    }
    for d in dirs {
        let f = blackbird::load_flight(&d)?;
        println!("{}  ({})", f.name, d.display());
        println!(
            "  poses   {:>6} rows, {:.3} s, {:.1} Hz",
            f.poses.len(),
            f.duration_us() as f64 * 1e-6,
            (f.poses.len() - 1) as f64 / (f.duration_us().max(1) as f64 * 1e-6)
        );
        match &f.rpm {
            Some(r) => println!("  rpm     {:>6} rows", r.len()),
            None => println!("  rpm     none (replay sends no ESC_STATUS)"),
        }
        match &f.imu {
            Some(r) => println!("  imu     {:>6} rows", r.len()),
            None => println!("  imu     none (replay sends no HIGHRES_IMU)"),
        }
        match f.offset {
            Some(o) => println!("  offset  {:?}", o),
            None => println!("  offset  none"),
        }
    }
    Ok(())
}

fn replay_cmd(args: ReplayArgs) -> anyhow::Result<()> {
    // clap enforces both (`required = true`) unless a subcommand was given.
    let log = args.log.context("--log is required")?;
    let connect = args.connect.context("--connect is required")?;
    let endpoint = runner::parse_endpoint(&connect)?;
    let faults = FaultConfig {
        loss: args.loss,
        dup: args.dup,
        reorder: args.reorder,
        corrupt: args.corrupt,
        delay_ms: args.delay_ms,
    };
    faults.validate().map_err(anyhow::Error::msg)?;
    let cut = match (args.cut_after_offboard, args.cut_for) {
        (Some(a), Some(f)) => {
            anyhow::ensure!(
                a >= 0.0 && f > 0.0 && a.is_finite() && f.is_finite(),
                "--cut-after-offboard must be >= 0 and --cut-for > 0 seconds, got {a} and {f}"
            );
            Some(sitl_replay::link::LinkCut::new((a * 1e6) as u64, (f * 1e6) as u64))
        }
        _ => None,
    };

    let hold_after_offboard_us = match args.hold_after_offboard {
        Some(s) => {
            anyhow::ensure!(
                s >= 0.0 && s.is_finite(),
                "--hold-after-offboard must be a number of seconds >= 0, got {s}"
            );
            Some((s * 1e6) as u64)
        }
        None => None,
    };
    let signing_key = args.signing_key.as_deref().map(laplass_protocol::signing::read_key).transpose()?;
    anyhow::ensure!(
        signing_key.is_none() || args.mavlink == 2,
        "--signing-key needs --mavlink 2: MAVLink 1 frames cannot be signed"
    );

    // The mission first: a bad file is named before anything else is read or started.
    let mission = args.mission.as_deref().map(MissionGeometry::load).transpose()?;
    let dir = blackbird::find_flight_dir(&log)?;
    let flight = blackbird::load_flight(&dir)?;
    info!(
        "loaded {}: {} poses, rpm {}, imu {}",
        flight.name,
        flight.poses.len(),
        flight.rpm.as_ref().map_or("none".to_string(), |r| r.len().to_string()),
        flight.imu.as_ref().map_or("none".to_string(), |r| r.len().to_string()),
    );
    let replay = ReplayConfig {
        speed: args.speed,
        start_at_s: args.start_at,
        duration_s: args.duration,
        looping: args.looping,
        subtract_offset: args.subtract_offset,
    };
    let summary = Summary {
        schema_version: SCHEMA_VERSION,
        flight: FlightInfo {
            name: flight.name.clone(),
            dir: dir.display().to_string(),
            poses: flight.poses.len(),
            rpm_rows: flight.rpm.as_ref().map(Vec::len),
            imu_rows: flight.imu.as_ref().map(Vec::len),
            duration_s: flight.duration_us() as f64 * 1e-6,
            offset_subtracted: args.subtract_offset && flight.offset.is_some(),
        },
        replay: ReplayInfo {
            speed: args.speed,
            start_at_s: args.start_at,
            looping: args.looping,
            ended_by: if args.duration.is_some() { "duration".into() } else { String::new() },
            ..Default::default()
        },
        ..Default::default()
    };
    let source = if args.sim {
        let place = args.place.as_deref().map(sitl_replay::simvehicle::Placement::parse).transpose()?;
        let v = SimVehicle::from_log_placed(
            &flight,
            args.start_at,
            place,
            args.ground_z,
            args.noise,
            args.seed,
            args.speed,
        )?;
        let s = v.start();
        info!(
            "simulating from {:.3} s into the log: position {:?}, {}",
            s.log_time_s,
            s.position,
            if s.on_ground { "on the ground" } else { "in the air" }
        );
        Source::Sim(v)
    } else {
        Source::Replay(Schedule::new(flight, &replay)?)
    };
    let tlog = match &args.tlog {
        Some(t) => t.clone(),
        None => default_tlog(args.summary.as_deref())?,
    };
    let cfg = RunConfig {
        mission,
        duration_s: if args.sim { args.duration } else { None },
        endpoint,
        faults,
        fault_direction: args.fault_direction,
        seed: args.seed,
        tlog: Some(tlog),
        system_id: args.system_id,
        component_id: args.component_id,
        deny_arming: args.deny_arming.clone(),
        actuator_targets: !args.no_actuator_target,
        pause_until_offboard: args.pause_until_offboard,
        cut,
        mavlink_version: args.mavlink,
        signing_key,
        false_arm_ack: args.false_arm_ack,
        hold_after_offboard_us,
    };
    let rt =
        tokio::runtime::Builder::new_current_thread().enable_all().build().context("cannot start the async runtime")?;
    let summary = rt.block_on(runner::run(source, &cfg, summary))?;
    info!(
        "done ({}): sent {} frames, received {} frames",
        summary.replay.ended_by,
        summary.sent.values().sum::<u64>(),
        summary.received.frames
    );
    if let Some(path) = &args.summary {
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, json + "\n").with_context(|| format!("cannot write the summary {}", path.display()))?;
    }
    Ok(())
}
