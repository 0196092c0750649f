//! The MAVLink vocabulary that both ends of the LaPlaSS link share: the ground station
//! (`laplass-gcs`) and the fake vehicle (`sitl-replay`).
//!
//! - [`Mode`]: PX4 flight modes and their `custom_mode` encoding.
//! - [`messages`]: the ground-station messages that more than one place builds.
//! - [`CAPABILITY_SET_ACTUATOR_TARGET`]: how a vehicle says it takes rotor speeds.
//! - [`tlog`]: the `.tlog` telemetry-log format, read and written.
//! - [`signing`]: MAVLink 2 signing keys, signing and verifying frames, datagrams split
//!   into frames.
//! - [`process`]: stopping a vehicle process the way it expects.
//!
//! Only the message definitions of the `mavlink` crate are used here, no transport and no
//! async runtime: the sockets belong to the applications.

pub mod messages;
mod mode;
pub mod process;
pub mod signing;
pub mod tlog;

pub use mode::{px4, Mode};

use mavlink::dialects::ardupilotmega::MavProtocolCapability;

/// The AUTOPILOT_VERSION capability bit that says the autopilot takes
/// SET_ACTUATOR_CONTROL_TARGET: bit 1024, `MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET` in
/// MAVLink until 2022, when it was marked reserved (mavlink/mavlink#1784: neither PX4 nor
/// ArduPilot set it), so the mavlink crate calls it `RESERVED3`. No other capability bit or
/// standard message says whether a vehicle takes actuator targets; this one is what the bit
/// meant, and a real autopilot leaves it clear, so a ground station that checks it sends
/// them only to a vehicle that asks for them on purpose (sitl-replay, unless run with
/// `--no-actuator-target`).
pub const CAPABILITY_SET_ACTUATOR_TARGET: MavProtocolCapability =
    MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_RESERVED3;
