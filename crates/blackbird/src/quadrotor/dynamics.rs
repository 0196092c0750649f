//! Rigid-body quadrotor dynamics with first-order rotors, as a Drake-style system.
//!
//! - **State** [`QuadState`]: position and velocity in world NED, attitude (unit quaternion
//!   body FRD → world), body rates (FRD), rotor speeds [rpm].
//! - **Input** [`DynamicsInput`]: commanded rotor speeds [rpm], plus an external force (world)
//!   and torque (body) used by the process noise, and an offset on the rotor command (rotor
//!   speed noise).
//! - **Output**: the state itself and, for sensors, the acceleration over the last step.
//!
//! Equations (no aerodynamic effects beyond `T = C_T rpm²`, `Q = C_Q rpm²` and an optional
//! linear drag):
//!
//! ```text
//! ṗ = v
//! v̇ = g e_z + (R(q) (0, 0, −T) − R D Rᵀ v + F_ext) / m
//! q̇ = ½ q ⊗ (0, ω)
//! J ω̇ = τ_rotors + τ_ext − ω × J ω
//! ṙpm_i = (clamp(rpm_cmd_i) − rpm_i) / τ_motor
//! ```
//!
//! Gyroscopic effects of the rotors and the reaction torque of rotor acceleration are
//! neglected (rotor inertia is not in the README's parameter set).
//!
//! **Integration**: classical fourth-order Runge–Kutta with a fixed step (1 ms by default in
//! [`super::sim::SimConfig`]). The fastest mode is the motor lag (τ = 20 ms); RK4 is stable
//! for `h λ` up to about 2.8, so 1 ms is 50× inside the limit and its local error on the
//! rigid body is far below the noise levels of interest, while costing only 4 derivative
//! evaluations per step. The quaternion is integrated as four free components and
//! re-normalised after every step (the drift per step is O(h⁵), the normalisation keeps it
//! from accumulating). Inputs are held constant over a step (zero-order hold).
//!
//! **Ground contact** is a kinematic constraint applied after each step rather than a stiff
//! spring (a spring would force a much smaller step): the ground is the plane `z = ground_z`
//! (NED, so the vehicle is below ground when `z > ground_z`). When the vehicle reaches it the
//! position is projected back onto it and downward velocity is removed (a perfectly inelastic
//! landing gear). While the rotors cannot lift the vehicle (upward thrust component below the
//! weight) it rests: static friction holds the horizontal velocity at zero and the legs stop
//! any rotation, so body rates are zeroed and the attitude (whatever tilt the vehicle stands
//! at, as logged) is kept. Once the thrust exceeds the weight, the vertical acceleration is
//! upward and the vehicle lifts off by itself.

use super::mixer::Mixer;
use super::params::QuadrotorParams;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3, Vector4};

/// A rotor commanded to its lower limit stops once within this many rpm of it [rpm].
pub const STOP_BAND_RPM: f64 = 10.0;

/// Full state of the vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadState {
    /// Position of the centre of mass in world NED [m].
    pub position: Vector3<f64>,
    /// Velocity in world NED [m/s].
    pub velocity: Vector3<f64>,
    /// Attitude, body FRD → world NED.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity of the body in body FRD [rad/s].
    pub body_rates: Vector3<f64>,
    /// Rotor speeds [rpm], rotor order 1–4.
    pub rotor_rpm: Vector4<f64>,
}

impl QuadState {
    /// At rest at `position`, level with heading `yaw` [rad], rotors at `rpm` each.
    pub fn at_rest(position: Vector3<f64>, yaw: f64, rpm: f64) -> Self {
        QuadState {
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            body_rates: Vector3::zeros(),
            rotor_rpm: Vector4::repeat(rpm),
        }
    }
}

/// Inputs of the dynamics, held constant over one integration step.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicsInput {
    /// Commanded rotor speeds [rpm]; clamped to the rotor limits.
    pub rotor_cmd: Vector4<f64>,
    /// External force in world NED [N] (disturbance).
    pub force_ext: Vector3<f64>,
    /// External torque in body FRD [N m] (disturbance).
    pub torque_ext: Vector3<f64>,
}

impl DynamicsInput {
    /// Only a rotor command, no disturbance.
    pub fn rotors(rotor_cmd: Vector4<f64>) -> Self {
        DynamicsInput { rotor_cmd, force_ext: Vector3::zeros(), torque_ext: Vector3::zeros() }
    }
}

/// Time derivative of the state, with the quaternion derivative as a free 4-vector.
#[derive(Clone, Copy, Debug)]
struct Derivative {
    dp: Vector3<f64>,
    dv: Vector3<f64>,
    dq: Quaternion<f64>,
    dw: Vector3<f64>,
    drpm: Vector4<f64>,
}

