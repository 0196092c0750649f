//! A trained model on disk and in memory: `models/NAME/` holds
//!
//! - `accurate.safetensors`: the state and control VAEs and the latent dynamics
//!   ([`AccurateNetworks`]), in the safetensors format tch's `VarStore` reads;
//! - `latent_linear.safetensors`: the latent linear map `A, B, c` ([`LatentLinear`]);
//! - `metadata.msgpack`: [`ModelMetadata`] with rmp-serde: dimensions, normalisation, the data
//!   and settings used, the calibration of the noise and the evaluation metrics.
//!
//! [`LearnedModel`] runs the networks without gradients, batched: deterministic rollouts (the
//! mean prediction, for evaluation and the planner's decoding) and sampled ones (for the
//! validator and the calibration). The device is the first CUDA GPU when libtorch finds one,
//! else the CPU; on the CPU what the validator and the planner run goes through
//! [`inference`](super::inference) instead of tch ([`Backend`]).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use laplass_problem::trained::{
    check_regular_file, read_metadata, read_regular_file, ModelError, TrainedRegion, METADATA_FILE,
};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use super::baselines::{ModelEvaluation, Predictor, RolloutStart};
use super::dataset::{DatasetConfig, Normalization};
use super::inference;
use super::kinematics::{Kinematics, Track};
use super::networks::{reparameterise, AccurateNetworks, Architecture, LatentLinear};
use crate::model::sample_seed;
use laplass_problem::layout::{ControlLayout, StateLayout};

pub const ACCURATE_FILE: &str = "accurate.safetensors";
pub const LINEAR_FILE: &str = "latent_linear.safetensors";
/// The largest weights file read [bytes]: the paper's 4 x 500 architecture is about 20 MB.
pub const WEIGHTS_BYTES: u64 = 1 << 30;

/// Everything about a model that is not a weight.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelMetadata {
    pub format_version: u32,
    pub architecture: Architecture,
    /// Layout, step and the trained ranges: what a mission is checked against, read without
    /// the rest by `laplass_problem::trained::TrainedRegion::read`.
    #[serde(flatten)]
    pub region: TrainedRegion,
    /// Train-split statistics the networks' inputs and outputs are normalised with.
    pub normalization: Normalization,
    pub grid_steps_per_step: usize,
    /// Multiplies every encoder standard deviation when sampling, fitted on the validation
    /// split so that the 90 % region of the 1-step prediction holds 90 % of next positions.
    pub noise_scale: f64,
    /// Standard deviation per model step of the walk a sampled prediction's
    /// velocity takes (m/s; for the 6-D pose, of its position, m; see
    /// [`Kinematics::add_walk`]), fitted on the validation split for the 10- and 30-step
    /// predictions. Why: the encoders' spread is what one step is uncertain about; it does
    /// not grow with the horizon the way a disturbed vehicle's spread does, and noise added
    /// in the latent space did not either (a closed-loop vehicle's latent dynamics damp it):
    /// at the latent noise that held 90 % of 1-step positions, its 10-step region held 41 %
    /// (`models/sim-quad`, a one-off grid of noise values, not kept in the repo).
    pub process_noise: f64,
    /// The share of itself the process noise's walk keeps each model step (see
    /// [`Kinematics::add_walk`]): below 1 the walk is damped, as a vehicle under its own
    /// controller is, fitted with [`Self::process_noise`] so that both the 10- and the 30-step
    /// regions hold 90 %. Absent (a random walk, 1) in files written before it existed, and
    /// not written when 1, so such a file's checksum still matches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub process_noise_decay: Option<f64>,
    /// The rotors' specific thrust fitted on the training flights, for the plans'
    /// consistency check. Absent in files written before it existed (`laplass upgrade-model`
    /// adds it); not written when absent, so such a file's checksum still matches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thrust: Option<super::dataset::ThrustFit>,
    pub data: DataRecord,
    pub settings: super::train::TrainSettings,
    pub training: TrainingRecord,
    pub evaluation: Option<Evaluation>,
    /// Checksums of the weights files and of this metadata as written, checked on load, so
    /// that a file damaged on disk or in transfer is refused rather than planned with. Absent
    /// in files written before they existed (`laplass upgrade-model` adds them).
    #[serde(default)]
    pub checksums: Option<Checksums>,
}

/// SHA-256 of a model's files, lower-case hex. `metadata` is that of the metadata itself with
/// `checksums` left out (a file cannot hold its own hash), so a changed normalisation or noise
/// calibration, which no range check can tell from a true one, is caught as well.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Checksums {
    pub accurate: String,
    pub latent_linear: String,
    pub metadata: String,
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

impl Checksums {
    /// The checksums of the weights files in `dir` and of `meta`.
    pub fn of(dir: &Path, meta: &ModelMetadata) -> Result<Checksums, ModelError> {
        let file = |name: &str| read_regular_file(&dir.join(name), WEIGHTS_BYTES).map(|b| sha256_hex(&b));
        let unsealed = ModelMetadata { checksums: None, ..meta.clone() };
        let bytes = rmp_serde::to_vec_named(&unsealed).map_err(|e| ModelError::file(&dir.join(METADATA_FILE), e))?;
        Ok(Checksums {
            accurate: file(ACCURATE_FILE)?,
            latent_linear: file(LINEAR_FILE)?,
            metadata: sha256_hex(&bytes),
        })
    }
}

/// Writes `meta` with the checksums of it and of the weights files beside it into `dir`
/// (through a temporary file, so a reader never sees half of it).
fn write_sealed_metadata(dir: &Path, meta: &ModelMetadata) -> Result<(), ModelError> {
    let path = dir.join(METADATA_FILE);
    let sealed = ModelMetadata { checksums: Some(Checksums::of(dir, meta)?), ..meta.clone() };
    let bytes = rmp_serde::to_vec_named(&sealed).map_err(|e| ModelError::file(&path, e))?;
    let tmp = dir.join(format!(".{METADATA_FILE}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &path)).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        ModelError::file(&path, e)
    })
}

