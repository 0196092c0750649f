//! Collision risk of a Gaussian state against ellipsoidal obstacles, per step and along a
//! probabilistic flow tube (the paper's "fast risk assessment", Algorithm 1).
//!
//! For `x ~ N(mu, S)` and the obstacle `{x : (x - c)^T E (x - c) <= 1}` the collision
//! probability is the lower tail `P(Q <= 1)` of the quadratic form `Q = (x - c)^T E (x - c)`.
//! [`reduce`] writes `Q` as a weighted sum of noncentral chi-squares,
//! `Q = offset + sum_i l_i chi2_1(delta_i)`; [`WeightedChi2`] evaluates its distribution by
//! * [`WeightedChi2::cdf`]: exact (conditional quadrature for up to three unit terms, see
//!   `exact.rs` for why; Ruben's positive series otherwise), accurate in the lower tail;
//! * [`WeightedChi2::ltz_cdf`] / [`WeightedChi2::ltz_sf`]: the Liu-Tang-Zhang approximation the
//!   paper uses, which under-reports in the lower tail;
//!
//! and [`collision_probability`] chooses between these and a Monte Carlo estimate in the
//! original coordinates by [`RiskMethod`]. [`path_risk`] combines the per-step probabilities
//! into the per-obstacle risk `R_k = 1 - prod_t (1 - p_kt)` (independence across steps, as in
//! the paper) and the total `sum_k R_k`.

mod exact;
mod ltz;
mod monte_carlo;
mod quadrature;
mod ruben;
mod special;

use laplass_problem::settings::RiskMethod;
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::flow_tube::{FlowTube, Gaussian};
use laplass_problem::obstacle::Ellipsoid;

