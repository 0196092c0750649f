//! `laplass train`: fits the learned dynamics on flights (a vehicle's telemetry logs or
//! Blackbird flight directories) and writes `models/NAME/`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use laplass::learn::dataset::{load_dataset, DatasetConfig};
use laplass::learn::model::default_device;
use laplass::learn::train::{train, Phase, TrainSettings};
use laplass_problem::layout::{ControlLayout, StateLayout};

#[derive(Args)]
pub struct TrainArgs {
    /// Flights: a vehicle's MAVLink telemetry logs (FILE.tlog: LOCAL_POSITION_NED,
    /// ATTITUDE_QUATERNION and ESC_STATUS, and POSITION_TARGET_LOCAL_NED for
    /// `--control position-target`), PX4 logs (FILE.ulg: vehicle_local_position,
    /// vehicle_attitude and esc_status), or Blackbird flight directories (each with
    /// groundTruthPoses.csv and csv/); they need rotor speeds.
    #[arg(long, required = true, num_args = 1.., value_name = "FILE.tlog|FILE.ulg|DIR")]
    data: Vec<PathBuf>,
    /// Where to write the model (a directory, replaced when training ends).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Epochs of the accurate model.
    #[arg(long)]
    epochs: Option<usize>,
    /// Epochs of the latent linear map.
    #[arg(long)]
    linear_epochs: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// State: `full` (position, velocity, attitude quaternion, body rates) or the paper's `pose6`.
    #[arg(long, value_enum)]
    layout: Option<StateLayout>,
    /// Model time step in milliseconds (a multiple of the 10 ms alignment grid).
    #[arg(long, value_name = "MS")]
    step_ms: Option<u64>,
    /// Latent state size (the paper: 9).
    #[arg(long)]
    latent_state: Option<usize>,
    /// Latent control size (the paper: 7).
    #[arg(long)]
    latent_control: Option<usize>,
    /// Hidden layers per network (the paper: 4).
    #[arg(long)]
    layers: Option<usize>,
    /// Units per hidden layer (the paper: 500).
    #[arg(long)]
    width: Option<usize>,
    /// Model steps of the prediction loss (m).
    #[arg(long)]
    horizon: Option<usize>,
    #[arg(long)]
    batch: Option<usize>,
    #[arg(long)]
    learning_rate: Option<f64>,
    /// Train on the flights moved to every place and heading (each window turned about the
    /// down axis and moved horizontally at random): a multirotor's dynamics away from walls
    /// and the ground do not depend on either, and a few minutes of flight visit few of them.
    #[arg(long)]
    augment: bool,
    /// Control: the paper's `rotor-speeds`, or `position-target`, the target the vehicle's own
    /// position controller tracked (POSITION_TARGET_LOCAL_NED in a .tlog): a model of the
    /// vehicle under that controller, planned as the setpoints the ground station sends.
    #[arg(long, value_enum, default_value = "rotor-speeds")]
    control: ControlLayout,
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let mut s = TrainSettings { seed: a.seed, symmetry_augmentation: a.augment, ..TrainSettings::default() };
    let config = DatasetConfig { control: a.control, ..DatasetConfig::default() };
    if let Some(ms) = a.step_ms {
        let grid_ms = (config.dt_us / 1000) as u64;
        anyhow::ensure!(
            ms > 0 && ms % grid_ms == 0,
            "--step-ms {ms}: the model step must be a positive multiple of the {grid_ms} ms alignment grid"
        );
        s.grid_steps_per_step = (ms / grid_ms) as usize;
    }
    macro_rules! set {
        ($($field:ident),*) => { $( if let Some(v) = a.$field { s.$field = v; } )* };
    }
    set!(epochs, linear_epochs, layout, latent_state, latent_control, layers, width, horizon, batch, learning_rate);

    let data = load_dataset(&a.data, &config)?;
    let device = default_device();
    eprintln!(
        "training a {:?} model of {:?} ({} hidden layers x {}, latents {}/{}, step {} ms, m = {}{}) on {device:?}, seed {}",
        s.layout,
        config.control,
        s.layers,
        s.width,
        s.latent_state,
        s.latent_control,
        s.grid_steps_per_step * 10,
        s.horizon,
        if s.symmetry_augmentation { ", moved to every place and heading" } else { "" },
        s.seed
    );

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                eprintln!("\nstopped without saving");
                std::process::exit(130);
            }
            eprintln!("\nstopping: the best weights so far are kept and saved after the linear map and calibration (Ctrl-C again quits without saving)");
        })
        .context("cannot install the Ctrl-C handler")?;
    }
    let bar = ProgressBar::new(s.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed} elapsed, ~{eta} left)")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("accurate model");
    let mut phase = Phase::Accurate;
    let model = train(&data, a.data.clone(), &s, device, &stop, &mut |p| {
        if p.phase != phase {
            phase = p.phase;
            match p.phase {
                Phase::Linear => {
                    bar.set_prefix("latent linear map");
                    bar.set_length(p.epochs as u64);
                    bar.set_position(0);
                }
                Phase::Calibration => bar.set_message("calibrating the noise on the validation split"),
                Phase::Evaluation => bar.set_message("evaluating on the test split"),
                Phase::Accurate => {}
            }
        }
        if matches!(p.phase, Phase::Accurate | Phase::Linear) {
            let line = format!(
                "loss {:.4}, validation {:.4} (best {:.4})",
                p.train_loss, p.validation_loss, p.best_validation_loss
            );
            // without a terminal the bar is hidden: log a line every 10 epochs instead
            if bar.is_hidden() && (p.epoch % 10 == 0 || p.epoch == p.epochs) {
                eprintln!("{} epoch {}/{}: {line}", bar.prefix(), p.epoch, p.epochs);
            }
            bar.set_position(p.epoch as u64);
            bar.set_message(line);
        }
    })?;
    bar.finish_and_clear();
    model.save(&a.out)?;
    let t = &model.meta.training;
    println!(
        "wrote {}: {} epochs{} in {:.0} s, best epoch {} (validation prediction loss {:.5}), latent linear loss {:.5}, encoder noise scale {:.3}, process noise {:.4} m/s per step (the walk keeps {:.3} of itself a step)",
        a.out.display(),
        t.epochs_run,
        if t.stopped_early { " (stopped early)" } else { "" },
        t.seconds,
        t.best_epoch,
        t.best_validation_loss,
        t.linear_validation_loss,
        model.meta.noise_scale,
        model.meta.process_noise,
        model.meta.walk_decay()
    );
    if let Some(e) = &model.meta.evaluation {
        crate::eval_model::print_evaluation(e);
    }
    Ok(())
}
