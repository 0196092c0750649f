//! `laplass bench sampler`: how fast the validator samples a learned model.

use std::path::PathBuf;

use clap::Args;
use laplass::learn::model::{Backend, LearnedModel, ModelMetadata};
use laplass::learn::networks::Architecture;
use laplass::learn::sampler::bench_sampler;

#[derive(Args)]
pub struct SamplerArgs {
    /// A model directory written by `laplass train`.
    #[arg(long, value_name = "DIR", default_value = "models/blackbird-full")]
    model: PathBuf,
    /// Time an untrained model with this many hidden layers per network instead (with
    /// --width; the paper's is 4 x 500), latents of 9 and 7 as the paper's, --model's
    /// normalisation and layout.
    #[arg(long, requires = "width")]
    layers: Option<usize>,
    /// Units per hidden layer of the untrained model (with --layers).
    #[arg(long, requires = "layers")]
    width: Option<usize>,
    /// Backends to time, in this order (a profile of one needs only that one).
    #[arg(long, value_enum, num_args = 1.., default_values_t = [Backend::Tch, Backend::Cpu])]
    backend: Vec<Backend>,
    /// Trajectories per validation.
    #[arg(long, default_value_t = 10_000)]
    samples: usize,
    /// Steps per trajectory.
    #[arg(long, default_value_t = 30)]
    steps: usize,
    /// Timed repetitions (the median is reported).
    #[arg(long, default_value_t = 11)]
    repeats: usize,
    #[arg(long)]
    json: bool,
}

/// The paper's latent sizes (state, control).
const PAPER_LATENTS: (usize, usize) = (9, 7);

pub fn run(a: SamplerArgs) -> anyhow::Result<()> {
    let (mut model, name) = match (a.layers, a.width) {
        (Some(layers), Some(width)) => {
            let mut meta = ModelMetadata::read(&a.model)?;
            meta.architecture = Architecture {
                layers,
                width,
                latent_state: PAPER_LATENTS.0,
                latent_control: PAPER_LATENTS.1,
                ..meta.architecture
            };
            meta.check().map_err(anyhow::Error::msg)?;
            (LearnedModel::untrained(meta), "untrained".to_string())
        }
        _ => (LearnedModel::load(&a.model)?, a.model.display().to_string()),
    };
    let b = bench_sampler(&mut model, &a.backend, a.samples, a.steps, a.repeats);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(());
    }
    let arch = model.meta.architecture;
    println!(
        "sampler: {name} {} x {} (latent {}/{}), {} trajectories x {} steps, median of {} on {} ({} torch / {} rayon threads)",
        arch.layers,
        arch.width,
        arch.latent_state,
        arch.latent_control,
        b.samples,
        b.steps,
        b.repeats,
        b.device,
        b.torch_threads,
        b.rayon_threads
    );
    println!(
        "  matmul on this machine: {:.1} GFLOP/s (1024^3), {:.1} GFLOP/s ({} x {} x {} layer shape); {} multiply-adds per trajectory-step",
        b.matmul_gflops, b.layer_matmul_gflops, b.layer_shape[0], b.layer_shape[1], b.layer_shape[2], b.macs_per_step
    );
    for t in &b.backends {
        println!(
            "  {:>3}: median {:7.1} ms, {:.3e} trajectory-steps/s, {:6.1} GFLOP/s = {:3.0} % of the 1024^3 matmul, {:3.0} % of the layer-shape matmul",
            t.backend,
            1e3 * t.median_s,
            t.trajectory_steps_per_s,
            t.achieved_gflops,
            t.percent_of_matmul,
            t.percent_of_layer_matmul
        );
    }
    Ok(())
}
