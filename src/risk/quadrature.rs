//! Adaptive Gauss-Kronrod quadrature (10/21-point and 3/7-point pairs) over a list of
//! breakpoints, with global error control: the piece with the largest error estimate is
//! bisected until the summed estimate is below the requested relative tolerance. The 21-point
//! rule (exact to degree 31) integrates a smooth peak over several of its widths in one piece,
//! which is what the exact method's breakpoints hand it.
//!
//! The rules' constants are QUADPACK's (Piessens et al., 1983), kept to their published digits.

#![allow(clippy::excessive_precision)]

/// A Gauss-Kronrod pair on [-1, 1]: the non-negative half of the Kronrod abscissae (centre
/// last), their Kronrod weights, and the Gauss weights at the same abscissae (zero where an
/// abscissa is a Kronrod-only node).
#[derive(Debug)]
pub(crate) struct Rule {
    x: &'static [f64],
    wk: &'static [f64],
    wg: &'static [f64],
}

/// 10-point Gauss, 21-point Kronrod (exact to degree 31): the work-horse for pieces that carry
/// the mass.
pub(crate) static K21: Rule = Rule {
    x: &[
        0.995_657_163_025_808_080_735_527_280_689_003,
        0.973_906_528_517_171_720_077_964_012_084_452,
        0.930_157_491_355_708_226_001_207_180_059_508,
        0.865_063_366_688_984_510_732_096_688_423_493,
        0.780_817_726_586_416_897_063_717_578_345_042,
        0.679_409_568_299_024_406_234_327_365_114_874,
        0.562_757_134_668_604_683_339_000_099_272_694,
        0.433_395_394_129_247_190_799_265_943_165_784,
        0.294_392_862_701_460_198_131_126_603_103_866,
        0.148_874_338_981_631_210_884_826_001_129_720,
        0.0,
    ],
    wk: &[
        0.011_694_638_867_371_874_278_064_396_062_192,
        0.032_558_162_307_964_727_478_818_972_459_390,
        0.054_755_896_574_351_996_031_381_300_244_580,
        0.075_039_674_810_919_952_767_043_140_916_190,
        0.093_125_454_583_697_605_535_065_465_083_366,
        0.109_387_158_802_297_641_899_210_590_325_805,
        0.123_491_976_262_065_851_077_958_109_831_074,
        0.134_709_217_311_473_325_928_054_001_771_707,
        0.142_775_938_577_060_080_797_094_273_138_717,
        0.147_739_104_901_338_491_374_841_515_972_068,
        0.149_445_554_002_916_905_664_936_468_389_821,
    ],
    wg: &[
        0.0,
        0.066_671_344_308_688_137_593_568_809_893_332,
        0.0,
        0.149_451_349_150_580_593_145_776_339_657_697,
        0.0,
        0.219_086_362_515_982_043_995_534_934_228_163,
        0.0,
        0.269_266_719_309_996_355_091_226_921_569_469,
        0.0,
        0.295_524_224_714_752_870_173_892_994_651_338,
        0.0,
    ],
};

/// 3-point Gauss, 7-point Kronrod (exact to degree 11): for tail pieces, whose share of the
/// integral is so small that a few per cent of it is within the tolerance.
pub(crate) static K7: Rule = Rule {
    x: &[
        0.960_491_268_708_020_283_423_507_092_5,
        0.774_596_669_241_483_377_035_853_079_9,
        0.434_243_749_346_802_558_002_071_502_8,
        0.0,
    ],
    wk: &[
        0.104_656_226_026_467_265_193_823_857_1,
        0.268_488_089_868_333_440_728_569_276_2,
        0.401_397_414_775_962_222_905_051_818_6,
        0.450_916_538_658_474_142_345_109_108_0,
    ],
    wg: &[0.0, 5.0 / 9.0, 0.0, 8.0 / 9.0],
};

/// One Gauss-Kronrod estimate of a two-component integrand: the first component drives the
/// error estimate, the second (an auxiliary quantity wanted with the same nodes) rides along.
#[derive(Debug, Clone, Copy)]
struct Piece {
    a: f64,
    b: f64,
    rule: &'static Rule,
    val: [f64; 2],
    err: f64,
}

