//! `laplass-gcs`: the LaPlaSS ground station. It connects to a vehicle over MAVLink, waits
//! for its state, plans a risk-bounded trajectory from that state, shows the plan to the
//! operator, and on confirmation flies it in offboard as a stream of position, velocity and
//! acceleration setpoints while watching the vehicle against the plan's flow tube.
//!
//! The protocol logic is pure and tested without sockets (in the spirit of tokio's
//! mini-redis: connection, frames and commands kept apart):
//!
//! | module | what |
//! |---|---|
//! | [`link`] | which frames are the vehicle's (signature, system, component, address), our 1 Hz heartbeat, vehicle discovery, link loss after 3 s and recovery |
//! | [`command`] | COMMAND_LONG / COMMAND_ACK with timeouts, resends (`confirmation` + 1), IN_PROGRESS |
//! | [`confirm`] | an accepted command believed only once the heartbeat shows it; in flight, a mode the station did not command ends the flight |
//! | [`mission`] | mission upload: MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK |
//! | [`setpoint`] | the plan as a smooth reference, its rotor speeds, and the setpoint stream on a fixed grid (positions; rotor speeds as SET_ACTUATOR_CONTROL_TARGET where the vehicle takes them) |
//! | [`telemetry`] | position, attitude, rotor speeds; SET_MESSAGE_INTERVAL rates; STATUSTEXT |
//! | [`planning`] | the planner boundary: live state in, plan out (real-space 2-D for the Dubins car, latent 3-D for a learned model) |
//! | [`monitor`] | tracking error, distance from the path and the tube, clearance, goal |
//! | [`flight`] | the in-flight decisions: settle at the goal (without a stopping tail), replan after leaving the tube, the replan limit, how the flight ends |
//! | [`receding`] | receding-horizon flight: replans every period from the plan's state at a hand-over knot, spliced in without a hold; the risk bound charged step by step |
//! | [`identify`] | identification flights (`laplass-gcs identify`): a seeded program of hovers, steps, climbs, yaw turns, sweeps and braking inside the operator's box, checked against it |
//! | [`stopping`] | the stop on leaving the tube: along the plan or in place, whichever the obstacle check prefers |
//! | [`report`] | the end report (text and JSON) |
//! | [`connection`] | the thin I/O layer: the UDP socket (mavlink's connection for TCP and serial), signing, the tlog |
//! | [`last_resort`] | a panic in flight: a HOLD sent from the panic hook, before anything is printed |
//! | [`keys`] | the abort key at the terminal in flight (non-canonical mode, restored on drop) |
//! | [`session`] | the event loop and the mission flow over a connection |
//! | [`sim`] | `--sim`: starting the `sitl-replay` vehicle on loopback |
//!
//! The MAVLink vocabulary it shares with the vehicle (PX4 modes, message builders, the
//! actuator-target capability bit, the tlog format) is `laplass_protocol`'s; the missions are
//! `laplass_problem`'s. `sitl-replay` is only a child process (`--sim`) and a test
//! dependency.

pub mod command;
pub mod confirm;
pub mod connection;
pub mod flight;
pub mod identify;
pub mod keys;
pub mod last_resort;
pub mod link;
pub mod mission;
pub mod monitor;
pub mod planning;
pub mod receding;
pub mod report;
pub mod session;
pub mod setpoint;
pub mod sim;
pub mod stopping;
pub mod telemetry;