/// Bounds on an architecture read from disk: far above any model trained here (the paper's
/// is 4 x 500 with latents of 9 and 7), low enough that building the networks cannot exhaust
/// memory.
const MAX_LAYERS: usize = 16;
const MAX_WIDTH: usize = 4096;
const MAX_LATENT: usize = 256;
/// Bounds on the calibrated noise: a spread this many times the encoders' own is no model.
const MAX_NOISE: f64 = 100.0;

impl ModelMetadata {
    /// The process noise walk's decay per step, 1 for an undamped walk.
    pub fn walk_decay(&self) -> f64 {
        self.process_noise_decay.unwrap_or(1.0)
    }

    /// Reads only the metadata of the model in `dir`, checked ([`Self::check`]): enough to
    /// check a mission against the model (dimensions, trained region) without loading any
    /// weights.
    pub fn read(dir: &Path) -> Result<ModelMetadata, ModelError> {
        let meta = read_metadata(dir, |m: &ModelMetadata| m.format_version)?;
        meta.check().map_err(|e| ModelError::file(&dir.join(METADATA_FILE), e))?;
        Ok(meta)
    }

    /// Whether every number a plan depends on is one a model can have: sizes bounded and
    /// consistent with the layout, the normalisation finite with positive spreads, the noise
    /// calibration finite and bounded. Metadata is data from disk: a NaN `noise_scale` made
    /// every sample NaN, which no collision test catches. Names the field that fails.
    pub fn check(&self) -> Result<(), String> {
        self.region.check()?;
        if let Some(t) = &self.thrust {
            if !(t.per_rpm2.is_finite() && t.per_rpm2 > 0.0) {
                return Err(format!(
                    "thrust.per_rpm2 is {}; the rotors' thrust must be positive and finite",
                    t.per_rpm2
                ));
            }
        }
        let a = &self.architecture;
        let layout = self.region.layout;
        let control = self.region.control;
        if a.state_dim != layout.dim() || a.control_dim != control.dim() {
            return Err(format!(
                "architecture.state_dim {} and control_dim {} do not match the {layout:?} and {control:?} layouts ({} and {})",
                a.state_dim,
                a.control_dim,
                layout.dim(),
                control.dim()
            ));
        }
        for (name, v, max) in [
            ("layers", a.layers, MAX_LAYERS),
            ("width", a.width, MAX_WIDTH),
            ("latent_state", a.latent_state, MAX_LATENT),
            ("latent_control", a.latent_control, MAX_LATENT),
        ] {
            if !(1..=max).contains(&v) {
                return Err(format!("architecture.{name} is {v}; it must lie in 1..={max}"));
            }
        }
        let n = &self.normalization;
        if n.layout != layout {
            return Err(format!("normalization.layout is {:?} but the model's layout is {layout:?}", n.layout));
        }
        for (name, mean, std, len) in [
            ("state", &n.state_mean, &n.state_std, a.state_dim),
            ("control", &n.control_mean, &n.control_std, a.control_dim),
        ] {
            if mean.len() != len || std.len() != len {
                return Err(format!("normalization.{name}_mean and {name}_std need {len} entries each"));
            }
            if let Some(k) = (0..len).find(|&k| !(mean[k].is_finite() && std[k].is_finite() && std[k] > 0.0)) {
                return Err(format!(
                    "normalization.{name}_mean[{k}] = {}, {name}_std[{k}] = {}: a mean must be finite and a spread finite and > 0",
                    mean[k], std[k]
                ));
            }
        }
        if !(1..=1000).contains(&self.grid_steps_per_step) {
            return Err(format!("grid_steps_per_step is {}; it must lie in 1..=1000", self.grid_steps_per_step));
        }
        if !(n.dt_s.is_finite() && n.dt_s > 0.0) {
            return Err(format!("normalization.dt_s is {}; a grid step must be > 0", n.dt_s));
        }
        if !(self.noise_scale.is_finite() && self.noise_scale > 0.0 && self.noise_scale <= MAX_NOISE) {
            return Err(format!("noise_scale is {:?}; it must be > 0 and at most {MAX_NOISE}", self.noise_scale));
        }
        if !(self.process_noise.is_finite() && (0.0..=MAX_NOISE).contains(&self.process_noise)) {
            return Err(format!("process_noise is {:?}; it must lie in [0, {MAX_NOISE}]", self.process_noise));
        }
        if let Some(d) = self.process_noise_decay.filter(|d| !(d.is_finite() && *d > 0.0 && *d < 1.0)) {
            return Err(format!("process_noise_decay is {d:?}; it must lie in (0, 1) (absent for an undamped walk)"));
        }
        Ok(())
    }
}

/// Which data a model was trained on.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DataRecord {
    /// The flight directories as given on the command line.
    pub flights: Vec<PathBuf>,
    pub dataset: DatasetConfig,
    /// Samples (model steps, all phases) per split: train, validation, test.
    pub samples: [usize; 3],
}

/// How training went.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainingRecord {
    pub epochs_run: usize,
    pub best_epoch: usize,
    /// Validation prediction loss (normalised MSE) of the kept weights.
    pub best_validation_loss: f64,
    pub linear_validation_loss: f64,
    /// Whether the operator stopped it before the last epoch.
    pub stopped_early: bool,
    pub seconds: f64,
    pub device: String,
    /// Per epoch: (train loss, validation prediction loss).
    pub history: Vec<(f64, f64)>,
}

/// Test-split metrics, as `laplass eval-model` reports them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    pub accurate: ModelEvaluation,
    pub latent_linear: ModelEvaluation,
    pub arx: ModelEvaluation,
    pub constant_velocity: ModelEvaluation,
    pub calibration: Vec<Calibration>,
}

/// Share of true states inside the model's predicted region.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Calibration {
    pub steps: usize,
    /// Nominal probability of the region (0.9).
    pub level: f64,
    /// Observed share of true positions inside it.
    pub share: f64,
    pub starts: usize,
    pub samples_per_start: usize,
}

/// The device libtorch computes on: a GPU when it finds one.
pub fn default_device() -> Device {
    Device::cuda_if_available()
}

