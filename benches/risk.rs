//! Criterion benchmarks of one collision probability by each method, for a 2-D and a 3-D
//! case: the example (p = 2.7e-5, a covariance with 0.03 and 0.06 standard deviations
//! against a rotated 10 x 5 cm ellipse) and the 3-D reference case `3d_ratio100_p1e-06`
//! (p = 1.4e-6, variance ratio 100, rotated ellipsoid).

use criterion::{criterion_group, criterion_main, Criterion};
use laplass::flow_tube::Gaussian;
use laplass::risk::collision_probability;
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::RiskMethod;
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;

fn case_2d() -> (Gaussian, Ellipsoid) {
    let g = Gaussian { mean: DVector::zeros(2), cov: DMatrix::from_row_slice(2, 2, &[9e-4, 4e-4, 4e-4, 3.6e-3]) };
    (g, Ellipsoid::planar([0.2, 0.05], [0.1, 0.05], 30f64.to_radians()))
}

fn case_3d() -> (Gaussian, Ellipsoid) {
    let g = Gaussian {
        mean: DVector::from_vec(vec![0.7577609529635956, -0.1033396426386517, 0.832455380573663]),
        cov: DMatrix::from_row_slice(
            3,
            3,
            &[
                0.000290478662113749,
                0.0003110644066862306,
                0.00015982780401375718,
                0.0003110644066862306,
                0.0005616919659930471,
                0.0002758028586319276,
                0.00015982780401375718,
                0.0002758028586319276,
                0.00014682937189320396,
            ],
        ),
    };
    let shape = DMatrix::from_row_slice(
        3,
        3,
        &[
            37.16327400545388,
            -23.582796634994303,
            32.80122135908224,
            -23.582796634994303,
            43.35074930381012,
            -23.800077505345413,
            32.80122135908224,
            -23.800077505345413,
            55.597087801847096,
        ],
    );
    (g, Ellipsoid { center: DVector::from_vec(vec![0.5, -0.2, 1.0]), shape })
}

fn benches(c: &mut Criterion) {
    for (dim, (g, o)) in [("2d", case_2d()), ("3d", case_3d())] {
        for method in [RiskMethod::Exact, RiskMethod::Ltz, RiskMethod::MonteCarlo { samples: 10_000, seed: 1 }] {
            let name = match method {
                RiskMethod::MonteCarlo { samples, .. } => format!("risk_{dim}/mc_{samples}"),
                m => format!("risk_{dim}/{}", m.name()),
            };
            c.bench_function(&name, |b| {
                b.iter(|| black_box(collision_probability(black_box(&g), black_box(&o), &method).unwrap()))
            });
        }
    }
}

criterion_group!(risk, benches);
criterion_main!(risk);
