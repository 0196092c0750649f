//! `sitl-replay`: a fake vehicle that behaves on the wire like a real autopilot, for
//! testing ground stations without one. It replays real Blackbird flights as MAVLink
//! telemetry, speaks the autopilot side of the protocols, and can fly received setpoints
//! in a closed-loop quadrotor simulation with the Blackbird vehicle's parameters.

/// Quadrotor simulator with the Blackbird parameters (closed loop for `--sim`).
pub mod quadrotor;

/// Reader and writer for flights in the Blackbird dataset's official file layout.
pub mod blackbird;

/// The autopilot side of the protocols: commands, parameters, mission, offboard (pure).
pub mod autopilot;
/// Seeded link-fault injection (loss, duplicates, reordering, delay, corruption).
pub mod link;
/// Ground-station messages shared with `laplass-gcs` and the tests.
pub mod messages;
/// The mission file's obstacles and goal, and the collision/goal monitor.
pub mod mission_file;
/// The replay schedule: which telemetry message when, from which log sample (pure).
pub mod replay;
/// The replay's socket I/O around the schedule and the fault model.
pub mod runner;
/// The `--sim` vehicle: simulator + telemetry from the simulated state (pure).
pub mod simvehicle;
/// The JSON run summary.
pub mod summary;
/// Synthetic Blackbird-like flights flown by the quadrotor simulator.
pub mod synth;
/// The telemetry messages, built from a vehicle snapshot (shared by the replay and `--sim`).
pub mod telemetry;
/// `.tlog` reading and writing.
pub mod tlog;
