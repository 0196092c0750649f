//! Whether a state is one a learned model knows, judged on the whole state at once.
//!
//! A per-channel range lets through states that no flight came near: the Blackbird flight
//! never hovers (its slowest state is 0.29 m/s at 27 degrees of tilt), yet a hover lies
//! inside the range of every channel. [`KnownStates`] keeps a sample of the training states
//! and measures a state's distance to the nearest of them, each feature in units of its
//! training spread; a state farther than [`KnownStates::threshold`] is not known.
//!
//! The features are the state modulo the symmetry the model was trained with
//! ([`features`]): for a model trained on flights moved to every place and heading (see
//! `laplass::learn::dataset::symmetry`) they leave out the horizontal position and the
//! heading, and express the velocity in the heading's frame; otherwise they keep both. The
//! attitude enters as the gravity direction in the body frame (the tilt, free of the
//! quaternion's sign) plus, where the heading matters, its cosine and sine.
//!
//! The threshold comes from the validation split, states the networks were not fitted on:
//! [`THRESHOLD_FACTOR`] times the [`THRESHOLD_QUANTILE`] quantile of their distances to the
//! training sample. Such states are known in the sense that matters (the model predicts
//! them as well as it predicts anything), so what lies a few times farther out than almost
//! all of them is where the model has no evidence.

use crate::layout::StateLayout;
use blackbird::frames::{ned_to_body, quat_to_euler};
use serde::{Deserialize, Serialize};

/// The quantile of the validation states' distances the threshold is set from.
pub const THRESHOLD_QUANTILE: f64 = 0.99;
/// How many times that distance a known state may lie from the training sample.
pub const THRESHOLD_FACTOR: f64 = 2.0;
/// Training states kept at most: a nearest-neighbour search over them takes well under a
/// millisecond, and the metadata stays a few hundred kilobytes.
pub const MAX_REFERENCES: usize = 4000;
/// Largest feature count a file may claim (the layouts have at most 14).
const MAX_DIM: usize = 64;

/// A sample of the training states, as scaled [`features`], and the distance beyond which a
/// state is not known.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KnownStates {
    /// The features leave out the horizontal position and the heading.
    pub symmetric: bool,
    /// Divides each feature: its standard deviation over the training states.
    pub scale: Vec<f64>,
    /// The scaled features of the kept training states, row after row.
    pub points: Vec<f32>,
    /// The largest distance to the nearest kept state of a known state.
    pub threshold: f64,
}

/// Why a state is not known.
#[derive(Debug, Clone, PartialEq)]
pub struct Unknown {
    /// Distance to the nearest training state (units of the features' spreads).
    pub distance: f64,
    pub threshold: f64,
    /// The feature that contributes most to that distance, and its value next to the
    /// nearest training state's.
    pub feature: &'static str,
    pub value: f64,
    pub nearest: f64,
}

impl std::fmt::Display for Unknown {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the state is {:.1} training spreads from the nearest state the model was trained on (at most {:.1} for a state it knows); most of the gap is {} = {:.3} where the nearest training state has {:.3}",
            self.distance, self.threshold, self.feature, self.value, self.nearest
        )
    }
}

/// The names of [`features`] for `layout`, in order.
pub fn feature_names(layout: StateLayout, symmetric: bool) -> &'static [&'static str] {
    match (layout, symmetric) {
        (StateLayout::Full, true) => &[
            "z_m",
            "v_forward_mps",
            "v_left_mps",
            "vz_mps",
            "gravity_body_x",
            "gravity_body_y",
            "gravity_body_z",
            "p_radps",
            "q_radps",
            "r_radps",
        ],
        (StateLayout::Full, false) => &[
            "x_m",
            "y_m",
            "z_m",
            "vx_mps",
            "vy_mps",
            "vz_mps",
            "gravity_body_x",
            "gravity_body_y",
            "gravity_body_z",
            "cos_yaw",
            "sin_yaw",
            "p_radps",
            "q_radps",
            "r_radps",
        ],
        (StateLayout::Pose6, true) => &["z_m", "roll_rad", "pitch_rad"],
        (StateLayout::Pose6, false) => &["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "cos_yaw", "sin_yaw"],
    }
}

/// The state `x` of `layout` as the features the check compares (see the module doc).
pub fn features(layout: StateLayout, symmetric: bool, x: &[f64]) -> Vec<f64> {
    let q = layout.attitude(x);
    let yaw = quat_to_euler(q)[2];
    let (s, c) = yaw.sin_cos();
    match layout {
        StateLayout::Full => {
            // The direction of gravity (NED down) seen from the body.
            let g = ned_to_body(q, [0.0, 0.0, 1.0]);
            let (v, w) = ([x[3], x[4], x[5]], [x[10], x[11], x[12]]);
            if symmetric {
                vec![x[2], c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2], g[0], g[1], g[2], w[0], w[1], w[2]]
            } else {
                vec![x[0], x[1], x[2], v[0], v[1], v[2], g[0], g[1], g[2], c, s, w[0], w[1], w[2]]
            }
        }
        StateLayout::Pose6 if symmetric => vec![x[2], x[3], x[4]],
        StateLayout::Pose6 => vec![x[0], x[1], x[2], x[3], x[4], c, s],
    }
}