/// Why a risk could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiskError {
    #[error("dimension mismatch: {what} has dimension {found}, expected {expected}")]
    DimensionMismatch { what: &'static str, expected: usize, found: usize },
    #[error("{what} has a non-finite entry")]
    NonFinite { what: &'static str },
    #[error("{what} is not symmetric")]
    NotSymmetric { what: &'static str },
    #[error("covariance is not positive semidefinite (eigenvalue {min_eigenvalue:e})")]
    CovarianceNotPositiveSemidefinite { min_eigenvalue: f64 },
    #[error("obstacle shape matrix is not positive definite (eigenvalue {min_eigenvalue:e})")]
    ShapeNotPositiveDefinite { min_eigenvalue: f64 },
    #[error("invalid weighted chi-square: {0}")]
    InvalidForm(String),
    #[error("Monte Carlo needs at least one sample")]
    NoSamples,
    /// The stochastic model's samples are not all finite numbers: a NaN position lies in no
    /// obstacle, so counting them would call the plan safe on nothing.
    #[error("{count} of {total} sampled trajectories have a non-finite position (first at step {step}); the model or its metadata is corrupt: check it with `laplass eval-model`, or retrain it")]
    NonFiniteSamples { count: usize, total: usize, step: usize },
    #[error("{method} did not converge within {terms} terms")]
    NoConvergence { method: &'static str, terms: usize },
}

/// One term `weight * chi2_dof(noncentrality)` of a [`WeightedChi2`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Chi2Term {
    pub weight: f64,
    pub dof: f64,
    pub noncentrality: f64,
}

/// `offset + sum_i weight_i chi2_{dof_i}(noncentrality_i)`, independent terms, all weights
/// positive (as the quadratic form of a Gaussian against an ellipsoid always gives).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightedChi2 {
    pub terms: Vec<Chi2Term>,
    pub offset: f64,
}

impl WeightedChi2 {
    fn validate(&self) -> Result<(), RiskError> {
        for t in &self.terms {
            if !(t.weight > 0.0 && t.weight.is_finite()) {
                return Err(RiskError::InvalidForm(format!("weight {} is not positive and finite", t.weight)));
            }
            if !(t.dof > 0.0 && t.dof.is_finite()) {
                return Err(RiskError::InvalidForm(format!("degrees of freedom {} are not positive", t.dof)));
            }
            if !(t.noncentrality >= 0.0 && t.noncentrality.is_finite()) {
                return Err(RiskError::InvalidForm(format!("noncentrality {} is negative", t.noncentrality)));
            }
        }
        if !self.offset.is_finite() {
            return Err(RiskError::InvalidForm("offset is not finite".into()));
        }
        Ok(())
    }

    /// The terms with integer degrees of freedom split into one-dof terms `l (Z + u)^2`,
    /// a `chi2_h(delta)` becoming `h` terms of shift `sqrt(delta/h)` (only the total
    /// noncentrality matters); `None` if some dof is not an integer.
    fn unit_terms(&self) -> Option<Vec<exact::UnitTerm>> {
        let mut out = Vec::new();
        for t in &self.terms {
            if t.dof.fract() != 0.0 || t.dof > 16.0 {
                return None;
            }
            let h = t.dof as usize;
            let shift = (t.noncentrality / t.dof).sqrt();
            out.extend(std::iter::repeat_n(exact::UnitTerm { weight: t.weight, shift }, h));
        }
        Some(out)
    }

    /// Exact `P(X <= q)`. Up to three unit-dof terms (every 2-D and 3-D collision
    /// probability) go to the conditional quadrature of `exact.rs` (quadrature tolerance 1e-7
    /// relative in every tail; a few microseconds in 2-D, ~0.1 ms in 3-D); larger or
    /// fractional-dof sums to Ruben's series, which can return [`RiskError::NoConvergence`]
    /// for very unequal weights. Where a Chernoff bound shows the answer rounds to 0 or to 1
    /// in `f64`, that is returned without integrating.
    pub fn cdf(&self, q: f64) -> Result<f64, RiskError> {
        self.validate()?;
        let level = q - self.offset;
        if self.ln_chernoff_lower(level) < LN_UNDERFLOW {
            // The probability is below the smallest subnormal: 0 is its correctly rounded value.
            return Ok(0.0);
        }
        if self.ln_chernoff_upper(level) < LN_HALF_ULP_OF_ONE {
            // The complement is below half an ulp of 1: 1 is the correctly rounded value.
            return Ok(1.0);
        }
        match self.unit_terms() {
            Some(units) if units.len() <= 3 => Ok(exact::ln_cdf(&units, level).exp().min(1.0)),
            _ => self.cdf_ruben(q),
        }
    }

    /// `ln` of the Chernoff bound `P(X <= q) <= inf_{t > 0} e^{tq} E[e^{-tX}]` (offset
    /// already subtracted from `q`), stopping as soon as it is below [`LN_UNDERFLOW`]. With
    /// `K(t) = sum_i h_i/2 ln(1 + 2 l_i t) + delta_i l_i t/(1 + 2 l_i t)` the exponent
    /// `f(t) = t q - K(t)` is convex with `f(0) = 0`, and `f'` is concave and increasing, so
    /// Newton's method from `t = 0` climbs monotonically to the minimiser. Used to skip the
    /// quadrature where the answer underflows anyway (a far-away obstacle), which is most of
    /// the (obstacle, step) pairs of a plan.
    fn ln_chernoff_lower(&self, q: f64) -> f64 {
        if self.terms.is_empty() {
            return if q >= 0.0 { 0.0 } else { f64::NEG_INFINITY };
        }
        if q <= 0.0 {
            return f64::NEG_INFINITY;
        }
        let eval = |t: f64| -> (f64, f64, f64) {
            let (mut k, mut k1, mut k2) = (0.0, 0.0, 0.0);
            for term in &self.terms {
                let (l, h, d) = (term.weight, term.dof, term.noncentrality);
                let g = 1.0 / (1.0 + 2.0 * l * t);
                k += 0.5 * h * (2.0 * l * t).ln_1p() + d * l * t * g;
                k1 += h * l * g + d * l * g * g;
                k2 += -2.0 * h * l * l * g * g - 4.0 * d * l * l * g * g * g;
            }
            (t * q - k, q - k1, -k2)
        };
        let mut t = 0.0;
        let mut best = 0.0f64;
        for _ in 0..50 {
            let (f, f1, f2) = eval(t);
            best = best.min(f);
            if best < LN_UNDERFLOW || f1 >= 0.0 || f2.is_nan() || f2 <= 0.0 {
                break;
            }
            let step = -f1 / f2;
            t += step;
            if step <= 1e-6 * t {
                break;
            }
        }
        best
    }

    /// `ln` of the Chernoff bound on the upper tail, `P(X > q) <= inf e^{-tq} E[e^{tX}]` over
    /// `0 < t < 1/(2 max l)`, stopping as soon as it is below [`LN_HALF_ULP_OF_ONE`]. The
    /// exponent `f(t) = -tq + sum_i -h_i/2 ln(1 - 2 l_i t) + delta_i l_i t/(1 - 2 l_i t)` is
    /// convex and its derivative convex, so Newton's method may overshoot the minimiser once
    /// (a step past the pole is halved back towards it) and then descends to it from the right.
    fn ln_chernoff_upper(&self, q: f64) -> f64 {
        if self.terms.is_empty() {
            return if q >= 0.0 { f64::NEG_INFINITY } else { 0.0 };
        }
        let lmax = self.terms.iter().map(|t| t.weight).fold(0.0, f64::max);
        let pole = 0.5 / lmax;
        let eval = |t: f64| -> (f64, f64, f64) {
            let (mut f, mut f1, mut f2) = (-t * q, -q, 0.0);
            for term in &self.terms {
                let (l, h, d) = (term.weight, term.dof, term.noncentrality);
                let g = 1.0 / (1.0 - 2.0 * l * t);
                f += -0.5 * h * (-2.0 * l * t).ln_1p() + d * l * t * g;
                f1 += h * l * g + d * l * g * g;
                f2 += 2.0 * h * l * l * g * g + 4.0 * d * l * l * g * g * g;
            }
            (f, f1, f2)
        };
        let mut t = 0.0;
        let mut best = 0.0f64;
        for _ in 0..60 {
            let (f, f1, f2) = eval(t);
            best = best.min(f);
            if best < LN_HALF_ULP_OF_ONE || f1 == 0.0 || f2.is_nan() || f2 <= 0.0 {
                break;
            }
            let mut next = t - f1 / f2;
            if next >= pole {
                next = 0.5 * (t + pole);
            }
            if next <= 0.0 || (next - t).abs() <= 1e-9 * t {
                break;
            }
            t = next;
        }
        best
    }

    /// `P(X <= q)` by Ruben's series (positive mixture of central chi-square cdfs), for any
    /// number of terms and real degrees of freedom; slow when the weights are very unequal
    /// or `q` is large compared with the smallest weight.
    pub fn cdf_ruben(&self, q: f64) -> Result<f64, RiskError> {
        self.validate()?;
        let level = q - self.offset;
        if self.terms.is_empty() {
            return Ok(if level >= 0.0 { 1.0 } else { 0.0 });
        }
        ruben::cdf(&self.terms, level)
    }

    /// Liu-Tang-Zhang estimate of the upper tail `P(X > q)`.
    pub fn ltz_sf(&self, q: f64) -> Result<f64, RiskError> {
        self.validate()?;
        let level = q - self.offset;
        if self.terms.is_empty() {
            return Ok(if level >= 0.0 { 0.0 } else { 1.0 });
        }
        ltz::sf(&self.terms, level)
    }

    /// Liu-Tang-Zhang estimate of the lower tail `P(X <= q)` (the complement of
    /// [`Self::ltz_sf`], computed without the subtraction).
    pub fn ltz_cdf(&self, q: f64) -> Result<f64, RiskError> {
        self.validate()?;
        let level = q - self.offset;
        if self.terms.is_empty() {
            return Ok(if level >= 0.0 { 1.0 } else { 0.0 });
        }
        ltz::cdf(&self.terms, level)
    }
}

/// Below `e^-746` a probability rounds to zero in `f64`.
const LN_UNDERFLOW: f64 = -746.0;

/// `ln 2^-54`: a probability within this of 1 rounds to 1 in `f64`.
const LN_HALF_ULP_OF_ONE: f64 = -37.43;

/// Largest absolute entry, the scale for the symmetry and rank tolerances.
fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.iter().fold(0.0f64, |a, x| a.max(x.abs()))
}