fn apply<F: FnMut(f64) -> [f64; 2]>(rule: &'static Rule, f: &mut F, a: f64, b: f64) -> Piece {
    let m = rule.x.len() - 1;
    let c = 0.5 * (a + b);
    let h = 0.5 * (b - a);
    let fc = f(c);
    let mut resk = [fc[0] * rule.wk[m], fc[1] * rule.wk[m]];
    let mut resg = fc[0] * rule.wg[m];
    let mut fv = [[0.0f64; 2]; 10];
    for (j, fvj) in fv.iter_mut().enumerate().take(m) {
        let f1 = f(c - h * rule.x[j]);
        let f2 = f(c + h * rule.x[j]);
        *fvj = [f1[0], f2[0]];
        resk[0] += rule.wk[j] * (f1[0] + f2[0]);
        resk[1] += rule.wk[j] * (f1[1] + f2[1]);
        resg += rule.wg[j] * (f1[0] + f2[0]);
    }
    // QUADPACK's error heuristic: |K - G| is a gross overestimate for smooth integrands (the
    // Kronrod result is far more accurate than the Gauss one), so it is scaled by the
    // integrand's mean absolute deviation and raised to the power 1.5.
    let mean = 0.5 * resk[0];
    let mut resasc = rule.wk[m] * (fc[0] - mean).abs();
    for (wk, fvj) in rule.wk.iter().zip(&fv).take(m) {
        resasc += wk * ((fvj[0] - mean).abs() + (fvj[1] - mean).abs());
    }
    resasc *= h.abs();
    let mut err = ((resk[0] - resg) * h).abs();
    if resasc != 0.0 && err != 0.0 {
        err = resasc * (200.0 * err / resasc).powf(1.5).min(1.0);
    }
    let val = [resk[0] * h, resk[1] * h];
    err = err.max(50.0 * f64::EPSILON * val[0].abs());
    Piece { a, b, rule, val, err }
}

/// Integral of `f` over the given pieces `(a, b, rule)`, until the summed error estimate of
/// the first component is below `rel_tol` of it or below `abs_tol`; a piece that has to be
/// refined is bisected with its own rule. Returns both components.
pub(crate) fn integrate<F: FnMut(f64) -> [f64; 2]>(
    mut f: F,
    pieces: &[(f64, f64, &'static Rule)],
    rel_tol: f64,
    abs_tol: f64,
) -> [f64; 2] {
    const MAX_PIECES: usize = 400;
    let mut pieces: Vec<Piece> =
        pieces.iter().filter(|p| p.1 > p.0).map(|&(a, b, rule)| apply(rule, &mut f, a, b)).collect();
    loop {
        let total: f64 = pieces.iter().map(|p| p.val[0]).sum();
        let err: f64 = pieces.iter().map(|p| p.err).sum();
        let done = err <= (rel_tol * total.abs()).max(abs_tol) || pieces.len() >= MAX_PIECES;
        let worst = pieces.iter().enumerate().max_by(|x, y| x.1.err.total_cmp(&y.1.err)).map(|(i, p)| (i, *p));
        let split = match worst {
            Some((i, w)) if !done => {
                let mid = 0.5 * (w.a + w.b);
                // A piece that cannot be split further in floating point is accepted as it is.
                (mid > w.a && mid < w.b).then_some((i, w, mid))
            }
            _ => None,
        };
        match split {
            Some((i, w, mid)) => {
                pieces[i] = apply(w.rule, &mut f, w.a, mid);
                pieces.push(apply(w.rule, &mut f, mid, w.b));
            }
            None => {
                return [total, pieces.iter().map(|p| p.val[1]).sum()];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kronrod_rules_are_exact_to_their_degrees() {
        for (rule, kdeg, gdeg) in [(&K21, 31, 19), (&K7, 11, 5)] {
            let m = rule.x.len() - 1;
            let moment = |k: i32, w: &[f64]| -> f64 {
                w[m] * if k == 0 { 1.0 } else { 0.0 }
                    + (0..m).map(|j| w[j] * (rule.x[j].powi(k) + (-rule.x[j]).powi(k))).sum::<f64>()
            };
            for k in 0..=kdeg {
                let exact = if k % 2 == 0 { 2.0 / (k as f64 + 1.0) } else { 0.0 };
                assert!((moment(k, rule.wk) - exact).abs() < 1e-15, "Kronrod degree {k}");
                if k <= gdeg {
                    assert!((moment(k, rule.wg) - exact).abs() < 1e-15, "Gauss degree {k}");
                }
            }
            // And the piece evaluation itself on a polynomial of the top degree.
            let mut f = |x: f64| [x.powi(kdeg - 1), 0.0];
            let p = apply(rule, &mut f, -1.0, 1.0);
            assert!((p.val[0] - 2.0 / kdeg as f64).abs() < 1e-15);
        }
    }

    #[test]
    fn adaptive_integration_of_a_narrow_peak_between_breakpoints() {
        // A Gaussian of width 1e-4 centred at 0.3, with breakpoints at the peak and 4 and 8
        // widths either side, as the exact method lays them.
        let s = 1e-4;
        let f = |x: f64| [(-0.5 * ((x - 0.3) / s).powi(2)).exp(), 0.0];
        let pts = [0.0, 0.3 - 8.0 * s, 0.3 - 4.0 * s, 0.3, 0.3 + 4.0 * s, 0.3 + 8.0 * s, 1.0];
        let pieces: Vec<_> = pts.windows(2).map(|w| (w[0], w[1], &K21)).collect();
        let v = integrate(f, &pieces, 1e-12, 0.0)[0];
        let exact = s * (2.0 * std::f64::consts::PI).sqrt();
        assert!(((v - exact) / exact).abs() < 1e-11);
    }
}