impl KnownStates {
    /// The check for a model trained on `train` states, its threshold set from the
    /// `validation` states (both in `layout`). `None` without training states.
    pub fn fit(layout: StateLayout, symmetric: bool, train: &[Vec<f64>], validation: &[Vec<f64>]) -> Option<Self> {
        let raw: Vec<Vec<f64>> = train.iter().map(|x| features(layout, symmetric, x)).collect();
        let dim = raw.first()?.len();
        let n = raw.len() as f64;
        let scale: Vec<f64> = (0..dim)
            .map(|k| {
                let mean = raw.iter().map(|f| f[k]).sum::<f64>() / n;
                let sd = (raw.iter().map(|f| (f[k] - mean).powi(2)).sum::<f64>() / n).sqrt();
                // A feature that never varied (a flight at one height) still has a unit:
                // a tenth of the unit's size counts as one spread.
                sd.max(0.1)
            })
            .collect();
        // Evenly spread over the flights, so that every part of them is represented.
        let stride = raw.len().div_ceil(MAX_REFERENCES).max(1);
        let points =
            raw.iter().step_by(stride).flat_map(|f| f.iter().zip(&scale).map(|(v, s)| (v / s) as f32)).collect();
        let mut known = KnownStates { symmetric, scale, points, threshold: f64::INFINITY };
        let mut d: Vec<f64> = validation.iter().map(|x| known.nearest(layout, x).0).collect();
        d.sort_by(f64::total_cmp);
        let q = d.get(((d.len() as f64 * THRESHOLD_QUANTILE) as usize).min(d.len().saturating_sub(1))).copied();
        // Without validation states nothing measures how far held-out states lie: one spread.
        known.threshold = THRESHOLD_FACTOR * q.unwrap_or(1.0).max(0.1);
        Some(known)
    }

