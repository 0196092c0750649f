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

impl FlowTube {
    /// Fits a Gaussian (sample mean, unbiased sample covariance) to the samples at every
    /// step. Sums are taken about the first sample of the step, which keeps the one-pass
    /// covariance free of cancellation when the spread is small against the position.
    pub fn fit(samples: &crate::model::Samples) -> Self {
        use rayon::prelude::*;
        let (n, d) = (samples.count, samples.dim);
        let steps = (0..samples.steps)
            .into_par_iter()
            .map(|t| {
                let shift: Vec<f64> = samples.at(0, t).to_vec();
                let mut sum = vec![0.0; d];
                let mut prod = vec![0.0; d * d];
                let mut y = vec![0.0; d];
                for i in 0..n {
                    for (k, (x, s)) in samples.at(i, t).iter().zip(&shift).enumerate() {
                        y[k] = x - s;
                        sum[k] += y[k];
                    }
                    for a in 0..d {
                        for b in 0..=a {
                            prod[a * d + b] += y[a] * y[b];
                        }
                    }
                }
                let nf = n as f64;
                let mean = DVector::from_iterator(d, (0..d).map(|k| shift[k] + sum[k] / nf));
                let denom = (n.max(2) - 1) as f64;
                let mut cov = DMatrix::zeros(d, d);
                for a in 0..d {
                    for b in 0..=a {
                        let c = (prod[a * d + b] - sum[a] * sum[b] / nf) / denom;
                        cov[(a, b)] = c;
                        cov[(b, a)] = c;
                    }
                }
                Gaussian { mean, cov }
            })
            .collect();
        FlowTube { steps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Samples;

    #[test]
    fn fit_matches_the_textbook_estimates_far_from_the_origin() {
        // Three samples of one step at a large offset: the shifted sums must not lose the
        // small spread.
        let base = 1.0e6;
        let pts = [[base + 1.0, base + 2.0], [base + 2.0, base + 2.0], [base + 3.0, base + 5.0]];
        let samples = Samples { count: 3, steps: 1, dim: 2, data: pts.iter().flatten().copied().collect() };
        let g = &FlowTube::fit(&samples).steps[0];
        assert!((g.mean[0] - (base + 2.0)).abs() < 1e-9 && (g.mean[1] - (base + 3.0)).abs() < 1e-9);
        // var x = 1, var y = 3, cov = 1.5 (denominator n - 1).
        assert!((g.cov[(0, 0)] - 1.0).abs() < 1e-9);
        assert!((g.cov[(1, 1)] - 3.0).abs() < 1e-9);
        assert!((g.cov[(0, 1)] - 1.5).abs() < 1e-9 && g.cov[(1, 0)] == g.cov[(0, 1)]);
    }
}