/// Checks a matrix for finiteness and symmetry (to 1e-9 of its largest entry) and returns
/// its symmetric part.
fn symmetric(m: &DMatrix<f64>, what: &'static str) -> Result<DMatrix<f64>, RiskError> {
    if m.iter().any(|x| !x.is_finite()) {
        return Err(RiskError::NonFinite { what });
    }
    let tol = 1e-9 * max_abs(m);
    for i in 0..m.nrows() {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > tol {
                return Err(RiskError::NotSymmetric { what });
            }
        }
    }
    Ok((m + m.transpose()) * 0.5)
}

fn check_dims(g: &Gaussian, obstacle: &Ellipsoid) -> Result<usize, RiskError> {
    let n = g.mean.len();
    let dims = [
        ("covariance rows", g.cov.nrows()),
        ("covariance columns", g.cov.ncols()),
        ("obstacle centre", obstacle.center.len()),
        ("obstacle shape rows", obstacle.shape.nrows()),
        ("obstacle shape columns", obstacle.shape.ncols()),
    ];
    if n == 0 {
        return Err(RiskError::DimensionMismatch { what: "mean", expected: 1, found: 0 });
    }
    for (what, found) in dims {
        if found != n {
            return Err(RiskError::DimensionMismatch { what, expected: n, found });
        }
    }
    if g.mean.iter().any(|x| !x.is_finite()) {
        return Err(RiskError::NonFinite { what: "mean" });
    }
    if obstacle.center.iter().any(|x| !x.is_finite()) {
        return Err(RiskError::NonFinite { what: "obstacle centre" });
    }
    Ok(n)
}

