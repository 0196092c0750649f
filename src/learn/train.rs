//! Training of the learned dynamics, in three phases:
//!
//! 1. **Accurate model.** The state and control VAEs and the latent dynamics, jointly, on the
//!    paper's weighted loss over windows of `m + 1` model steps:
//!    - reconstruction: `||x - D_x(z_x)||^2` over every state of the window, and the same for
//!      the controls, with `z` drawn from the encoders;
//!    - prediction: the latent rollout from the first state's drawn latent through the drawn
//!      control latents, decoded at every step 1..m and compared with the true states (the
//!      paper's `||x_{t+m} - x̂_{t+m}||` at every step, not just the last, which gives the
//!      first steps a direct signal too);
//!    - KL of both posteriors from `N(0, I)`;
//!    - latent consistency: the rolled latent against the encoder's mean of the true state
//!      (held fixed), so that the rollout stays where the decoder was trained.
//!
//!    Every epoch ends with the validation prediction loss of the mean rollout; the weights
//!    with the lowest one are kept (early stopping by selection, so a stopped or
//!    over-fitting run still returns its best model).
//! 2. **Latent linear map** `z' = A z_x + B z_u + c`, the accurate networks frozen: started at
//!    the least-squares fit of one-step latent pairs (encoder means), then trained on the
//!    m-step linearity loss (linear rollout of the encoded start against the encoded states).
//! 3. **Noise calibration** on the validation split (see [`super::evaluation::fit_noise`]):
//!    the scale of the encoders' standard deviations that puts 90 % of the next-step
//!    positions inside the predicted 90 % region, and the process noise (a walk of the
//!    predicted velocity, damped where the data say so, see [`super::kinematics`]) that does
//!    the same 10 and 30 steps ahead.
//!
//! With [`TrainSettings::symmetry_augmentation`] every train window of every epoch is moved
//! to a random place and heading first (see [`super::dataset::symmetry`]), and the
//! normalisation and the trained region are those of the moved data; validation, calibration
//! and evaluation use the flights as flown.
//!
//! Everything is in normalised coordinates, and reproducible from the seed on a given
//! device and thread count.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Device, Tensor};

use super::dataset::{Dataset, Split, Symmetry};
use super::evaluation;
use super::model::{latent_rollout, DataRecord, Dynamics, LearnedModel, ModelMetadata, Networks, TrainingRecord};
use super::networks::{kl_to_standard_normal, reparameterise, Architecture};
use laplass_problem::known::KnownStates;
use laplass_problem::layout::{ControlLayout, StateLayout};
use laplass_problem::trained::{TrainedRegion, FORMAT_VERSION};

/// Largest gradient norm of one optimiser step: a rollout through a bad region of the latent
/// space can produce one huge gradient that undoes what the epochs before learned.
const GRADIENT_CLIP: f64 = 10.0;

/// Weights of the loss terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    pub reconstruction: f64,
    pub prediction: f64,
    pub kl: f64,
    pub latent: f64,
}

/// Every setting of a training run (recorded in the model's metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    pub layout: StateLayout,
    /// Grid steps (10 ms) per model step.
    pub grid_steps_per_step: usize,
    pub latent_state: usize,
    pub latent_control: usize,
    pub layers: usize,
    pub width: usize,
    /// `m`: model steps of the prediction loss.
    pub horizon: usize,
    pub epochs: usize,
    pub linear_epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub weights: LossWeights,
    pub seed: u64,
    /// Train on every window moved by a random turn about the down axis and a horizontal
    /// move (see [`super::dataset::symmetry`]). Off for the paper's Blackbird model. Not
    /// written when off, so the checksums of models written before it existed still match.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub symmetry_augmentation: bool,
}

