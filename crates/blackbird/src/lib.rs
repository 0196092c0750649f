//! The Blackbird quadrotor and its data: the bottom of the LaPlaSS workspace.
//!
//! - [`log`]: flights in the MIT Blackbird dataset's official file layout, read and written
//!   byte-compatibly, with errors that name the file, line and field.
//! - [`synth`]: synthetic flights in the same layout, flown by the plant, for machines without
//!   the real recordings.
//! - [`quadrotor`]: the closed-loop quadrotor plant with the Blackbird's parameters (the vehicle
//!   behind `sitl-replay --sim`, and the physics against which learned plans are checked).
//! - [`frames`]: quaternions, NED/FRD and angle wrapping, in one place.
//! - [`RotorSpeeds`]: the four rotor speeds, the control input of the plant and of the learned
//!   models.
//! - [`fixtures`]: where the real flights are, for tests and for `--sim`.
//!
//! Plain numerical code: no async, no MAVLink, no neural networks, so both the planner and the
//! fake vehicle build on it.

pub mod fixtures;
pub mod frames;
pub mod log;
pub mod quadrotor;
mod rotor;
pub mod synth;

pub use log::*;
pub use rotor::{RotorSpeeds, ROTOR_NAMES};
