//! Ruben's (1962) series for the distribution of a positive-weighted sum of noncentral
//! chi-squares: `P(sum <= q) = sum_k a_k P(chi2_{n + 2k} <= q / beta)` with `a_k >= 0`,
//! `sum a_k = 1` and `n = sum h_i`, for `0 < beta <= min l_i`.
//!
//! Derivation (which fixes the coefficients): with `y = 1/(1 - 2 beta t)` the moment generating
//! function of the sum is `y^{n/2} psi(y)`, `psi(y) = prod_i (beta/l_i)^{h_i/2}
//! (1 - g_i y)^{-h_i/2} exp(delta_i/2 ((1 - g_i) y/(1 - g_i y) - 1))`, `g_i = 1 - beta/l_i`,
//! and a mixture of `beta chi2_{n+2k}` has `sum a_k y^{n/2 + k}`. So the `a_k` are the Taylor
//! coefficients of `psi`, whose logarithm has coefficients
//! `c_j = sum_i h_i g_i^j/(2j) + delta_i (1 - g_i) g_i^{j-1}/2` for `j >= 1`, and
//! `k a_k = sum_{j=1}^k j c_j a_{k-j}`. With `beta = min l` every `g_i` lies in `[0, 1)`, all
//! terms are non-negative and the sum has no cancellation in either tail.
//!
//! The number of terms grows with `max(l)/min(l)` (the `g_i^j` decay) and with `q/min(l)` (the
//! chi-square cdfs stay near one), so this is the general-purpose fallback for sums that the
//! quadrature does not cover (more than three unit terms, non-integer degrees of freedom), not
//! the collision-probability path.

use super::special::chi2_cdf;
use super::{Chi2Term, RiskError};

/// Most terms tried before giving up (the recursion is quadratic in this).
const MAX_TERMS: usize = 20_000;

/// `P(sum <= q)` to a relative truncation error of about `1e-14`.
pub(crate) fn cdf(terms: &[Chi2Term], q: f64) -> Result<f64, RiskError> {
    if q.is_nan() || q <= 0.0 {
        return Ok(0.0);
    }
    let beta = terms.iter().map(|t| t.weight).fold(f64::INFINITY, f64::min);
    let n: f64 = terms.iter().map(|t| t.dof).sum();
    let y = q / beta;
    let g: Vec<f64> = terms.iter().map(|t| 1.0 - beta / t.weight).collect();
    let ln_a0: f64 = terms.iter().map(|t| 0.5 * t.dof * (beta / t.weight).ln() - 0.5 * t.noncentrality).sum();

    // Coefficients are kept as b_k = a_k e^{-ln_scale}; ln_scale moves up when the b_k grow
    // (large noncentralities make a_0 underflow while later a_k are of order one).
    let mut ln_scale = ln_a0;
    let mut b: Vec<f64> = Vec::with_capacity(256);
    let mut jc: Vec<f64> = Vec::with_capacity(256); // j c_j, j = 1, 2, ...
    let mut pow_g: Vec<f64> = vec![1.0; terms.len()]; // g_i^{j-1}
    b.push(1.0);
    let mut sum = chi2_cdf(n, y);
    let mut mass = 1.0;
    let mut fk = chi2_cdf(n + 2.0, y);
    for k in 1..MAX_TERMS {
        let mut c = 0.0;
        for ((t, gi), pg) in terms.iter().zip(&g).zip(pow_g.iter_mut()) {
            c += 0.5 * t.dof * gi * *pg + k as f64 * 0.5 * t.noncentrality * (1.0 - gi) * *pg;
            *pg *= gi;
        }
        jc.push(c);
        let bk = (1..=k).map(|j| jc[j - 1] * b[k - j]).sum::<f64>() / k as f64;
        b.push(bk);
        sum += bk * fk;
        mass += bk;
        if mass > 1e250 {
            let s = 1e-250;
            b.iter_mut().for_each(|x| *x *= s);
            sum *= s;
            mass *= s;
            ln_scale += 250.0 * std::f64::consts::LN_10;
        }
        // Remainder <= (1 - sum_{j<=k} a_j) * P(chi2_{n+2k+2} <= y) (the cdfs fall with k).
        fk = chi2_cdf(n + 2.0 * (k + 1) as f64, y);
        let left = (-(mass.ln() + ln_scale).exp_m1()).max(0.0);
        if left == 0.0 || (left * fk).ln() <= (1e-14f64).ln() + sum.ln() + ln_scale {
            return Ok((sum.ln() + ln_scale).exp().min(1.0));
        }
    }
    Err(RiskError::NoConvergence { method: "Ruben's series", terms: MAX_TERMS })
}
