//! Physical parameters of the MIT Blackbird quadrotor.
//!
//! Every value comes from the "Vehicle parameters" table of `../shared/blackbird/README.md`,
//! which collects what the dataset authors and third-party users published and what the
//! logged flights support. The doc comment of each field repeats its source and the
//! confidence the README gives it, so that nobody mistakes a guess for a measurement.
//!
//! Conventions (the same as the Blackbird `groundTruthPoses.csv`):
//! - world frame **NED** (x north, y east, z down), gravity `+g` along world z;
//! - body frame **FRD** (x forward, y right, z down);
//! - attitude quaternion **body → world**, stored `(w, x, y, z)`;
//! - rotor speeds in rev/min (rpm), thrust `T_i = C_T · rpm_i²` along body `−z`.

use nalgebra::{Matrix3, Vector2, Vector3};

/// Spin direction of a rotor **seen from above** (looking down along body `+z`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Spin {
    /// Clockwise seen from above: the rotor's angular velocity points along body `+z`
    /// (down), so the drag reaction torque on the airframe is along body `−z`.
    Clockwise,
    /// Counter-clockwise seen from above: reaction torque along body `+z`.
    CounterClockwise,
}

impl Spin {
    /// Sign of the yaw (body z) reaction torque this rotor puts on the airframe.
    ///
    /// The motor drives the rotor against aerodynamic drag; the equal and opposite torque
    /// acts on the frame, i.e. opposite to the rotor's spin vector. A CW rotor spins about
    /// `+z_FRD` (right-hand rule, z pointing away from an observer above), so it pushes
    /// the frame about `−z_FRD`.
    pub fn yaw_torque_sign(self) -> f64 {
        match self {
            Spin::Clockwise => -1.0,
            Spin::CounterClockwise => 1.0,
        }
    }
}

/// Physical parameters of a quadrotor with four identical fixed-pitch rotors.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadrotorParams {
    /// Total mass [kg].
    /// Blackbird: 0.915 kg, from LIMO (`MASS=0.915`), VIMO (`2.03e-8/0.915`) and a
    /// third-party analysis script. Confidence: high.
    pub mass: f64,
    /// Inertia tensor about the centre of mass in body FRD [kg m²].
    /// Blackbird: diag(4.9e-3, 4.9e-3, 6.9e-3), the FlightGoggles default
    /// (pyFlightGoggles `multicopterDynamicsSim.yaml`); a rough regression on the logs gives
    /// Ixx ≈ 6.8e-3, Iyy ≈ 1.1e-2. Confidence: medium–low.
    pub inertia: Matrix3<f64>,
    /// Rotor hub positions in body FRD (x forward, y right) [m], in rotor order 1–4.
    /// Blackbird: a square X with "adjacent motors 18 cm apart" (paper, quoted by a
    /// third-party script), so (±0.09, ±0.09) m, 0.127 m from the CoM. Rotor order
    /// 1 = front-left, 2 = front-right, 3 = rear-right, 4 = rear-left (third-party
    /// docstring and Blackbird issue #26; a regression agrees). Confidence: medium.
    /// Rotors are assumed to lie in the CoM's plane (no z offset).
    pub rotor_positions: [Vector2<f64>; 4],
    /// Spin direction of each rotor seen from above, rotor order 1–4.
    /// Blackbird: 1 and 3 CW, 2 and 4 CCW, inferred from a yaw regression only; nothing
    /// published. Confidence: low–medium.
    pub rotor_spin: [Spin; 4],
    /// Thrust coefficient `C_T` with `T = C_T · rpm²` [N/rpm²].
    /// Blackbird: 2.03e-8 is the *effective* value used by LIMO/VIMO (adjusted for exact hover
    /// compensation); a fit on the clover 5 m/s flight gives 2.06e-8 and the README's check
    /// puts it within about 2 % of the thrust the mocap accelerations require. The dataset
    /// authors' published value is 2.27e-8 (uzh-rpg/vimo issue #4), which over-predicts
    /// thrust by ~10 % on the logs.
    pub thrust_coeff: f64,
    /// Drag-torque coefficient `C_Q` with `Q = C_Q · rpm²` [N m/rpm²].
    /// Blackbird: ≈ 1.5–2.1e-10 from a yaw regression assuming Izz = 4.9–6.9e-3
    /// (κ = C_Q/C_T ≈ 0.007–0.010 m); 2e-10 used here. FlightGoggles' 2.85e-9 N m/rpm² does
    /// not fit the data. Confidence: low.
    pub torque_coeff: f64,
    /// First-order motor time constant [s]: `d rpm/dt = (rpm_cmd − rpm) / τ`.
    /// Blackbird: not published; FlightGoggles default 0.02 s (rotor inertia 6.62e-6).
    /// Confidence: low.
    pub motor_time_constant: f64,
    /// Lowest rotor speed [rpm]. Blackbird: not published; 0 (rotors stopped).
    pub rpm_min: f64,
    /// Highest rotor speed [rpm]. Blackbird: not published; FlightGoggles max 2200 rad/s =
    /// 21.0k rpm. The clover 5 m/s flight uses 1.3k–15.3k in flight (1–99 % = 7.5k–14.3k).
    pub rpm_max: f64,
    /// Gravitational acceleration [m/s²], along world `+z` (NED). The README's checks use 9.81.
    pub gravity: f64,
    /// Linear rotor-drag coefficients in body FRD [N/(m/s)]: `F_drag = −diag(d) · v_body`.
    /// Not in the README's set-up (which has no drag); default zero. The README notes that the
    /// thrust axis is a median 6° off the specific force at 5 m/s, which such a drag would
    /// explain; it is left at zero so the physics matches the README's simulator set-up.
    pub linear_drag: Vector3<f64>,
}