/// The networks, their variable stores and the device.
pub(crate) struct Networks {
    pub accurate_vs: nn::VarStore,
    pub linear_vs: nn::VarStore,
    pub accurate: AccurateNetworks,
    pub linear: LatentLinear,
}

impl Networks {
    pub fn new(a: &Architecture, device: Device) -> Networks {
        let accurate_vs = nn::VarStore::new(device);
        let linear_vs = nn::VarStore::new(device);
        let accurate = AccurateNetworks::new(accurate_vs.root(), a);
        let linear = LatentLinear::new(linear_vs.root() / "latent_linear", a);
        Networks { accurate_vs, linear_vs, accurate, linear }
    }

    pub fn device(&self) -> Device {
        self.accurate_vs.device()
    }
}

/// What runs a model's sampled and mean rollouts, its encoders and decoders (training and
/// [`LearnedModel::predict`] are always tch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// libtorch on the model's device.
    Tch,
    /// [`inference`](super::inference): f32 on all the CPU's cores.
    Cpu,
}

/// A trained model, ready to predict and sample.
pub struct LearnedModel {
    pub meta: ModelMetadata,
    /// tch tensors are `Send` but not `Sync`; the validator's model trait is shared between
    /// threads, so calls take turns (each call is one batched computation anyway).
    nets: Mutex<Networks>,
    /// The same weights for [`Backend::Cpu`].
    cpu: inference::Accurate,
    backend: Backend,
}

impl std::fmt::Debug for LearnedModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnedModel").field("meta", &self.meta).finish_non_exhaustive()
    }
}

/// Which latent step a rollout uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dynamics {
    /// The accurate model's residual network.
    Accurate,
    /// The planner's latent linear map.
    Linear,
}

impl LearnedModel {
    /// The model of `meta` and `nets`, on [`Backend::Cpu`] unless the networks are on a GPU.
    pub(crate) fn from_parts(meta: ModelMetadata, nets: Networks) -> LearnedModel {
        let channels = Kinematics::new(meta.region.layout, meta.region.dt_s).channels();
        let cpu = tch::no_grad(|| inference::Accurate::from_tch(&nets.accurate, channels));
        let backend = if nets.device() == Device::Cpu { Backend::Cpu } else { Backend::Tch };
        LearnedModel { meta, nets: Mutex::new(nets), cpu, backend }
    }

    /// Freshly initialised (untrained) networks of `meta.architecture` on [`default_device`]:
    /// the work of a model of that size, for timing one that was never trained.
    pub fn untrained(meta: ModelMetadata) -> LearnedModel {
        let nets = Networks::new(&meta.architecture, default_device());
        LearnedModel::from_parts(meta, nets)
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Runs the rollouts, encoders and decoders on `backend` from now on.
    pub fn set_backend(&mut self, backend: Backend) {
        self.backend = backend;
    }

    /// Reads `dir` (see the module docs) onto [`default_device`], refusing a model whose
    /// metadata fails [`ModelMetadata::check`], whose weights files do not match the checksum
    /// in its metadata, or whose weights are not all finite.
    pub fn load(dir: &Path) -> Result<LearnedModel, ModelError> {
        let meta = ModelMetadata::read(dir)?;
        let metadata = dir.join(METADATA_FILE);
        let Some(expected) = &meta.checksums else {
            return Err(ModelError::file(
                &metadata,
                format!("no checksums of the model's files (written before laplass kept them); if you trust these files, add them with `laplass upgrade-model {}`", dir.display()),
            ));
        };
        let found = Checksums::of(dir, &meta)?;
        for (name, want, got) in [
            (ACCURATE_FILE, &expected.accurate, &found.accurate),
            (LINEAR_FILE, &expected.latent_linear, &found.latent_linear),
            (METADATA_FILE, &expected.metadata, &found.metadata),
        ] {
            if want != got {
                return Err(ModelError::file(
                    &dir.join(name),
                    format!("SHA-256 {got} does not match {want} in {METADATA_FILE}: the file is damaged or was changed; copy the model again or retrain it"),
                ));
            }
        }
        Self::load_weights(dir, meta)
    }

    /// The weights of `dir` with `meta`, every weight checked finite.
    fn load_weights(dir: &Path, meta: ModelMetadata) -> Result<LearnedModel, ModelError> {
        let mut nets = Networks::new(&meta.architecture, default_device());
        for (vs, name) in [(&mut nets.accurate_vs, ACCURATE_FILE), (&mut nets.linear_vs, LINEAR_FILE)] {
            let path = dir.join(name);
            check_regular_file(&path, WEIGHTS_BYTES)?;
            vs.load(&path).map_err(|e| {
                ModelError::file(&path, format!("cannot load the weights ({e}); the directory must be written by `laplass train` with the same architecture as its metadata"))
            })?;
            let mut variables: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
            variables.sort_by(|a, b| a.0.cmp(&b.0));
            if let Some((var, _)) = variables.iter().find(|(_, t)| t.isfinite().all().int64_value(&[]) == 0) {
                return Err(ModelError::file(
                    &path,
                    format!("weight `{var}` has a non-finite entry; retrain the model"),
                ));
            }
        }
        Ok(LearnedModel::from_parts(meta, nets))
    }

    /// Brings a model written by an earlier laplass up to date: adds the checksums (after
    /// the checks [`Self::load`] makes otherwise: metadata, finite weights), the training
    /// states of the joint state check and the thrust fit (both rebuilt from the flights its
    /// metadata names, read from the directory this runs in). Returns the checksums. A model that has both is
    /// only checked.
    pub fn upgrade(dir: &Path) -> Result<Checksums, ModelError> {
        let meta = ModelMetadata::read(dir)?;
        let sealed = meta.checksums.is_some();
        let mut model = if sealed { Self::load(dir)? } else { Self::load_weights(dir, meta)? };
        if model.meta.region.known_states.is_none() || model.meta.thrust.is_none() {
            let m = &model.meta;
            let data = super::dataset::load_dataset(&m.data.flights, &m.data.dataset).map_err(|e| {
                ModelError::file(
                    &dir.join(METADATA_FILE),
                    format!("the joint state check and the thrust fit are built from the flights the model was trained on, which cannot be read ({e}); run from the directory it was trained in"),
                )
            })?;
            let coarse = data.with_model_step(m.grid_steps_per_step);
            let known = super::train::known_states(&coarse, m.region.layout, m.settings.symmetry_augmentation);
            model.meta.region.known_states = model.meta.region.known_states.take().or(known);
            model.meta.thrust = model.meta.thrust.take().or_else(|| coarse.thrust_fit());
        } else if sealed {
            return Ok(model.meta.checksums.expect("sealed"));
        }
        write_sealed_metadata(dir, &model.meta)?;
        Self::load(dir).map(|m| m.meta.checksums.expect("checked by load"))
    }

    /// Writes the model into `dir`, all or nothing: the files go to a sibling temporary
    /// directory first, which then replaces `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        save_parts(&self.meta, &self.nets.lock().unwrap(), dir)
    }

