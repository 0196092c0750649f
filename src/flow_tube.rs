//! The probabilistic flow tube: the Gaussian fitted to the sampled states at each time step.

use nalgebra::{DMatrix, DVector};

/// A Gaussian `N(mean, cov)` over the risk-relevant coordinates (the position).
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    pub mean: DVector<f64>,
    pub cov: DMatrix<f64>,
}

/// The sequence of per-step Gaussians `N(mu_t, Sigma_t)`, `t = 0..=T` (step 0 is the start).
#[derive(Debug, Clone, PartialEq)]
pub struct FlowTube {
    pub steps: Vec<Gaussian>,
}
