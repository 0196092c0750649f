//! Special functions for the risk module: the error function and its scaled complement
//! (which keep their relative accuracy far into the tail), the probability of a symmetric
//! band under a shifted normal, and the (non)central chi-square distribution functions built
//! on the regularised incomplete gamma function.
//!
//! The error functions use W. J. Cody's rational Chebyshev approximations ("Rational Chebyshev
//! approximations for the error function", Math. Comp. 23, 1969; the coefficients of his
//! public-domain CALERF), because the exact method evaluates them in its inner loop and they
//! give `erfcx` without any exponential: `erfc` then costs one `exp` instead of libm's two.
//! `lgamma` comes from `libm`.

#![allow(clippy::excessive_precision)] // Cody's coefficients, to his published digits.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// `ln sqrt(2 pi)`.
pub(crate) const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// `1/sqrt(pi)`.
const FRAC_1_SQRT_PI: f64 = 0.564_189_583_547_756_286_948_079_451_560_8;

/// Where Cody's first interval (a rational approximation of `erf`) ends.
const CODY_THRESH: f64 = 0.468_75;

/// `erf(x)` for `0 <= x <= 0.46875`: `x A(x^2) / B(x^2)`.
fn erf_small(x: f64) -> f64 {
    const A: [f64; 5] = [
        3.161_123_743_870_565_6,
        113.864_154_151_050_16,
        377.485_237_685_302_02,
        3_209.377_589_138_469_5,
        0.185_777_706_184_603_15,
    ];
    const B: [f64; 4] =
        [23.601_290_952_344_12, 244.024_637_934_444_17, 1_282.616_526_077_372_3, 2_844.236_833_439_170_6];
    let z = x * x;
    let mut num = A[4] * z;
    let mut den = z;
    for i in 0..3 {
        num = (num + A[i]) * z;
        den = (den + B[i]) * z;
    }
    x * (num + A[3]) / (den + B[3])
}

/// `erfcx(x) = exp(x^2) erfc(x)` for `x > 0.46875`: Cody's second (up to 4) and third
/// intervals, both rational in `x` or `1/x^2` with no exponential.
fn erfcx_large(x: f64) -> f64 {
    if x <= 4.0 {
        const C: [f64; 9] = [
            0.564_188_496_988_670_09,
            8.883_149_794_388_376,
            66.119_190_637_141_63,
            298.635_138_197_400_13,
            881.952_221_241_769_1,
            1_712.047_612_634_070_6,
            2_051.078_377_826_071_5,
            1_230.339_354_797_997_2,
            2.153_115_354_744_038_5e-8,
        ];
        const D: [f64; 8] = [
            15.744_926_110_709_835,
            117.693_950_891_312_5,
            537.181_101_862_009_9,
            1_621.389_574_566_690_2,
            3_290.799_235_733_459_6,
            4_362.619_090_143_247,
            3_439.367_674_143_721_6,
            1_230.339_354_803_749_4,
        ];
        let mut num = C[8] * x;
        let mut den = x;
        for i in 0..7 {
            num = (num + C[i]) * x;
            den = (den + D[i]) * x;
        }
        (num + C[7]) / (den + D[7])
    } else {
        const P: [f64; 6] = [
            0.305_326_634_961_232_34,
            0.360_344_899_949_804_44,
            0.125_781_726_111_229_25,
            0.016_083_785_148_742_277,
            6.587_491_615_298_378e-4,
            0.016_315_387_137_302_098,
        ];
        const Q: [f64; 5] = [
            2.568_520_192_289_822_4,
            1.872_952_849_923_460_5,
            0.527_905_102_951_428_4,
            0.060_518_341_312_441_32,
            0.002_335_204_976_268_691_8,
        ];
        if x >= 6.71e7 {
            return FRAC_1_SQRT_PI / x;
        }
        let z = 1.0 / (x * x);
        let mut num = P[5] * z;
        let mut den = z;
        for i in 0..4 {
            num = (num + P[i]) * z;
            den = (den + Q[i]) * z;
        }
        (FRAC_1_SQRT_PI - z * (num + P[4]) / (den + Q[4])) / x
    }
}

