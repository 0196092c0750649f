//! The exact lower tail `P(sum_i l_i (Z_i + u_i)^2 <= q)` of a weighted sum of up to three
//! noncentral chi-squares with one degree of freedom each (`Z` standard normal), by
//! conditioning and adaptive quadrature.
//!
//! Why this and not Ruben's series or Imhof's inversion: the collision probability is a lower
//! tail, often 1e-6..1e-12, and covariances in a flow tube range from tiny (the start) to
//! thin needles. Imhof computes `1/2 - integral/pi` and loses everything below ~1e-10 to the
//! subtraction; Ruben's series is a positive mixture (no cancellation) but needs on the order
//! of `max(l)/min(l)` plus `q/min(l)` terms, i.e. 1e4..1e6 for elongated or tiny covariances.
//! Conditioning on all coordinates but the last leaves an integrand that is positive, smooth
//! and, in the right coordinates, unimodal, so relative accuracy is kept down to any tail and
//! the cost does not grow with anisotropy.
//!
//! With `w = z + u` the region is the ellipse (ellipsoid) `sum l_i w_i^2 <= q` under the
//! density of `N(u, I)`. In 2-D, integrate out `w2` exactly (a normal band probability) and
//! substitute `w1 = R sin(t)`, `R = sqrt(q/l1)`, so that the band half-width is
//! `rho cos(t)`, `rho = sqrt(q/l2)`:
//!
//! `P = int_{-pi/2}^{pi/2} phi(R sin t - u1) G(rho cos t; u2) R cos t dt`,
//! `G(r; u) = P(|Z + u| <= r)`.
//!
//! The substitution removes the square-root singularity of the band width at the ends of the
//! ellipse. It is carried out in the half-angle variable `x = tan(t/2)` in `[-1, 1]`, where
//! `sin t = 2x/(1+x^2)`, `cos t = (1-x^2)/(1+x^2)` and `dt = 2 dx/(1+x^2)`: the same smooth
//! integrand without trigonometric functions. In 3-D the outer variable is treated the same
//! way and the inner integral is the 2-D problem at the level `q cos^2 t`.
//!
//! The integrand is not searched for blindly. In `w1` it is log-concave: `G(r)` is log-concave
//! and increasing in `r` (Prekopa: the band indicator is jointly log-concave in `(z, r)`), and
//! `r(w1) = sqrt((q - l1 w1^2)/l2)` is concave, so `ln G(r(w1))` is concave; in 3-D the inner
//! 2-D probability is a marginal of a log-concave density over a convex set, log-concave again.
//! The integrand is therefore unimodal in `x` too (a monotone change of variable). The mode is
//! found by a safeguarded Newton (2-D, analytic derivatives) or secant (3-D) iteration, the
//! width `s` from the curvature there, and breakpoints are laid at the mode and at
//! `mode +- 5.5 s 2^k` until the log-integrand has fallen by DROP (log-concavity then bounds
//! what is left, see [`DROP`]) or the end of the range is reached. A peak that is narrow
//! compared with the range (tiny covariance, far-away mean) is thus always straddled by
//! breakpoints, and the adaptive Gauss-Kronrod rule only refines smooth pieces: 21 points
//! where the mass is, 7 where the integrand is already e^-15 below its peak.
//! Everything is carried in logarithms relative to the peak, so probabilities far below the
//! smallest double are still computed to full relative accuracy (and underflow to 0 only at the
//! very end).
//!
//! Cost (release build, one core): a 2-D probability takes 40..150 integrand evaluations,
//! 3-6 microseconds, 12 at the 99th percentile of random thin and tiny covariances at the rim
//! of an obstacle; a 3-D one nests ~50 2-D ones, 0.1-0.3 ms, 0.45 ms at that 99th percentile.
//! Measured relative error against gx2 is below 3e-9 on the reference cases.

use super::quadrature::{integrate, Rule, K21, K7};
use super::special::{band, band_d2log, band_value, LN_SQRT_2PI};

/// Relative tolerance of the quadratures (the target is 1e-6 on the probability).
const REL_TOL: f64 = 1e-7;
/// Log-drop at a breakpoint past which the rest of that side is dropped. In `w` the integrand
/// `g = e^h` is log-concave, so beyond a point `b` where `h` has fallen by `D` from a point `a`
/// on the other side, `h` lies below its chord through `a` and `b` extended: the mass beyond
/// `b` is at most `e^-D` times the mass between `a` and `b` (both bounded by the same chord
/// slope). The integral in the half-angle variable is the same integral in `w`, so with
/// `D = 18` the neglected part is below 1.6e-8 of the total on each side.
const DROP: f64 = 18.0;
/// The first breakpoint away from the mode, in widths (a Gaussian peak has dropped by 15
/// there, and by 60 at the second).
const FIRST_STEP: f64 = 5.5;

