//! The JSON run summary written on exit (`--summary FILE`), for tests and CI.
//!
//! Schema stability: fields are only ever added. New sections (commands and their results,
//! mode changes, setpoints, mission items, the flown path, collisions) arrive as new optional
//! fields with `#[serde(default)]`, so a consumer must ignore keys it does not know, and an old
//! summary still deserialises into a newer [`Summary`]. [`SCHEMA_VERSION`] is bumped only if an
//! existing field changes meaning.

use crate::autopilot::AutopilotReport;
use crate::link::{FaultConfig, FaultStats};
use crate::monitor::{Collision, GoalReport};
use crate::simvehicle::SimStart;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Bumped only when an existing field changes meaning (adding fields does not bump it).
pub const SCHEMA_VERSION: u32 = 1;

/// Everything a test wants to know about a run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct Summary {
    /// [`SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// The flight replayed.
    pub flight: FlightInfo,
    /// How the replay went.
    pub replay: ReplayInfo,
    /// Telemetry handed to the link, by MAVLink message name (before link faults).
    pub sent: BTreeMap<String, u64>,
    /// What arrived from the ground station (after incoming link faults).
    pub received: ReceivedInfo,
    /// Link fault configuration and what it did per direction.
    pub link: LinkInfo,
    /// The tlog of received frames, if one was written.
    pub tlog: Option<TlogInfo>,
    /// What the autopilot did: commands and results, mode changes, STATUSTEXT, parameters,
    /// setpoint statistics, mission transfers and items, the ground station's heartbeat.
    pub autopilot: Option<AutopilotReport>,
    /// The flown path (vehicle time, NED), 10 Hz, thinned by halves on long runs.
    pub path: Vec<PathPoint>,
    /// Stays inside the `--mission` obstacles.
    pub collisions: Vec<Collision>,
    /// Whether and when the `--mission` goal box was reached.
    pub goal: Option<GoalReport>,
    /// The `--sim` run: its start and end.
    pub sim: Option<SimInfo>,
}

/// One point of the flown path.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct PathPoint {
    /// Vehicle time [s]: log seconds into the replay, or simulated seconds.
    pub t_s: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// The `--sim` run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct SimInfo {
    pub start: SimStart,
    pub sim_seconds: f64,
    pub final_position: [f64; 3],
    pub final_velocity: [f64; 3],
    pub on_ground: bool,
}

/// The flight replayed.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct FlightInfo {
    /// `<traj>/<yaw>/<maxSpeed>`.
    pub name: String,
    /// Directory it was loaded from.
    pub dir: String,
    /// Rows per stream.
    pub poses: usize,
    pub rpm_rows: Option<usize>,
    pub imu_rows: Option<usize>,
    /// Pose-stream span, seconds.
    pub duration_s: f64,
    /// Whether positions had the normalisation offset subtracted.
    pub offset_subtracted: bool,
}

/// How the replay went.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ReplayInfo {
    pub speed: f64,
    pub start_at_s: f64,
    pub looping: bool,
    /// Passes completed over the window (0 for a replay that ran once to the end).
    pub loops_completed: u64,
    /// Log seconds covered, loops included.
    pub log_seconds: f64,
    /// Wall-clock seconds from the first message to exit.
    pub wall_seconds: f64,
    /// `end_of_log`, `duration`, or `interrupted` (SIGINT/SIGTERM).
    pub ended_by: String,
    /// Telemetry frames that could not be sent (no peer yet in `udpin` mode, or a socket error).
    pub unsent: u64,
    /// MAVLink version of the frames sent (`--mavlink`).
    pub mavlink_version: u8,
    /// With MAVLink 1: messages left out because their id does not fit a MAVLink 1 frame.
    pub v2_only_not_sent: u64,
}

/// What arrived from the ground station.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ReceivedInfo {
    /// Valid frames by MAVLink message name.
    pub by_type: BTreeMap<String, u64>,
    /// Valid frames in all.
    pub frames: u64,
    /// Datagrams that held bytes outside any valid frame: malformed, truncated, wrong CRC, or
    /// a message id outside the dialect (these are dropped).
    pub malformed_datagrams: u64,
    /// Frames with a valid CRC whose payload did not decode (for example a bad enum value).
    pub undecodable_frames: u64,
    /// Source addresses seen.
    pub peers: Vec<String>,
    /// System ids seen in received frames.
    pub system_ids: Vec<u32>,
    /// Whether a signing key was given (`--signing-key`): then only signed frames count.
    pub signed: bool,
    /// With a key: frames without a signature, refused.
    pub unsigned_refused: u64,
    /// With a key: frames signed with another key or replayed, refused.
    pub bad_signature: u64,
}

/// Link fault configuration and counters.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct LinkInfo {
    pub seed: u64,
    /// Faults on telemetry going out (`None`: that direction is clean).
    pub outgoing_faults: Option<FaultConfig>,
    /// Faults on frames coming in.
    pub incoming_faults: Option<FaultConfig>,
    pub outgoing: FaultStats,
    pub incoming: FaultStats,
    /// The link cut, when one was asked for (`start_us` None: never triggered).
    pub cut: Option<crate::link::LinkCut>,
}

/// The tlog written.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct TlogInfo {
    pub path: String,
    pub records: u64,
}