/// State with the quaternion as a free 4-vector (the RK4 stages leave the unit sphere).
#[derive(Clone, Copy, Debug)]
struct RawState {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: Quaternion<f64>,
    w: Vector3<f64>,
    rpm: Vector4<f64>,
}

impl RawState {
    fn plus(&self, d: &Derivative, h: f64) -> RawState {
        RawState {
            p: self.p + d.dp * h,
            v: self.v + d.dv * h,
            q: self.q + d.dq * h,
            w: self.w + d.dw * h,
            rpm: self.rpm + d.drpm * h,
        }
    }
}

/// The quadrotor plant: parameters plus the rotor map.
#[derive(Clone, Debug)]
pub struct QuadrotorDynamics {
    params: QuadrotorParams,
    mixer: Mixer,
    inertia_inv: Matrix3<f64>,
    /// Ground plane height in NED [m] (`None`: no ground).
    ground_z: Option<f64>,
}

/// What happened at the ground during a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ContactInfo {
    /// The vehicle touched the ground plane during the step.
    pub in_contact: bool,
    /// The vehicle is resting on the ground (thrust below weight).
    pub resting: bool,
}

impl QuadrotorDynamics {
    /// A plant with the given parameters and ground plane (`None`: free space).
    pub fn new(params: QuadrotorParams, ground_z: Option<f64>) -> Self {
        let mixer = Mixer::new(&params);
        let inertia_inv = params.inertia.try_inverse().expect("inertia must be invertible");
        QuadrotorDynamics { params, mixer, inertia_inv, ground_z }
    }

    /// The physical parameters.
    pub fn params(&self) -> &QuadrotorParams {
        &self.params
    }

    /// The rotor map of this airframe.
    pub fn mixer(&self) -> &Mixer {
        &self.mixer
    }

    /// The ground plane (NED z), if any.
    pub fn ground_z(&self) -> Option<f64> {
        self.ground_z
    }

    /// State derivative for a (possibly non-normalised) quaternion.
    fn derivative(&self, x: &RawState, u: &DynamicsInput) -> Derivative {
        let p = &self.params;
        let q_unit = UnitQuaternion::from_quaternion(x.q);
        let rot = q_unit.to_rotation_matrix();
        // Rotors cannot spin backwards: thrust uses the clamped physical speed.
        let rpm = x.rpm.map(|r| r.max(0.0));
        let wrench = self.mixer.wrench(&rpm);
        let thrust_world = rot * Vector3::new(0.0, 0.0, -wrench.thrust);
        let v_body = rot.inverse() * x.v;
        let drag_world = rot * (-p.linear_drag.component_mul(&v_body));
        let dv = Vector3::new(0.0, 0.0, p.gravity) + (thrust_world + drag_world + u.force_ext) / p.mass;
        let jw = p.inertia * x.w;
        let dw = self.inertia_inv * (wrench.torque + u.torque_ext - x.w.cross(&jw));
        let omega = Quaternion::new(0.0, x.w.x, x.w.y, x.w.z);
        let dq = x.q * omega * 0.5;
        let cmd = u.rotor_cmd.map(|c| c.clamp(p.rpm_min, p.rpm_max));
        let drpm = (cmd - x.rpm) / p.motor_time_constant;
        Derivative { dp: x.v, dv, dq, dw, drpm }
    }

    /// Acceleration [m/s², world NED] at the given state and input (no ground force).
    pub fn acceleration(&self, x: &QuadState, u: &DynamicsInput) -> Vector3<f64> {
        self.derivative(&Self::raw(x), u).dv
    }

    /// Angular acceleration [rad/s², body] at the given state and input.
    pub fn angular_acceleration(&self, x: &QuadState, u: &DynamicsInput) -> Vector3<f64> {
        self.derivative(&Self::raw(x), u).dw
    }

    fn raw(x: &QuadState) -> RawState {
        RawState { p: x.position, v: x.velocity, q: *x.attitude.quaternion(), w: x.body_rates, rpm: x.rotor_rpm }
    }

