//! Monte Carlo estimate of the collision probability, sampling `x = mean + L z` in the
//! original coordinates (so it shares nothing with the chi-square reduction it is used to
//! check), with `L` the covariance factor from [`super::covariance_factor`].
//!
//! Samples are drawn in fixed chunks, chunk `i` from its own generator seeded from
//! `(seed, i)`; the chunks are counted in parallel with rayon when there are several. The
//! estimate therefore depends only on `(samples, seed)`, not on the number of threads.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;
use rayon::prelude::*;

const CHUNK: usize = 1 << 15;

/// SplitMix64 finaliser: decorrelates the seeds of neighbouring chunks.
pub(crate) fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Fraction of `samples` draws of `d + L z` (`d = mean - centre`, `z ~ N(0, I_r)`) with
/// `x^T E x <= 1`.
pub(crate) fn estimate(
    d: &DVector<f64>,
    factor: &DMatrix<f64>,
    shape: &DMatrix<f64>,
    samples: usize,
    seed: u64,
) -> f64 {
    let n = d.len();
    let r = factor.ncols();
    // Row-major copies: the inner loops run over small fixed-size slices.
    let l: Vec<f64> = (0..n).flat_map(|i| (0..r).map(move |j| factor[(i, j)])).collect();
    let e: Vec<f64> = (0..n).flat_map(|i| (0..n).map(move |j| shape[(i, j)])).collect();
    let d: Vec<f64> = d.iter().copied().collect();
    let chunks = samples.div_ceil(CHUNK);
    let count = |c: usize| -> u64 {
        let mut rng = Pcg64::seed_from_u64(mix(seed ^ mix(c as u64)));
        let len = CHUNK.min(samples - c * CHUNK);
        let mut z = vec![0.0; r];
        let mut x = vec![0.0; n];
        let mut hits = 0u64;
        for _ in 0..len {
            for zj in z.iter_mut() {
                *zj = StandardNormal.sample(&mut rng);
            }
            for i in 0..n {
                x[i] = d[i] + (0..r).map(|j| l[i * r + j] * z[j]).sum::<f64>();
            }
            let level: f64 = (0..n).map(|i| x[i] * (0..n).map(|j| e[i * n + j] * x[j]).sum::<f64>()).sum();
            hits += u64::from(level <= 1.0);
        }
        hits
    };
    let hits: u64 =
        if chunks > 1 { (0..chunks).into_par_iter().map(count).sum() } else { (0..chunks).map(count).sum() };
    hits as f64 / samples as f64
}