/// `exp(-x^2)` with `x^2` split into its rounded value and the exact rounding error (one fused
/// multiply-add), so that large `x` do not lose `x^2 * 2^-53` to the rounding of the square.
fn exp_neg_sq(x: f64) -> f64 {
    let hi = x * x;
    let lo = x.mul_add(x, -hi);
    (-hi).exp() * (1.0 - lo)
}

/// Scaled complementary error function `erfcx(x) = exp(x^2) erfc(x)` for `x >= 0`.
pub(crate) fn erfcx(x: f64) -> f64 {
    debug_assert!(x >= 0.0);
    if x <= CODY_THRESH {
        (x * x).exp() * (1.0 - erf_small(x))
    } else {
        erfcx_large(x)
    }
}

/// `erfc(x)` for `x >= 0` (the tests' reference formulas use it).
#[cfg(test)]
pub(crate) fn erfc(x: f64) -> f64 {
    if x <= CODY_THRESH {
        1.0 - erf_small(x)
    } else {
        exp_neg_sq(x) * erfcx_large(x)
    }
}

/// `erf(x)` for `x >= 0`.
pub(crate) fn erf(x: f64) -> f64 {
    if x <= CODY_THRESH {
        erf_small(x)
    } else {
        1.0 - exp_neg_sq(x) * erfcx_large(x)
    }
}

/// The probability of the band `|Z + u| <= r` (`Z` standard normal, `r >= 0`) written as
/// `mant * exp(expo)`, so that it stays representable far in the tail, together with
/// `dlog = d/dr ln P` (the quantity the mode search of the exact method needs).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Band {
    pub mant: f64,
    pub expo: f64,
    pub dlog: f64,
}

impl Band {
    pub fn ln(&self) -> f64 {
        self.expo + self.mant.ln()
    }
}

/// `P(-r <= Z + u <= r) = Phi(r - u) - Phi(-r - u)`, evaluated without cancellation.
///
/// With `u >= 0` (the band is symmetric, so the sign of `u` does not matter) put
/// `a = u - r` and `b = u + r`, the band being `Z in [a, b]` after reflection.
/// * `a < 0`: the band straddles 0 and `P = (erf(b/sqrt2) + erf(-a/sqrt2))/2`, a sum of two
///   non-negative terms.
/// * `a >= 0`: both ends lie in the upper tail, `P = Q(a) - Q(b)` with `Q` the normal survival
///   function. Writing `Q(x) = exp(-x^2/2) erfcx(x/sqrt2)/2` and using `b^2 - a^2 = 4ur`,
///   `P = Q(a) [ (1 - e^{-2ur}) + e^{-2ur} (1 - erfcx(b')/erfcx(a')) ]`: both brackets are
///   non-negative (erfcx decreases), so the difference of two tails is never formed.
///
/// The density of the band's edge is `phi(a) + phi(b) = phi(a)(1 + e^{-2ur})`, which gives
/// `dlog` without leaving the scaled representation.
pub(crate) fn band(u: f64, r: f64) -> Band {
    let u = u.abs();
    let a = u - r;
    let b = u + r;
    let e = (-2.0 * u * r).exp();
    if a < 0.0 {
        let p = 0.5 * (erf(b * FRAC_1_SQRT_2) + erf(-a * FRAC_1_SQRT_2));
        let dens = (-0.5 * a * a - LN_SQRT_2PI).exp() * (1.0 + e);
        Band { mant: p, expo: 0.0, dlog: dens / p }
    } else {
        let xa = a * FRAC_1_SQRT_2;
        let xb = b * FRAC_1_SQRT_2;
        let ea = erfcx(xa);
        let eb = erfcx(xb);
        let c = -(-2.0 * u * r).exp_m1() + e * ((ea - eb) / ea);
        // Q(a) = exp(-a^2/2) * ea / 2; Mills ratio Q(a)/phi(a) = sqrt(pi/2) * ea.
        let mills = (PI / 2.0).sqrt() * ea;
        Band { mant: 0.5 * ea * c, expo: -0.5 * a * a, dlog: (1.0 + e) / (mills * c) }
    }
}

