//! Tests of the risk module against published values, gx2 references
//! (`tests/reference/risk_cases.json`, from `tests/reference/gen_risk_cases.py`), closed forms,
//! Monte Carlo, and the path-risk formula of the paper's Algorithm 1.

use laplass::flow_tube::{FlowTube, Gaussian};
use laplass::risk::{collision_probability, path_risk, reduce, Chi2Term, PathRisk, RiskError, WeightedChi2};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::RiskMethod;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

fn gaussian(mean: &[f64], cov: &[f64]) -> Gaussian {
    let n = mean.len();
    Gaussian { mean: DVector::from_column_slice(mean), cov: DMatrix::from_row_slice(n, n, cov) }
}

/// `R diag(v) R^T` for the planar rotation by `angle` radians.
fn planar_cov(variances: [f64; 2], angle: f64) -> DMatrix<f64> {
    let (s, c) = angle.sin_cos();
    let r = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
    let m = &r * DMatrix::from_diagonal(&DVector::from_column_slice(&variances)) * r.transpose();
    (&m + m.transpose()) * 0.5
}

fn form(weights: &[f64], dofs: &[f64], noncentralities: &[f64]) -> WeightedChi2 {
    let terms = weights
        .iter()
        .zip(dofs)
        .zip(noncentralities)
        .map(|((&weight, &dof), &noncentrality)| Chi2Term { weight, dof, noncentrality })
        .collect();
    WeightedChi2 { terms, offset: 0.0 }
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

/// `p` within `k` standard errors of a Monte Carlo estimate from `n` samples.
fn within_mc(p: f64, mc: f64, n: usize, k: f64) -> bool {
    let se = (p * (1.0 - p) / n as f64).sqrt();
    (mc - p).abs() <= k * se
}

// -- Liu, Tang & Zhang (2009), Table 1: P(Q > q), their approximation and Imhof's value. --

struct Published {
    weights: &'static [f64],
    dofs: &'static [f64],
    noncentralities: &'static [f64],
    q: &'static [f64],
    ltz: &'static [f64],
    exact: &'static [f64],
}

const PUBLISHED: [Published; 5] = [
    Published {
        weights: &[0.5, 0.4, 0.1],
        dofs: &[1.0, 2.0, 1.0],
        noncentralities: &[1.0, 0.6, 0.8],
        q: &[2.0, 6.0, 8.0],
        ltz: &[0.457753, 0.031079, 0.006883],
        exact: &[0.457461, 0.031109, 0.006885],
    },
    Published {
        weights: &[0.7, 0.3],
        dofs: &[1.0, 1.0],
        noncentralities: &[6.0, 2.0],
        q: &[1.0, 6.0, 15.0],
        ltz: &[0.955046, 0.407587, 0.022340],
        exact: &[0.954873, 0.407565, 0.022343],
    },
    Published {
        weights: &[0.995, 0.005],
        dofs: &[1.0, 2.0],
        noncentralities: &[1.0, 1.0],
        q: &[2.0, 8.0, 12.0],
        ltz: &[0.347946, 0.033475, 0.006748],
        exact: &[0.347939, 0.033475, 0.006748],
    },
    Published {
        weights: &[0.35, 0.15, 0.35, 0.15],
        dofs: &[1.0, 1.0, 6.0, 2.0],
        noncentralities: &[6.0, 2.0, 6.0, 2.0],
        q: &[3.5, 8.0, 13.0],
        ltz: &[0.956315, 0.415248, 0.046228],
        exact: &[0.956318, 0.415239, 0.046231],
    },
    Published {
        weights: &[0.6, 0.3, 0.1],
        dofs: &[1.0, 1.0, 1.0],
        noncentralities: &[0.0, 0.0, 0.0],
        q: &[2.0],
        ltz: &[0.126187],
        exact: &[0.123959],
    },
];

#[test]
fn published_ltz_values_to_six_decimals() {
    for row in &PUBLISHED {
        let f = form(row.weights, row.dofs, row.noncentralities);
        for (&q, &want) in row.q.iter().zip(row.ltz) {
            let got = f.ltz_sf(q).unwrap();
            assert!((got - want).abs() <= 5e-7, "LTZ {:?} q={q}: {got:.7} vs {want}", row.weights);
            // The lower-tail form is the complement.
            let lower = f.ltz_cdf(q).unwrap();
            assert!((lower + got - 1.0).abs() < 1e-12);
        }
    }
}

#[test]
fn exact_method_reproduces_the_published_imhof_values() {
    for row in &PUBLISHED {
        let f = form(row.weights, row.dofs, row.noncentralities);
        for (&q, &want) in row.q.iter().zip(row.exact) {
            // Rows 2, 3 and 5 are at most three unit-dof terms (a chi2_2(delta) is two equal
            // weights with noncentrality delta/2 each) and go to the quadrature; rows 1 and 4 to
            // Ruben's series.
            let upper = 1.0 - f.cdf(q).unwrap();
            assert!((upper - want).abs() <= 5e-7, "exact {:?} q={q}: {upper:.7} vs {want}", row.weights);
            // Both exact methods, to the quadrature's relative tolerance of 1e-7.
            let ruben = 1.0 - f.cdf_ruben(q).unwrap();
            assert!((ruben - upper).abs() < 1e-7, "Ruben {ruben} vs {upper}");
        }
    }
}

#[test]
fn quadrature_and_ruben_agree_deep_in_the_lower_tail() {
    // Sums the quadrature handles, at levels down to probabilities of ~1e-15: the two exact
    // methods share nothing but the special functions.
    let cases: [(&[f64], &[f64], &[f64]); 4] = [
        (&[0.7, 0.3], &[1.0, 1.0], &[6.0, 2.0]),
        (&[0.995, 0.005], &[1.0, 2.0], &[1.0, 1.0]),
        (&[2.0, 0.5, 0.1], &[1.0, 1.0, 1.0], &[3.0, 0.0, 7.0]),
        (&[1.0, 0.02], &[1.0, 1.0], &[40.0, 10.0]),
    ];
    for (w, h, d) in cases {
        let f = form(w, h, d);
        for q in [0.01, 0.1, 0.5, 2.0] {
            let a = f.cdf(q).unwrap();
            let b = f.cdf_ruben(q).unwrap();
            assert!(rel(a, b) < 1e-8, "{w:?} q={q}: quadrature {a:e} vs Ruben {b:e}");
        }
    }
}

/// `P(chi2_2(delta) <= x) = sum_j Pois(j; delta/2) P(chi2_{2j+2} <= x)`, and for even degrees
/// of freedom `P(chi2_{2j+2} <= x) = P(Poisson(x/2) > j)`: a double Poisson sum of positive
/// terms, summed in logs, that is exact in every tail.
fn ncx2_2_cdf(delta: f64, x: f64) -> f64 {
    let ln_pois = |k: usize, m: f64| -> f64 {
        if m == 0.0 {
            return if k == 0 { 0.0 } else { f64::NEG_INFINITY };
        }
        let lf: f64 = (1..=k).map(|i| (i as f64).ln()).sum();
        k as f64 * m.ln() - m - lf
    };
    let (m, y) = (0.5 * delta, 0.5 * x);
    let mut total = 0.0;
    for j in 0..2000 {
        // P(Poisson(y) > j) = sum_{i > j} Pois(i; y).
        let tail: f64 = (j + 1..j + 400).map(|i| (ln_pois(i, y) + ln_pois(j, m)).exp()).sum();
        total += tail;
        if j as f64 > m + 40.0 * (m.sqrt() + 1.0) {
            break;
        }
    }
    total
}

#[test]
fn isotropic_covariance_against_a_circle_is_a_noncentral_chi2_2() {
    // sigma^2 I against a disc of radius rho: Q = (rho/sigma)^-2 chi2_2(|mu - c|^2/sigma^2).
    let sigma: f64 = 0.03;
    let rho: f64 = 0.1;
    let circle = Ellipsoid::planar([0.0, 0.0], [rho, rho], 0.0);
    for dist in [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3] {
        let g = gaussian(&[dist * 0.6, dist * 0.8], &[sigma * sigma, 0.0, 0.0, sigma * sigma]);
        let want = ncx2_2_cdf(dist * dist / (sigma * sigma), (rho / sigma).powi(2));
        let exact = collision_probability(&g, &circle, &RiskMethod::Exact).unwrap();
        let ltz = collision_probability(&g, &circle, &RiskMethod::Ltz).unwrap();
        assert!(rel(exact, want) < 1e-8, "exact at {dist}: {exact:e} vs {want:e}");
        // One weight: the LTZ fit recovers the distribution itself.
        assert!(rel(ltz, want) < 1e-8, "LTZ at {dist}: {ltz:e} vs {want:e}");
    }
}

#[test]
fn ltz_under_reports_a_thin_covariance_grazing_a_rotated_ellipse() {
    // Reference case 2d_ratio100_p0.01: a covariance of 0.03^2 along 75 deg with a variance
    // ratio of 100, beside the ellipse of semi-axes (0.1, 0.05) at 30 deg. gx2 (Ruben's
    // series, confirmed by its ray-trace integral) gives 0.0119549823...
    let obstacle = Ellipsoid::planar([0.2, 0.05], [0.1, 0.05], 30f64.to_radians());
    let g = Gaussian {
        mean: DVector::from_vec(vec![0.10364479962644495, 0.014929575147270308]),
        cov: planar_cov([9e-4, 9e-6], 75f64.to_radians()),
    };
    let reference = 0.011954982323506558;
    let exact = collision_probability(&g, &obstacle, &RiskMethod::Exact).unwrap();
    let ltz = collision_probability(&g, &obstacle, &RiskMethod::Ltz).unwrap();
    let n = 1_000_000;
    let mc = collision_probability(&g, &obstacle, &RiskMethod::MonteCarlo { samples: n, seed: 7 }).unwrap();
    assert!(rel(exact, reference) < 1e-6, "exact {exact} vs gx2 {reference}");
    assert!(within_mc(exact, mc, n, 5.0), "exact {exact} vs Monte Carlo {mc}");
    // The LTZ fit puts all of its mass above the level: it reports no risk at all.
    assert!(ltz < 1e-3 * exact, "LTZ {ltz:e} vs exact {exact:e}");
}

// -- gx2 references. --

struct Case {
    name: String,
    g: Gaussian,
    obstacle: Ellipsoid,
    probability: f64,
}

fn reference_cases() -> Vec<Case> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/reference/risk_cases.json"))
        .expect("tests/reference/risk_cases.json (see gen_risk_cases.py)");
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let numbers =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    json["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let n = c["dim"].as_u64().unwrap() as usize;
            Case {
                name: c["name"].as_str().unwrap().to_string(),
                g: Gaussian {
                    mean: DVector::from_vec(numbers(&c["mean"])),
                    cov: DMatrix::from_row_slice(n, n, &numbers(&c["cov"])),
                },
                obstacle: Ellipsoid {
                    center: DVector::from_vec(numbers(&c["center"])),
                    shape: DMatrix::from_row_slice(n, n, &numbers(&c["shape"])),
                },
                probability: c["probability"].as_f64().unwrap(),
            }
        })
        .collect()
}