/// `S = L L^T` with `L = V_r D_r^{1/2}` (`n x r`) over the eigenvalues of `S` that are not
/// zero to rounding.
struct CovFactor {
    /// `L`, `n x r`.
    factor: DMatrix<f64>,
    /// The kept eigenvectors `V_r`, `n x r`.
    vecs: DMatrix<f64>,
    /// The kept eigenvalues `D_r`.
    vals: DVector<f64>,
}

/// Factors the covariance into a [`CovFactor`].
///
/// Eigenvalues below `-1e-10 max|eig|` make the covariance indefinite: an error. Eigenvalues
/// up to `1e-12 max|eig|` in magnitude are treated as exactly zero: the distribution is then
/// degenerate (it lives on a lower-dimensional affine subspace), which the reduction handles
/// exactly rather than by adding jitter. A variance ratio below 1e-12 is past what the
/// entries of `S` resolve anyway (rounding an entry perturbs an eigenvalue by ~1e-16 of the
/// largest). A zero covariance gives `r = 0`: the collision probability is then the
/// indicator of the mean lying inside the obstacle.
fn covariance_factor(cov: &DMatrix<f64>) -> Result<CovFactor, RiskError> {
    let s = symmetric(cov, "covariance")?;
    let n = s.nrows();
    let eig = SymmetricEigen::new(s);
    let scale = eig.eigenvalues.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let min = eig.eigenvalues.iter().copied().fold(f64::INFINITY, f64::min);
    if min < -1e-10 * scale {
        return Err(RiskError::CovarianceNotPositiveSemidefinite { min_eigenvalue: min });
    }
    let keep: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] > 1e-12 * scale).collect();
    let vecs = DMatrix::from_fn(n, keep.len(), |i, j| eig.eigenvectors[(i, keep[j])]);
    let vals = DVector::from_iterator(keep.len(), keep.iter().map(|&i| eig.eigenvalues[i]));
    let factor = DMatrix::from_fn(n, keep.len(), |i, j| vecs[(i, j)] * vals[j].sqrt());
    Ok(CovFactor { factor, vecs, vals })
}

/// The obstacle's shape matrix, symmetric and checked positive definite.
fn shape_matrix(obstacle: &Ellipsoid) -> Result<DMatrix<f64>, RiskError> {
    let e = symmetric(&obstacle.shape, "obstacle shape")?;
    let eig = SymmetricEigen::new(e.clone());
    let min = eig.eigenvalues.iter().copied().fold(f64::INFINITY, f64::min);
    if min.is_nan() || min <= 0.0 {
        return Err(RiskError::ShapeNotPositiveDefinite { min_eigenvalue: min });
    }
    Ok(e)
}

