//! Closed-loop quadrotor simulator with the MIT Blackbird's physical parameters.
//!
//! It is the vehicle behind `sitl-replay --sim` (it flies the setpoints a ground station
//! sends) and the physics ground truth against which the latent planner's learned model is
//! checked (plans flown open loop, many times with noise). Plain numerical code, no I/O, in
//! the Drake style: each part is a system with explicit inputs, state and outputs.
//!
//! - [`params`]: the vehicle parameters with their sources ([`QuadrotorParams::blackbird`]).
//! - [`mixer`]: rotor speeds ↔ body wrench, with desaturation.
//! - [`dynamics`]: rigid body + first-order rotors + ground contact, RK4.
//! - [`controller`]: cascaded position/velocity/attitude/rate controller.
//! - [`sim`]: plant + controller + seeded process noise, stepped in fixed time.
//!
//! Conventions: world NED, body FRD, quaternion body → world `(w, x, y, z)`, rotors numbered
//! 1 FL, 2 FR, 3 RR, 4 RL, speeds in rpm — the same as the Blackbird logs.

pub mod controller;
pub mod dynamics;
pub mod mixer;
pub mod params;
pub mod sim;

pub use controller::{
    attitude_from_thrust_vector, AttitudeTarget, ControlOutput, Controller, ControllerGains, PositionTarget, Setpoint,
};
pub use dynamics::{ContactInfo, DynamicsInput, QuadState, QuadrotorDynamics};
pub use mixer::{MixOutput, Mixer, Wrench};
pub use params::{QuadrotorParams, Spin};
pub use sim::{ProcessNoise, SimConfig, Simulation};