impl Default for TrainSettings {
    /// The defaults of `laplass train`; `models/README.md` gives the measurements behind them.
    fn default() -> Self {
        TrainSettings {
            layout: StateLayout::Full,
            grid_steps_per_step: 10,
            latent_state: 16,
            latent_control: 7,
            layers: 2,
            width: 64,
            horizon: 20,
            epochs: 120,
            linear_epochs: 20,
            batch: 512,
            learning_rate: 1e-3,
            weights: LossWeights { reconstruction: 1.0, prediction: 1.0, kl: 1e-3, latent: 0.1 },
            seed: 0,
            symmetry_augmentation: false,
        }
    }
}

impl TrainSettings {
    /// The networks' shape for controls in `control`.
    pub fn architecture(&self, control: ControlLayout) -> Architecture {
        Architecture {
            state_dim: self.layout.dim(),
            control_dim: control.dim(),
            latent_state: self.latent_state,
            latent_control: self.latent_control,
            layers: self.layers,
            width: self.width,
        }
    }

    fn check(&self) -> Result<(), TrainError> {
        let positive = [
            ("grid_steps_per_step", self.grid_steps_per_step),
            ("latent_state", self.latent_state),
            ("latent_control", self.latent_control),
            ("layers", self.layers),
            ("width", self.width),
            ("horizon", self.horizon),
            ("batch", self.batch),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(TrainError::Settings(format!("{name} must be at least 1")));
            }
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(TrainError::Settings(format!("learning rate must be positive, got {}", self.learning_rate)));
        }
        Ok(())
    }
}

/// Why training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("invalid training settings: {0}")]
    Settings(String),
    #[error("the {split:?} split has no window of {len} model steps ({step_s} s each); load a longer flight or lower --horizon")]
    NoWindows { split: Split, len: usize, step_s: f64 },
    #[error(transparent)]
    Evaluation(#[from] super::baselines::BaselineError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
}

/// What the progress display shows.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub phase: Phase,
    pub epoch: usize,
    pub epochs: usize,
    pub train_loss: f64,
    pub validation_loss: f64,
    pub best_validation_loss: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Accurate,
    Linear,
    Calibration,
    Evaluation,
}

/// Windows of one split as `[count, m + 1, dim]` tensors.
struct WindowTensors {
    x: Tensor,
    u: Tensor,
    count: i64,
}

fn window_tensors(
    w: super::dataset::Windows,
    data: &Dataset,
    split: Split,
    device: Device,
) -> Result<WindowTensors, TrainError> {
    let len = w.len;
    if w.count == 0 {
        return Err(TrainError::NoWindows { split, len, step_s: data.dt_s() });
    }
    let shape = |d: usize| [w.count as i64, len as i64, d as i64];
    Ok(WindowTensors {
        x: Tensor::from_slice(&w.states).view(shape(w.state_dim)).to_device(device),
        u: Tensor::from_slice(&w.controls).view(shape(w.control_dim)).to_device(device),
        count: w.count as i64,
    })
}

/// The phase-1 loss terms of a batch. With `sample` false every latent is the encoder's mean
/// (the validation measure).
struct Losses {
    total: Tensor,
    prediction: Tensor,
}

fn accurate_losses(nets: &Networks, x: &Tensor, u: &Tensor, w: &LossWeights, sample: bool) -> Losses {
    let m = x.size()[1] - 1;
    let a = &nets.accurate;
    let draw = |mu: &Tensor, lv: &Tensor| {
        if sample {
            reparameterise(mu, lv, &mu.randn_like(), 1.0)
        } else {
            mu.shallow_clone()
        }
    };
    let (mu_x, lv_x) = a.state.encode(x);
    let z_x = draw(&mu_x, &lv_x);
    let u = u.narrow(1, 0, m);
    let (mu_u, lv_u) = a.control.encode(&u);
    let z_u = draw(&mu_u, &lv_u);
    let reconstruction = a.state.decode(&z_x).mse_loss(x, tch::Reduction::Mean)
        + a.control.decode(&z_u).mse_loss(&u, tch::Reduction::Mean);
    let z0 = z_x.select(1, 0);
    let rolled = latent_rollout(nets, Dynamics::Accurate, &z0, &z_u).narrow(1, 1, m);
    let prediction = a.state.decode(&rolled).mse_loss(&x.narrow(1, 1, m), tch::Reduction::Mean);
    let latent = rolled.mse_loss(&mu_x.narrow(1, 1, m).detach(), tch::Reduction::Mean);
    let kl = kl_to_standard_normal(&mu_x, &lv_x) + kl_to_standard_normal(&mu_u, &lv_u);
    let total = &reconstruction * w.reconstruction + &prediction * w.prediction + kl * w.kl + latent * w.latent;
    Losses { total, prediction }
}