/// One term `weight * (Z + shift)^2`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct UnitTerm {
    pub weight: f64,
    pub shift: f64,
}

/// `ln P(sum_i weight_i (Z_i + shift_i)^2 <= q)` for at most three terms, all weights `> 0`.
pub(crate) fn ln_cdf(terms: &[UnitTerm], q: f64) -> f64 {
    if terms.is_empty() {
        return if q >= 0.0 { 0.0 } else { f64::NEG_INFINITY };
    }
    // A NaN level fails every comparison and ends here too.
    if q.is_nan() || q <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if q.is_infinite() {
        return 0.0;
    }
    match terms {
        [t] => band(t.shift, (q / t.weight).sqrt()).ln(),
        [a, b] => {
            let pair = if outer_term(terms) == 0 { Pair::new(*a, *b) } else { Pair::new(*b, *a) };
            pair.ln_cdf(q, REL_TOL, None, false).ln_p
        }
        [_, _, _] => {
            let mut t = [terms[0], terms[1], terms[2]];
            let first = outer_term(&t);
            t.swap(0, first);
            let inner = if outer_term(&t[1..]) == 0 { Pair::new(t[1], t[2]) } else { Pair::new(t[2], t[1]) };
            Triple { outer: t[0], inner }.ln_cdf(q)
        }
        _ => panic!("the quadrature handles at most three terms"),
    }
}

/// Which term to integrate on the outside (of two or three); any choice is correct, but the
/// cost is not. The outer integrand carries the inner probability at the level `q - l_i w_i^2`, which
/// moves by about `2 l_i (|u_i| + 1)` per unit of `w_i` around the outer Gaussian; the inner
/// probability switches from ~1 to ~0 over a level range of the order of the standard
/// deviation of the inner sum, `sqrt(sum_j 2 l_j^2 (1 + 2 u_j^2))`. When that is small against
/// the former, the outer integrand has a sharp edge that the quadrature must resolve at every
/// level; the term maximising the ratio keeps the outer integrand smooth. (Near the rim of a
/// large obstacle with a small covariance that is the term with the smallest weight; for a
/// covariance as large as the obstacle, usually the largest.)
fn outer_term(t: &[UnitTerm]) -> usize {
    let var: Vec<f64> = t.iter().map(|x| 2.0 * x.weight * x.weight * (1.0 + 2.0 * x.shift * x.shift)).collect();
    let total: f64 = var.iter().sum();
    let score = |i: usize| (total - var[i]).max(0.0).sqrt() / (t[i].weight * (t[i].shift.abs() + 1.0));
    (0..t.len()).max_by(|&i, &j| score(i).total_cmp(&score(j))).unwrap_or(0)
}

/// The point of the ellipsoid `sum l_i w_i^2 = q` closest to `u` (the mean in whitened
/// coordinates) when `u` is outside, else `u` itself: where the mass of a far-away Gaussian
/// concentrates, used only as the starting point of the mode search. The closest point is
/// `w_i = u_i / (1 + tau l_i)` with `tau > 0` the root of a convex decreasing function, which
/// Newton's method from `tau = 0` approaches monotonically.
fn closest_point_guess(terms: &[UnitTerm], q: f64) -> Vec<f64> {
    let level = |tau: f64| -> (f64, f64) {
        let mut f = -q;
        let mut df = 0.0;
        for t in terms {
            let g = 1.0 + tau * t.weight;
            let w = t.shift / g;
            f += t.weight * w * w;
            df -= 2.0 * t.weight * t.weight * w * w / g;
        }
        (f, df)
    };
    let mut tau = 0.0;
    let (f0, _) = level(0.0);
    if f0 > 0.0 {
        for _ in 0..60 {
            let (f, df) = level(tau);
            let step = -f / df;
            if !step.is_finite() || step <= 0.0 {
                break;
            }
            tau += step;
            if step <= 1e-10 * tau {
                break;
            }
        }
    }
    terms.iter().map(|t| t.shift / (1.0 + tau * t.weight)).collect()
}

