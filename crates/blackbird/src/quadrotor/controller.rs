//! Cascaded tracking controller: position → velocity → acceleration/thrust vector →
//! attitude → body rates → torque → rotor speeds.
//!
//! The structure is the one of PX4's multicopter stack (and of Mellinger/Lee geometric
//! controllers at the thrust-vector stage), with every stage a small explicit function of its
//! inputs so that each can be tested alone:
//!
//! 1. **Position** (P): `v_sp = v_ff + K_p (p_sp − p)`, limited to the horizontal and vertical
//!    speed limits.
//! 2. **Velocity** (PI + feed-forward): `a_sp = a_ff + K_v (v_sp − v) + K_i ∫(v_sp − v)`.
//! 3. **Thrust vector**: the force the rotors must produce is `f = m (a_sp − g e_z)` (NED, so
//!    gravity is `+g e_z`). Its vertical part is limited to the usable thrust range, its
//!    horizontal part to the tilt limit and to what is left of the thrust budget (vertical
//!    first, as PX4 does: height is kept before horizontal tracking). The desired body z axis
//!    is `−f/|f|`; with the desired yaw it fixes the attitude setpoint. The collective thrust
//!    is the projection of `f` on the *current* thrust axis, which automatically reduces
//!    thrust while the attitude is still far from the setpoint.
//! 4. **Attitude** (P on the quaternion error, tilt-prioritised): yaw has a lower gain than
//!    roll/pitch, so the reduced (tilt-only) attitude error is corrected first and only a
//!    `K_yaw/K_rp` share of the yaw error is mixed in (PX4's `AttitudeControl`). Gives the
//!    body-rate setpoint, plus yaw-rate or body-rate feed-forward, limited per axis.
//! 5. **Rates** (PI): `τ = J (K_ω (ω_sp − ω) + K_iω ∫ …) + ω × J ω`; the last term cancels the
//!    gyroscopic coupling of the rigid body. A rotor-speed feed-forward, when given, supplies
//!    the torque feed-forward instead of the gyroscopic term (see [`PositionTarget::rotor_ff`]).
//! 6. **Mixer**: inverts the rotor geometry ([`super::mixer::Mixer`]) with desaturation and
//!    clamps the speeds to the rotor limits.
//!
//! **Anti-windup**: the velocity integrator is frozen while the thrust vector was limited
//! (tilt or thrust range) and the rate integrator while the mixer had to desaturate; both are
//! frozen on the ground (the contact holds the vehicle, so the errors there are not the
//! controller's to remove) and both are clamped in magnitude.
//!
//! Gains are chosen from the plant: the rate loop with the 20 ms motor lag is
//! `τ_m s² + s + K_ω`, damped ζ ≈ 0.75 at `K_ω = 22` rad/s; each outer loop is roughly 3×
//! slower than the loop inside it (attitude 7, velocity 3.2, position 1.0 rad/s), and the
//! position/velocity pair `s² + K_v s + K_v K_p` is damped ζ = ½√(K_v/K_p) ≈ 0.9.

use super::dynamics::QuadState;
use super::mixer::{Mixer, Wrench};
use super::params::QuadrotorParams;
use crate::frames::{wrap_pi, yaw_of};
use nalgebra::{UnitQuaternion, Vector3, Vector4};