#[test]
fn exact_method_matches_gx2_to_one_part_in_a_million() {
    let cases = reference_cases();
    assert!(cases.len() >= 50);
    let smallest = cases.iter().map(|c| c.probability).fold(1.0, f64::min);
    assert!(smallest < 2e-12, "the references reach down to 1e-12");
    assert!(cases.iter().any(|c| c.g.mean.len() == 3) && cases.iter().any(|c| c.g.mean.len() == 2));
    let mut worst = (0.0, String::new());
    for c in &cases {
        let p = collision_probability(&c.g, &c.obstacle, &RiskMethod::Exact).unwrap();
        let e = rel(p, c.probability);
        if e > worst.0 {
            worst = (e, c.name.clone());
        }
        assert!(e < 1e-6, "{}: exact {p:e} vs gx2 {:e} (relative error {e:.1e})", c.name, c.probability);
    }
    println!("worst relative error against gx2: {:.2e} ({})", worst.0, worst.1);
}

#[test]
fn monte_carlo_agrees_with_gx2_for_moderate_probabilities() {
    let n = 1_000_000;
    let mut checked = 0;
    for (i, c) in reference_cases().iter().enumerate() {
        if !(1e-3..=0.99).contains(&c.probability) {
            continue;
        }
        let mc =
            collision_probability(&c.g, &c.obstacle, &RiskMethod::MonteCarlo { samples: n, seed: 1000 + i as u64 })
                .unwrap();
        assert!(within_mc(c.probability, mc, n, 5.0), "{}: Monte Carlo {mc} vs {}", c.name, c.probability);
        checked += 1;
    }
    assert!(checked >= 15, "only {checked} moderate cases");
}