    /// Whether the check is one a model can have: as many scales as `layout`'s features,
    /// positive and finite, whole rows of finite points, a positive threshold.
    pub fn check(&self, layout: StateLayout) -> Result<(), String> {
        let dim = feature_names(layout, self.symmetric).len();
        if self.scale.len() != dim || dim > MAX_DIM {
            return Err(format!(
                "known_states.scale has {} entries; the {layout:?} layout needs {dim}",
                self.scale.len()
            ));
        }
        if let Some(s) = self.scale.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(format!("known_states.scale holds {s}; every scale must be positive and finite"));
        }
        if self.points.is_empty()
            || !self.points.len().is_multiple_of(dim)
            || self.points.iter().any(|p| !p.is_finite())
        {
            return Err(format!(
                "known_states.points must be whole rows of {dim} finite numbers, got {} numbers",
                self.points.len()
            ));
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(format!("known_states.threshold is {}; it must be positive and finite", self.threshold));
        }
        Ok(())
    }

    /// The distance from `x` to the nearest kept training state, and that state's row.
    fn nearest(&self, layout: StateLayout, x: &[f64]) -> (f64, usize) {
        let f: Vec<f64> = features(layout, self.symmetric, x).iter().zip(&self.scale).map(|(v, s)| v / s).collect();
        let dim = f.len();
        let (mut best, mut row) = (f64::INFINITY, 0);
        for (i, p) in self.points.chunks_exact(dim).enumerate() {
            let d: f64 = p.iter().zip(&f).map(|(&a, b)| (f64::from(a) - b).powi(2)).sum();
            if d < best {
                (best, row) = (d, i);
            }
        }
        (best.sqrt(), row)
    }

    /// The distance from `x` to the nearest kept training state (units of the features'
    /// spreads), to compare with [`KnownStates::threshold`].
    pub fn distance(&self, layout: StateLayout, x: &[f64]) -> f64 {
        self.nearest(layout, x).0
    }

    /// `Ok` when `x` is a state the model knows, else how far it is and in which feature.
    pub fn judge(&self, layout: StateLayout, x: &[f64]) -> Result<(), Unknown> {
        let (distance, row) = self.nearest(layout, x);
        if distance <= self.threshold {
            return Ok(());
        }
        let names = feature_names(layout, self.symmetric);
        let f = features(layout, self.symmetric, x);
        let dim = f.len();
        let p = &self.points[row * dim..(row + 1) * dim];
        let k = (0..dim)
            .max_by(|&a, &b| {
                let gap = |k: usize| (f[k] / self.scale[k] - f64::from(p[k])).abs();
                gap(a).total_cmp(&gap(b))
            })
            .unwrap_or(0);
        Err(Unknown {
            distance,
            threshold: self.threshold,
            feature: names[k],
            value: f[k],
            nearest: f64::from(p[k]) * self.scale[k],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use blackbird::frames::{euler_to_quat, wrap_pi};

    fn full(p: [f64; 3], v: [f64; 3], euler: [f64; 3], w: [f64; 3]) -> Vec<f64> {
        let q = euler_to_quat(euler);
        vec![p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3], w[0], w[1], w[2]]
    }

    #[test]
    fn symmetric_features_do_not_see_the_place_or_the_heading() {
        let a = full([1.0, 2.0, -1.5], [1.0, 0.0, 0.1], [0.1, -0.2, 0.0], [0.1, 0.2, 0.3]);
        let b = full([-4.0, 7.0, -1.5], [0.0, 1.0, 0.1], [0.1, -0.2, std::f64::consts::FRAC_PI_2], [0.1, 0.2, 0.3]);
        let (fa, fb) = (features(StateLayout::Full, true, &a), features(StateLayout::Full, true, &b));
        assert!(fa.iter().zip(&fb).all(|(x, y)| (x - y).abs() < 1e-12), "{fa:?} {fb:?}");
        let neg: Vec<f64> = a.iter().enumerate().map(|(k, &v)| if (6..10).contains(&k) { -v } else { v }).collect();
        assert_eq!(features(StateLayout::Full, false, &a), features(StateLayout::Full, false, &neg));
        assert_ne!(features(StateLayout::Full, false, &a), features(StateLayout::Full, false, &b));
    }

    #[test]
    fn a_hover_is_not_known_to_a_model_that_only_saw_fast_tilted_flight() {
        // Flight at 2-3 m/s, tilted 20-30 degrees forward, every heading.
        let flight = |i: usize| {
            let t = i as f64 * 0.01;
            let (yaw, speed, tilt) = (wrap_pi(t), 2.0 + 0.5 * (t * 1.3).sin(), 0.35 + 0.08 * (t * 0.7).cos());
            full(
                [3.0 * t.cos(), 3.0 * t.sin(), -1.5],
                [speed * yaw.cos(), speed * yaw.sin(), 0.0],
                [0.0, -tilt, yaw],
                [0.0, 0.0, 0.2],
            )
        };
        let train: Vec<_> = (0..5000).map(flight).collect();
        let validation: Vec<_> = (5000..6000).map(flight).collect();
        for symmetric in [false, true] {
            let k = KnownStates::fit(StateLayout::Full, symmetric, &train, &validation).unwrap();
            k.check(StateLayout::Full).unwrap();
            assert!(validation.iter().all(|x| k.judge(StateLayout::Full, x).is_ok()));
            let hover = full([0.0, 0.0, -1.5], [0.0; 3], [0.0; 3], [0.0; 3]);
            let e = k.judge(StateLayout::Full, &hover).unwrap_err();
            assert!(e.distance > e.threshold, "{e}");
            assert!(e.to_string().contains("training spreads"), "{e}");
        }
    }

    #[test]
    fn a_damaged_check_is_refused_by_field() {
        let mut k = KnownStates { symmetric: true, scale: vec![1.0; 10], points: vec![0.0; 20], threshold: 1.0 };
        k.check(StateLayout::Full).unwrap();
        k.points.push(f32::NAN);
        assert!(k.check(StateLayout::Full).unwrap_err().contains("known_states.points"));
        k.points.pop();
        k.scale[3] = 0.0;
        assert!(k.check(StateLayout::Full).unwrap_err().contains("known_states.scale"));
        k.scale[3] = 1.0;
        k.threshold = f64::NAN;
        assert!(k.check(StateLayout::Full).unwrap_err().contains("threshold"));
    }
}