/// The band probability alone, `(mant, expo)` with `P = mant * exp(expo)`: the integrand's
/// version of [`band`]. In the upper-tail case `P = e^{-a^2/2} [erfcx(a') - e^{-2ur}
/// erfcx(b')]/2`; the bracket is differenced directly once `2ur > 1/2`, where it cannot lose
/// more than a few bits, and through [`band`]'s cancellation-free form below that (a band
/// narrower than ~1/u, near the rim of the ellipse).
pub(crate) fn band_value(u: f64, r: f64) -> (f64, f64) {
    let u = u.abs();
    let a = u - r;
    let b = u + r;
    if a < 0.0 {
        (0.5 * (erf(b * FRAC_1_SQRT_2) + erf(-a * FRAC_1_SQRT_2)), 0.0)
    } else {
        let two_ur = 2.0 * u * r;
        let ea = erfcx(a * FRAC_1_SQRT_2);
        let mant = if two_ur > 40.0 {
            // The far edge's tail is below e^-40 of the near one's.
            0.5 * ea
        } else if two_ur > 0.5 {
            0.5 * (ea - (-two_ur).exp() * erfcx(b * FRAC_1_SQRT_2))
        } else {
            let eb = erfcx(b * FRAC_1_SQRT_2);
            0.5 * ea * (-(-two_ur).exp_m1() + (-two_ur).exp() * ((ea - eb) / ea))
        };
        (mant, -0.5 * a * a)
    }
}

/// `d^2/dr^2 ln P` of the band, from its first derivative `dlog` (see [`band`]):
/// with `G' = phi(a)(1 + e)` and `G'' = phi(a)(a - b e)`, `(ln G)'' = G''/G - (G'/G)^2`.
pub(crate) fn band_d2log(u: f64, r: f64, dlog: f64) -> f64 {
    let u = u.abs();
    let a = u - r;
    let b = u + r;
    let e = (-2.0 * u * r).exp();
    dlog * ((a - b * e) / (1.0 + e) - dlog)
}

/// `ln Gamma(x)` for `x > 0`.
pub(crate) fn ln_gamma(x: f64) -> f64 {
    libm::lgamma(x)
}

/// Regularised incomplete gamma functions `(P(a, x), Q(a, x))`, `a > 0`.
///
/// Below `x < a + 1` the power series `P = x^a e^-x / Gamma(a+1) * sum_n x^n / ((a+1)...(a+n))`
/// converges quickly and `P` is the small one; above it the continued fraction for `Q`
/// (evaluated by the modified Lentz method) does, and `Q` is the small one. The larger of
/// the two is formed as one minus the smaller, which loses nothing since it is at least ~0.4.
pub(crate) fn gamma_pq(a: f64, x: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    if x.is_infinite() {
        return (1.0, 0.0);
    }
    let ln_pref = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut n = a;
        for _ in 0..100_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term < sum * 1e-17 {
                break;
            }
        }
        let p = (ln_pref + sum.ln()).exp();
        (p, 1.0 - p)
    } else {
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..100_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        let q = (ln_pref + h.ln()).exp();
        (1.0 - q, q)
    }
}

/// `P(chi2_k <= x)`.
pub(crate) fn chi2_cdf(k: f64, x: f64) -> f64 {
    gamma_pq(0.5 * k, 0.5 * x).0
}

/// `x^a e^-x / Gamma(a + 1)`: the step between consecutive regularised incomplete gammas,
/// `P(a, x) = P(a + 1, x) + step(a, x)` and `Q(a + 1, x) = Q(a, x) + step(a, x)`.
fn gamma_step(a: f64, x: f64) -> f64 {
    (a * x.ln() - x - ln_gamma(a + 1.0)).exp()
}

/// The Poisson window that carries the noncentral chi-square mixture: `j` from `lo` to `hi`
/// around the mode of `Poisson(m)`, wide enough (ten standard deviations and some) that the
/// weights outside are below `e^-50` of the mode's.
fn poisson_window(m: f64) -> (usize, usize, usize) {
    let mode = m.floor();
    let half = (10.0 * m.sqrt() + 20.0).ceil();
    let lo = (mode - half).max(0.0) as usize;
    let hi = (mode + half) as usize;
    (lo, mode as usize, hi)
}