fn linear_loss(nets: &Networks, mu_x: &Tensor, mu_u: &Tensor) -> Tensor {
    let m = mu_u.size()[1];
    let rolled = latent_rollout(nets, Dynamics::Linear, &mu_x.select(1, 0), mu_u).narrow(1, 1, m);
    rolled.mse_loss(&mu_x.narrow(1, 1, m), tch::Reduction::Mean)
}

/// Mean of `f` over `count` rows in batches, without gradients.
fn batched_mean(count: i64, batch: i64, mut f: impl FnMut(i64, i64) -> f64) -> f64 {
    tch::no_grad(|| {
        let mut acc = 0.0;
        let mut start = 0;
        while start < count {
            let len = batch.min(count - start);
            acc += f(start, len) * len as f64;
            start += len;
        }
        acc / count as f64
    })
}

/// Trains a model on `data` (the 10 ms dataset; the model step comes from `settings`).
/// `flights` are recorded in the metadata. `progress` is called after every epoch; when
/// `stop` becomes true the current phase ends at the next batch with its best weights and
/// the remaining phases run (the linear map and calibration take seconds), so an
/// interrupted run still yields a complete model.
pub fn train(
    data: &Dataset,
    flights: Vec<PathBuf>,
    settings: &TrainSettings,
    device: Device,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(Progress),
) -> Result<LearnedModel, TrainError> {
    settings.check()?;
    let started = Instant::now();
    tch::manual_seed(settings.seed as i64);
    let mut rng = Pcg64Mcg::seed_from_u64(settings.seed);
    let coarse = data.with_model_step(settings.grid_steps_per_step);
    let len = settings.horizon + 1;
    // With augmentation: where moved windows may start, and a stream of draws of its own so
    // that the shuffles stay those of an unaugmented run.
    let mut moves = Pcg64Mcg::seed_from_u64(settings.seed ^ 0x5eed_5a11);
    let area = match (settings.symmetry_augmentation, coarse.area(Split::Train)) {
        (true, Some(area)) => Some(area),
        _ => None,
    };
    let norm = match &area {
        Some(area) => coarse.moved_normalization(settings.layout, &mut moves, area),
        None => coarse.normalization(settings.layout),
    };
    let train_windows = |moves: &mut Pcg64Mcg| match &area {
        Some(area) => coarse.moved_windows(Split::Train, &norm, len, 1, moves, area),
        None => coarse.windows(Split::Train, &norm, len, 1),
    };
    let mut train_w = window_tensors(train_windows(&mut moves), &coarse, Split::Train, device)?;
    let val_w = window_tensors(coarse.windows(Split::Validation, &norm, len, 1), &coarse, Split::Validation, device)?;
    let arch = settings.architecture(data.config.control);
    let mut nets = Networks::new(&arch, device);
    let batch = settings.batch as i64;
    let eval_batch = 4096;

    // Phase 1: the accurate model.
    let mut opt = nn::Adam::default().build(&nets.accurate_vs, settings.learning_rate)?;
    // `VarStore::copy` fills variables that exist: build the same networks in the store that
    // keeps the best epoch's weights
    let mut best_vs = nn::VarStore::new(device);
    let _shadow = super::networks::AccurateNetworks::new(best_vs.root(), &arch);
    best_vs.copy(&nets.accurate_vs)?;
    let (mut best, mut best_epoch, mut history) = (f64::INFINITY, 0, Vec::new());
    let mut epochs_run = 0;
    let mut order: Vec<i64> = (0..train_w.count).collect();
    for epoch in 1..=settings.epochs {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        // cosine decay to a tenth: large steps early, fine ones for the last digits
        let progress_frac = (epoch - 1) as f64 / settings.epochs.max(1) as f64;
        opt.set_lr(settings.learning_rate * (0.1 + 0.45 * (1.0 + (std::f64::consts::PI * progress_frac).cos())));
        if area.is_some() && epoch > 1 {
            train_w = window_tensors(train_windows(&mut moves), &coarse, Split::Train, device)?;
        }
        order.shuffle(&mut rng);
        let perm = Tensor::from_slice(&order).to_device(device);
        let (mut sum, mut seen) = (0.0, 0);
        for chunk in (0..train_w.count).step_by(batch as usize) {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let idx = perm.narrow(0, chunk, batch.min(train_w.count - chunk));
            let l = accurate_losses(
                &nets,
                &train_w.x.index_select(0, &idx),
                &train_w.u.index_select(0, &idx),
                &settings.weights,
                true,
            );
            opt.backward_step_clip_norm(&l.total, GRADIENT_CLIP);
            sum += l.total.double_value(&[]) * idx.size()[0] as f64;
            seen += idx.size()[0];
        }
        if seen < train_w.count {
            break; // stopped mid-epoch: the epoch does not count
        }
        epochs_run = epoch;
        let val = batched_mean(val_w.count, eval_batch, |s, n| {
            accurate_losses(&nets, &val_w.x.narrow(0, s, n), &val_w.u.narrow(0, s, n), &settings.weights, false)
                .prediction
                .double_value(&[])
        });
        if val < best {
            best = val;
            best_epoch = epoch;
            best_vs.copy(&nets.accurate_vs)?;
        }
        let train_loss = sum / seen as f64;
        history.push((train_loss, val));
        progress(Progress {
            phase: Phase::Accurate,
            epoch,
            epochs: settings.epochs,
            train_loss,
            validation_loss: val,
            best_validation_loss: best,
        });
    }
    let stopped_early = epochs_run < settings.epochs;
    nets.accurate_vs.copy(&best_vs)?;
    nets.accurate_vs.freeze();

    // Phase 2: the latent linear map.
    let encode = |w: &WindowTensors| -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let (mx, _) = nets.accurate.state.encode(&w.x);
            let (mu, _) = nets.accurate.control.encode(&w.u.narrow(1, 0, settings.horizon as i64));
            (mx, mu)
        })
    };
    let (tr_zx, tr_zu) = encode(&train_w);
    let (va_zx, va_zu) = encode(&val_w);
    least_squares_start(&nets, &tr_zx, &tr_zu)?;
    let mut lin_opt = nn::Adam::default().build(&nets.linear_vs, settings.learning_rate)?;
    let val_linear = |nets: &Networks| {
        batched_mean(val_w.count, eval_batch, |s, n| {
            linear_loss(nets, &va_zx.narrow(0, s, n), &va_zu.narrow(0, s, n)).double_value(&[])
        })
    };
    let mut best_lin = val_linear(&nets);
    let mut best_lin_vs = nn::VarStore::new(device); // as best_vs, for the linear map
    let _lin_shadow = super::networks::LatentLinear::new(best_lin_vs.root() / "latent_linear", &arch);
    best_lin_vs.copy(&nets.linear_vs)?;
    for epoch in 1..=settings.linear_epochs {
        if stop.load(Ordering::Relaxed) && epoch > 1 {
            break;
        }
        order.shuffle(&mut rng);
        let perm = Tensor::from_slice(&order).to_device(device);
        let mut sum = 0.0;
        for chunk in (0..train_w.count).step_by(batch as usize) {
            let idx = perm.narrow(0, chunk, batch.min(train_w.count - chunk));
            let loss = linear_loss(&nets, &tr_zx.index_select(0, &idx), &tr_zu.index_select(0, &idx));
            lin_opt.backward_step_clip_norm(&loss, GRADIENT_CLIP);
            sum += loss.double_value(&[]) * idx.size()[0] as f64;
        }
        let val = val_linear(&nets);
        if val < best_lin {
            best_lin = val;
            best_lin_vs.copy(&nets.linear_vs)?;
        }
        progress(Progress {
            phase: Phase::Linear,
            epoch,
            epochs: settings.linear_epochs,
            train_loss: sum / train_w.count as f64,
            validation_loss: val,
            best_validation_loss: best_lin,
        });
    }
    nets.linear_vs.copy(&best_lin_vs)?;
    nets.linear_vs.freeze();

    // The region of what training saw: with augmentation, the moved train split.
    let (state_min, state_max) = match &area {
        Some(area) => channel_range(&coarse, |s| Symmetry::draw(&mut moves, s, area).apply(s).state(settings.layout)),
        None => channel_range(&coarse, |s| s.state(settings.layout)),
    };
    // A position target moves with the vehicle; rotor speeds do not.
    let control = coarse.config.control;
    let (control_min, control_max) = match (&area, control) {
        (Some(area), ControlLayout::PositionTarget) => {
            channel_range(&coarse, |s| Symmetry::draw(&mut moves, s, area).apply(s).control(control))
        }
        _ => channel_range(&coarse, |s| s.control(control)),
    };
    let known_states = known_states(&coarse, settings.layout, settings.symmetry_augmentation);
    let meta = ModelMetadata {
        format_version: FORMAT_VERSION,
        architecture: arch,
        region: TrainedRegion {
            layout: settings.layout,
            control,
            dt_s: coarse.dt_s(),
            state_min,
            state_max,
            control_min,
            control_max,
            known_states,
        },
        normalization: norm,
        grid_steps_per_step: settings.grid_steps_per_step,
        noise_scale: 1.0,
        process_noise: 0.0,
        process_noise_decay: None,
        thrust: coarse.thrust_fit(),
        data: DataRecord { flights, dataset: data.config.clone(), samples: Split::ALL.map(|s| coarse.len(s)) },
        settings: settings.clone(),
        training: TrainingRecord {
            epochs_run,
            best_epoch,
            best_validation_loss: best,
            linear_validation_loss: best_lin,
            stopped_early,
            seconds: 0.0,
            device: format!("{device:?}"),
            history,
        },
        evaluation: None,
        checksums: None,
    };
    let mut model = LearnedModel::from_parts(meta, nets);

    // Phase 3: calibration on the validation split.
    progress(Progress {
        phase: Phase::Calibration,
        epoch: 0,
        epochs: 0,
        train_loss: f64::NAN,
        validation_loss: f64::NAN,
        best_validation_loss: f64::NAN,
    });
    evaluation::fit_noise(&mut model, &coarse, settings.seed)?;

    progress(Progress {
        phase: Phase::Evaluation,
        epoch: 0,
        epochs: 0,
        train_loss: f64::NAN,
        validation_loss: f64::NAN,
        best_validation_loss: f64::NAN,
    });
    model.meta.evaluation = Some(evaluation::evaluate_model(&model, data, settings.seed)?);
    model.meta.training.seconds = started.elapsed().as_secs_f64();
    Ok(model)
}

