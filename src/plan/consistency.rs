//! Whether a learned plan is physically consistent: its decoded states and planned rotor
//! speeds describe motion a quadrotor can make.
//!
//! A learned model's decoder can produce states that no vehicle has: velocities that
//! disagree with the positions' own differences, quaternion components no attitude has, attitudes
//! whose thrust axis does not point where the motion needs the thrust, rotor speeds whose
//! thrust is not what the motion needs. A plan can be safe under the model and still be all
//! of these, and then the vehicle does something else. [`check`] measures each from the plan
//! alone, at the model's step; the thrust is `c · Σ ω²` with `c` fitted on the model's own
//! training flights ([`crate::learn::dataset::ThrustFit`]), so no physical parameter of the
//! vehicle is assumed. Body torques are not checked: they need the vehicle's inertia and
//! arm lengths, which its logs do not give.
//!
//! The limits are loose by design: they catch plans that are not physical, not plans that
//! are merely imperfect. They sit above what the paper's Blackbird plans show (on
//! `missions/avoid.yaml`: velocities 1.2 m/s RMS from the positions' differences, thrust axis
//! 23 deg RMS off; its plans flew 60 of 60 closed-loop
//! flights without a collision) and below the plans from states that model did not know
//! (velocities about 3 m/s off, quaternion components of 1.5, half the steps short of
//! thrust), whose flights hit the pillar.

use crate::learn::dataset::specific_thrust;
use serde::Serialize;

/// Largest RMS gap between the planned velocities and the central differences of the
/// planned positions [m/s] (the training data has 0 by construction).
pub const MAX_VELOCITY_GAP_RMS_MPS: f64 = 1.5;
/// Largest gap at any one step between the planned velocity and the positions' difference
/// around it [m/s]; the first and last steps are judged by their one-sided difference against
/// the mean velocity over it. What the RMS limit lets through: one step whose decoded
/// position jumps (a plan of the embedded vehicle's target model reached its goal by a 0.96 m
/// jump in its last 100 ms, 4.8 m/s off, which the plant could not follow; the Blackbird
/// plans' largest gap is 2.1 m/s).
pub const MAX_VELOCITY_GAP_MPS: f64 = 3.0;
/// Largest magnitude of a planned quaternion component: a unit quaternion's are at most 1,
/// and one far beyond is not an attitude at all. The norm itself is reported, not judged: a
/// decoded quaternion of norm 0.5 still names an attitude, whose physical content (the
/// thrust axis) the direction check judges; the Blackbird model's plans, which fly, decode
/// to norms within 0.52 of 1.
pub const MAX_QUATERNION_COMPONENT: f64 = 1.25;
/// The band of the planned thrust over the thrust the planned motion needs.
pub const THRUST_RATIO_BAND: [f64; 2] = [0.7, 1.4];
/// Largest share of steps whose thrust ratio is outside [`THRUST_RATIO_BAND`].
pub const MAX_THRUST_OUTSIDE_SHARE: f64 = 0.25;
/// Largest RMS angle between the planned thrust axis and the force the motion needs [deg].
pub const MAX_THRUST_DIRECTION_RMS_DEG: f64 = 30.0;

/// `v <= max`, false for a NaN: a figure that is not a number fails its limit.
fn within(v: f64, max: f64) -> bool {
    v <= max
}

/// The consistency figures of one plan, and what fails.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Consistency {
    pub velocity_gap_rms_mps: f64,
    pub velocity_gap_max_mps: f64,
    pub quaternion_norm_error_max: f64,
    pub quaternion_component_max: f64,
    /// Median over the steps of the planned thrust over the needed one (`None` without a
    /// thrust fit).
    pub thrust_ratio_median: Option<f64>,
    /// Share of steps with the ratio outside [`THRUST_RATIO_BAND`].
    pub thrust_outside_share: Option<f64>,
    pub thrust_direction_rms_deg: f64,
    pub thrust_direction_max_deg: f64,
    /// Each limit the plan exceeds, in words; empty for a consistent plan.
    pub failures: Vec<String>,
}

impl Consistency {
    pub fn consistent(&self) -> bool {
        self.failures.is_empty()
    }
}