    pub fn layout(&self) -> StateLayout {
        self.meta.region.layout
    }

    /// What the model's controls are.
    pub fn control_layout(&self) -> ControlLayout {
        self.meta.region.control
    }

    pub fn state_dim(&self) -> usize {
        self.meta.architecture.state_dim
    }

    pub(crate) fn with_networks<T>(&self, f: impl FnOnce(&Networks) -> T) -> T {
        let nets = self.nets.lock().unwrap_or_else(|e| e.into_inner());
        tch::no_grad(|| f(&nets))
    }

    fn on_cpu(&self) -> bool {
        self.backend == Backend::Cpu
    }

    /// Rows as one row-major f32 array.
    fn flat(rows: &[Vec<f64>]) -> Vec<f32> {
        rows.iter().flat_map(|r| r.iter().map(|&v| v as f32)).collect()
    }

    /// A row-major f32 array as rows of `dim`.
    fn unflat(flat: &[f32], dim: usize) -> Vec<Vec<f64>> {
        flat.chunks(dim.max(1)).map(|c| c.iter().map(|&v| f64::from(v)).collect()).collect()
    }

    /// The means of an encoder's `[mu, logvar]` rows of a `dim`-wide latent.
    fn means(encoded: &[f32], dim: usize) -> Vec<f32> {
        encoded.chunks(2 * dim).flat_map(|c| c[..dim].iter().copied()).collect()
    }