/// Half of the integration range in the half-angle variable.
const END: f64 = 1.0;

/// `(sin t, cos t, dt/dx)` at `t = 2 atan(x)`.
#[inline]
fn half_angle(x: f64) -> (f64, f64, f64) {
    let k = 2.0 / (1.0 + x * x);
    // (1 - x)(1 + x) is exact near the ends, where cos t is small.
    (k * x, 0.5 * k * (1.0 - x) * (1.0 + x), k)
}

/// The half-angle variable `x` with `R sin(2 atan x) = w`, kept strictly inside `(-1, 1)`
/// (the ends are where the integrand vanishes).
fn half_angle_of(w: f64, big_r: f64) -> f64 {
    let y = (w / big_r).clamp(-1.0, 1.0);
    let x = y / (1.0 + ((1.0 - y) * (1.0 + y)).sqrt());
    x.clamp(-END * (1.0 - 1e-12), END * (1.0 - 1e-12))
}

/// A piece whose larger end value is this far below the peak (in log) carries at most
/// ~e^-15 of the integral (by the bound of [`DROP`]), so the 7-point rule's few per cent are
/// well within tolerance there.
const TAIL_DROP: f64 = 15.0;

/// An upper bound on the width of the peak at `x`: in `w = R sin t` the log-integrand is the
/// Gaussian's `-(w - u)^2/2` plus a concave function, so its curvature is at least 1 and the
/// peak at most one unit wide in `w`, i.e. `1/(dw/dx) = 1/(R cos t dt/dx)` in `x` (capped at
/// the half-range). It keeps the breakpoints honest where the curvature could not be measured.
fn gaussian_width(big_r: f64, x: f64) -> f64 {
    let (_, c, k) = half_angle(x);
    (1.0 / (big_r * c * k)).min(END)
}

/// A point between `inner` and `outer` (log-drops from `h0` below `lo` and above `hi` there)
/// whose drop lies in `[lo, hi]`, by bisection; the last inner point if the window is not
/// found in 40 steps.
fn bracket<F: FnMut(f64) -> f64>(
    ln_f: &mut F,
    h0: f64,
    mut inner: (f64, f64),
    mut outer: (f64, f64),
    lo: f64,
    hi: f64,
) -> (f64, f64) {
    for _ in 0..40 {
        let m = 0.5 * (inner.0 + outer.0);
        let hm = ln_f(m);
        let drop = h0 - hm;
        if drop < lo {
            inner = (m, hm);
        } else if drop > hi {
            outer = (m, hm);
        } else {
            return (m, hm);
        }
    }
    inner
}

/// The pieces to integrate around a mode `t0` of width `s` (log-integrand `h0` there):
/// breakpoints at `t0 +- FIRST_STEP s 2^k` until `ln_f` has dropped by DROP below `h0` or the
/// end of `[-1, 1]` is reached. Pieces entirely TAIL_DROP below the peak get the 7-point
/// rule, the others the 21-point one.
///
/// A probe that has dropped by more than `2 DROP` means the log-integrand falls far faster
/// than the curvature at the mode said: an edge, e.g. the band probability of a thin
/// covariance switching off across the rim of a large ellipse. Bisection then finds a point
/// `b_hi` past the edge with a drop in `[DROP, 2 DROP]` and a point `b_lo` with a drop in
/// `[1, 3]` before it (unimodality makes the drop monotone on each side of the mode), so that
/// the edge gets a piece of its own instead of being hunted down by repeated bisection of the
/// integral.
fn pieces<F: FnMut(f64) -> f64>(mut ln_f: F, t0: f64, h0: f64, s: f64) -> Vec<(f64, f64, &'static Rule)> {
    let rule = |ha: f64, hb: f64| -> &'static Rule {
        if ha.max(hb) < h0 - TAIL_DROP {
            &K7
        } else {
            &K21
        }
    };
    let mut out = Vec::with_capacity(12);
    for dir in [-1.0, 1.0] {
        let (mut a, mut ha) = (t0, h0);
        let mut step = FIRST_STEP * s;
        loop {
            let t = t0 + dir * step;
            if t * dir >= END {
                out.push((a.min(dir * END), a.max(dir * END), rule(ha, f64::NEG_INFINITY)));
                break;
            }
            let ht = ln_f(t);
            if ht < h0 - 2.0 * DROP {
                let (b_hi, h_hi) = bracket(&mut ln_f, h0, (a, ha), (t, ht), DROP, 2.0 * DROP);
                let mut a1 = (a, ha);
                if h0 - ha < 1.0 {
                    let (b_lo, h_lo) = bracket(&mut ln_f, h0, (a, ha), (b_hi, h_hi), 1.0, 3.0);
                    if b_lo != a {
                        out.push((a.min(b_lo), a.max(b_lo), rule(ha, h_lo)));
                        a1 = (b_lo, h_lo);
                    }
                }
                out.push((a1.0.min(b_hi), a1.0.max(b_hi), rule(a1.1, h_hi)));
                break;
            }
            out.push((a.min(t), a.max(t), rule(ha, ht)));
            if ht < h0 - DROP {
                break;
            }
            (a, ha) = (t, ht);
            step *= 2.0;
        }
    }
    out
}

