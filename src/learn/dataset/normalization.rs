//! Per-channel normalisation of states and controls, fitted on the train split.

use super::*;

/// Per-channel normalisation `(v - mean) / std`, fitted on the train split; what a model's
/// metadata must carry to be applied to new data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub layout: StateLayout,
    pub state_channels: Vec<String>,
    pub state_mean: Vec<f64>,
    pub state_std: Vec<f64>,
    pub control_channels: Vec<String>,
    pub control_mean: Vec<f64>,
    pub control_std: Vec<f64>,
    /// Grid step the data was aligned to [s].
    pub dt_s: f64,
    /// Number of train samples the statistics come from.
    pub train_samples: usize,
}

impl Normalization {
    pub fn normalize_state(&self, x: &[f64]) -> Vec<f64> {
        scale(x, &self.state_mean, &self.state_std)
    }
    pub fn denormalize_state(&self, z: &[f64]) -> Vec<f64> {
        unscale(z, &self.state_mean, &self.state_std)
    }
    pub fn normalize_control(&self, u: &[f64]) -> Vec<f64> {
        scale(u, &self.control_mean, &self.control_std)
    }
    pub fn denormalize_control(&self, z: &[f64]) -> Vec<f64> {
        unscale(z, &self.control_mean, &self.control_std)
    }
}

fn scale(v: &[f64], mean: &[f64], std: &[f64]) -> Vec<f64> {
    v.iter().zip(mean).zip(std).map(|((v, m), s)| (v - m) / s).collect()
}

fn unscale(z: &[f64], mean: &[f64], std: &[f64]) -> Vec<f64> {
    z.iter().zip(mean).zip(std).map(|((z, m), s)| z * s + m).collect()
}

/// Running mean / variance (Welford: one pass, no cancellation on channels like Unix-time-sized
/// offsets or 10^4 rpm).
pub(super) struct ChannelStats {
    n: usize,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl ChannelStats {
    fn new(dim: usize) -> Self {
        ChannelStats { n: 0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }
    fn add(&mut self, v: &[f64]) {
        self.n += 1;
        let n = self.n as f64;
        for (c, &x) in v.iter().enumerate() {
            let d = x - self.mean[c];
            self.mean[c] += d / n;
            self.m2[c] += d * (x - self.mean[c]);
        }
    }
    /// Mean and population std. A constant channel gets std 1 (it carries no information, and
    /// dividing by ~0 would blow its noise up to order 1).
    fn finish(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.n.max(1) as f64;
        let std = self
            .m2
            .iter()
            .zip(&self.mean)
            .map(|(m2, m)| {
                let s = (m2 / n).sqrt();
                if s > 1e-9 * m.abs().max(1.0) {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        (self.mean.clone(), std)
    }
}

impl Dataset {
    /// Per-channel mean and std of states and controls over the train split only.
    pub fn normalization(&self, layout: StateLayout) -> Normalization {
        self.normalization_of(layout, |s| *s)
    }

    /// [`Dataset::normalization`] of the train split with each sample moved by its own
    /// random [`Symmetry`] into `area`: the statistics of what an augmented training sees.
    pub fn moved_normalization(&self, layout: StateLayout, rng: &mut impl rand::Rng, area: &Area) -> Normalization {
        self.normalization_of(layout, |s| Symmetry::draw(rng, s, area).apply(s))
    }

    fn normalization_of(&self, layout: StateLayout, mut map: impl FnMut(&Sample) -> Sample) -> Normalization {
        let mut states = ChannelStats::new(layout.dim());
        let control = self.config.control;
        let mut controls = ChannelStats::new(control.dim());
        for seg in self.segments(Split::Train) {
            for s in &seg.samples {
                let moved = map(s);
                states.add(&moved.state(layout));
                controls.add(&moved.control(control));
            }
        }
        let (state_mean, state_std) = states.finish();
        let (control_mean, control_std) = controls.finish();
        Normalization {
            layout,
            state_channels: layout.channel_names().iter().map(|s| s.to_string()).collect(),
            state_mean,
            state_std,
            control_channels: match control {
                // The names models were written with before the layouts existed.
                ControlLayout::RotorSpeeds => blackbird::ROTOR_NAMES.iter().map(|s| s.to_string()).collect(),
                ControlLayout::PositionTarget => control.channel_names().iter().map(|s| s.to_string()).collect(),
            },
            control_mean,
            control_std,
            dt_s: self.dt_s(),
            train_samples: states.n,
        }
    }
}
