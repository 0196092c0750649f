//! Criterion benchmarks of the planner's hot parts on the paper's Dubins problem:
//! sampling and fitting the flow tube (10^4 trajectories), one QP solve, and a whole
//! generate-and-test plan.

use criterion::{criterion_group, criterion_main, Criterion};
use laplass::flow_tube::FlowTube;
use laplass::model::StochasticModel;
use laplass::plan::MissionPlanner;
use laplass_problem::mission;
use std::hint::black_box;
use std::path::Path;

fn dubins_mission() -> mission::Mission {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml");
    mission::load(&path).expect("missions/dubins.yaml loads")
}

fn benches(c: &mut Criterion) {
    let mission = dubins_mission();
    let planner = MissionPlanner::new(&mission).expect("a Dubins mission");
    let outcome = planner.plan(0).unwrap();
    let controls = outcome.plan().unwrap().candidate.controls.clone();
    let (model, start) = (planner.stochastic_model(), planner.start_distribution().clone());

    c.bench_function("dubins/sample_10k_x20", |b| b.iter(|| black_box(model.sample(&start, &controls, 10_000, 1))));
    let samples = model.sample(&start, &controls, 10_000, 1);
    c.bench_function("dubins/fit_flow_tube_10k_x20", |b| b.iter(|| black_box(FlowTube::fit(&samples))));
    let qp = planner.generator().qp_about_guess(&[]);
    c.bench_function("dubins/qp_solve", |b| b.iter(|| black_box(qp.solve().unwrap())));
    c.bench_function("dubins/plan", |b| b.iter(|| black_box(planner.plan(0).unwrap())));
}

criterion_group! {
    name = planner;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(planner);