/// Two terms `l1 (Z1 + u1)^2 + l2 (Z2 + u2)^2`.
#[derive(Debug, Clone, Copy)]
struct Pair {
    l1: f64,
    u1: f64,
    l2: f64,
    u2: f64,
}

impl Pair {
    fn new(a: UnitTerm, b: UnitTerm) -> Self {
        Self { l1: a.weight, u1: a.shift, l2: b.weight, u2: b.shift.abs() }
    }

    /// `h = ln[phi(R sin t - u1) G(rho cos t)] + ln sqrt(2 pi)` at `t = 2 atan x` and its
    /// first two derivatives in `x` (from those in `t` by the chain rule, `dt/dx = k`,
    /// `d^2t/dx^2 = -k sin t`).
    fn h_derivs(&self, big_r: f64, rho: f64, x: f64) -> (f64, f64, f64) {
        let (s, c, k) = half_angle(x);
        let d = big_r * s - self.u1;
        let r = rho * c;
        let b = band(self.u2, r);
        let h = -0.5 * d * d + b.ln();
        let ht1 = -d * big_r * c - b.dlog * rho * s;
        let d2 = band_d2log(self.u2, r, b.dlog);
        let ht2 = -big_r * big_r * c * c + d * big_r * s + d2 * rho * rho * s * s - b.dlog * rho * c;
        (h, k * ht1, k * k * ht2 - k * s * ht1)
    }

    fn h(&self, big_r: f64, rho: f64, x: f64) -> f64 {
        let (s, c, _) = half_angle(x);
        let d = big_r * s - self.u1;
        let (mant, expo) = band_value(self.u2, rho * c);
        -0.5 * d * d + expo + mant.ln()
    }

    /// `ln P(Q <= q)` (and `d ln P / dq` when `want_dq`) to relative tolerance `tol`, the mode
    /// search starting from `start` when given (a nearby problem's mode) and from the
    /// closest-point guess otherwise.
    fn ln_cdf(&self, q: f64, tol: f64, start: Option<f64>, want_dq: bool) -> PairResult {
        let big_r = (q / self.l1).sqrt();
        let rho = (q / self.l2).sqrt();
        let mut t = match start {
            Some(t) if t.abs() < END => t,
            _ => {
                let guess = closest_point_guess(
                    &[UnitTerm { weight: self.l1, shift: self.u1 }, UnitTerm { weight: self.l2, shift: self.u2 }],
                    q,
                );
                half_angle_of(guess[0], big_r)
            }
        };

        // Safeguarded Newton on h'(x): h' > 0 left of the mode and < 0 right of it (h' -> -+inf
        // at +-1), so a sign bracket is kept and bisection replaces any Newton step that
        // leaves it. The mode only places breakpoints, so a thousandth of a width will do.
        let (mut lo, mut hi) = (-END, END);
        let (mut h0, mut h2_0);
        let mut iters = 0;
        loop {
            let (h, h1, h2) = self.h_derivs(big_r, rho, t);
            h0 = h;
            h2_0 = h2;
            if h1 > 0.0 {
                lo = t;
            } else if h1 < 0.0 {
                hi = t;
            } else {
                break;
            }
            let mut next = if h2 < 0.0 && h2.is_finite() && h1.is_finite() { t - h1 / h2 } else { f64::NAN };
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            let width = if h2 < 0.0 { 1.0 / (-h2).sqrt() } else { f64::INFINITY };
            let step = (next - t).abs();
            iters += 1;
            if step <= 1e-3 * width.min(1.0) || hi - lo <= 4.0 * f64::EPSILON || iters >= 200 {
                break;
            }
            t = next;
        }
        let width = if h2_0 < 0.0 && h2_0.is_finite() {
            (1.0 / (-h2_0).sqrt()).min(gaussian_width(big_r, t))
        } else {
            gaussian_width(big_r, t)
        };
        let pts = pieces(|x| self.h(big_r, rho, x), t, h0, width);

        let (u1, u2) = (self.u1, self.u2);
        let integral = if want_dq {
            let half_over_q = 0.5 / q;
            integrate(
                |x| {
                    let (s, c, k) = half_angle(x);
                    let d = big_r * s - u1;
                    let b = band(u2, rho * c);
                    let f = (-0.5 * d * d + b.expo - h0).exp() * b.mant * big_r * c * k;
                    // d/dq of ln[integrand]: R and rho scale as sqrt(q).
                    let dq = (-d * big_r * s + b.dlog * rho * c) * half_over_q + half_over_q;
                    [f, f * dq]
                },
                &pts,
                tol,
                0.0,
            )
        } else {
            integrate(
                |x| {
                    let (s, c, k) = half_angle(x);
                    let d = big_r * s - u1;
                    let (mant, expo) = band_value(u2, rho * c);
                    [(-0.5 * d * d + expo - h0).exp() * mant * big_r * c * k, 0.0]
                },
                &pts,
                tol,
                0.0,
            )
        };
        PairResult { ln_p: h0 - LN_SQRT_2PI + integral[0].ln(), dln_dq: integral[1] / integral[0], mode: t }
    }
}

