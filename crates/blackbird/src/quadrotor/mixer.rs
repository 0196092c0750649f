//! The rotor map ("mixer"): between squared rotor speeds and the body wrench.
//!
//! For a fixed-pitch rotor at body position `(x_i, y_i, 0)` with thrust `T_i = C_T s_i`
//! (`s_i = rpm_i²`) along body `−z`, the moment is `r × F = (x_i, y_i, 0) × (0, 0, −T_i)
//! = (−y_i T_i, x_i T_i, 0)`, and the drag reaction adds `σ_i C_Q s_i` about body z with
//! `σ_i = ±1` from the spin direction. Hence the linear map
//!
//! ```text
//! [T ]   [  C_T      C_T      C_T      C_T   ] [s_1]
//! [τx] = [ −y_1 C_T −y_2 C_T −y_3 C_T −y_4 C_T ] [s_2]
//! [τy]   [  x_1 C_T  x_2 C_T  x_3 C_T  x_4 C_T ] [s_3]
//! [τz]   [  σ_1 C_Q  σ_2 C_Q  σ_3 C_Q  σ_4 C_Q ] [s_4]
//! ```
//!
//! For the Blackbird (1 FL, 2 FR, 3 RR, 4 RL): roll `τx ∝ +(1,4) −(2,3)` (the left rotors
//! lift the left side: right wing down, positive FRD roll), pitch `τy ∝ +(1,2) −(3,4)`
//! (front rotors raise the nose), yaw `τz ∝ −(1,3) +(2,4)` (CW rotors 1 and 3 push the frame
//! about −z). This agrees with the regression quoted in the README.
//!
//! The map is invertible for any non-degenerate X or + layout, so the mixer solves for `s`
//! exactly when the result is inside the rotor limits and otherwise desaturates with the usual
//! priority (roll/pitch first, then collective thrust, then yaw), as PX4 does without air-mode.

use super::params::QuadrotorParams;
use nalgebra::{Matrix4, Vector3, Vector4};

/// A body wrench: collective thrust (along body −z) and body torque.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wrench {
    /// Collective thrust [N], positive upward along body −z.
    pub thrust: f64,
    /// Torque about the body FRD axes [N m].
    pub torque: Vector3<f64>,
}

impl Wrench {
    fn to_vector(self) -> Vector4<f64> {
        Vector4::new(self.thrust, self.torque.x, self.torque.y, self.torque.z)
    }
    fn from_vector(v: Vector4<f64>) -> Self {
        Wrench { thrust: v[0], torque: Vector3::new(v[1], v[2], v[3]) }
    }
}

/// Result of mixing: rotor speeds and whether the request had to be changed to fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MixOutput {
    /// Rotor speeds [rpm], rotor order 1–4, inside the limits.
    pub rpm: Vector4<f64>,
    /// True when the requested wrench was not reachable within the rotor limits and some part
    /// of it (yaw, collective thrust or roll/pitch) was reduced. Used for anti-windup.
    pub saturated: bool,
}

/// Forward and inverse rotor map of one airframe.
#[derive(Clone, Debug)]
pub struct Mixer {
    /// Wrench = `allocation` · rpm².
    allocation: Matrix4<f64>,
    /// rpm² = `inverse` · wrench.
    inverse: Matrix4<f64>,
    s_min: f64,
    s_max: f64,
}

impl Mixer {
    /// Builds the map from the rotor geometry, spin directions and coefficients.
    ///
    /// # Panics
    /// If the geometry is degenerate (allocation matrix not invertible), which cannot happen
    /// for a quadrotor whose rotors are not collinear and whose spins are balanced.
    pub fn new(p: &QuadrotorParams) -> Self {
        let mut a = Matrix4::zeros();
        for i in 0..4 {
            let r = p.rotor_positions[i];
            a[(0, i)] = p.thrust_coeff;
            a[(1, i)] = -r.y * p.thrust_coeff;
            a[(2, i)] = r.x * p.thrust_coeff;
            a[(3, i)] = p.rotor_spin[i].yaw_torque_sign() * p.torque_coeff;
        }
        let inverse = a.try_inverse().expect("degenerate rotor geometry: allocation not invertible");
        Mixer { allocation: a, inverse, s_min: p.rpm_min.max(0.0).powi(2), s_max: p.rpm_max.powi(2) }
    }

    /// The allocation matrix (wrench = A · rpm²).
    pub fn allocation(&self) -> &Matrix4<f64> {
        &self.allocation
    }

    /// Wrench produced by the given rotor speeds [rpm] (thrust ∝ rpm², sign of rpm ignored:
    /// fixed-pitch rotors do not reverse here).
    pub fn wrench(&self, rpm: &Vector4<f64>) -> Wrench {
        let s = rpm.map(|w| w * w);
        Wrench::from_vector(self.allocation * s)
    }

    /// Squared rotor speeds that produce exactly `w`, without limits (may be negative).
    pub fn unmix_unlimited(&self, w: &Wrench) -> Vector4<f64> {
        self.inverse * w.to_vector()
    }