fn ln_poisson(j: usize, m: f64) -> f64 {
    j as f64 * m.ln() - m - ln_gamma(j as f64 + 1.0)
}

/// `P(chi2_k(d) <= x)` for the noncentral chi-square with `k > 0` degrees of freedom and
/// noncentrality `d >= 0`, as the Poisson mixture `sum_j Pois(j; d/2) P(k/2 + j, x/2)`.
///
/// The lower regularised gammas are generated downwards from the top of the window,
/// `P(a, x) = P(a + 1, x) + step`, which only adds positive terms. Below the Poisson window the
/// sum continues (the gamma factor grows as `j` falls, so in the lower tail the small-`j` terms
/// can dominate) until the terms are negligible and still falling.
pub(crate) fn ncx2_cdf(k: f64, d: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if d <= 0.0 {
        return chi2_cdf(k, x);
    }
    let m = 0.5 * d;
    let y = 0.5 * x;
    let (lo, mode, hi) = poisson_window(m);
    let mut a = 0.5 * k + hi as f64;
    let mut p = gamma_pq(a, y).0;
    let mut w = ln_poisson(hi, m).exp();
    let mut sum = 0.0;
    let mut prev = 0.0;
    let mut j = hi;
    loop {
        let term = w * p;
        sum += term;
        if j == 0 || (j < lo.min(mode) && term < 1e-17 * sum && term <= prev) {
            break;
        }
        prev = term;
        // Step from j to j - 1.
        a -= 1.0;
        p += gamma_step(a, y);
        w *= j as f64 / m;
        j -= 1;
    }
    sum.min(1.0)
}

