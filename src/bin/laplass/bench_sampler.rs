//! `laplass bench sampler`: how fast the validator samples a learned model.

use std::path::PathBuf;

use clap::Args;
use laplass::learn::model::LearnedModel;
use laplass::learn::sampler::bench_sampler;

#[derive(Args)]
pub struct SamplerArgs {
    /// A model directory written by `laplass train`.
    #[arg(long, value_name = "DIR", default_value = "models/blackbird-full")]
    model: PathBuf,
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

pub fn run(a: SamplerArgs) -> anyhow::Result<()> {
    let model = LearnedModel::load(&a.model)?;
    let b = bench_sampler(&model, a.samples, a.steps, a.repeats);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(());
    }
    println!(
        "sampler: {} trajectories x {} steps, median of {} on {} ({} threads)",
        b.samples, b.steps, b.repeats, b.device, b.threads
    );
    println!(
        "  median {:.1} ms per validation sample set, {:.3e} trajectory-steps/s",
        1e3 * b.sample_median_s,
        b.trajectory_steps_per_s
    );
    println!("  {} multiply-adds per trajectory-step -> {:.1} GFLOP/s achieved", b.macs_per_step, b.achieved_gflops);
    println!(
        "  matmul on this machine: {:.1} GFLOP/s (1024^3), {:.1} GFLOP/s ({} x {} x {} layer shape); sampler at {:.0} % / {:.0} % of them",
        b.matmul_gflops,
        b.layer_matmul_gflops,
        b.samples,
        model.meta.architecture.width,
        model.meta.architecture.width,
        100.0 * b.achieved_gflops / b.matmul_gflops,
        100.0 * b.achieved_gflops / b.layer_matmul_gflops
    );
    Ok(())
}
