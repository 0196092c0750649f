//! The Liu-Tang-Zhang (2009) approximation of a weighted sum of noncentral chi-squares by one
//! noncentral chi-square `chi2_l(d)`, matched on the skewness (and, where possible, the
//! kurtosis) of the standardised sum. It is the method of the LaPlaSS paper.
//!
//! It is fitted for the upper tail. In the lower tail, which is where collision probabilities
//! live, the fitted distribution can put all of its mass above the level while the true one
//! does not (a thin covariance grazing an ellipse: `tests/risk.rs` pins such a case), so it
//! under-reports risk; it is kept for comparison with the paper and for speed.

use super::special::{ncx2_cdf, ncx2_sf};
use super::{Chi2Term, RiskError};

/// The fitted `chi2_l(d)` and the affine map from the level of the sum to its level.
#[derive(Debug, Clone, Copy)]
struct Fit {
    c1: f64,
    c2: f64,
    a: f64,
    l: f64,
    d: f64,
}

impl Fit {
    fn new(terms: &[Chi2Term]) -> Result<Self, RiskError> {
        // c_k = sum l_i^k h_i + k sum l_i^k delta_i: the k-th cumulant over 2^{k-1} (k-1)!.
        let mut c = [0.0f64; 5];
        for t in terms {
            let mut lk = 1.0;
            for (k, ck) in c.iter_mut().enumerate().skip(1) {
                lk *= t.weight;
                *ck += lk * t.dof + k as f64 * lk * t.noncentrality;
            }
        }
        let s1 = c[3] / c[2].powf(1.5);
        let s2 = c[4] / (c[2] * c[2]);
        let (a, d, l) = if s1 * s1 > s2 {
            let a = 1.0 / (s1 - (s1 * s1 - s2).sqrt());
            let d = s1 * a * a * a - a * a;
            (a, d, a * a - 2.0 * d)
        } else {
            (1.0 / s1, 0.0, 1.0 / (s1 * s1))
        };
        if !(l > 0.0 && d >= 0.0 && a.is_finite()) {
            return Err(RiskError::InvalidForm(format!(
                "Liu-Tang-Zhang fit failed (l = {l}, d = {d}); weights must be positive"
            )));
        }
        Ok(Self { c1: c[1], c2: c[2], a, l, d })
    }

    /// The level of `chi2_l(d)` that corresponds to the level `q` of the sum:
    /// `t* = (q - c1)/sqrt(2 c2)` standardised, then `t* sqrt(2) a + l + d`.
    fn level(&self, q: f64) -> f64 {
        let t = (q - self.c1) / (2.0 * self.c2).sqrt();
        t * std::f64::consts::SQRT_2 * self.a + self.l + self.d
    }
}

/// LTZ estimate of `P(sum > q)`.
pub(crate) fn sf(terms: &[Chi2Term], q: f64) -> Result<f64, RiskError> {
    let fit = Fit::new(terms)?;
    Ok(ncx2_sf(fit.l, fit.d, fit.level(q)))
}

/// LTZ estimate of `P(sum <= q)`: the complement of [`sf`], evaluated as the lower tail of
/// the fitted distribution directly so that the approximation itself is not blurred by a
/// subtraction from one.
pub(crate) fn cdf(terms: &[Chi2Term], q: f64) -> Result<f64, RiskError> {
    let fit = Fit::new(terms)?;
    Ok(ncx2_cdf(fit.l, fit.d, fit.level(q)))
}