#[test]
fn ltz_is_far_off_on_the_reference_cases() {
    // Not a requirement on LTZ, a record of why the exact method exists: across the gx2 cases
    // with probabilities of 1e-4 and more, LTZ reports zero risk for some.
    let zeros = reference_cases()
        .iter()
        .filter(|c| c.probability > 1e-4)
        .filter(|c| collision_probability(&c.g, &c.obstacle, &RiskMethod::Ltz).unwrap() == 0.0)
        .count();
    assert!(zeros >= 3, "{zeros}");
}

// -- Reduction and degenerate inputs. --

#[test]
fn reduction_gives_one_unit_term_per_dimension() {
    let g = gaussian(&[0.1, 0.2, 0.3], &[2e-3, 1e-4, 0.0, 1e-4, 1e-3, 2e-4, 0.0, 2e-4, 5e-4]);
    let o =
        Ellipsoid::from_semi_axes(DVector::from_vec(vec![0.2, 0.2, 0.2]), &[0.3, 0.2, 0.1], &DMatrix::identity(3, 3));
    let f = reduce(&g, &o).unwrap();
    assert_eq!(f.terms.len(), 3);
    assert_eq!(f.offset, 0.0);
    assert!(f.terms.iter().all(|t| t.dof == 1.0 && t.weight > 0.0 && t.noncentrality >= 0.0));
    // Determinant of M = L^T E L equals det(S) det(E).
    let prod: f64 = f.terms.iter().map(|t| t.weight).product();
    let det = g.cov.determinant() * o.shape.determinant();
    assert!(rel(prod, det) < 1e-10);
}

