//! The closed-loop simulation: plant + controller + process noise, stepped in fixed time.
//!
//! Time is kept as an integer count of physics steps so that runs are exactly reproducible
//! and independent of how a caller slices `step(dt)` calls. The controller runs at its own
//! fixed period (a multiple of the physics step, zero-order hold in between), as on a real
//! flight controller. The disturbances are band-limited white noise (as Simulink's block of
//! that name): a fresh Gaussian sample every `hold` seconds, held in between, so the given
//! standard deviations are the actual force/torque/rpm spreads whatever the physics step.
//! All randomness comes from one `Pcg64` seeded from [`SimConfig::seed`].

use super::controller::{ControlOutput, Controller, ControllerGains, PositionTarget, Setpoint};
use super::dynamics::{DynamicsInput, QuadState, QuadrotorDynamics};
use super::mixer::Wrench;
use super::params::QuadrotorParams;
use crate::frames::yaw_of;
use nalgebra::{UnitQuaternion, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;

/// Process noise: band-limited white disturbances (all zero: a deterministic run).
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessNoise {
    /// Standard deviation of the external force, per world NED axis [N].
    pub force_std: Vector3<f64>,
    /// Standard deviation of the external torque, per body FRD axis [N m].
    pub torque_std: Vector3<f64>,
    /// Standard deviation of an offset added to each rotor's speed command [rpm] (ESC and
    /// rotor imperfections; the first-order rotor lag smooths it).
    pub rotor_rpm_std: f64,
    /// How long each sample is held [s] (the noise bandwidth is about 1/(2·hold)). Rounded to
    /// a whole number of physics steps, at least one.
    pub hold: f64,
}

impl ProcessNoise {
    /// No noise.
    pub fn none() -> Self {
        ProcessNoise { force_std: Vector3::zeros(), torque_std: Vector3::zeros(), rotor_rpm_std: 0.0, hold: 0.01 }
    }

    /// Gusty-indoor level used by the tests and the synthetic flight: 0.1 N force (≈ 1.1 %
    /// of the weight, 0.11 m/s²), 2e-3 N m torque (0.4 rad/s² on roll), 100 rpm on each
    /// rotor command (≈ 1 % of hover), resampled at 100 Hz.
    pub fn moderate() -> Self {
        ProcessNoise {
            force_std: Vector3::repeat(0.1),
            torque_std: Vector3::repeat(2e-3),
            rotor_rpm_std: 100.0,
            hold: 0.01,
        }
    }

    fn is_zero(&self) -> bool {
        self.force_std == Vector3::zeros() && self.torque_std == Vector3::zeros() && self.rotor_rpm_std == 0.0
    }
}

impl Default for ProcessNoise {
    fn default() -> Self {
        Self::none()
    }
}

/// Configuration of a [`Simulation`].
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Vehicle parameters.
    pub params: QuadrotorParams,
    /// Controller gains.
    pub gains: ControllerGains,
    /// Process noise.
    pub noise: ProcessNoise,
    /// Integration step [s] (RK4).
    pub physics_dt: f64,
    /// Controller period [s], rounded to a whole number of physics steps.
    pub control_dt: f64,
    /// Ground plane height (NED z) [m]; `None` for free space.
    pub ground_z: Option<f64>,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl Default for SimConfig {
    /// Blackbird, default gains, no noise, 1 ms RK4, 500 Hz control, no ground, seed 0.
    fn default() -> Self {
        SimConfig {
            params: QuadrotorParams::blackbird(),
            gains: ControllerGains::default(),
            noise: ProcessNoise::none(),
            physics_dt: 1e-3,
            control_dt: 2e-3,
            ground_z: None,
            seed: 0,
        }
    }
}

/// A quadrotor flying its setpoint in closed loop.
#[derive(Clone, Debug)]
pub struct Simulation {
    dynamics: QuadrotorDynamics,
    controller: Controller,
    noise: ProcessNoise,
    rng: Pcg64,
    state: QuadState,
    setpoint: Setpoint,
    h: f64,
    control_every: u64,
    noise_every: u64,
    steps: u64,
    target_time: f64,
    on_ground: bool,
    last_control: ControlOutput,
    force_ext: Vector3<f64>,
    torque_ext: Vector3<f64>,
    rpm_noise: Vector4<f64>,
    last_accel: Vector3<f64>,
}

/// A vehicle within this distance of the ground plane counts as standing on it at start [m].
const ON_GROUND_TOLERANCE: f64 = 0.02;

impl Simulation {
    /// Starts from `initial`. If a ground plane is set and the vehicle stands on it (within
    /// 2 cm), it is placed on it, rests, and its setpoint is motors-off; otherwise it holds
    /// its initial position and heading.
    pub fn new(cfg: SimConfig, initial: QuadState) -> Self {
        assert!(cfg.physics_dt > 0.0, "physics_dt must be positive");
        let dynamics = QuadrotorDynamics::new(cfg.params.clone(), cfg.ground_z);
        let mut controller = Controller::new(cfg.params.clone(), cfg.gains.clone());
        let mut state = initial;
        let on_ground = match cfg.ground_z {
            Some(gz) if state.position.z >= gz - ON_GROUND_TOLERANCE => {
                state.position.z = gz;
                state.velocity = Vector3::zeros();
                state.body_rates = Vector3::zeros();
                true
            }
            _ => false,
        };
        controller.reset(&state);
        let setpoint = if on_ground {
            Setpoint::motors_off()
        } else {
            Setpoint::Position(PositionTarget::hold(state.position, yaw_of(&state.attitude)))
        };
        let h = cfg.physics_dt;
        let control_every = ((cfg.control_dt / h).round() as u64).max(1);
        let noise_every = ((cfg.noise.hold / h).round() as u64).max(1);
        let last_control = ControlOutput {
            rotor_cmd: state.rotor_rpm,
            wrench: dynamics.mixer().wrench(&state.rotor_rpm),
            attitude_sp: state.attitude,
            rate_sp: state.body_rates,
            mixer_saturated: false,
            thrust_limited: false,
        };
        let g = cfg.params.gravity;
        Simulation {
            dynamics,
            controller,
            noise: cfg.noise,
            rng: Pcg64::seed_from_u64(cfg.seed),
            state,
            setpoint,
            h,
            control_every,
            noise_every,
            steps: 0,
            target_time: 0.0,
            on_ground,
            last_control,
            force_ext: Vector3::zeros(),
            torque_ext: Vector3::zeros(),
            rpm_noise: Vector4::zeros(),
            last_accel: if on_ground { Vector3::zeros() } else { Vector3::new(0.0, 0.0, g) },
        }
    }

    /// Starts from a logged pose and velocity (e.g. a Blackbird `groundTruthPoses.csv` row and
    /// a differenced velocity): body rates zero, rotors at hover speed in flight or stopped on
    /// the ground.
    pub fn from_log_state(
        cfg: SimConfig,
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
        velocity: Vector3<f64>,
    ) -> Self {
        let on_ground = matches!(cfg.ground_z, Some(gz) if position.z >= gz - ON_GROUND_TOLERANCE);
        let rpm = if on_ground { 0.0 } else { cfg.params.hover_rpm() };
        let state =
            QuadState { position, velocity, attitude, body_rates: Vector3::zeros(), rotor_rpm: Vector4::repeat(rpm) };
        Self::new(cfg, state)
    }

    /// Sets the body rates (a start in flight at logged rates).
    pub fn set_body_rates(&mut self, rates: Vector3<f64>) {
        self.state.body_rates = rates;
    }

    /// Advances the clock by `dt` seconds without moving the vehicle: its state stays as
    /// it is (`--pause-until-offboard`).
    pub fn pause(&mut self, dt: f64) {
        self.target_time += dt;
        let eps = 1e-6 * self.h;
        while (self.steps + 1) as f64 * self.h <= self.target_time + eps {
            self.steps += 1;
        }
    }

    /// Replaces the setpoint; it is used from the next controller update on.
    pub fn set_setpoint(&mut self, sp: Setpoint) {
        self.setpoint = sp;
    }

    /// The setpoint being flown.
    pub fn setpoint(&self) -> &Setpoint {
        &self.setpoint
    }

    /// Advances the simulation by `dt` seconds (in whole physics steps; a remainder carries
    /// over to the next call, so the clock never drifts).
    pub fn step(&mut self, dt: f64) {
        self.target_time += dt;
        // Summing many small dt's accumulates rounding error (1 ms added 10⁴ times is off by
        // ~1e-12 s); a tolerance of 1e-6 steps keeps such a sum from dropping a step.
        let eps = 1e-6 * self.h;
        while (self.steps + 1) as f64 * self.h <= self.target_time + eps {
            self.physics_step();
        }
    }

    fn physics_step(&mut self) {
        if self.steps.is_multiple_of(self.control_every) {
            let dt_c = self.control_every as f64 * self.h;
            self.last_control = self.controller.update(&self.state, &self.setpoint, self.on_ground, dt_c);
        }
        if self.steps.is_multiple_of(self.noise_every) && !self.noise.is_zero() {
            self.resample_noise();
        }
        // The rotor-speed noise only acts on running rotors (a stopped ESC outputs nothing).
        let cmd = &self.last_control.rotor_cmd;
        let rotor_cmd = Vector4::from_fn(|i, _| if cmd[i] > 0.0 { cmd[i] + self.rpm_noise[i] } else { 0.0 });
        let input = DynamicsInput { rotor_cmd, force_ext: self.force_ext, torque_ext: self.torque_ext };
        let v0 = self.state.velocity;
        let contact = self.dynamics.step(&mut self.state, &input, self.h);
        self.last_accel = (self.state.velocity - v0) / self.h;
        self.on_ground = contact.resting;
        self.steps += 1;
    }

    fn resample_noise(&mut self) {
        let (n, rng) = (&self.noise, &mut self.rng);
        let mut g = || -> f64 { rng.sample(StandardNormal) };
        self.force_ext = Vector3::new(g() * n.force_std.x, g() * n.force_std.y, g() * n.force_std.z);
        self.torque_ext = Vector3::new(g() * n.torque_std.x, g() * n.torque_std.y, g() * n.torque_std.z);
        let s = n.rotor_rpm_std;
        self.rpm_noise = Vector4::new(g() * s, g() * s, g() * s, g() * s);
    }

    /// Simulated time since the start [s].
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.h
    }

    /// The current state.
    pub fn state(&self) -> &QuadState {
        &self.state
    }

    /// Whether the vehicle is resting on the ground.
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }

    /// The last controller output (rotor command, setpoints, saturation flags).
    pub fn last_control(&self) -> &ControlOutput {
        &self.last_control
    }

    /// The wrench the rotors produce at their current speeds.
    pub fn rotor_wrench(&self) -> Wrench {
        self.dynamics.mixer().wrench(&self.state.rotor_rpm)
    }

    /// Mean acceleration over the last physics step [m/s², world NED], contact included.
    pub fn acceleration(&self) -> Vector3<f64> {
        self.last_accel
    }

    /// Specific force (what an ideal accelerometer measures) in body FRD [m/s²]:
    /// `Rᵀ (a − g e_z)`; about `(0, 0, −g)` at hover or standing on the ground.
    pub fn specific_force_body(&self) -> Vector3<f64> {
        let g = self.dynamics.params().gravity;
        self.state.attitude.inverse() * (self.last_accel - Vector3::new(0.0, 0.0, g))
    }

    /// Rotor speed at which the vehicle hovers [rpm] (`√(m g / 4 C_T)`).
    pub fn hover_rpm(&self) -> f64 {
        self.dynamics.params().hover_rpm()
    }

    /// The vehicle parameters.
    pub fn params(&self) -> &QuadrotorParams {
        self.dynamics.params()
    }

    /// The plant (for open-loop use and inspection).
    pub fn dynamics(&self) -> &QuadrotorDynamics {
        &self.dynamics
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The physics step [s].
    pub fn physics_dt(&self) -> f64 {
        self.h
    }
}