/// The figures of a plan of the full state layout (`x, y, z, vx, vy, vz, qw, qx, qy, qz, p,
/// q, r`): `states` `0..=T`, `rotor_rpm` one row per step `0..T`, `dt` the model step [s],
/// `thrust_per_rpm2` the fitted specific thrust per squared rotor speed [m/s² per rpm²].
/// `None` for fewer than three states.
pub fn check(
    states: &[Vec<f64>],
    rotor_rpm: &[Vec<f64>],
    dt: f64,
    thrust_per_rpm2: Option<f64>,
) -> Option<Consistency> {
    let n = states.len();
    if n < 3 || rotor_rpm.len() + 1 < n || states.iter().any(|x| x.len() < 13) {
        return None;
    }
    let p = |k: usize| [states[k][0], states[k][1], states[k][2]];
    let v = |k: usize| [states[k][3], states[k][4], states[k][5]];
    let norm = |a: [f64; 3]| a.iter().map(|c| c * c).sum::<f64>().sqrt();
    let gaps: Vec<f64> = (1..n - 1)
        .map(|k| {
            let (a, b, vk) = (p(k - 1), p(k + 1), v(k));
            norm(std::array::from_fn(|i| vk[i] - (b[i] - a[i]) / (2.0 * dt)))
        })
        .collect();
    let one_sided = |k: usize| {
        let (a, b, va, vb) = (p(k), p(k + 1), v(k), v(k + 1));
        norm(std::array::from_fn(|i| 0.5 * (va[i] + vb[i]) - (b[i] - a[i]) / dt))
    };
    let end_gap = one_sided(0).max(one_sided(n - 2));
    let q_err =
        states.iter().map(|x| (x[6..10].iter().map(|c| c * c).sum::<f64>().sqrt() - 1.0).abs()).fold(0.0, f64::max);
    let q_max = states.iter().flat_map(|x| x[6..10].iter().map(|c| c.abs())).fold(0.0, f64::max);

    // Step k's rotor speeds act between states k and k+1: the motion they must give is the
    // mean acceleration over that step, which with gravity removed is the specific thrust.
    let mut ratios = Vec::new();
    let mut angles = Vec::new();
    for k in 0..n - 1 {
        let needed = specific_thrust(v(k), v(k + 1), dt);
        let q = blackbird::frames::unit_quaternion([states[k][6], states[k][7], states[k][8], states[k][9]]);
        let axis = q * nalgebra::Vector3::new(0.0, 0.0, -1.0);
        let need = nalgebra::Vector3::from(needed);
        angles.push(axis.angle(&need).to_degrees());
        if let Some(c) = thrust_per_rpm2 {
            let planned = c * rotor_rpm[k].iter().map(|w| w * w).sum::<f64>();
            ratios.push(planned / need.norm().max(1e-9));
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let (thrust_ratio_median, thrust_outside_share) = if ratios.is_empty() {
        (None, None)
    } else {
        let outside = ratios.iter().filter(|r| !(THRUST_RATIO_BAND[0]..=THRUST_RATIO_BAND[1]).contains(*r)).count();
        let mut sorted = ratios.clone();
        sorted.sort_by(f64::total_cmp);
        (Some(sorted[sorted.len() / 2]), Some(outside as f64 / ratios.len() as f64))
    };
    let mut c = Consistency {
        velocity_gap_rms_mps: rms(&gaps),
        velocity_gap_max_mps: max(&gaps).max(end_gap),
        quaternion_norm_error_max: q_err,
        quaternion_component_max: q_max,
        thrust_ratio_median,
        thrust_outside_share,
        thrust_direction_rms_deg: rms(&angles),
        thrust_direction_max_deg: max(&angles),
        failures: Vec::new(),
    };
    if !within(c.velocity_gap_rms_mps, MAX_VELOCITY_GAP_RMS_MPS) {
        c.failures.push(format!(
            "its velocities disagree with its positions' differences by {:.2} m/s RMS (at most {MAX_VELOCITY_GAP_RMS_MPS})",
            c.velocity_gap_rms_mps
        ));
    }
    if !within(c.velocity_gap_max_mps, MAX_VELOCITY_GAP_MPS) {
        c.failures.push(format!(
            "at one step its velocity disagrees with its positions' difference by {:.2} m/s (at most {MAX_VELOCITY_GAP_MPS}): its position jumps",
            c.velocity_gap_max_mps
        ));
    }
    if !within(c.quaternion_component_max, MAX_QUATERNION_COMPONENT) {
        c.failures.push(format!(
            "a quaternion component reaches {:.2} in magnitude (at most {MAX_QUATERNION_COMPONENT}; a unit quaternion's are at most 1)",
            c.quaternion_component_max
        ));
    }
    if let Some(share) = c.thrust_outside_share {
        if !within(share, MAX_THRUST_OUTSIDE_SHARE) {
            c.failures.push(format!(
                "on {:.0} % of its steps the planned rotor speeds give a thrust outside {:.1}-{:.1} times what its motion needs (at most {:.0} %)",
                100.0 * share,
                THRUST_RATIO_BAND[0],
                THRUST_RATIO_BAND[1],
                100.0 * MAX_THRUST_OUTSIDE_SHARE
            ));
        }
    }
    if !within(c.thrust_direction_rms_deg, MAX_THRUST_DIRECTION_RMS_DEG) {
        c.failures.push(format!(
            "its thrust axis points {:.0} deg RMS away from the force its motion needs (at most {MAX_THRUST_DIRECTION_RMS_DEG})",
            c.thrust_direction_rms_deg
        ));
    }
    Some(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::dataset::STANDARD_GRAVITY as G;
    use blackbird::frames::euler_to_quat;

    /// A hover at 1.5 m, then a constant 1 m/s² acceleration north with the attitude and
    /// the thrust that need: physical by construction.
    fn accelerating(dt: f64, c: f64) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let a = 1.0;
        let tilt = (a / G).atan();
        let q = euler_to_quat([0.0, -tilt, 0.0]);
        let states = (0..=20)
            .map(|k| {
                let t = k as f64 * dt;
                vec![0.5 * a * t * t, 0.0, -1.5, a * t, 0.0, 0.0, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0]
            })
            .collect();
        let w = ((a * a + G * G).sqrt() / (4.0 * c)).sqrt();
        (states, vec![vec![w; 4]; 20])
    }

    #[test]
    fn a_physical_plan_passes_and_each_kind_of_damage_is_named() {
        let (dt, c) = (0.1, 2.0e-8);
        let (states, rpm) = accelerating(dt, c);
        let ok = check(&states, &rpm, dt, Some(c)).unwrap();
        assert!(ok.consistent(), "{:?}", ok.failures);
        assert!(ok.velocity_gap_rms_mps < 1e-9 && ok.thrust_direction_max_deg < 1e-6, "{ok:?}");
        assert!((ok.thrust_ratio_median.unwrap() - 1.0).abs() < 1e-9);

        let mut fast = states.clone();
        fast.iter_mut().for_each(|x| x[3] += 3.0);
        assert!(check(&fast, &rpm, dt, Some(c)).unwrap().velocity_gap_rms_mps > 2.9);
        assert!(check(&fast, &rpm, dt, Some(c)).unwrap().failures[0].contains("velocities"));
        // One jump at the last step: within the RMS limit, caught at its step.
        let mut jump = states.clone();
        jump[20][1] += 0.9;
        let j = check(&jump, &rpm, dt, Some(c)).unwrap();
        assert!(j.velocity_gap_rms_mps < MAX_VELOCITY_GAP_RMS_MPS, "{j:?}");
        assert!(j.failures.iter().any(|f| f.contains("position jumps")), "{j:?}");
        let mut stretched = states.clone();
        stretched.iter_mut().for_each(|x| x[6] *= 1.5);
        let s = check(&stretched, &rpm, dt, Some(c)).unwrap();
        assert!(s.failures.iter().any(|f| f.contains("component reaches 1.50")), "{s:?}");
        // A shrunk quaternion still names the attitude: reported, not failed.
        let mut shrunk = states.clone();
        shrunk.iter_mut().for_each(|x| x[6..10].iter_mut().for_each(|c| *c *= 0.5));
        let s = check(&shrunk, &rpm, dt, Some(c)).unwrap();
        assert!(s.consistent() && (s.quaternion_norm_error_max - 0.5).abs() < 1e-9, "{s:?}");
        let weak: Vec<Vec<f64>> = rpm.iter().map(|r| r.iter().map(|w| w * 0.7).collect()).collect();
        assert!(check(&states, &weak, dt, Some(c)).unwrap().failures.iter().any(|f| f.contains("thrust outside")));
        let mut level = states.clone();
        let q = euler_to_quat([0.0, 0.9, 0.0]);
        level.iter_mut().for_each(|x| x[6..10].copy_from_slice(&q));
        assert!(check(&level, &rpm, dt, Some(c)).unwrap().failures.iter().any(|f| f.contains("thrust axis")));
        assert!(check(&states, &rpm, dt, None).unwrap().thrust_outside_share.is_none());
        assert!(check(&states[..2], &rpm, dt, Some(c)).is_none());
    }
}