impl QuadrotorParams {
    /// The Blackbird set-up of the README ("A simulator set-up that fits these logs").
    pub fn blackbird() -> Self {
        let a = 0.09;
        QuadrotorParams {
            mass: 0.915,
            inertia: Matrix3::from_diagonal(&Vector3::new(4.9e-3, 4.9e-3, 6.9e-3)),
            rotor_positions: [
                Vector2::new(a, -a),  // 1 front-left
                Vector2::new(a, a),   // 2 front-right
                Vector2::new(-a, a),  // 3 rear-right
                Vector2::new(-a, -a), // 4 rear-left
            ],
            rotor_spin: [Spin::Clockwise, Spin::CounterClockwise, Spin::Clockwise, Spin::CounterClockwise],
            thrust_coeff: 2.03e-8,
            torque_coeff: 2e-10,
            motor_time_constant: 0.02,
            rpm_min: 0.0,
            rpm_max: 21_000.0,
            gravity: 9.81,
            linear_drag: Vector3::zeros(),
        }
    }

    /// Weight `m g` [N].
    pub fn weight(&self) -> f64 {
        self.mass * self.gravity
    }

    /// Rotor speed at which four equal rotors carry the weight [rpm]:
    /// `4 C_T rpm² = m g`. About 10.5k rpm for the Blackbird.
    pub fn hover_rpm(&self) -> f64 {
        (self.weight() / (4.0 * self.thrust_coeff)).sqrt()
    }

    /// Largest collective thrust, all rotors at `rpm_max` [N].
    pub fn max_thrust(&self) -> f64 {
        4.0 * self.thrust_coeff * self.rpm_max * self.rpm_max
    }
}

impl Default for QuadrotorParams {
    fn default() -> Self {
        Self::blackbird()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blackbird_hover_rpm_is_about_10_5k() {
        let p = QuadrotorParams::blackbird();
        let h = p.hover_rpm();
        assert!((h - 10_514.0).abs() < 5.0, "hover rpm {h}");
        // thrust-to-weight ratio at full speed ≈ 4
        let tw = p.max_thrust() / p.weight();
        assert!(tw > 3.9 && tw < 4.1, "T/W {tw}");
    }

    #[test]
    fn spin_signs() {
        assert_eq!(Spin::Clockwise.yaw_torque_sign(), -1.0);
        assert_eq!(Spin::CounterClockwise.yaw_torque_sign(), 1.0);
    }
}