/// A position/velocity/acceleration target in world NED, like MAVLink
/// `SET_POSITION_TARGET_LOCAL_NED`: each part may be absent (the message's type mask).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct PositionTarget {
    /// Position [m, NED]. Absent: velocity control only.
    pub position: Option<Vector3<f64>>,
    /// Velocity [m/s, NED]; feed-forward when a position is given, the setpoint otherwise.
    /// Absent: zero.
    pub velocity: Option<Vector3<f64>>,
    /// Acceleration feed-forward [m/s², NED]. Absent: zero.
    pub acceleration: Option<Vector3<f64>>,
    /// Heading [rad] (rotation about world z, from north towards east). Absent: keep the
    /// heading held so far (integrated with `yaw_rate` when that is given).
    pub yaw: Option<f64>,
    /// Yaw-rate [rad/s] about world z: feed-forward with `yaw`, the setpoint without it.
    pub yaw_rate: Option<f64>,
    /// Rotor-speed feed-forward [rpm] (e.g. planned rotor speeds, MAVLink
    /// `SET_ACTUATOR_CONTROL_TARGET`). Its body torque, from the rotor map, is added to the
    /// rate controller's output in place of the model's gyroscopic term, so that angular
    /// accelerations the plan contains are not left to feedback. Its collective thrust is not
    /// used: the thrust feed-forward comes from `acceleration`.
    pub rotor_ff: Option<Vector4<f64>>,
}

impl PositionTarget {
    /// Hold `position` with heading `yaw`.
    pub fn hold(position: Vector3<f64>, yaw: f64) -> Self {
        PositionTarget { position: Some(position), yaw: Some(yaw), ..Default::default() }
    }
}

/// An attitude + thrust target, like MAVLink `SET_ATTITUDE_TARGET`.
#[derive(Clone, Debug, PartialEq)]
pub struct AttitudeTarget {
    /// Desired attitude, body FRD → world NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body-rate feed-forward [rad/s, FRD]. Absent: zero.
    pub body_rates: Option<Vector3<f64>>,
    /// Collective thrust as a fraction of the largest collective thrust (all rotors at
    /// `rpm_max`), 0..1, as MAVLink's normalised thrust. The Blackbird hovers at ≈ 0.25.
    pub thrust: f64,
}

impl AttitudeTarget {
    /// A target with the collective thrust given in newtons.
    pub fn with_thrust_newtons(attitude: UnitQuaternion<f64>, thrust_n: f64, p: &QuadrotorParams) -> Self {
        AttitudeTarget { attitude, body_rates: None, thrust: thrust_n / p.max_thrust() }
    }
}

/// What the vehicle is asked to do.
#[derive(Clone, Debug, PartialEq)]
pub enum Setpoint {
    /// Track a position/velocity/acceleration target.
    Position(PositionTarget),
    /// Track an attitude and collective thrust.
    Attitude(AttitudeTarget),
    /// Command rotor speeds [rpm] directly, open loop (clamped to the limits). All zeros:
    /// motors off (disarmed).
    RotorSpeeds(Vector4<f64>),
}

impl Setpoint {
    /// Rotors stopped.
    pub fn motors_off() -> Self {
        Setpoint::RotorSpeeds(Vector4::zeros())
    }
}

/// Gains and limits of the cascade.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerGains {
    /// Position P gain [1/s] (x, y, z).
    pub pos_p: Vector3<f64>,
    /// Velocity P gain [1/s] (x, y, z).
    pub vel_p: Vector3<f64>,
    /// Velocity I gain [1/s²] (x, y, z).
    pub vel_i: Vector3<f64>,
    /// Largest acceleration the velocity integrator may contribute [m/s²].
    pub vel_i_limit: f64,
    /// Attitude P gain [1/s] (roll, pitch, yaw).
    pub att_p: Vector3<f64>,
    /// Rate P gain [1/s] (roll, pitch, yaw), multiplied by the inertia.
    pub rate_p: Vector3<f64>,
    /// Rate I gain [1/s²] (roll, pitch, yaw).
    pub rate_i: Vector3<f64>,
    /// Largest angular acceleration the rate integrator may contribute [rad/s²].
    pub rate_i_limit: f64,
    /// Horizontal speed limit [m/s].
    pub max_speed_xy: f64,
    /// Climb-rate limit [m/s].
    pub max_speed_up: f64,
    /// Descent-rate limit [m/s].
    pub max_speed_down: f64,
    /// Tilt limit of the thrust axis from vertical [rad].
    pub max_tilt: f64,
    /// Body-rate setpoint limits [rad/s] (roll, pitch, yaw).
    pub max_rates: Vector3<f64>,
    /// Share of the largest collective thrust the position loop may ask for, leaving the rest
    /// for attitude control.
    pub thrust_max_frac: f64,
    /// Smallest share of the weight the position loop asks for in flight, so that the rotors
    /// keep some attitude authority during fast descents.
    pub thrust_min_frac: f64,
}

