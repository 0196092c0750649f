//! Vehicle models, kept apart from the planners and solvers that use them.
//!
//! Two roles, as in the paper:
//! - a [`StochasticModel`] is the accurate model the validator samples to build the
//!   probabilistic flow tube (closed-form Dubins car here, the learned VAE model later);
//! - a [`NominalModel`] is the deterministic model whose linearisation the convex planner
//!   uses to propose candidates in real space.

pub mod dubins;

use nalgebra::{DMatrix, DVector};

/// Distribution of the initial state `x_0 ~ I(x_0)`.
#[derive(Debug, Clone, PartialEq)]
pub enum StartDistribution {
    /// Uniform on the box `mean ± halfwidth` (the paper's Dubins benchmark).
    Uniform { mean: DVector<f64>, halfwidth: DVector<f64> },
}

impl StartDistribution {
    pub fn mean(&self) -> &DVector<f64> {
        match self {
            StartDistribution::Uniform { mean, .. } => mean,
        }
    }
}

/// Sampled trajectories of the risk-relevant coordinates (the position), laid out
/// `[sample][step][coordinate]` so each sample is written by one thread.
#[derive(Debug, Clone)]
pub struct Samples {
    pub count: usize,
    /// Steps per trajectory, the start included (`horizon + 1`).
    pub steps: usize,
    pub dim: usize,
    pub data: Vec<f64>,
}

impl Samples {
    /// Position of sample `i` at step `t`.
    pub fn at(&self, i: usize, t: usize) -> &[f64] {
        let o = (i * self.steps + t) * self.dim;
        &self.data[o..o + self.dim]
    }

    /// Samples `rows` of these.
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Samples {
        let per = self.steps * self.dim;
        Samples {
            count: rows.len(),
            steps: self.steps,
            dim: self.dim,
            data: self.data[rows.start * per..rows.end * per].to_vec(),
        }
    }

    /// These samples followed by `more` (of the same steps and dimension).
    pub fn append(&mut self, more: Samples) {
        assert_eq!((self.steps, self.dim), (more.steps, more.dim), "samples of another shape");
        self.count += more.count;
        self.data.extend(more.data);
    }
}

/// The accurate model the validator samples.
pub trait StochasticModel: Sync {
    /// Dimension of the state.
    fn state_dim(&self) -> usize;
    /// Dimension of the control.
    fn control_dim(&self) -> usize;
    /// Dimension of the position, the coordinates obstacles live in.
    fn position_dim(&self) -> usize;
    /// Samples `count` trajectories of `controls.len()` steps from `start`, returning their
    /// positions at every step including the start. The result depends only on the
    /// arguments (`seed` included), not on the number of threads.
    fn sample(&self, start: &StartDistribution, controls: &[DVector<f64>], count: usize, seed: u64) -> Samples;

    /// The trajectories `rows` of those [`Self::sample`] draws with the same arguments and
    /// `count = rows.end`, row for row the same values (every row has its own seed): the
    /// validator's full pass draws only the rows its screening pass has not. This default
    /// draws them all and keeps `rows`.
    fn sample_rows(
        &self,
        start: &StartDistribution,
        controls: &[DVector<f64>],
        rows: std::ops::Range<usize>,
        seed: u64,
    ) -> Samples {
        self.sample(start, controls, rows.end, seed).rows(rows)
    }
}

/// The deterministic model `x_{t+1} = f(x_t, u_t)` a real-space planner linearises.
pub trait NominalModel {
    fn state_dim(&self) -> usize;
    fn control_dim(&self) -> usize;
    /// Indices of the position coordinates within the state.
    fn position_indices(&self) -> Vec<usize>;
    /// One noise-free step.
    fn step(&self, x: &DVector<f64>, u: &DVector<f64>) -> DVector<f64>;
    /// Jacobians `(df/dx, df/du)` at `(x, u)`.
    fn jacobians(&self, x: &DVector<f64>, u: &DVector<f64>) -> (DMatrix<f64>, DMatrix<f64>);

    /// Noise-free rollout from `x0`: `controls.len() + 1` states.
    fn rollout(&self, x0: &DVector<f64>, controls: &[DVector<f64>]) -> Vec<DVector<f64>> {
        let mut xs = Vec::with_capacity(controls.len() + 1);
        xs.push(x0.clone());
        for u in controls {
            let next = self.step(xs.last().unwrap(), u);
            xs.push(next);
        }
        xs
    }
}

/// A seed for sample `index` of a run seeded with `seed`: SplitMix64 of the pair, so
/// neighbouring indices get unrelated streams and results do not depend on scheduling.
pub fn sample_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
