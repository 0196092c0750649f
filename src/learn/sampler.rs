//! The learned model as the validator's [`StochasticModel`]: 10^4 trajectories in one batched
//! pass (see [`LearnedModel::sample_positions`] for how the draws are made). A plan of
//! position targets is sampled as the vehicle is sent it, each trajectory's control the
//! plan's target less where the trajectory is ([`LearnedModel::sample_targets_from`]).

use nalgebra::DVector;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use laplass_problem::layout::ControlLayout;

use super::model::{Backend, LearnedModel};
use crate::model::{sample_seed, Samples, StartDistribution, StochasticModel};

/// Keeps the start-state draws apart from the latent draws made with the same seed.
const START_STREAM: u64 = 0x0053_5441_5254;

impl StochasticModel for LearnedModel {
    fn state_dim(&self) -> usize {
        self.meta.architecture.state_dim
    }

    fn control_dim(&self) -> usize {
        self.meta.architecture.control_dim
    }

    fn position_dim(&self) -> usize {
        3
    }

    fn sample(&self, start: &StartDistribution, controls: &[DVector<f64>], count: usize, seed: u64) -> Samples {
        self.sample_rows(start, controls, 0..count, seed)
    }

    fn sample_rows(
        &self,
        start: &StartDistribution,
        controls: &[DVector<f64>],
        rows: std::ops::Range<usize>,
        seed: u64,
    ) -> Samples {
        let StartDistribution::Uniform { mean, halfwidth } = start;
        let starts: Vec<Vec<f64>> = rows
            .clone()
            .map(|i| {
                if halfwidth.iter().all(|&h| h == 0.0) {
                    return mean.as_slice().to_vec();
                }
                let mut rng = Pcg64Mcg::seed_from_u64(sample_seed(seed ^ START_STREAM, i as u64));
                mean.iter()
                    .zip(halfwidth.iter())
                    .map(|(&m, &h)| if h > 0.0 { m + rng.random_range(-h..=h) } else { m })
                    .collect()
            })
            .collect();
        let x0s: Vec<&[f64]> = starts.iter().map(|s| s.as_slice()).collect();
        // The nominal plan a target model's samples are pulled towards is rolled out again
        // at each call (one row's mean rollout, small beside the samples): the trait passes
        // controls only.
        let data = match self.control_layout() {
            ControlLayout::PositionTarget => {
                self.sample_targets_from(&x0s, mean.as_slice(), controls, rows.start, seed)
            }
            ControlLayout::RotorSpeeds => {
                let us: Vec<&[f64]> = controls.iter().map(|u| u.as_slice()).collect();
                self.sample_positions_from(&x0s, &[us.as_slice()], rows.start, seed)
            }
        };
        Samples { count: rows.len(), steps: controls.len() + 1, dim: 3, data }
    }
}

/// What `laplass bench sampler` measures: the validator's sampling of the learned model on
/// each [`Backend`], and the machine's own matrix-multiply rate in the same run, so that they
/// can be compared as ratios.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SamplerBench {
    pub samples: usize,
    pub steps: usize,
    pub repeats: usize,
    pub torch_threads: i32,
    pub rayon_threads: usize,
    pub device: String,
    /// Network multiply-adds of one trajectory step (see `Architecture::sampling_macs_per_step`).
    pub macs_per_step: usize,
    /// Median rate of a 1024^3 f32 matmul through libtorch (the machine's dense peak).
    pub matmul_gflops: f64,
    /// `[samples, width, width]`: the network's own layer shape, `[samples, width] x [width, width]`.
    pub layer_shape: [usize; 3],
    /// Median rate of a matmul of `layer_shape` through libtorch.
    pub layer_matmul_gflops: f64,
    pub backends: Vec<BackendTiming>,
}

/// One backend's sampling in [`SamplerBench`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct BackendTiming {
    pub backend: String,
    /// Median wall time of one `sample` call [s].
    pub median_s: f64,
    pub trajectory_steps_per_s: f64,
    /// `2 * macs * samples * steps / time`.
    pub achieved_gflops: f64,
    pub percent_of_matmul: f64,
    pub percent_of_layer_matmul: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of each of `tasks` tasks (`run(i)` runs task `i`) over `repeats` rounds