impl Default for ControllerGains {
    fn default() -> Self {
        ControllerGains {
            pos_p: Vector3::new(1.0, 1.0, 1.2),
            vel_p: Vector3::new(3.2, 3.2, 4.0),
            vel_i: Vector3::new(0.4, 0.4, 1.0),
            vel_i_limit: 3.0,
            att_p: Vector3::new(7.0, 7.0, 3.0),
            rate_p: Vector3::new(22.0, 22.0, 12.0),
            rate_i: Vector3::new(10.0, 10.0, 5.0),
            rate_i_limit: 20.0,
            max_speed_xy: 6.0,
            max_speed_up: 3.0,
            max_speed_down: 1.5,
            max_tilt: 40f64.to_radians(),
            max_rates: Vector3::new(6.0, 6.0, 3.0),
            thrust_max_frac: 0.85,
            thrust_min_frac: 0.1,
        }
    }
}

/// Everything the controller computed in one update, for logging and telemetry.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlOutput {
    /// Rotor-speed command [rpm], within the limits.
    pub rotor_cmd: Vector4<f64>,
    /// The wrench requested from the mixer (before desaturation).
    pub wrench: Wrench,
    /// Attitude setpoint (the current attitude in rotor-speed mode).
    pub attitude_sp: UnitQuaternion<f64>,
    /// Body-rate setpoint [rad/s].
    pub rate_sp: Vector3<f64>,
    /// The mixer had to desaturate.
    pub mixer_saturated: bool,
    /// The thrust vector was limited (tilt or thrust range).
    pub thrust_limited: bool,
}

/// The cascaded controller with its integrator state.
#[derive(Clone, Debug)]
pub struct Controller {
    params: QuadrotorParams,
    mixer: Mixer,
    gains: ControllerGains,
    vel_int: Vector3<f64>,
    rate_int: Vector3<f64>,
    yaw_hold: f64,
    mixer_saturated: bool,
    thrust_limited: bool,
}

