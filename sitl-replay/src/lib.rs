//! `sitl-replay`: a fake vehicle that behaves on the wire like a real autopilot, for
//! testing ground stations without one. It replays real Blackbird flights as MAVLink
//! telemetry, speaks the autopilot side of the protocols, and can fly received setpoints
//! in the closed-loop quadrotor plant of the `blackbird` crate.
//!
//! The flight data and the plant are the `blackbird` crate's, the mission the planning
//! problem's (`laplass_problem`), and the MAVLink vocabulary shared with the ground station
//! `laplass_protocol`'s; this crate is the vehicle's side of the link only.

/// The autopilot side of the protocols: commands, parameters, mission, offboard (pure).
pub mod autopilot;
/// Seeded link-fault injection (loss, duplicates, reordering, delay, corruption).
pub mod link;
/// The mission's obstacles and goal, and the collision/goal monitor.
pub mod monitor;
/// The replay schedule: which telemetry message when, from which log sample (pure).
pub mod replay;
/// The replay's socket I/O around the schedule and the fault model.
pub mod runner;
/// The `--sim` vehicle: simulator + telemetry from the simulated state (pure).
pub mod simvehicle;
/// The JSON run summary.
pub mod summary;
/// The telemetry messages, built from a vehicle snapshot (shared by the replay and `--sim`).
pub mod telemetry;