    fn tensor_values(t: &Tensor) -> Vec<f32> {
        Vec::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1)).expect("a float tensor")
    }

    /// A row-major array as a `[rows, dim]` tensor on `device`.
    fn tensor(flat: &[f32], dim: usize, device: Device) -> Tensor {
        Tensor::from_slice(flat).view([(flat.len() / dim) as i64, dim as i64]).to_device(device)
    }

    fn normalized_states(&self, xs: &[&[f64]]) -> Vec<f32> {
        let n = &self.meta.normalization;
        xs.iter().flat_map(|x| n.normalize_state(x)).map(|v| v as f32).collect()
    }

    /// `[rows][steps][control_dim]` normalised controls.
    fn normalized_controls<C: AsRef<[f64]>>(&self, us: &[&[C]]) -> Vec<f32> {
        let n = &self.meta.normalization;
        us.iter().flat_map(|u| u.iter()).flat_map(|u| n.normalize_control(u.as_ref())).map(|v| v as f32).collect()
    }

    fn states_tensor(&self, xs: &[&[f64]], device: Device) -> Tensor {
        Self::tensor(&self.normalized_states(xs), self.state_dim(), device)
    }

    /// `[rows, steps, control_dim]` normalised controls.
    fn controls_tensor<C: AsRef<[f64]>>(&self, us: &[&[C]], device: Device) -> Tensor {
        let steps = us.first().map_or(0, |u| u.len());
        let du = self.meta.architecture.control_dim;
        Self::tensor(&self.normalized_controls(us), du, device).view([us.len() as i64, steps as i64, du as i64])
    }

    /// Physical states from normalised ones, row-major.
    fn denormalized_states(&self, flat: &[f32]) -> Vec<Vec<f64>> {
        let n = &self.meta.normalization;
        Self::unflat(flat, self.state_dim()).iter().map(|x| n.denormalize_state(x)).collect()
    }

    /// Physical states from a `[..., state_dim]` tensor of normalised ones, as rows.
    fn rows(&self, x: &Tensor) -> Vec<Vec<f64>> {
        self.denormalized_states(&Self::tensor_values(x))
    }

    /// Mean predictions: every start encoded to its latent mean, controls to theirs, rolled
    /// with `dynamics`, decoded. All starts must have the same number of controls. Returns,
    /// per start, the states after each control (physical units).
    pub fn predict<C: AsRef<[f64]>>(
        &self,
        x0s: &[&[f64]],
        controls: &[&[C]],
        dynamics: Dynamics,
    ) -> Vec<Vec<Vec<f64>>> {
        if x0s.is_empty() {
            return Vec::new();
        }
        let steps = controls[0].len();
        assert!(controls.iter().all(|u| u.len() == steps), "every start needs the same number of controls");
        let x = self.with_networks(|nets| {
            let dev = nets.device();
            let (z0, _) = nets.accurate.state.encode(&self.states_tensor(x0s, dev));
            let (mu_u, _) = nets.accurate.control.encode(&self.controls_tensor(controls, dev));
            let z = latent_rollout(nets, dynamics, &z0, &mu_u);
            nets.accurate.state.decode(&z)
        });
        let rows = self.rows(&x);
        let kinematics = self.kinematics();
        rows.chunks(steps + 1).zip(x0s).map(|(c, x0)| kinematics.trajectory(x0, c).split_off(1)).collect()
    }

    /// How the model's predicted positions follow from its decoded states.
    pub fn kinematics(&self) -> Kinematics {
        Kinematics::new(self.layout(), self.meta.region.dt_s)
    }

    /// The predicted states `0..=T` of the latent trajectory `zs` (`z_0 ..= z_T`) that starts
    /// at `x0`: decoded, with the positions of [`Kinematics`].
    pub fn decode_trajectory(&self, x0: &[f64], zs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.kinematics().trajectory(x0, &self.decode_states(zs))
    }

    /// Sampled rollouts, the accurate model as the validator sees it: row `r` starts from
    /// `x0s[r]` with controls `controls[r]` (or `controls[0]` for every row when only one
    /// sequence is given, encoded once), its start latent drawn from the state encoder's
    /// distribution and each control latent from the control encoder's, with standard
    /// deviations times [`ModelMetadata::noise_scale`]; the decoded [`Kinematics::channels`]
    /// then take a walk of [`ModelMetadata::process_noise`] per step (damped by
    /// [`ModelMetadata::walk_decay`]) and are
    /// integrated from the row's start, corrected by its reconstruction gap
    /// ([`Kinematics::gap`]). The draws of row `r` come from `sample_seed(seed, r)`
    /// (the networks') and `sample_seed(!seed, r)` (the walk's), so a row does not depend on
    /// the batch it is in. Returns the positions of every step including the start,
    /// `[row][step][3]` flattened. The controls are taken as given: for a model of position
    /// targets each row's offsets relative to itself, as a logged flight's are (the
    /// calibration and evaluation); the validator samples a plan of targets with
    /// [`Self::sample_targets_from`].
    pub fn sample_positions<C: AsRef<[f64]>>(&self, x0s: &[&[f64]], controls: &[&[C]], seed: u64) -> Vec<f64> {
        self.sample_positions_from(x0s, controls, 0, seed)
    }

    /// [`Self::sample_positions`] for the rows `first ..` of a larger batch: `x0s[r]` is row
    /// `first + r`, drawn with that row's seeds.
    pub fn sample_positions_from<C: AsRef<[f64]>>(
        &self,
        x0s: &[&[f64]],
        controls: &[&[C]],
        first: usize,
        seed: u64,
    ) -> Vec<f64> {
        let decoded = self.sample_channels(x0s, controls, first, seed);
        self.walk_and_integrate(x0s, decoded, first, seed, self.meta.process_noise, self.meta.walk_decay())
    }

    /// Sampled rollouts of a plan of position targets as the vehicle is sent them: the station
    /// sends each step's target as the plan's nominal state plus the step's offset
    /// (`MissionPlanner::reference`), so a row that has drifted from the plan is pulled back
    /// towards it, where [`Self::sample_positions_from`] would give every row the offset
    /// itself, relative to wherever the row is. Row `r` starts from `x0s[r]` (row `first +
    /// r` of the batch), the nominal plan from `nominal_start` with `controls`; at each step
    /// a row's control is the target less its own predicted position and velocity (the
    /// heading offset as planned: the rows do not decode their heading). The draws are
    /// those of [`Self::sample_positions_from`]. Returns the positions `[row][step][3]`.
    ///
    /// # Panics
    /// For a model of rotor speeds, or one without velocities in its state.
    pub fn sample_targets_from<C: AsRef<[f64]> + Sync>(
        &self,
        x0s: &[&[f64]],
        nominal_start: &[f64],
        controls: &[C],
        first: usize,
        seed: u64,
    ) -> Vec<f64> {
        assert_eq!(self.control_layout(), ControlLayout::PositionTarget, "targets are sent only to a model of them");
        let v = self.layout().velocity_channels().expect("a model of position targets has the full state");
        let (z, _) = self.latent_mean_rollout(nominal_start, controls);
        let nominal = self.decode_trajectory(nominal_start, &z);
        let n = &self.meta.normalization;
        // the targets sent, [position, velocity] of each step
        let targets: Vec<[f64; 6]> = controls
            .iter()
            .zip(&nominal)
            .map(|(u, x)| {
                let u = u.as_ref();
                std::array::from_fn(|i| if i < 3 { x[i] + u[i] } else { x[v[i - 3]] + u[i] })
            })
            .collect();
        let channels = self.kinematics().channels();
        let channel = |v: &[f64]| channels.map(|c| v[c] as f32);
        let (channel_mean, channel_std) = (channel(&n.state_mean), channel(&n.state_std));
        let steps = controls.len();
        let control = |k: usize, t: &Track, out: &mut [f32]| {
            let (target, planned) = (&targets[k], controls[k].as_ref());
            for (i, o) in out.iter_mut().enumerate() {
                let u = match i {
                    0..3 => target[i] - t.position[i],
                    3..6 => target[i] - t.channel[i - 3],
                    _ => planned[i],
                };
                *o = ((u - n.control_mean[i]) / n.control_std[i]) as f32;
            }
        };
        let draws = network_draws(seed, first);
        let walk_rng = |r: usize| walk_rng(seed, first + r);
        let (kinematics, sigma, decay) = (self.kinematics(), self.meta.process_noise, self.meta.walk_decay());
        if self.backend == Backend::Cpu {
            return self.cpu.sample_tracking(&inference::TrackingSpec {
                x0: &self.normalized_states(x0s),
                x0_physical: x0s,
                steps,
                draws,
                noise_scale: self.meta.noise_scale as f32,
                channel_mean,
                channel_std,
                kinematics,
                walk_sigma: sigma,
                walk_decay: decay,
                walk_rng,
                control,
            });
        }
        // tch: the whole batch a step at a time, the rows' kinematics and controls on the host
        let rows = x0s.len();
        let a = self.meta.architecture;
        let (nz, nu, du) = (a.latent_state, a.latent_control, a.control_dim);
        let per_row = nz + steps * nu;
        let mut eps = vec![0f32; rows * per_row];
        eps.chunks_mut(per_row.max(1)).enumerate().for_each(|(r, chunk)| draws(r, chunk));
        let mut walks: Vec<Pcg64Mcg> = (0..rows).map(walk_rng).collect();
        let scale = self.meta.noise_scale;
        let mut out = vec![0f64; rows * (steps + 1) * 3];
        self.with_networks(|nets| {
            let dev = nets.device();
            let (mean, std) =
                (Tensor::from_slice(&channel_mean).to_device(dev), Tensor::from_slice(&channel_std).to_device(dev));
            let decoded = |z: &Tensor| -> Vec<[f64; 3]> {
                let x = nets.accurate.state.decode(z).narrow(-1, channels[0] as i64, 3) * &std + &mean;
                let v: Vec<f32> = Vec::try_from(x.to_device(Device::Cpu).flatten(0, -1)).expect("a float tensor");
                v.chunks_exact(3).map(|c| [0, 1, 2].map(|i| f64::from(c[i]))).collect()
            };
            let eps = Tensor::from_slice(&eps).view([rows as i64, per_row as i64]).to_device(dev);
            let (mu_x, lv_x) = nets.accurate.state.encode(&self.states_tensor(x0s, dev));
            let starts = decoded(&mu_x);
            let mut z = reparameterise(&mu_x, &lv_x, &eps.narrow(1, 0, nz as i64), scale);
            let mut tracks: Vec<Track> = decoded(&z)
                .into_iter()
                .enumerate()
                .map(|(r, d)| kinematics.track(x0s[r], kinematics.gap(x0s[r], starts[r]), d))
                .collect();
            let mut u = vec![0f32; rows * du];
            for k in 0..=steps {
                for (o, t) in out.chunks_exact_mut((steps + 1) * 3).zip(&tracks) {
                    o[k * 3..][..3].copy_from_slice(&t.position);
                }
                if k == steps {
                    break;
                }
                for (t, u) in tracks.iter().zip(u.chunks_exact_mut(du)) {
                    control(k, t, u);
                }
                let (mu_u, lv_u) = nets.accurate.control.encode(&Self::tensor(&u, du, dev));
                let zu = reparameterise(&mu_u, &lv_u, &eps.narrow(1, (nz + k * nu) as i64, nu as i64), scale);
                z = nets.accurate.dynamics.step(&z, &zu);
                for ((t, d), rng) in tracks.iter_mut().zip(decoded(&z)).zip(&mut walks) {
                    t.advance(d, sigma, decay, || [0, 1, 2].map(|_| StandardNormal.sample(&mut *rng)));
                }
            }
        });
        out
    }

    /// The second half of [`Self::sample_positions_from`]: the decoded channels of
    /// [`Self::sample_channels`] take a walk of step `sigma` and decay `decay` and are
    /// integrated. Apart so that the noise calibration tries walks without running the
    /// networks again (the walk is drawn from its own seeds, after the networks). `decoded`
    /// is walked and corrected in place.
    pub(super) fn walk_and_integrate(
        &self,
        x0s: &[&[f64]],
        mut decoded: Vec<f64>,
        first: usize,
        seed: u64,
        sigma: f64,
        decay: f64,
    ) -> Vec<f64> {
        if x0s.is_empty() {
            return Vec::new();
        }
        // a row of `decoded`: the start's channels, then those of steps `0..=T`
        let per_row = decoded.len() / x0s.len() - 3;
        let kinematics = self.kinematics();
        let mut out = vec![0.0; x0s.len() * per_row];
        use rayon::prelude::*;
        out.par_chunks_mut(per_row).zip(decoded.par_chunks_mut(per_row + 3)).enumerate().for_each(|(r, (out, row))| {
            let (start, g) = row.split_at_mut(3);
            let g = g.as_chunks_mut::<3>().0;
            if sigma > 0.0 {
                let mut rng = walk_rng(seed, first + r);
                Kinematics::add_walk(g, sigma, decay, || StandardNormal.sample(&mut rng));
            }
            let gap = kinematics.gap(x0s[r], [start[0], start[1], start[2]]);
            kinematics.integrate_into(x0s[r], gap, g, out.as_chunks_mut::<3>().0);
        });
        out
    }

    /// [`Self::sample_positions`] before the integration, `[row][1 + step][3]` flattened: first
    /// the decoded [`Kinematics::channels`] of the row's start latent mean (what its
    /// reconstruction gap is measured from), then those of every sampled step including the
    /// start.
    pub(super) fn sample_channels<C: AsRef<[f64]>>(
        &self,
        x0s: &[&[f64]],
        controls: &[&[C]],
        first: usize,
        seed: u64,
    ) -> Vec<f64> {
        let rows = x0s.len();
        let steps = controls.first().map_or(0, |u| u.len());
        let a = self.meta.architecture;
        let (nz, nu) = (a.latent_state, a.latent_control);
        // one stream per row: the start latent, then each step's control latent
        let per_row = nz + steps * nu;
        let draws = network_draws(seed, first);
        let n = &self.meta.normalization;
        let channels = self.kinematics().channels();
        if self.backend == Backend::Cpu {
            let channel = |v: &[f64]| channels.map(|c| v[c] as f32);
            return self.cpu.sample_channels(&inference::SampleSpec {
                x0: &self.normalized_states(x0s),
                controls: &self.normalized_controls(controls),
                shared_controls: controls.len() == 1,
                steps,
                draws,
                noise_scale: self.meta.noise_scale as f32,
                channel_mean: channel(&n.state_mean),
                channel_std: channel(&n.state_std),
            });
        }
        let mut eps = vec![0f32; rows * per_row];
        use rayon::prelude::*;
        eps.par_chunks_mut(per_row.max(1)).enumerate().for_each(|(r, chunk)| draws(r, chunk));
        let scale = self.meta.noise_scale;
        let positions = self.with_networks(|nets| {
            let dev = nets.device();
            let eps = Tensor::from_slice(&eps).view([rows as i64, per_row as i64]).to_device(dev);
            let eps_x = eps.narrow(1, 0, nz as i64);
            let eps_u = eps.narrow(1, nz as i64, (steps * nu) as i64).view([rows as i64, steps as i64, nu as i64]);
            let (mu_x, lv_x) = nets.accurate.state.encode(&self.states_tensor(x0s, dev));
            let z0 = reparameterise(&mu_x, &lv_x, &eps_x, scale);
            let (mu_u, lv_u) = nets.accurate.control.encode(&self.controls_tensor(controls, dev));
            let zu = reparameterise(&mu_u, &lv_u, &eps_u, scale);
            let z = Tensor::cat(&[mu_x.unsqueeze(1), latent_rollout(nets, Dynamics::Accurate, &z0, &zu)], 1);
            let x = nets.accurate.state.decode(&z);
            // the kinematics' three channels are consecutive in both layouts
            let of = |v: &[f64]| Tensor::from_slice(&channels.map(|c| v[c] as f32)).to_device(dev);
            (x.narrow(-1, channels[0] as i64, 3) * of(&n.state_std) + of(&n.state_mean)).to_device(Device::Cpu)
        });
        let flat: Vec<f32> = Vec::try_from(positions.flatten(0, -1)).expect("a float tensor");
        flat.into_iter().map(f64::from).collect()
    }

    /// The accurate model's mean rollout from `x0` with `controls`, in the latent space: the
    /// latent states `z_0 ..= z_T` (what [`Self::predict`] decodes) and the latent means of
    /// the controls.
    pub fn latent_mean_rollout<C: AsRef<[f64]>>(&self, x0: &[f64], controls: &[C]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let nz = self.meta.architecture.latent_state;
        let nu = self.meta.architecture.latent_control;
        let (z, zu) = if self.on_cpu() {
            let z0 = Self::means(&self.cpu.state_encoder.forward(&self.normalized_states(&[x0])), nz);
            let zu = Self::means(&self.cpu.control_encoder.forward(&self.normalized_controls(&[controls])), nu);
            (self.cpu.mean_rollout(&z0, &zu), zu)
        } else {
            self.with_networks(|nets| {
                let dev = nets.device();
                let (z0, _) = nets.accurate.state.encode(&self.states_tensor(&[x0], dev));
                let (mu_u, _) = nets.accurate.control.encode(&self.controls_tensor(&[controls], dev));
                let z = latent_rollout(nets, Dynamics::Accurate, &z0, &mu_u);
                (Self::tensor_values(&z), Self::tensor_values(&mu_u))
            })
        };
        (Self::unflat(&z, nz), Self::unflat(&zu, nu))
    }

    /// One step of the accurate latent dynamics for each row: `z' = z + g(z, z_u)` from the
    /// latent states `zs` and latent controls `zus` (the planner linearises it).
    pub fn latent_steps(&self, zs: &[Vec<f64>], zus: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let next = self.latent_steps_flat(&Self::flat(zs), &Self::flat(zus));
        Self::unflat(&next, self.meta.architecture.latent_state)
    }

    /// [`Self::latent_steps`] on row-major f32 rows (`z` `[rows][nz]`, `zu` `[rows][nu]`):
    /// for the planner's Jacobians, thousands of rows a call, which as a `Vec` per row took
    /// longer to build than to run.
    pub(crate) fn latent_steps_flat(&self, z: &[f32], zu: &[f32]) -> Vec<f32> {
        let (nz, nu) = (self.meta.architecture.latent_state, self.meta.architecture.latent_control);
        if self.on_cpu() {
            return self.cpu.steps(z, zu);
        }
        self.with_networks(|nets| {
            let dev = nets.device();
            Self::tensor_values(&nets.accurate.dynamics.step(&Self::tensor(z, nz, dev), &Self::tensor(zu, nu, dev)))
        })
    }

    /// Latent means of states (for the planner's encoding of the problem).
    pub fn encode_states(&self, xs: &[&[f64]]) -> Vec<Vec<f64>> {
        let nz = self.meta.architecture.latent_state;
        let z = if self.on_cpu() {
            Self::means(&self.cpu.state_encoder.forward(&self.normalized_states(xs)), nz)
        } else {
            self.with_networks(|nets| {
                Self::tensor_values(&nets.accurate.state.encode(&self.states_tensor(xs, nets.device())).0)
            })
        };
        Self::unflat(&z, nz)
    }

    /// Latent means of controls.
    pub fn encode_controls<C: AsRef<[f64]>>(&self, us: &[C]) -> Vec<Vec<f64>> {
        let nu = self.meta.architecture.latent_control;
        let z = if self.on_cpu() {
            Self::means(&self.cpu.control_encoder.forward(&self.normalized_controls(&[us])), nu)
        } else {
            self.with_networks(|nets| {
                Self::tensor_values(&nets.accurate.control.encode(&self.controls_tensor(&[us], nets.device())).0)
            })
        };
        Self::unflat(&z, nu)
    }

    /// Decodes latent controls to physical ones (in [`Self::control_layout`]).
    pub fn decode_controls(&self, zs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let nu = self.meta.architecture.latent_control;
        let z = Self::flat(zs);
        let u = if self.on_cpu() {
            self.cpu.control_decoder.forward(&z)
        } else {
            self.with_networks(|nets| {
                Self::tensor_values(&nets.accurate.control.decode(&Self::tensor(&z, nu, nets.device())))
            })
        };
        let n = &self.meta.normalization;
        Self::unflat(&u, self.meta.architecture.control_dim).iter().map(|c| n.denormalize_control(c)).collect()
    }

    /// Decodes latent states to physical states.
    pub fn decode_states(&self, zs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.denormalized_states(&self.decode_states_flat(&Self::flat(zs)))
    }

    /// The state decoder on row-major f32 latents: normalised states, row-major.
    fn decode_states_flat(&self, z: &[f32]) -> Vec<f32> {
        if self.on_cpu() {
            return self.cpu.state_decoder.forward(z);
        }
        let nz = self.meta.architecture.latent_state;
        self.with_networks(|nets| Self::tensor_values(&nets.accurate.state.decode(&Self::tensor(z, nz, nets.device()))))
    }

    /// Three decoded state channels `channels` of latent states and their Jacobians, one
    /// column per latent coordinate, by central differences in one batched decoder pass.
    /// Differences rather than autograd because the decoder runs in f32 without gradients
    /// everywhere else and a step of 1e-3 latent units (latents are scaled to about unit
    /// spread by the KL term) keeps the f32 rounding of the decoded values about 1e-4 of the
    /// derivative.
    pub fn decode_with_jacobians(&self, zs: &[Vec<f64>], channels: [usize; 3]) -> Vec<([f64; 3], Vec<[f64; 3]>)> {
        const H: f64 = 1e-3;
        let nz = self.meta.architecture.latent_state;
        // each point, then the point moved by +H and -H along each coordinate in turn
        let mut batch = Vec::with_capacity(zs.len() * (2 * nz + 1) * nz);
        for z in zs {
            push_moved(&mut batch, z, None, 0.0);
            for k in 0..nz {
                for s in [H, -H] {
                    push_moved(&mut batch, z, Some(k), s);
                }
            }
        }
        let x = self.decode_states_flat(&batch);
        let n = &self.meta.normalization;
        let dim = self.state_dim();
        // the channels of decoded row `r`, in physical units
        let channel = |r: usize| channels.map(|i| f64::from(x[r * dim + i]) * n.state_std[i] + n.state_mean[i]);
        (0..zs.len())
            .map(|p| {
                let r = p * (2 * nz + 1);
                let jac = (0..nz)
                    .map(|k| {
                        let (a, b) = (channel(r + 1 + 2 * k), channel(r + 2 + 2 * k));
                        [0, 1, 2].map(|i| (a[i] - b[i]) / (2.0 * H))
                    })
                    .collect();
                (channel(r), jac)
            })
            .collect()
    }

    /// The latent linear map as `(A, B, c)` row-major.
    pub fn linear_map(&self) -> (Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>) {
        self.with_networks(|nets| {
            let m = |t: &Tensor| -> Vec<Vec<f64>> {
                let rows = t.size()[0] as usize;
                let flat: Vec<f32> = Vec::try_from(t.to_device(Device::Cpu).flatten(0, -1)).unwrap();
                flat.chunks(flat.len() / rows).map(|c| c.iter().map(|&v| f64::from(v)).collect()).collect()
            };
            let c: Vec<f32> = Vec::try_from(nets.linear.c.to_device(Device::Cpu)).unwrap();
            (m(&nets.linear.a), m(&nets.linear.b), c.into_iter().map(f64::from).collect())
        })
    }
}