#[test]
fn a_nearly_singular_covariance_tends_to_the_singular_one() {
    let o = Ellipsoid::planar([0.0, 0.0], [0.2, 0.1], 0.4);
    let singular = gaussian(&[0.15, 0.05], &[1e-2, 0.0, 0.0, 0.0]);
    let p0 = collision_probability(&singular, &o, &RiskMethod::Exact).unwrap();
    assert!(p0 > 0.01 && p0 < 0.99);
    for eps in [1e-8, 1e-10] {
        let near = gaussian(&[0.15, 0.05], &[1e-2, 0.0, 0.0, eps]);
        let p = collision_probability(&near, &o, &RiskMethod::Exact).unwrap();
        assert!((p - p0).abs() < 100.0 * eps.sqrt(), "eps {eps}: {p} vs {p0}");
    }
    // Rank one in 3-D, along a rotated direction.
    let o3 = Ellipsoid::from_semi_axes(DVector::zeros(3), &[0.3, 0.2, 0.1], &DMatrix::identity(3, 3));
    let v = DVector::from_vec(vec![0.6, 0.8, 0.0]);
    let g3 = Gaussian { mean: DVector::from_vec(vec![0.0, 0.0, 0.05]), cov: &v * v.transpose() * 1e-2 };
    let p3 = collision_probability(&g3, &o3, &RiskMethod::Exact).unwrap();
    let mc3 = collision_probability(&g3, &o3, &RiskMethod::MonteCarlo { samples: 400_000, seed: 3 }).unwrap();
    assert!(within_mc(p3, mc3, 400_000, 5.0), "{p3} vs {mc3}");
}

#[test]
fn bad_inputs_are_reported() {
    let o = Ellipsoid::planar([0.0, 0.0], [0.2, 0.1], 0.4);
    let nan = gaussian(&[f64::NAN, 0.0], &[1e-2, 0.0, 0.0, 1e-2]);
    assert_eq!(collision_probability(&nan, &o, &RiskMethod::Exact), Err(RiskError::NonFinite { what: "mean" }));
    let wrong = Ellipsoid::planar([0.0, 0.0], [0.2, 0.1], 0.4);
    let g3 = gaussian(&[0.0, 0.0, 0.0], &[1e-2, 0.0, 0.0, 0.0, 1e-2, 0.0, 0.0, 0.0, 1e-2]);
    assert!(matches!(collision_probability(&g3, &wrong, &RiskMethod::Ltz), Err(RiskError::DimensionMismatch { .. })));
    let bad_form = WeightedChi2 { terms: vec![Chi2Term { weight: -1.0, dof: 1.0, noncentrality: 0.0 }], offset: 0.0 };
    assert!(matches!(bad_form.cdf(1.0), Err(RiskError::InvalidForm(_))));
}