/// `P(chi2_k(d) > x)`: the same mixture over upper regularised gammas, generated upwards from
/// the bottom of the window, `Q(a + 1, x) = Q(a, x) + step`, again adding positive terms only.
pub(crate) fn ncx2_sf(k: f64, d: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    if d <= 0.0 {
        return gamma_pq(0.5 * k, 0.5 * x).1;
    }
    let m = 0.5 * d;
    let y = 0.5 * x;
    let (lo, _, hi) = poisson_window(m);
    let mut a = 0.5 * k + lo as f64;
    let mut q = gamma_pq(a, y).1;
    let mut w = ln_poisson(lo, m).exp();
    let mut sum = 0.0;
    for j in lo..=hi {
        sum += w * q;
        q += gamma_step(a, y);
        a += 1.0;
        w *= m / (j as f64 + 1.0);
    }
    sum.min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    /// `ln P(Z > x)`, through erfcx in the upper tail so that it never underflows.
    fn ln_norm_sf(x: f64) -> f64 {
        if x >= 0.0 {
            -0.5 * x * x + (0.5 * erfcx(x * FRAC_1_SQRT_2)).ln()
        } else {
            (-0.5 * erfc(-x * FRAC_1_SQRT_2)).ln_1p()
        }
    }

    fn norm_sf(x: f64) -> f64 {
        if x >= 0.0 {
            0.5 * erfc(x * FRAC_1_SQRT_2)
        } else {
            1.0 - 0.5 * erfc(-x * FRAC_1_SQRT_2)
        }
    }

    #[test]
    fn error_functions_match_libm_and_known_values() {
        // erfcx(1) = e * erfc(1) = 0.42758357615580700...
        assert!(rel(erfcx(1.0), 0.427_583_576_155_807) < 1e-15);
        // erfcx(30) ~ 1/(30 sqrt(pi)) (1 - 1/1800 + 3/3240000 ...) = 0.018795888861416751...
        assert!(rel(erfcx(30.0), 0.018_795_888_861_416_751) < 1e-15);
        // Against libm (musl) across the intervals and their joins.
        let mut x = 0.0;
        while x < 26.0 {
            assert!(rel(erf(x).max(1e-300), libm::erf(x).max(1e-300)) < 4e-16, "erf {x}");
            assert!(rel(erfc(x), libm::erfc(x)) < 1e-14, "erfc {x}");
            x += 0.003_1;
        }
        for x in [CODY_THRESH, 4.0] {
            let (lo, hi) = (erfcx(x * (1.0 - 1e-15)), erfcx(x * (1.0 + 1e-15)));
            assert!(rel(lo, hi) < 1e-14, "join at {x}");
        }
    }

    #[test]
    fn normal_tail_logs_are_accurate_far_out() {
        // Q(10) = 7.6198530241604696e-24, Q(40) = 3.655893540915e-350 (ln = -804.6084420137538).
        assert!(rel(ln_norm_sf(10.0).exp(), 7.619_853_024_160_47e-24) < 1e-13);
        assert!(rel(ln_norm_sf(40.0), -804.608_442_013_753_8) < 1e-14);
        assert!(rel(ln_norm_sf(-3.0).exp(), 1.0 - 1.349_898_031_630_094_5e-3) < 1e-15);
    }

    #[test]
    fn band_agrees_with_direct_formula_and_keeps_tiny_values() {
        for &(u, r) in &[(0.0, 0.5), (0.3, 2.0), (2.0, 1.0), (5.0, 0.2), (1.0, 1e-6)] {
            let direct = norm_sf(-(r - u)) - norm_sf(-(-r - u));
            let b = band(u, r);
            assert!(rel(b.mant * b.expo.exp(), direct) < 1e-9, "u={u} r={r}");
            // d/dr ln P by central differences.
            let h = 1e-6 * r.max(1e-3);
            let fd = (band(u, r + h).ln() - band(u, r - h).ln()) / (2.0 * h);
            assert!(rel(b.dlog, fd) < 1e-5, "u={u} r={r} {} {fd}", b.dlog);
        }
        // Far tail: P(|Z + 40| <= 1) = Q(39) - Q(41) ~ Q(39) (1 - e^-80 ...).
        let b = band(40.0, 1.0);
        assert!(rel(b.ln(), ln_norm_sf(39.0)) < 1e-12);
    }

    #[test]
    fn incomplete_gamma_and_chi_square_known_values() {
        // P(chi2_2 <= x) = 1 - exp(-x/2).
        for &x in &[1e-8, 0.5, 3.0, 40.0] {
            assert!(rel(chi2_cdf(2.0, x), -(-0.5 * x).exp_m1()) < 1e-14);
        }
        // P(chi2_1 <= x) = erf(sqrt(x/2)).
        for &x in &[1e-10, 0.1, 1.0, 10.0] {
            assert!(rel(chi2_cdf(1.0, x), libm::erf((0.5 * x).sqrt())) < 1e-13);
        }
        // Q(3.5, 20) from the closed recursion of half-integer gammas:
        // Q(1/2, y) = erfc(sqrt y), Q(a+1, y) = Q(a, y) + y^a e^-y / Gamma(a+1).
        let y: f64 = 20.0;
        let mut q = libm::erfc(y.sqrt());
        let mut a = 0.5;
        while a < 3.5 {
            q += (a * y.ln() - y - ln_gamma(a + 1.0)).exp();
            a += 1.0;
        }
        assert!(rel(gamma_pq(3.5, y).1, q) < 1e-12);
    }

    #[test]
    fn noncentral_chi_square_matches_its_two_dof_closed_form() {
        // chi2_1(d) <= x  <=>  |Z + sqrt d| <= sqrt x.
        for &(d, x) in &[(0.5f64, 0.3f64), (4.0, 2.0), (30.0, 5.0), (200.0, 150.0), (9.0, 40.0)] {
            let b = band(d.sqrt(), x.sqrt());
            let exact = b.mant * b.expo.exp();
            assert!(rel(ncx2_cdf(1.0, d, x), exact) < 1e-10, "cdf d={d} x={x}");
            let sf = ncx2_sf(1.0, d, x);
            assert!(((sf + exact) - 1.0).abs() < 1e-13, "sf d={d} x={x}");
        }
    }
}