/// Appends `v` to `out` in f32, its coordinate `at` (if any) moved by `s`: a row of a batch
/// of central differences, built flat as the networks take it.
pub(crate) fn push_moved(out: &mut Vec<f32>, v: &[f64], at: Option<usize>, s: f64) {
    out.extend(v.iter().enumerate().map(|(i, &x)| if Some(i) == at { (x + s) as f32 } else { x as f32 }));
}

/// Fills row `first + r`'s standard normal draws of the networks (a sampled rollout's start
/// latent, then its control latents), from `sample_seed(seed, first + r)`.
fn network_draws(seed: u64, first: usize) -> impl Fn(usize, &mut [f32]) + Sync {
    move |r, chunk| {
        let mut rng = Pcg64Mcg::seed_from_u64(sample_seed(seed, (first + r) as u64));
        for v in chunk {
            *v = StandardNormal.sample(&mut rng);
        }
    }
}

/// Row `row`'s generator of the process noise walk's draws, apart from the networks'.
fn walk_rng(seed: u64, row: usize) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(sample_seed(!seed, row as u64))
}

/// Rolls `z0` (`[rows, nz]`) through `zu` (`[rows or 1, steps, nu]` latent controls);
/// returns `[rows, steps + 1, nz]` with the start first.
pub(crate) fn latent_rollout(nets: &Networks, dynamics: Dynamics, z0: &Tensor, zu: &Tensor) -> Tensor {
    let steps = zu.size()[1];
    let rows = z0.size()[0];
    let mut zs = vec![z0.shallow_clone()];
    for k in 0..steps {
        let u = zu.select(1, k).expand([rows, zu.size()[2]], false);
        let z = zs.last().unwrap();
        zs.push(match dynamics {
            Dynamics::Accurate => nets.accurate.dynamics.step(z, &u),
            Dynamics::Linear => nets.linear.step(z, &u),
        });
    }
    Tensor::stack(&zs, 1)
}