/// The quadratic form `Q = (x - c)^T E (x - c)`, `x ~ N(mu, S)`, as
/// `offset + sum_i l_i (Z_i + u_i)^2`, i.e. a [`WeightedChi2`] with one degree of freedom per
/// term and noncentralities `u_i^2`.
///
/// With `S = L L^T` (`L = V D^{1/2}` from the eigen-decomposition of `S`, so that a singular
/// covariance is handled, see below), `x = mu + L z` and `d = mu - c`:
/// `Q = (d + L z)^T E (d + L z)`. Let `M = L^T E L = P diag(l) P^T`.
/// * Full rank: `Q = (z + L^-1 d)^T M (z + L^-1 d)`, so `u = P^T D^{-1/2} V^T d` and the
///   offset is zero.
/// * Rank `r < n` (zero variance in some directions): completing the square in `z`,
///   `u = diag(l)^-1 P^T L^T E d` and the offset is `d_perp^T E d_perp` with
///   `d_perp = d - L P u`, the part of `d` that no draw can cancel (the E-distance from the
///   centre to the affine subspace the state lives on). With `r = 0` the form is the constant
///   `d^T E d`.
pub fn reduce(g: &Gaussian, obstacle: &Ellipsoid) -> Result<WeightedChi2, RiskError> {
    check_dims(g, obstacle)?;
    let e = shape_matrix(obstacle)?;
    let CovFactor { factor, vecs, vals } = covariance_factor(&g.cov)?;
    let n = g.mean.len();
    let r = factor.ncols();
    let d = &g.mean - &obstacle.center;
    if r == 0 {
        return Ok(WeightedChi2 { terms: Vec::new(), offset: d.dot(&(&e * &d)) });
    }
    let m = factor.transpose() * &e * &factor;
    let m = (&m + m.transpose()) * 0.5;
    let eig = SymmetricEigen::new(m);
    let l = eig.eigenvalues;
    let p = eig.eigenvectors;
    let (u, offset) = if r == n {
        let whitened = DVector::from_iterator(r, (0..r).map(|j| vecs.column(j).dot(&d) / vals[j].sqrt()));
        (p.transpose() * whitened, 0.0)
    } else {
        let y = p.transpose() * (factor.transpose() * (&e * &d));
        let u = DVector::from_iterator(r, (0..r).map(|i| y[i] / l[i]));
        let d_perp = &d - &factor * (&p * &u);
        (u, d_perp.dot(&(&e * &d_perp)))
    };
    let terms = (0..r).map(|i| Chi2Term { weight: l[i], dof: 1.0, noncentrality: u[i] * u[i] }).collect();
    Ok(WeightedChi2 { terms, offset })
}

/// `P((x - c)^T E (x - c) <= 1)` for `x ~ N(g.mean, g.cov)` and the obstacle `{c, E}`, in any
/// dimension (the exact method is fastest in 2-D and 3-D).
///
/// Errors: mismatched dimensions, non-finite entries, a non-symmetric or indefinite
/// covariance, a shape matrix that is not positive definite, zero Monte Carlo samples. A
/// positive semidefinite but singular covariance is not an error (see [`reduce`]): e.g. a
/// zero covariance gives 1 if the mean is inside the obstacle and 0 if not.
pub fn collision_probability(g: &Gaussian, obstacle: &Ellipsoid, method: &RiskMethod) -> Result<f64, RiskError> {
    match *method {
        RiskMethod::Exact => reduce(g, obstacle)?.cdf(1.0),
        RiskMethod::Ltz => reduce(g, obstacle)?.ltz_cdf(1.0),
        RiskMethod::MonteCarlo { samples, seed } => {
            if samples == 0 {
                return Err(RiskError::NoSamples);
            }
            check_dims(g, obstacle)?;
            let e = shape_matrix(obstacle)?;
            let cf = covariance_factor(&g.cov)?;
            let d = &g.mean - &obstacle.center;
            Ok(monte_carlo::estimate(&d, &cf.factor, &e, samples, seed))
        }
    }
}

/// Collision risk along a flow tube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathRisk {
    /// `per_step[k][t]`: probability of being inside obstacle `k` at step `t`.
    pub per_step: Vec<Vec<f64>>,
    /// `R_k = 1 - prod_t (1 - per_step[k][t])`.
    pub per_obstacle: Vec<f64>,
    /// `by_step[k][t]`: the risk of entering obstacle `k` by step `t`, as `per_obstacle`
    /// counts it (so `by_step[k]` ends at `R_k`): the risk of a plan's first steps, which a
    /// ground station that replans in flight charges to the bound.
    #[serde(default)]
    pub by_step: Vec<Vec<f64>>,
    /// `sum_k R_k` (Algorithm 1's `risk`; a union bound over obstacles, so it can exceed 1).
    pub total: f64,
}

impl PathRisk {
    /// The risk of `per_step`, its steps combined as independent (the paper's Algorithm 1).
    pub fn of_independent_steps(per_step: Vec<Vec<f64>>) -> Self {
        // `union_of_independent` of each prefix, by a running sum of the logs.
        let by_step: Vec<Vec<f64>> = per_step
            .iter()
            .map(|p| {
                p.iter()
                    .scan(0.0, |log_none: &mut f64, &x| {
                        *log_none += (-x).ln_1p();
                        Some(-log_none.exp_m1())
                    })
                    .collect()
            })
            .collect();
        let per_obstacle: Vec<f64> = per_step.iter().map(|p| union_of_independent(p)).collect();
        let total = per_obstacle.iter().sum();
        PathRisk { per_step, per_obstacle, by_step, total }
    }