/// after one warm-up round, the tasks taking turns within each round: on a shared machine the
/// load drifts, and timings taken in turn see the same drift, so that their ratios hold where
/// back-to-back blocks of repeats did not (the matmul rate measured before the sampling moved
/// by half between runs).
fn time_medians(repeats: usize, tasks: usize, mut run: impl FnMut(usize)) -> Vec<f64> {
    (0..tasks).for_each(&mut run);
    let mut times = vec![Vec::with_capacity(repeats.max(1)); tasks];
    for _ in 0..repeats.max(1) {
        for (i, t) in times.iter_mut().enumerate() {
            let start = std::time::Instant::now();
            run(i);
            t.push(start.elapsed().as_secs_f64());
        }
    }
    times.into_iter().map(median).collect()
}

/// Times `samples` trajectories of `steps` steps from the train-mean state with the
/// train-mean controls (values do not change the work), `repeats` times on each of
/// `backends` in turn; leaves the model on the backend it had.
pub fn bench_sampler(
    model: &mut LearnedModel,
    backends: &[Backend],
    samples: usize,
    steps: usize,
    repeats: usize,
) -> SamplerBench {
    let n = &model.meta.normalization;
    let mut x0 = n.state_mean.clone();
    if model.layout() == laplass_problem::layout::StateLayout::Full {
        let q = &mut x0[6..10];
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
        q.iter_mut().for_each(|v| *v /= norm);
    }
    let start = StartDistribution::Uniform { halfwidth: DVector::zeros(x0.len()), mean: DVector::from_vec(x0) };
    let controls = vec![DVector::from_column_slice(&n.control_mean); steps];
    let operands = |m: i64, k: i64, n: i64| {
        let a = tch::Tensor::randn([m, k], (tch::Kind::Float, tch::Device::Cpu));
        let b = tch::Tensor::randn([k, n], (tch::Kind::Float, tch::Device::Cpu));
        (a, b, 2.0 * (m * k * n) as f64)
    };
    let w = model.meta.architecture.width;
    let (square_a, square_b, square_flops) = operands(1024, 1024, 1024);
    let (layer_a, layer_b, layer_flops) = operands(samples as i64, w as i64, w as i64);
    let macs = model.meta.architecture.sampling_macs_per_step(model.control_layout());
    let was = model.backend();
    let mut seed = 0;
    let times = time_medians(repeats, 2 + backends.len(), |i| match i {
        0 => drop(std::hint::black_box(square_a.matmul(&square_b))),
        1 => drop(std::hint::black_box(layer_a.matmul(&layer_b))),
        b => {
            model.set_backend(backends[b - 2]);
            seed += 1;
            std::hint::black_box(model.sample(&start, &controls, samples, seed));
        }
    });
    let (matmul_gflops, layer_matmul_gflops) = (square_flops / times[0] / 1e9, layer_flops / times[1] / 1e9);
    let backends = backends
        .iter()
        .zip(&times[2..])
        .map(|(&backend, &t)| {
            let achieved_gflops = 2.0 * (macs * samples * steps) as f64 / t / 1e9;
            BackendTiming {
                backend: format!("{backend:?}").to_lowercase(),
                median_s: t,
                trajectory_steps_per_s: (samples * steps) as f64 / t,
                achieved_gflops,
                percent_of_matmul: 100.0 * achieved_gflops / matmul_gflops,
                percent_of_layer_matmul: 100.0 * achieved_gflops / layer_matmul_gflops,
            }
        })
        .collect();
    model.set_backend(was);
    SamplerBench {
        samples,
        steps,
        repeats,
        torch_threads: tch::get_num_threads(),
        rayon_threads: rayon::current_num_threads(),
        device: format!("{:?}", super::model::default_device()),
        macs_per_step: macs,
        matmul_gflops,
        layer_shape: [samples, w, w],
        layer_matmul_gflops,
        backends,
    }
}