    /// Advances `x` by one RK4 step of `h` seconds with the input held, then applies the
    /// quaternion normalisation, the rotor limits and the ground constraint.
    pub fn step(&self, x: &mut QuadState, u: &DynamicsInput, h: f64) -> ContactInfo {
        let x0 = Self::raw(x);
        let before = x.clone();
        let k1 = self.derivative(&x0, u);
        let k2 = self.derivative(&x0.plus(&k1, 0.5 * h), u);
        let k3 = self.derivative(&x0.plus(&k2, 0.5 * h), u);
        let k4 = self.derivative(&x0.plus(&k3, h), u);
        let sixth = h / 6.0;
        let comb = |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, d: Vector3<f64>| (a + (b + c) * 2.0 + d) * sixth;
        x.position += comb(k1.dp, k2.dp, k3.dp, k4.dp);
        x.velocity += comb(k1.dv, k2.dv, k3.dv, k4.dv);
        x.body_rates += comb(k1.dw, k2.dw, k3.dw, k4.dw);
        let dq = (k1.dq + (k2.dq + k3.dq) * 2.0 + k4.dq) * sixth;
        x.attitude = UnitQuaternion::from_quaternion(x0.q + dq);
        x.rotor_rpm += (k1.drpm + (k2.drpm + k3.drpm) * 2.0 + k4.drpm) * sixth;
        let p = &self.params;
        x.rotor_rpm = x.rotor_rpm.map(|r| r.clamp(p.rpm_min, p.rpm_max));
        // A first-order lag never reaches zero; a real rotor commanded to stop is stopped by
        // bearing friction once slow. Snap to the lower limit below STOP_BAND rpm above it.
        for i in 0..4 {
            if u.rotor_cmd[i] <= p.rpm_min && x.rotor_rpm[i] < p.rpm_min + STOP_BAND_RPM {
                x.rotor_rpm[i] = p.rpm_min;
            }
        }
        self.apply_ground(x, &before, u)
    }

    /// The kinematic ground constraint (see the module docs).
    fn apply_ground(&self, x: &mut QuadState, before: &QuadState, u: &DynamicsInput) -> ContactInfo {
        let Some(gz) = self.ground_z else {
            return ContactInfo::default();
        };
        if x.position.z < gz {
            return ContactInfo::default();
        }
        x.position.z = gz;
        if x.velocity.z > 0.0 {
            x.velocity.z = 0.0;
        }
        // Would the vehicle accelerate downward (into the ground) without the contact force?
        let a = self.acceleration(x, u);
        let resting = a.z >= 0.0;
        if resting {
            // Static friction and the legs: no sliding, no rotation. If the vehicle was already
            // standing here, it has not moved at all during the step.
            x.velocity = Vector3::zeros();
            x.body_rates = Vector3::zeros();
            if before.position.z >= gz {
                x.position = before.position;
                x.position.z = gz;
                x.attitude = before.attitude;
            }
        }
        ContactInfo { in_contact: true, resting }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_stays_normalised_under_spin() {
        let dynm = QuadrotorDynamics::new(QuadrotorParams::blackbird(), None);
        let mut x = QuadState::at_rest(Vector3::zeros(), 0.0, 0.0);
        x.body_rates = Vector3::new(3.0, -2.0, 5.0);
        for _ in 0..5000 {
            dynm.step(&mut x, &DynamicsInput::rotors(Vector4::zeros()), 1e-3);
        }
        assert!((x.attitude.quaternion().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rotor_lag_is_first_order() {
        let p = QuadrotorParams::blackbird();
        let dynm = QuadrotorDynamics::new(p.clone(), None);
        let mut x = QuadState::at_rest(Vector3::zeros(), 0.0, 0.0);
        let u = DynamicsInput::rotors(Vector4::repeat(10_000.0));
        let steps = (p.motor_time_constant / 1e-3).round() as usize;
        for _ in 0..steps {
            dynm.step(&mut x, &u, 1e-3);
        }
        // after one time constant: 1 − 1/e of the step
        let expect = 10_000.0 * (1.0 - (-1.0f64).exp());
        assert!((x.rotor_rpm[0] - expect).abs() < 1.0, "{} vs {expect}", x.rotor_rpm[0]);
    }

    #[test]
    fn rests_on_ground_then_lifts_off() {
        let p = QuadrotorParams::blackbird();
        let dynm = QuadrotorDynamics::new(p.clone(), Some(0.0));
        let mut x = QuadState::at_rest(Vector3::zeros(), 0.3, 0.0);
        // below hover: stays put
        let u = DynamicsInput::rotors(Vector4::repeat(0.9 * p.hover_rpm()));
        for _ in 0..1000 {
            let c = dynm.step(&mut x, &u, 1e-3);
            assert!(c.in_contact && c.resting);
        }
        assert_eq!(x.position, Vector3::zeros());
        assert_eq!(x.velocity, Vector3::zeros());
        // above hover: climbs (z decreases in NED)
        let u = DynamicsInput::rotors(Vector4::repeat(1.1 * p.hover_rpm()));
        for _ in 0..1000 {
            dynm.step(&mut x, &u, 1e-3);
        }
        assert!(x.position.z < -0.1, "z = {}", x.position.z);
    }
}