    /// The riskiest `(obstacle, step)`: the obstacle with the largest `R_k` and, within it,
    /// the step with the largest probability (the first on ties); `None` without obstacles
    /// or steps.
    pub fn riskiest(&self) -> Option<(usize, usize)> {
        let k = argmax(&self.per_obstacle)?;
        let t = argmax(&self.per_step[k])?;
        Some((k, t))
    }
}

fn argmax(v: &[f64]) -> Option<usize> {
    v.iter()
        .enumerate()
        .fold(None, |best: Option<(usize, f64)>, (i, &x)| match best {
            Some((_, b)) if x <= b || x.is_nan() => best,
            _ => Some((i, x)),
        })
        .map(|(i, _)| i)
}

/// `1 - prod_t (1 - p_t)` without losing tiny `p`: `-expm1(sum_t ln(1 - p_t))`.
fn union_of_independent(p: &[f64]) -> f64 {
    -p.iter().map(|&x| (-x).ln_1p()).sum::<f64>().exp_m1()
}

/// Risk of every step of `tube` (all of them, step 0 included: the caller decides what the
/// tube holds) against every obstacle, combined as in the paper's Algorithm 1.
///
/// The (obstacle, step) pairs are evaluated in parallel. With [`RiskMethod::MonteCarlo`] each
/// pair draws from its own stream, seeded from `(seed, obstacle, step)`, so the estimates at
/// different steps are independent and the result does not depend on the thread count.
pub fn path_risk(tube: &FlowTube, obstacles: &[Ellipsoid], method: &RiskMethod) -> Result<PathRisk, RiskError> {
    let steps = tube.steps.len();
    let flat: Vec<f64> = (0..obstacles.len() * steps)
        .into_par_iter()
        .map(|i| {
            let (k, t) = (i / steps, i % steps);
            let m = match *method {
                RiskMethod::MonteCarlo { samples, seed } => RiskMethod::MonteCarlo {
                    samples,
                    seed: monte_carlo::mix(seed ^ monte_carlo::mix(((k as u64) << 32) | t as u64)),
                },
                other => other,
            };
            collision_probability(&tube.steps[t], &obstacles[k], &m)
        })
        .collect::<Result<_, _>>()?;
    let per_step: Vec<Vec<f64>> =
        if steps == 0 { vec![Vec::new(); obstacles.len()] } else { flat.chunks(steps).map(<[f64]>::to_vec).collect() };
    Ok(PathRisk::of_independent_steps(per_step))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian(mean: &[f64], cov: &[f64]) -> Gaussian {
        let n = mean.len();
        Gaussian { mean: DVector::from_column_slice(mean), cov: DMatrix::from_row_slice(n, n, cov) }
    }

    #[test]
    fn reduction_preserves_mean_and_variance_of_the_form() {
        // E[Q] = tr(E S) + d^T E d and Var[Q] = 2 tr((ES)^2) + 4 d^T E S E d, in any basis.
        let g = gaussian(&[0.05, -0.02], &[9e-4, 4e-4, 4e-4, 3.6e-3]);
        let o = Ellipsoid::planar([0.2, 0.05], [0.1, 0.05], 0.5);
        let f = reduce(&g, &o).unwrap();
        let mean: f64 = f.offset + f.terms.iter().map(|t| t.weight * (1.0 + t.noncentrality)).sum::<f64>();
        let var: f64 = f.terms.iter().map(|t| 2.0 * t.weight * t.weight * (1.0 + 2.0 * t.noncentrality)).sum();
        let es = &o.shape * &g.cov;
        let d = &g.mean - &o.center;
        let m_ref = es.trace() + d.dot(&(&o.shape * &d));
        let v_ref = 2.0 * (&es * &es).trace() + 4.0 * d.dot(&(&o.shape * &g.cov * &o.shape * &d));
        assert!(((mean - m_ref) / m_ref).abs() < 1e-12);
        assert!(((var - v_ref) / v_ref).abs() < 1e-12);
        assert_eq!(f.offset, 0.0);
    }

    #[test]
    fn singular_covariance_reduces_to_fewer_terms_and_an_offset() {
        // Variance only along x; the mean sits 0.1 above the centre of a unit... ellipse with
        // semi-axes (0.2, 0.2): Q = ((x-c1)^2 + 0.1^2)/0.04, offset 0.25.
        let g = gaussian(&[0.0, 0.1], &[1e-2, 0.0, 0.0, 0.0]);
        let o = Ellipsoid::planar([0.0, 0.0], [0.2, 0.2], 0.0);
        let f = reduce(&g, &o).unwrap();
        assert_eq!(f.terms.len(), 1);
        assert!((f.offset - 0.25).abs() < 1e-12);
        assert!((f.terms[0].weight - 0.25).abs() < 1e-12);
        // P(0.25 Z^2 <= 0.75) = P(|Z| <= sqrt 3).
        let p = collision_probability(&g, &o, &RiskMethod::Exact).unwrap();
        let exact = libm::erf((1.5f64).sqrt());
        assert!((p - exact).abs() < 1e-12, "{p} vs {exact}");
    }

    #[test]
    fn zero_covariance_is_the_indicator_of_the_mean() {
        let o = Ellipsoid::planar([0.0, 0.0], [0.2, 0.1], 0.3);
        let inside = gaussian(&[0.05, 0.0], &[0.0; 4]);
        let outside = gaussian(&[0.5, 0.0], &[0.0; 4]);
        for m in [RiskMethod::Exact, RiskMethod::Ltz, RiskMethod::MonteCarlo { samples: 100, seed: 1 }] {
            assert_eq!(collision_probability(&inside, &o, &m).unwrap(), 1.0);
            assert_eq!(collision_probability(&outside, &o, &m).unwrap(), 0.0);
        }
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let o = Ellipsoid::planar([0.0, 0.0], [0.2, 0.1], 0.3);
        let indefinite = gaussian(&[0.0, 0.0], &[1e-2, 2e-2, 2e-2, 1e-2]);
        assert!(matches!(
            collision_probability(&indefinite, &o, &RiskMethod::Exact),
            Err(RiskError::CovarianceNotPositiveSemidefinite { .. })
        ));
        let asym = gaussian(&[0.0, 0.0], &[1e-2, 1e-3, 0.0, 1e-2]);
        assert!(matches!(
            collision_probability(&asym, &o, &RiskMethod::Ltz),
            Err(RiskError::NotSymmetric { what: "covariance" })
        ));
        let g3 = gaussian(&[0.0, 0.0, 0.0], &[1e-2, 0.0, 0.0, 0.0, 1e-2, 0.0, 0.0, 0.0, 1e-2]);
        assert!(matches!(collision_probability(&g3, &o, &RiskMethod::Exact), Err(RiskError::DimensionMismatch { .. })));
        let flat = Ellipsoid { center: DVector::zeros(2), shape: DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]) };
        let g = gaussian(&[0.0, 0.0], &[1e-2, 0.0, 0.0, 1e-2]);
        assert!(matches!(
            collision_probability(&g, &flat, &RiskMethod::Exact),
            Err(RiskError::ShapeNotPositiveDefinite { .. })
        ));
        assert_eq!(
            collision_probability(&g, &o, &RiskMethod::MonteCarlo { samples: 0, seed: 0 }),
            Err(RiskError::NoSamples)
        );
    }

    #[test]
    fn union_keeps_tiny_probabilities() {
        let p = vec![1e-17; 1000];
        assert!((union_of_independent(&p) - 1e-14).abs() < 1e-27);
        assert_eq!(union_of_independent(&[0.3, 1.0]), 1.0);
        assert!((union_of_independent(&[0.5, 0.5]) - 0.75).abs() < 1e-15);
    }

    #[test]
    fn method_names_round_trip_through_serde() {
        assert_eq!(serde_json::to_string(&RiskMethod::Exact).unwrap(), "\"exact\"");
        assert_eq!(serde_json::to_string(&RiskMethod::Ltz).unwrap(), "\"ltz\"");
        let mc = RiskMethod::MonteCarlo { samples: 10, seed: 3 };
        let s = serde_json::to_string(&mc).unwrap();
        assert_eq!(s, r#"{"mc":{"samples":10,"seed":3}}"#);
        assert_eq!(serde_json::from_str::<RiskMethod>(&s).unwrap(), mc);
        assert_eq!(mc.name(), "mc");
    }
}