/// The joint state check of a model trained on `data` (at the model's step): its train
/// states, the threshold from its validation states (see [`laplass_problem::known`]).
pub(crate) fn known_states(data: &Dataset, layout: StateLayout, symmetric: bool) -> Option<KnownStates> {
    let states =
        |split| -> Vec<Vec<f64>> { data.segments(split).flat_map(|g| &g.samples).map(|s| s.state(layout)).collect() };
    KnownStates::fit(layout, symmetric, &states(Split::Train), &states(Split::Validation))
}

/// Sets `A, B, c` to the least-squares fit of `z_{t+1}` on `[z_t, z_u,t, 1]` over every step
/// of every train window (normal equations in f64; a tiny ridge keeps them definite when a
/// latent direction is unused).
fn least_squares_start(nets: &Networks, zx: &Tensor, zu: &Tensor) -> Result<(), TrainError> {
    let (nz, nu) = (zx.size()[2], zu.size()[2]);
    let m = zu.size()[1];
    let flat = |t: Tensor| -> Vec<f64> {
        let v: Vec<f32> = Vec::try_from(t.to_device(Device::Cpu).contiguous().view([-1])).expect("a float tensor");
        v.into_iter().map(f64::from).collect()
    };
    let z_t = flat(zx.narrow(1, 0, m));
    let z_next = flat(zx.narrow(1, 1, m));
    let u_t = flat(zu.shallow_clone());
    let (nz, nu) = (nz as usize, nu as usize);
    let rows = z_t.len() / nz;
    let p = nz + nu + 1;
    let mut gram = DMatrix::<f64>::zeros(p, p);
    let mut rhs = DMatrix::<f64>::zeros(p, nz);
    let mut phi = DVector::<f64>::zeros(p);
    for r in 0..rows {
        phi.rows_mut(0, nz).copy_from_slice(&z_t[r * nz..(r + 1) * nz]);
        phi.rows_mut(nz, nu).copy_from_slice(&u_t[r * nu..(r + 1) * nu]);
        phi[p - 1] = 1.0;
        gram.ger(1.0, &phi, &phi, 1.0);
        for j in 0..nz {
            let y = z_next[r * nz + j];
            for i in 0..p {
                rhs[(i, j)] += phi[i] * y;
            }
        }
    }
    for i in 0..p - 1 {
        gram[(i, i)] += 1e-6 * rows as f64;
    }
    let theta = gram
        .cholesky()
        .ok_or_else(|| TrainError::Settings("the latent least-squares fit is singular".into()))?
        .solve(&rhs); // p x nz, columns are outputs
    let to_tensor = |m: DMatrix<f64>| {
        let (r, c) = (m.nrows(), m.ncols());
        let v: Vec<f32> = (0..r).flat_map(|i| (0..c).map(move |j| (i, j))).map(|(i, j)| m[(i, j)] as f32).collect();
        Tensor::from_slice(&v).view([r as i64, c as i64])
    };
    let a = to_tensor(theta.rows(0, nz).transpose());
    let b = to_tensor(theta.rows(nz, nu).transpose());
    let c = to_tensor(theta.rows(p - 1, 1).transpose()).view([-1]);
    tch::no_grad(|| {
        let dev = nets.device();
        let mut lin = nets.linear.a.shallow_clone();
        lin.copy_(&a.to_device(dev));
        let mut lb = nets.linear.b.shallow_clone();
        lb.copy_(&b.to_device(dev));
        let mut lc = nets.linear.c.shallow_clone();
        lc.copy_(&c.to_device(dev));
    });
    Ok(())
}

/// Per-channel min and max of `f` over the train split.
fn channel_range(data: &Dataset, mut f: impl FnMut(&super::dataset::Sample) -> Vec<f64>) -> (Vec<f64>, Vec<f64>) {
    let mut lo: Vec<f64> = Vec::new();
    let mut hi: Vec<f64> = Vec::new();
    for seg in data.segments(Split::Train) {
        for s in &seg.samples {
            let v = f(s);
            if lo.is_empty() {
                lo = v.clone();
                hi = v;
                continue;
            }
            for (i, x) in v.into_iter().enumerate() {
                lo[i] = lo[i].min(x);
                hi[i] = hi[i].max(x);
            }
        }
    }
    (lo, hi)
}