pub(crate) fn save_parts(meta: &ModelMetadata, nets: &Networks, dir: &Path) -> Result<(), ModelError> {
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| ModelError::file(parent, e))?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into());
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| ModelError::file(&tmp, e))?;
    let write = || -> Result<(), ModelError> {
        nets.accurate_vs.save(tmp.join(ACCURATE_FILE)).map_err(|e| ModelError::file(&tmp.join(ACCURATE_FILE), e))?;
        nets.linear_vs.save(tmp.join(LINEAR_FILE)).map_err(|e| ModelError::file(&tmp.join(LINEAR_FILE), e))?;
        write_sealed_metadata(&tmp, meta)?;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| ModelError::file(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| ModelError::file(dir, e))
    };
    let result = write();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Mean rollouts of the learned model with one of its latent steps, as a [`Predictor`].
pub struct MeanPredictor<'a> {
    pub model: &'a LearnedModel,
    pub dynamics: Dynamics,
}

impl Predictor for MeanPredictor<'_> {
    fn name(&self) -> String {
        match self.dynamics {
            Dynamics::Accurate => "accurate_vae".into(),
            Dynamics::Linear => "latent_linear".into(),
        }
    }
    fn layout(&self) -> StateLayout {
        self.model.layout()
    }
    fn rollout(&self, prev: &[f64], x0: &[f64], controls: &[Vec<f64>]) -> Vec<Vec<f64>> {
        self.rollout_batch(&[RolloutStart { prev, x0, controls }]).remove(0)
    }
    fn rollout_batch(&self, starts: &[RolloutStart<'_>]) -> Vec<Vec<Vec<f64>>> {
        // chunks bound the memory of one pass (rows x steps x width floats)
        let mut out = Vec::with_capacity(starts.len());
        for chunk in starts.chunks(4096) {
            let x0s: Vec<&[f64]> = chunk.iter().map(|s| s.x0).collect();
            let us: Vec<&[Vec<f64>]> = chunk.iter().map(|s| s.controls).collect();
            out.extend(self.model.predict(&x0s, &us, self.dynamics));
        }
        out
    }
}