impl Controller {
    /// A controller for the given airframe, integrators at zero and yaw hold at 0.
    pub fn new(params: QuadrotorParams, gains: ControllerGains) -> Self {
        let mixer = Mixer::new(&params);
        Controller {
            params,
            mixer,
            gains,
            vel_int: Vector3::zeros(),
            rate_int: Vector3::zeros(),
            yaw_hold: 0.0,
            mixer_saturated: false,
            thrust_limited: false,
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> &ControllerGains {
        &self.gains
    }

    /// The heading it holds [rad]: the last commanded one, or the one it found at reset.
    pub fn yaw_hold(&self) -> f64 {
        self.yaw_hold
    }

    /// Clears the integrators and holds the current heading.
    pub fn reset(&mut self, state: &QuadState) {
        self.vel_int = Vector3::zeros();
        self.rate_int = Vector3::zeros();
        self.yaw_hold = yaw_of(&state.attitude);
        self.mixer_saturated = false;
        self.thrust_limited = false;
    }

    /// One controller update of period `dt` [s]. `on_ground` comes from the contact model
    /// (a land detector on a real vehicle) and freezes the integrators.
    pub fn update(&mut self, state: &QuadState, sp: &Setpoint, on_ground: bool, dt: f64) -> ControlOutput {
        match sp {
            Setpoint::RotorSpeeds(rpm) => {
                let p = &self.params;
                let cmd = rpm.map(|r| r.clamp(p.rpm_min, p.rpm_max));
                self.reset(state);
                ControlOutput {
                    rotor_cmd: cmd,
                    wrench: self.mixer.wrench(&cmd),
                    attitude_sp: state.attitude,
                    rate_sp: state.body_rates,
                    mixer_saturated: false,
                    thrust_limited: false,
                }
            }
            Setpoint::Attitude(t) => {
                self.thrust_limited = false;
                self.yaw_hold = yaw_of(&t.attitude);
                let thrust = t.thrust.clamp(0.0, 1.0) * self.params.max_thrust();
                let ff = t.body_rates.unwrap_or_else(Vector3::zeros);
                let rate_sp = self.attitude_stage(&state.attitude, &t.attitude, &ff);
                self.finish(state, t.attitude, rate_sp, thrust, None, on_ground, dt)
            }
            Setpoint::Position(t) => {
                let acc_sp = self.position_velocity_stage(state, t, on_ground, dt);
                let (f, limited) = self.thrust_vector(&acc_sp);
                self.thrust_limited = limited;
                if let Some(y) = t.yaw {
                    self.yaw_hold = y;
                } else if let Some(r) = t.yaw_rate {
                    self.yaw_hold = wrap_pi(self.yaw_hold + r * dt);
                }
                let q_sp = attitude_from_thrust_vector(&f, self.yaw_hold);
                // Collective thrust: projection of f on the current thrust axis (−body z).
                let thrust_axis = state.attitude * Vector3::new(0.0, 0.0, -1.0);
                let t_min = self.gains.thrust_min_frac * self.params.weight();
                let thrust = if on_ground { f.dot(&thrust_axis).max(0.0) } else { f.dot(&thrust_axis).max(t_min) };
                // Yaw-rate feed-forward about world z, expressed in the body frame.
                let yaw_ff = match (t.yaw, t.yaw_rate) {
                    (Some(_), Some(r)) | (None, Some(r)) => state.attitude.inverse() * Vector3::new(0.0, 0.0, r),
                    _ => Vector3::zeros(),
                };
                let rate_sp = self.attitude_stage(&state.attitude, &q_sp, &yaw_ff);
                let tau_ff = t.rotor_ff.map(|rpm| self.mixer.wrench(&rpm).torque);
                self.finish(state, q_sp, rate_sp, thrust, tau_ff, on_ground, dt)
            }
        }
    }

    /// Stages 1–2: position and velocity loops; returns the acceleration setpoint [m/s², NED].
    fn position_velocity_stage(&mut self, s: &QuadState, t: &PositionTarget, on_ground: bool, dt: f64) -> Vector3<f64> {
        let g = &self.gains;
        let v_ff = t.velocity.unwrap_or_else(Vector3::zeros);
        let mut v_sp = match t.position {
            Some(p_sp) => v_ff + g.pos_p.component_mul(&(p_sp - s.position)),
            None => v_ff,
        };
        let h = (v_sp.x * v_sp.x + v_sp.y * v_sp.y).sqrt();
        if h > g.max_speed_xy {
            let k = g.max_speed_xy / h;
            v_sp.x *= k;
            v_sp.y *= k;
        }
        v_sp.z = v_sp.z.clamp(-g.max_speed_up, g.max_speed_down);
        let e_v = v_sp - s.velocity;
        if !on_ground && !self.thrust_limited {
            self.vel_int += g.vel_i.component_mul(&e_v) * dt;
            let n = self.vel_int.norm();
            if n > g.vel_i_limit {
                self.vel_int *= g.vel_i_limit / n;
            }
        }
        let a_ff = t.acceleration.unwrap_or_else(Vector3::zeros);
        a_ff + g.vel_p.component_mul(&e_v) + self.vel_int
    }

    /// Stage 3: the rotor force vector `f = m (a_sp − g e_z)` [N, NED], limited; returns it and
    /// whether a limit was active.
    pub fn thrust_vector(&self, acc_sp: &Vector3<f64>) -> (Vector3<f64>, bool) {
        let p = &self.params;
        let g = &self.gains;
        let mut f = (acc_sp - Vector3::new(0.0, 0.0, p.gravity)) * p.mass;
        let t_max = g.thrust_max_frac * p.max_thrust();
        let t_min = g.thrust_min_frac * p.weight();
        let mut limited = false;
        // Vertical first: f.z is negative (upward) in NED.
        let fz = f.z.clamp(-t_max, -t_min);
        if fz != f.z {
            limited = true;
            f.z = fz;
        }
        let fxy_max = (fz.abs() * g.max_tilt.tan()).min((t_max * t_max - fz * fz).max(0.0).sqrt());
        let fxy = (f.x * f.x + f.y * f.y).sqrt();
        if fxy > fxy_max {
            limited = true;
            let k = fxy_max / fxy;
            f.x *= k;
            f.y *= k;
        }
        (f, limited)
    }

    /// Stage 4: body-rate setpoint from the attitude error, tilt-prioritised, plus a body-rate
    /// feed-forward, limited per axis.
    pub fn attitude_stage(
        &self,
        q: &UnitQuaternion<f64>,
        q_sp: &UnitQuaternion<f64>,
        rate_ff: &Vector3<f64>,
    ) -> Vector3<f64> {
        let k = &self.gains.att_p;
        // Reduced attitude: the smallest rotation taking the current thrust axis to the
        // desired one, applied to the current attitude (corrects tilt only).
        let e_z = q * Vector3::z();
        let e_z_sp = q_sp * Vector3::z();
        let tilt = UnitQuaternion::rotation_between(&e_z, &e_z_sp)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&(q * Vector3::x_axis()), std::f64::consts::PI));
        let q_red = tilt * q;
        // Remaining yaw rotation (about the desired body z), mixed in at the yaw/tilt gain ratio.
        let mut q_mix = q_red.inverse() * q_sp;
        if q_mix.w < 0.0 {
            q_mix = UnitQuaternion::new_unchecked(-q_mix.into_inner());
        }
        let yaw_weight = if k.x > 0.0 { (k.z / k.x).clamp(0.0, 1.0) } else { 1.0 };
        let q_sp_mixed = q_red * q_mix.powf(yaw_weight);
        let mut q_err = q.inverse() * q_sp_mixed;
        if q_err.w < 0.0 {
            q_err = UnitQuaternion::new_unchecked(-q_err.into_inner());
        }
        // Small-angle: 2·vec(q_err) is the rotation vector of the error. Roll/pitch gain on all
        // axes of the mixed error: the yaw share was already scaled by the weight.
        let e = q_err.imag() * 2.0;
        let mut w = Vector3::new(k.x * e.x, k.y * e.y, k.x * e.z) + rate_ff;
        let m = &self.gains.max_rates;
        for i in 0..3 {
            w[i] = w[i].clamp(-m[i], m[i]);
        }
        w
    }

