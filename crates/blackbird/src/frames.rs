//! Frames and rotations, in one place for the whole project.
//!
//! Conventions: positions and velocities are NED (x north, y east, z down); the body frame is
//! FRD (forward, right, down); quaternions are `[w, x, y, z]`, the attitude of the body frame
//! relative to NED, so they rotate body vectors into NED. Euler angles are `[roll, pitch,
//! yaw]` in the aerospace Z-Y-X order that MAVLink's ATTITUDE uses. The plain-array helpers
//! serve the log formats; [`yaw_of`] serves the plant, which works in nalgebra types.

use nalgebra::{UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// Hamilton product `a ⊗ b` of `[w, x, y, z]` quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Conjugate (the inverse of a unit quaternion).
pub fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Rotates `v` by the unit quaternion `q` (for a body->NED quaternion: body vector -> NED).
pub fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(quat_mul(q, [0.0, v[0], v[1], v[2]]), quat_conj(q));
    [p[1], p[2], p[3]]
}

/// Expresses a NED vector in the body frame, given the body->NED attitude `q`.
pub fn ned_to_body(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    quat_rotate(quat_conj(q), v)
}

/// Euler angles `[roll, pitch, yaw]` (radians, aerospace Z-Y-X order, as MAVLink ATTITUDE
/// uses) of a body->NED quaternion.
pub fn quat_to_euler(q: [f64; 4]) -> [f64; 3] {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|c| c / n);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// IMU frame -> body FRD frame: the IMU is the body turned +90 deg about z, so
/// `v_body = [[0,-1,0],[1,0,0],[0,0,1]] v_imu`.
pub fn imu_to_body(v: [f64; 3]) -> [f64; 3] {
    [-v[1], v[0], v[2]]
}

/// Body FRD frame -> IMU frame (inverse of [`imu_to_body`]).
pub fn body_to_imu(v: [f64; 3]) -> [f64; 3] {
    [v[1], -v[0], v[2]]
}

// ---------------------------------------------------------------------------------------------

/// Quaternion `[w, x, y, z]` of Z-Y-X Euler angles `[roll, pitch, yaw]` (inverse of
/// [`quat_to_euler`]).
pub fn euler_to_quat(e: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (0.5 * e[0]).sin_cos();
    let (sp, cp) = (0.5 * e[1]).sin_cos();
    let (sy, cy) = (0.5 * e[2]).sin_cos();
    [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
}

/// Angle [rad] of the rotation between two unit quaternions (sign-independent).
pub fn attitude_error_rad(a: [f64; 4], b: [f64; 4]) -> f64 {
    let dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    2.0 * dot.abs().min(1.0).acos()
}

/// The `[w, x, y, z]` array of a log or a state vector as the plant's attitude (normalised).
pub fn unit_quaternion(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Heading of an attitude: rotation about world z of the body x axis projected on the
/// horizontal plane.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

/// Wraps an angle to (−π, π]: the boundary goes to +π, so that a heading of exactly π and one
/// of −π are reported alike.
pub fn wrap_pi(a: f64) -> f64 {
    let t = (a + PI).rem_euclid(2.0 * PI) - PI;
    if t <= -PI {
        t + 2.0 * PI
    } else {
        t
    }
}

/// Spherical interpolation of unit quaternions along the shorter arc.
pub fn slerp(a: [f64; 4], b: [f64; 4], s: f64) -> [f64; 4] {
    let mut dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|c| -c)
    } else {
        b
    };
    let (wa, wb) = if dot > 1.0 - 1e-10 {
        // nearly equal: the linear blend is exact to rounding and avoids 0/0
        (1.0 - s, s)
    } else {
        let th = dot.min(1.0).acos();
        let sin = th.sin();
        (((1.0 - s) * th).sin() / sin, (s * th).sin() / sin)
    };
    let q = [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i]);
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_pi_maps_both_boundaries_to_plus_pi() {
        assert_eq!(wrap_pi(PI), PI);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn euler_round_trip() {
        for e in [[0.1, -0.2, 0.3], [0.0, 0.0, 3.0], [-1.0, 0.5, -2.5]] {
            let back = quat_to_euler(euler_to_quat(e));
            for k in 0..3 {
                assert!((back[k] - e[k]).abs() < 1e-12, "{e:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn yaw_of_agrees_with_euler_yaw() {
        let q = euler_to_quat([0.2, -0.1, 1.2]);
        let uq = unit_quaternion(q);
        assert!((yaw_of(&uq) - quat_to_euler(q)[2]).abs() < 1e-12);
    }

    #[test]
    fn imu_frame_is_body_turned_90_deg_about_z() {
        // The IMU x axis points along body +y (right), IMU y along body -x.
        assert_eq!(imu_to_body([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
        assert_eq!(imu_to_body([0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0]);
        assert_eq!(body_to_imu(imu_to_body([0.3, -0.7, 9.0])), [0.3, -0.7, 9.0]);
    }
}