// -- Monte Carlo. --

#[test]
fn monte_carlo_is_reproducible_from_its_seed() {
    let o = Ellipsoid::planar([0.2, 0.05], [0.1, 0.05], 0.5);
    let g = gaussian(&[0.1, 0.0], &[9e-4, 4e-4, 4e-4, 3.6e-3]);
    // Above one chunk the draws are counted in parallel; the estimate must not depend on it.
    for n in [10_000, 300_000] {
        let a = collision_probability(&g, &o, &RiskMethod::MonteCarlo { samples: n, seed: 42 }).unwrap();
        let b = collision_probability(&g, &o, &RiskMethod::MonteCarlo { samples: n, seed: 42 }).unwrap();
        let c = collision_probability(&g, &o, &RiskMethod::MonteCarlo { samples: n, seed: 43 }).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}

// -- Path risk. --

/// An isotropic Gaussian centred on a disc: p = 1 - exp(-rho^2 / (2 sigma^2)).
fn centred(center: [f64; 2], p: f64, rho: f64) -> Gaussian {
    let var = -rho * rho / (2.0 * (-p).ln_1p());
    gaussian(&center, &[var, 0.0, 0.0, var])
}

#[test]
fn path_risk_follows_algorithm_one() {
    let rho = 0.1;
    let a = Ellipsoid::planar([0.0, 0.0], [rho, rho], 0.0);
    let b = Ellipsoid::planar([50.0, 50.0], [rho, rho], 0.0);
    // Steps centred on obstacle a with p = 0.1, 0.2, 0.5 there; b is 70 m away, over 300
    // standard deviations (p underflows to 0).
    let tube = FlowTube {
        steps: vec![centred([0.0, 0.0], 0.1, rho), centred([0.0, 0.0], 0.2, rho), centred([0.0, 0.0], 0.5, rho)],
    };
    let risk = path_risk(&tube, &[b.clone(), a.clone()], &RiskMethod::Exact).unwrap();
    for (t, want) in [0.1, 0.2, 0.5].iter().enumerate() {
        assert!(rel(risk.per_step[1][t], *want) < 1e-9, "step {t}: {}", risk.per_step[1][t]);
        assert_eq!(risk.per_step[0][t], 0.0);
    }
    // R = 1 - 0.9 * 0.8 * 0.5 = 0.64.
    assert!((risk.per_obstacle[1] - 0.64).abs() < 1e-9);
    assert_eq!(risk.per_obstacle[0], 0.0);
    assert!((risk.total - 0.64).abs() < 1e-9);
    assert_eq!(risk.riskiest(), Some((1, 2)));

    // Two obstacles at risk: total is the sum of the per-obstacle risks (a union bound).
    let tube2 = FlowTube { steps: vec![centred([0.0, 0.0], 0.3, rho), centred([50.0, 50.0], 0.6, rho)] };
    let r2 = path_risk(&tube2, &[a, b], &RiskMethod::Exact).unwrap();
    assert!((r2.per_obstacle[0] - 0.3).abs() < 1e-9 && (r2.per_obstacle[1] - 0.6).abs() < 1e-9);
    assert!((r2.total - 0.9).abs() < 1e-9);
    assert_eq!(r2.riskiest(), Some((1, 1)));
}

#[test]
fn path_risk_keeps_tiny_probabilities() {
    // 1000 steps at p = 1e-15 each: R = 1 - (1 - 1e-15)^1000 = 1e-12 (1 - 5e-13...), which
    // the naive product would round to 1.000088900582341e-12.
    let rho = 0.1;
    let a = Ellipsoid::planar([0.0, 0.0], [rho, rho], 0.0);
    let step = centred([0.0, 0.0], 1e-15, rho);
    let p = collision_probability(&step, &a, &RiskMethod::Exact).unwrap();
    assert!(rel(p, 1e-15) < 1e-9, "{p:e}");
    let tube = FlowTube { steps: vec![step; 1000] };
    let risk = path_risk(&tube, &[a], &RiskMethod::Exact).unwrap();
    let want = -(1000.0 * (-p).ln_1p()).exp_m1();
    assert!(rel(risk.per_obstacle[0], want) < 1e-12, "{:e} vs {want:e}", risk.per_obstacle[0]);
    assert!(rel(risk.total, 1e-12) < 1e-8);
}

#[test]
fn riskiest_handles_empty_and_ties() {
    let empty = PathRisk::of_independent_steps(vec![]);
    assert_eq!(empty.riskiest(), None);
    let no_steps = PathRisk::of_independent_steps(vec![vec![]]);
    assert_eq!(no_steps.riskiest(), None);
    let ties = PathRisk::of_independent_steps(vec![vec![0.1, 0.2, 0.2], vec![0.2, 0.1, 0.2]]);
    assert_eq!(ties.riskiest(), Some((0, 1)));
    // The risk by each step: 1 - 0.9, 1 - 0.9 * 0.8, 1 - 0.9 * 0.8 * 0.8, ending at R_0.
    for (got, want) in ties.by_step[0].iter().zip([0.1, 0.28, 0.424]) {
        assert!(rel(*got, want) < 1e-12, "{:?}", ties.by_step);
    }
    assert_eq!(ties.by_step[0][2], ties.per_obstacle[0]);
    assert_eq!(no_steps.by_step, vec![Vec::<f64>::new()]);
}

#[test]
fn path_risk_with_monte_carlo_draws_each_pair_independently() {
    let a = Ellipsoid::planar([0.0, 0.0], [0.1, 0.1], 0.0);
    let step = centred([0.0, 0.0], 0.3, 0.1);
    let tube = FlowTube { steps: vec![step.clone(), step] };
    let m = RiskMethod::MonteCarlo { samples: 20_000, seed: 5 };
    let r = path_risk(&tube, &[a], &m).unwrap();
    assert_ne!(r.per_step[0][0], r.per_step[0][1], "identical steps drew identical samples");
    assert_eq!(r, path_risk(&tube, &[Ellipsoid::planar([0.0, 0.0], [0.1, 0.1], 0.0)], &m).unwrap());
}

// -- Properties over random inputs. --

fn random_case(dim: usize, entries: &[f64], axes: &[f64], offset: &[f64]) -> (Gaussian, Ellipsoid) {
    // Covariance A A^T + 1e-6 I, with A's entries scaled to ~0.05; obstacle semi-axes
    // 0.05..0.3 along the columns of the orthogonal factor of another random matrix.
    let a = DMatrix::from_row_slice(dim, dim, &entries[..dim * dim]) * 0.05;
    let cov = &a * a.transpose() + DMatrix::identity(dim, dim) * 1e-6;
    let cov = (&cov + cov.transpose()) * 0.5;
    let rot = DMatrix::from_row_slice(dim, dim, &entries[dim * dim..2 * dim * dim]).qr().q();
    let obstacle = Ellipsoid::from_semi_axes(DVector::zeros(dim), &axes[..dim], &rot);
    let mean = DVector::from_column_slice(&offset[..dim]);
    (Gaussian { mean, cov }, obstacle)
}

fn scaled(o: &Ellipsoid, s: f64) -> Ellipsoid {
    Ellipsoid { center: o.center.clone(), shape: &o.shape / (s * s) }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn exact_is_a_probability_monotone_in_the_obstacle_and_agrees_with_sampling(
        dim in 2usize..=3,
        entries in prop::collection::vec(-1.0f64..1.0, 18),
        axes in prop::collection::vec(0.05f64..0.3, 3),
        offset in prop::collection::vec(-0.4f64..0.4, 3),
    ) {
        let (g, o) = random_case(dim, &entries, &axes, &offset);
        let p = collision_probability(&g, &o, &RiskMethod::Exact).unwrap();
        prop_assert!((0.0..=1.0).contains(&p));
        // A larger obstacle contains the smaller one.
        let bigger = collision_probability(&g, &scaled(&o, 1.1), &RiskMethod::Exact).unwrap();
        let smaller = collision_probability(&g, &scaled(&o, 0.9), &RiskMethod::Exact).unwrap();
        prop_assert!(bigger >= p * (1.0 - 1e-9) && p >= smaller * (1.0 - 1e-9), "{smaller} {p} {bigger}");
        if (1e-2..=0.99).contains(&p) {
            let n = 200_000;
            let mc = collision_probability(&g, &o, &RiskMethod::MonteCarlo { samples: n, seed: 11 }).unwrap();
            prop_assert!(within_mc(p, mc, n, 5.0), "exact {p} vs Monte Carlo {mc}");
        }
    }
}