    /// Stages 5–6: rate loop, mixer, and the integrator bookkeeping.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        s: &QuadState,
        attitude_sp: UnitQuaternion<f64>,
        rate_sp: Vector3<f64>,
        thrust: f64,
        torque_ff: Option<Vector3<f64>>,
        on_ground: bool,
        dt: f64,
    ) -> ControlOutput {
        let g = &self.gains;
        let e_w = rate_sp - s.body_rates;
        if !on_ground && !self.mixer_saturated {
            self.rate_int += g.rate_i.component_mul(&e_w) * dt;
            let n = self.rate_int.norm();
            if n > g.rate_i_limit {
                self.rate_int *= g.rate_i_limit / n;
            }
        }
        let j = &self.params.inertia;
        let ang_acc = g.rate_p.component_mul(&e_w) + self.rate_int;
        let ff = torque_ff.unwrap_or_else(|| s.body_rates.cross(&(j * s.body_rates)));
        let torque = j * ang_acc + ff;
        let wrench = Wrench { thrust, torque };
        let mix = self.mixer.mix(&wrench);
        self.mixer_saturated = mix.saturated;
        ControlOutput {
            rotor_cmd: mix.rpm,
            wrench,
            attitude_sp,
            rate_sp,
            mixer_saturated: mix.saturated,
            thrust_limited: self.thrust_limited,
        }
    }
}