    /// Rotor speeds [rpm] for the wrench `w`, desaturated to the rotor limits.
    ///
    /// Priority, highest first: roll/pitch torque, collective thrust, yaw torque.
    /// 1. Solve for the thrust + roll/pitch part. If its spread of rpm² does not fit between
    ///    the limits, scale the roll/pitch part down about the (clamped) mean.
    /// 2. Shift the collective (all rotors equally in rpm², which changes thrust only) as
    ///    little as needed to fit: thrust gives way to roll/pitch only.
    /// 3. Add the largest fraction of the yaw part that fits without moving the collective.
    ///    Yaw authority of a quadrotor is small (drag torque, C_Q/C_T ≈ 1 cm), so large yaw
    ///    requests are the usual cause of saturation; letting them change the thrust would
    ///    make the vehicle climb or sink while turning.
    pub fn mix(&self, w: &Wrench) -> MixOutput {
        let full = self.unmix_unlimited(w);
        if full.iter().all(|&s| s >= self.s_min && s <= self.s_max) {
            return MixOutput { rpm: full.map(f64::sqrt), saturated: false };
        }
        let span_limit = self.s_max - self.s_min;
        let base =
            self.unmix_unlimited(&Wrench { thrust: w.thrust, torque: Vector3::new(w.torque.x, w.torque.y, 0.0) });
        let yaw = self.unmix_unlimited(&Wrench { thrust: 0.0, torque: Vector3::new(0.0, 0.0, w.torque.z) });

        // Step 1: roll/pitch must fit in the spread; otherwise scale them down.
        let mut s = base;
        let spread = |v: &Vector4<f64>| v.max() - v.min();
        if spread(&s) > span_limit {
            let mean = s.mean().clamp(self.s_min, self.s_max);
            let diff = s.add_scalar(-s.mean());
            let k = span_limit / spread(&diff);
            s = diff * k;
            s.add_scalar_mut(mean);
        }
        s = self.shift_into_limits(s);

        // Step 3: the largest fraction of yaw that fits without moving the collective (each
        // bound is linear in the fraction, so this is a closed-form minimum over the rotors).
        let mut k: f64 = 1.0;
        for i in 0..4 {
            if yaw[i] > 0.0 {
                k = k.min((self.s_max - s[i]) / yaw[i]);
            } else if yaw[i] < 0.0 {
                k = k.min((self.s_min - s[i]) / yaw[i]);
            }
        }
        let s = (s + yaw * k.max(0.0)).map(|v| v.clamp(self.s_min, self.s_max));
        MixOutput { rpm: s.map(f64::sqrt), saturated: true }
    }

    /// Shifts all entries by the same amount (closest to zero shift) to fit the limits, if the
    /// spread allows; otherwise centres them in the range.
    fn shift_into_limits(&self, s: Vector4<f64>) -> Vector4<f64> {
        let lo = self.s_min - s.min(); // smallest allowed shift
        let hi = self.s_max - s.max(); // largest allowed shift
        let d = if lo <= hi { 0.0f64.clamp(lo, hi) } else { 0.5 * (lo + hi) };
        s.add_scalar(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signs_follow_the_readme_regression() {
        let p = QuadrotorParams::blackbird();
        let m = Mixer::new(&p);
        let h = p.hover_rpm();
        let base = m.wrench(&Vector4::repeat(h));
        assert!((base.thrust - p.weight()).abs() < 1e-9);
        assert!(base.torque.norm() < 1e-12);
        let d = 200.0;
        // roll: +(1,4) −(2,3) gives positive roll torque (right wing down)
        let w = m.wrench(&Vector4::new(h + d, h - d, h - d, h + d));
        assert!(w.torque.x > 0.0 && w.torque.y.abs() < 1e-9 && w.torque.z.abs() < 1e-9);
        // pitch: +(1,2) −(3,4) gives positive pitch torque (nose up)
        let w = m.wrench(&Vector4::new(h + d, h + d, h - d, h - d));
        assert!(w.torque.y > 0.0 && w.torque.x.abs() < 1e-9 && w.torque.z.abs() < 1e-9);
        // yaw: CCW rotors 2 and 4 faster gives +z torque (nose right)
        let w = m.wrench(&Vector4::new(h - d, h + d, h - d, h + d));
        assert!(w.torque.z > 0.0 && w.torque.x.abs() < 1e-9 && w.torque.y.abs() < 1e-9);
    }

    #[test]
    fn saturation_keeps_roll_and_pitch() {
        let p = QuadrotorParams::blackbird();
        let m = Mixer::new(&p);
        // very large yaw request at hover: roll/pitch zero and thrust kept, yaw reduced
        let req = Wrench { thrust: p.weight(), torque: Vector3::new(0.05, 0.0, 1.0) };
        let out = m.mix(&req);
        assert!(out.saturated);
        let got = m.wrench(&out.rpm);
        assert!((got.torque.x - 0.05).abs() < 1e-6, "{got:?}");
        assert!(got.torque.y.abs() < 1e-9);
        assert!(got.torque.z > 0.0 && got.torque.z < 1.0);
        assert!(out.rpm.iter().all(|&r| (0.0..=p.rpm_max + 1e-9).contains(&r)));
        // more thrust than the rotors can give: clamps, keeps the torque exactly
        let req = Wrench { thrust: 2.0 * p.max_thrust(), torque: Vector3::new(0.0, 0.02, 0.0) };
        let out = m.mix(&req);
        let got = m.wrench(&out.rpm);
        assert!(out.saturated && (got.torque.y - 0.02).abs() < 1e-6);
        assert!(got.thrust < p.max_thrust() + 1e-9);
    }
}
