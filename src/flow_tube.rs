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
    ///
    /// One pass over the samples in their order (trajectory after trajectory), in blocks of
    /// [`FIT_BLOCK`] trajectories on all cores, each block's sums added in block order: a
    /// pass per step read one position per 1-2 cache lines across the whole array (the
    /// validator's 10^4 x 46 steps took 17 ms a plan), and the fixed blocks keep the result
    /// the same whatever the thread count.
    pub fn fit(samples: &crate::model::Samples) -> Self {
        use rayon::prelude::*;
        let (n, d, steps) = (samples.count, samples.dim, samples.steps);
        assert!(n > 0, "a flow tube needs at least one sample");
        // per step: d sums, then the lower triangle of the products (row by row)
        let per_step = d + d * (d + 1) / 2;
        let shift: Vec<f64> = samples.data[..steps * d].to_vec();
        let block_sums = |rows: &[f64]| {
            let mut acc = vec![0.0; steps * per_step];
            for row in rows.chunks_exact(steps * d) {
                for ((x, s), acc) in row.chunks_exact(d).zip(shift.chunks_exact(d)).zip(acc.chunks_exact_mut(per_step))
                {
                    let (sum, prod) = acc.split_at_mut(d);
                    let mut p = prod.iter_mut();
                    for a in 0..d {
                        let ya = x[a] - s[a];
                        sum[a] += ya;
                        for b in 0..=a {
                            *p.next().expect("the triangle's entries") += ya * (x[b] - s[b]);
                        }
                    }
                }
            }
            acc
        };
        let blocks: Vec<Vec<f64>> = samples.data.par_chunks(FIT_BLOCK * steps * d).map(block_sums).collect();
        let mut total = vec![0.0; steps * per_step];
        for b in &blocks {
            total.iter_mut().zip(b).for_each(|(t, v)| *t += v);
        }
        let nf = n as f64;
        let denom = (n.max(2) - 1) as f64;
        let steps = total
            .chunks_exact(per_step)
            .zip(shift.chunks_exact(d))
            .map(|(acc, shift)| {
                let (sum, prod) = acc.split_at(d);
                let mean = DVector::from_iterator(d, (0..d).map(|k| shift[k] + sum[k] / nf));
                let mut cov = DMatrix::zeros(d, d);
                let mut p = prod.iter();
                for a in 0..d {
                    for b in 0..=a {
                        let c = (p.next().expect("the triangle's entries") - sum[a] * sum[b] / nf) / denom;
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

/// Trajectories per block of [`FlowTube::fit`]: a block's sums (46 steps x 9 in 3-D) stay
/// in L1 while its 1000 rows (about 1 MiB in 3-D) stream past.
const FIT_BLOCK: usize = 1000;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Samples;

    #[test]
    fn fit_over_many_blocks_matches_the_two_pass_estimates() {
        // More rows than a block, of several steps in 3-D: the blocks' sums must add up to
        // the straightforward two-pass mean and covariance of each step.
        let (count, steps, dim) = (2 * FIT_BLOCK + 357, 4, 3);
        let data: Vec<f64> =
            (0..count * steps * dim).map(|i| ((i * 7919) % 1009) as f64 / 1009.0 + (i % 3) as f64).collect();
        let samples = Samples { count, steps, dim, data };
        let tube = FlowTube::fit(&samples);
        for (t, g) in tube.steps.iter().enumerate() {
            let mean: Vec<f64> =
                (0..dim).map(|a| (0..count).map(|i| samples.at(i, t)[a]).sum::<f64>() / count as f64).collect();
            for a in 0..dim {
                assert!((g.mean[a] - mean[a]).abs() < 1e-12, "step {t} mean {a}");
                for b in 0..dim {
                    let c = (0..count)
                        .map(|i| (samples.at(i, t)[a] - mean[a]) * (samples.at(i, t)[b] - mean[b]))
                        .sum::<f64>()
                        / (count - 1) as f64;
                    assert!((g.cov[(a, b)] - c).abs() < 1e-12, "step {t} cov {a} {b}");
                }
            }
        }
    }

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