/// Attitude whose body z axis is along `−f` (thrust along `f`) and whose heading is `yaw`.
///
/// The body x axis is the projection of the heading direction `(cos ψ, sin ψ, 0)` onto the
/// plane normal to body z: `y_b = z_b × x_c / |…|`, `x_b = y_b × z_b`. Degenerate only when the
/// thrust is horizontal along the heading, which the tilt limit excludes.
pub fn attitude_from_thrust_vector(f: &Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
    let n = f.norm();
    let z_b = if n > 1e-9 { -f / n } else { Vector3::z() };
    let x_c = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let mut y_b = z_b.cross(&x_c);
    if y_b.norm() < 1e-6 {
        y_b = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    }
    let y_b = y_b.normalize();
    let x_b = y_b.cross(&z_b);
    let r = nalgebra::Matrix3::from_columns(&[x_b, y_b, z_b]);
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_thrust_gives_level_attitude_with_yaw() {
        let q = attitude_from_thrust_vector(&Vector3::new(0.0, 0.0, -9.0), 0.7);
        let expect = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7);
        assert!(q.angle_to(&expect) < 1e-12);
        assert!((yaw_of(&q) - 0.7).abs() < 1e-12);
    }

    #[test]
    fn forward_acceleration_pitches_nose_down() {
        // accelerating north (+x) with yaw 0 needs a nose-down pitch (negative FRD pitch)
        let f = Vector3::new(3.0, 0.0, -9.0);
        let q = attitude_from_thrust_vector(&f, 0.0);
        let (roll, pitch, _) = q.euler_angles();
        assert!(pitch < -0.2 && roll.abs() < 1e-12, "pitch {pitch}");
        // accelerating east (+y) needs a right roll (positive)
        let q = attitude_from_thrust_vector(&Vector3::new(0.0, 3.0, -9.0), 0.0);
        let (roll, _, _) = q.euler_angles();
        assert!(roll > 0.2, "roll {roll}");
    }

    #[test]
    fn thrust_vector_limits_tilt_and_range() {
        let c = Controller::new(QuadrotorParams::blackbird(), ControllerGains::default());
        let (f, lim) = c.thrust_vector(&Vector3::new(50.0, 0.0, 0.0));
        assert!(lim);
        let tilt = (f.x.hypot(f.y)).atan2(-f.z);
        assert!((tilt - c.gains.max_tilt).abs() < 1e-9, "tilt {tilt}");
        let (f, lim) = c.thrust_vector(&Vector3::new(0.0, 0.0, 0.0));
        assert!(!lim && (f.z + 0.915 * 9.81).abs() < 1e-12);
    }

    #[test]
    fn rotor_feed_forward_adds_its_torque() {
        let p = QuadrotorParams::blackbird();
        let mut c = Controller::new(p.clone(), ControllerGains::default());
        let s = QuadState::at_rest(Vector3::new(0.0, 0.0, -1.0), 0.0, p.hover_rpm());
        c.reset(&s);
        let hold = PositionTarget::hold(s.position, 0.0);
        let plain = c.update(&s, &Setpoint::Position(hold.clone()), false, 2e-3);
        let h = p.hover_rpm();
        let ff = Vector4::new(h + 200.0, h - 200.0, h - 200.0, h + 200.0);
        let with_ff = c.update(&s, &Setpoint::Position(PositionTarget { rotor_ff: Some(ff), ..hold }), false, 2e-3);
        let tau_ff = Mixer::new(&p).wrench(&ff).torque;
        assert!(tau_ff.x > 0.0);
        assert!((with_ff.wrench.torque - plain.wrench.torque - tau_ff).norm() < 1e-12);
        assert!((with_ff.wrench.thrust - plain.wrench.thrust).abs() < 1e-12);
    }
}
