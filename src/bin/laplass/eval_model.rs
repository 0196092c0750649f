//! `laplass eval-model`: a trained model against the baselines on the test split.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use laplass::learn::dataset::{load_dataset, DatasetConfig};
use laplass::learn::evaluation::{evaluate_model, evaluate_model_on};
use laplass::learn::model::{Evaluation, LearnedModel};

#[derive(Args)]
pub struct EvalArgs {
    /// A model directory written by `laplass train`.
    #[arg(long, value_name = "DIR")]
    model: PathBuf,
    /// Flights (telemetry logs or Blackbird flight directories); the test split of each is
    /// used, or all of it with --held-out.
    #[arg(long, required = true, num_args = 1.., value_name = "FILE.tlog|FILE.ulg|DIR")]
    data: Vec<PathBuf>,
    /// The --data flights are ones the model was not trained on: evaluate on all of each,
    /// with the ARX baseline fitted on the flights the model was trained on (the paths in
    /// its metadata, from the directory this runs in).
    #[arg(long)]
    held_out: bool,
    /// Seed of the calibration draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the evaluation as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let model = LearnedModel::load(&a.model)?;
    // the model's own dataset settings, so the splits and the grid are the ones it was trained on
    let config = &model.meta.data.dataset;
    let e = if a.held_out {
        let trained_on = &model.meta.data.flights;
        let fit = load_dataset(trained_on, config).with_context(|| {
            format!(
                "--held-out fits the ARX baseline on the flights the model was trained on ({}); run from the directory it was trained in",
                trained_on.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            )
        })?;
        let test = load_dataset(&a.data, &DatasetConfig { gap_steps: 0, ..config.clone() })?.held_out();
        evaluate_model_on(&model, &fit, &test, a.seed)?
    } else {
        evaluate_model(&model, &load_dataset(&a.data, config)?, a.seed)?
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        println!(
            "model {} ({:?} state, step {} ms, {} hidden layers x {}, latents {}/{})",
            a.model.display(),
            model.meta.region.layout,
            (model.meta.region.dt_s * 1000.0).round(),
            model.meta.architecture.layers,
            model.meta.architecture.width,
            model.meta.architecture.latent_state,
            model.meta.architecture.latent_control
        );
        println!(
            "noise: encoder scale {:.3}, process noise {:.4} m/s per step (the walk keeps {:.3} of itself a step)",
            model.meta.noise_scale,
            model.meta.process_noise,
            model.meta.walk_decay()
        );
        print_evaluation(&e);
    }
    Ok(())
}

/// The evaluation as a table: RMS (median) position and attitude errors per horizon.
pub fn print_evaluation(e: &Evaluation) {
    let first = &e.accurate;
    println!("test data, {} starts; RMS (median) errors, position [m] / attitude [deg]:", first.starts);
    print!("{:<18}", "model");
    for h in &first.horizons {
        print!(" | {:>27}", format!("{} steps ({:.2} s)", h.steps, h.seconds));
    }
    println!();
    for m in [&e.accurate, &e.latent_linear, &e.arx, &e.constant_velocity] {
        print!("{:<18}", m.model);
        for h in &m.horizons {
            print!(
                " | {:>27}",
                format!(
                    "{:.3} ({:.3}) / {:.1} ({:.1})",
                    h.position_rms_m, h.position_median_m, h.attitude_rms_deg, h.attitude_median_deg
                )
            );
        }
        println!();
    }
    for c in &e.calibration {
        println!(
            "calibration, {} step{}: {:.1} % of true positions inside the predicted {:.0} % region ({} starts x {} samples)",
            c.steps,
            if c.steps == 1 { "" } else { "s" },
            100.0 * c.share,
            100.0 * c.level,
            c.starts,
            c.samples_per_start
        );
    }
}