/// What [`Pair::ln_cdf`] returns.
#[derive(Debug, Clone, Copy)]
struct PairResult {
    ln_p: f64,
    dln_dq: f64,
    /// The mode of the integrand in the angle: the start for a neighbouring level.
    mode: f64,
}

/// Three terms: the outer one integrated like the first term of a pair, the inner two by
/// [`Pair`] at the level `q cos^2 t`.
struct Triple {
    outer: UnitTerm,
    inner: Pair,
}

impl Triple {
    fn ln_cdf(&self, q: f64) -> f64 {
        let (l1, u1) = (self.outer.weight, self.outer.shift);
        let big_r = (q / l1).sqrt();
        // The inner problems at neighbouring outer angles have neighbouring modes: each inner
        // mode search starts from the last one.
        let inner_mode = std::cell::Cell::new(None::<f64>);
        let inner = |level: f64, tol: f64, want_dq: bool| -> PairResult {
            let r = self.inner.ln_cdf(level, tol, inner_mode.get(), want_dq);
            if r.mode.is_finite() {
                inner_mode.set(Some(r.mode));
            }
            r
        };
        // Loose inner tolerance while searching: the mode only places breakpoints.
        let h_d = |x: f64| -> (f64, f64) {
            let (s, c, k) = half_angle(x);
            let d = big_r * s - u1;
            let r = inner(q * c * c, 1e-5, true);
            (-0.5 * d * d + r.ln_p, k * (-d * big_r * c - r.dln_dq * 2.0 * q * c * s))
        };
        let guess = closest_point_guess(
            &[
                self.outer,
                UnitTerm { weight: self.inner.l1, shift: self.inner.u1 },
                UnitTerm { weight: self.inner.l2, shift: self.inner.u2 },
            ],
            q,
        );
        let mut t = half_angle_of(guess[0], big_r);

        // Secant iteration on h'(x) inside a sign bracket, bisecting whenever the secant step
        // leaves the bracket or the bracket stops shrinking.
        let (mut lo, mut hi) = (-END, END);
        let (mut h0, mut g) = h_d(t);
        let mut prev: Option<(f64, f64)> = None;
        let mut slope = f64::NAN;
        let mut last_width = hi - lo;
        for iter in 0..100 {
            if g > 0.0 {
                lo = t;
            } else if g < 0.0 {
                hi = t;
            } else {
                break;
            }
            let mut next = match prev {
                Some((tp, gp)) if gp != g => {
                    slope = (g - gp) / (t - tp);
                    t - g / slope
                }
                _ => {
                    // First step: a probe of the scale of the Gaussian factor in x.
                    let (_, c, _) = half_angle(t);
                    let probe = (0.1 / (1.0 + big_r * c)).min(0.1);
                    t + probe * g.signum()
                }
            };
            if !(next > lo && next < hi) || (iter % 4 == 3 && hi - lo > 0.5 * last_width) {
                next = 0.5 * (lo + hi);
            }
            if iter % 4 == 3 {
                last_width = hi - lo;
            }
            let width = if slope < 0.0 { 1.0 / (-slope).sqrt() } else { f64::INFINITY };
            // Converged once a secant slope exists and the step is a hundredth of a width.
            if (slope.is_finite() && (next - t).abs() <= 1e-2 * width.min(1.0)) || hi - lo <= 4.0 * f64::EPSILON {
                break;
            }
            prev = Some((t, g));
            t = next;
            (h0, g) = h_d(t);
        }
        let width = if slope < 0.0 && slope.is_finite() { 1.0 / (-slope).sqrt() } else { END };
        let width = width.min(gaussian_width(big_r, t));
        let ln_f = |x: f64| -> f64 {
            let (s, c, _) = half_angle(x);
            let d = big_r * s - u1;
            -0.5 * d * d + inner(q * c * c, 1e-5, false).ln_p
        };
        let pts = pieces(ln_f, t, h0, width);
        // The core pieces need the inner probabilities to full accuracy; the tail pieces carry
        // less than e^-15 of the integral, so a 1e-4 inner tolerance is ample there.
        let (core, tails): (Vec<_>, Vec<_>) = pts.into_iter().partition(|p| std::ptr::eq(p.2, &K21));
        let outer = |inner_tol: f64| {
            move |x: f64| {
                let (s, c, k) = half_angle(x);
                let d = big_r * s - u1;
                let lp = inner(q * c * c, inner_tol, false).ln_p;
                [(-0.5 * d * d + lp - h0).exp() * big_r * c * k, 0.0]
            }
        };
        let core_total = integrate(outer(REL_TOL), &core, REL_TOL, 0.0)[0];
        let tail_total = integrate(outer(1e-4), &tails, 1e-3, REL_TOL * core_total)[0];
        h0 - LN_SQRT_2PI + (core_total + tail_total).ln()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(terms: &[(f64, f64)], q: f64) -> f64 {
        let t: Vec<UnitTerm> = terms.iter().map(|&(weight, shift)| UnitTerm { weight, shift }).collect();
        ln_cdf(&t, q).exp()
    }

    #[test]
    fn two_equal_central_terms_are_an_exponential() {
        // l (Z1^2 + Z2^2) <= q  <=>  chi2_2 <= q/l: P = 1 - exp(-q/(2l)).
        for &(l, q) in &[(1.0f64, 1.0f64), (0.01, 1.0), (100.0, 1.0), (1e-6, 3.0), (1e4, 1e-3)] {
            let exact = -(-q / (2.0 * l)).exp_m1();
            let got = p(&[(l, 0.0), (l, 0.0)], q);
            assert!(((got - exact) / exact).abs() < 1e-9, "l={l} q={q}: {got} vs {exact}");
        }
    }

    #[test]
    fn three_equal_central_terms_are_a_chi3() {
        // P(chi2_3 <= x) = erf(sqrt(x/2)) - sqrt(2x/pi) exp(-x/2).
        for &(l, q) in &[(1.0, 1.0), (0.05, 1.0), (30.0, 1.0)] {
            let x: f64 = q / l;
            let exact = if x < 1e-2 {
                // Series: (x/2)^{3/2} / Gamma(5/2) (1 - 3x/10 + ...).
                (0.5 * x).powf(1.5) / (0.75 * std::f64::consts::PI.sqrt()) * (1.0 - 0.3 * x)
            } else {
                libm::erf((0.5 * x).sqrt()) - (2.0 * x / std::f64::consts::PI).sqrt() * (-0.5 * x).exp()
            };
            let got = p(&[(l, 0.0), (l, 0.0), (l, 0.0)], q);
            assert!(((got - exact) / exact).abs() < 1e-8, "l={l}: {got} vs {exact}");
        }
    }

    #[test]
    fn a_far_tail_is_computed_below_the_smallest_double() {
        // Equal weights: P = P(chi2_2(d) <= q/l); with the mean 60 standard units away from a
        // unit disc the probability is ~e^-1770, far below f64's range; its logarithm is finite
        // and close to the Laplace estimate -(60-1)^2/2 + ln(...).
        let lp = ln_cdf(&[UnitTerm { weight: 1.0, shift: 60.0 }, UnitTerm { weight: 1.0, shift: 0.0 }], 1.0);
        assert!(lp.is_finite() && lp < -1740.0 && lp > -1760.0, "{lp}");
    }
}
