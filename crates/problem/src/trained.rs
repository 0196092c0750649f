//! What a mission needs to know of a learned model: the region it was trained on, read from
//! the model's metadata without loading any weights (and without the neural-network library).
//!
//! The metadata file is written by `laplass train` (`laplass::learn::model::ModelMetadata`,
//! which embeds [`TrainedRegion`]); [`read_metadata`] is the one reader of that file, used both
//! here, for the region, and there, for everything.

use crate::known::{KnownStates, Unknown};
use crate::layout::{ControlLayout, StateLayout};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Bumped when a model's files change incompatibly. 2: the process noise is a random walk of
/// the predicted velocity, no longer latent noise (a model of version 1 would be sampled with
/// the wrong spread).
pub const FORMAT_VERSION: u32 = 2;
/// The metadata file inside a model directory (MessagePack, fields by name).
pub const METADATA_FILE: &str = "metadata.msgpack";

/// How far beyond the trained range of a channel, as a share of that range, a learned
/// model's start may lie: a network extrapolates a little way, not far.
pub const TRAINED_MARGIN: f64 = 0.1;
/// The largest metadata file read [bytes]: the committed models' are a few kilobytes.
pub const METADATA_BYTES: u64 = 16 << 20;
/// The longest model time step [s].
const MAX_DT_S: f64 = 10.0;

/// The region a learned model knows: its state and control layouts and step, and the
/// per-channel range of the train states and controls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainedRegion {
    pub layout: StateLayout,
    /// The control vector; not written when it is the default (rotor speeds), so a model
    /// written before the choice existed keeps its checksum.
    #[serde(default, skip_serializing_if = "ControlLayout::is_rotor_speeds")]
    pub control: ControlLayout,
    /// Model time step [s] (the dataset's grid step times the grid steps per model step).
    pub dt_s: f64,
    /// Per-channel range of the train states (physical units).
    pub state_min: Vec<f64>,
    pub state_max: Vec<f64>,
    /// Per-channel range of the train controls (physical units: rpm for rotor speeds).
    pub control_min: Vec<f64>,
    pub control_max: Vec<f64>,
    /// The training states the joint check measures against (see [`crate::known`]).
    /// Absent in files written before it existed (`laplass upgrade-model` adds it); not
    /// written when absent, so the checksum of such a file still matches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub known_states: Option<KnownStates>,
}

impl TrainedRegion {
    /// Reads the region of the model in `dir` from its metadata.
    pub fn read(dir: &Path) -> Result<TrainedRegion, ModelError> {
        #[derive(Deserialize)]
        struct Header {
            format_version: u32,
            #[serde(flatten)]
            region: TrainedRegion,
        }
        let path = dir.join(METADATA_FILE);
        let region = read_metadata::<Header>(dir, |h| h.format_version)?.region;
        region.check().map_err(|e| ModelError::file(&path, e))?;
        Ok(region)
    }

    /// Whether the region is one a model can have: vectors as long as the layouts, finite
    /// numbers, `min <= max`, a positive step. A model's metadata is data from disk; a short
    /// vector or a NaN here would otherwise surface as a panic or a NaN plan.
    pub fn check(&self) -> Result<(), String> {
        let dim = self.layout.dim();
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= MAX_DT_S) {
            return Err(format!("dt_s is {}; a model step must be > 0 and at most {MAX_DT_S} s", self.dt_s));
        }
        for (name, min, max, len) in [
            ("state", &self.state_min, &self.state_max, dim),
            ("control", &self.control_min, &self.control_max, self.control.dim()),
        ] {
            if min.len() != len || max.len() != len {
                let layout = if name == "state" { format!("{:?}", self.layout) } else { format!("{:?}", self.control) };
                return Err(format!(
                    "{name}_min and {name}_max have {} and {} entries; the {layout} layout needs {len}",
                    min.len(),
                    max.len(),
                ));
            }
            if let Some(k) = (0..len).find(|&k| !(min[k].is_finite() && max[k].is_finite() && min[k] <= max[k])) {
                return Err(format!(
                    "{name}_min[{k}] = {} and {name}_max[{k}] = {}: the trained range must be finite with min <= max",
                    min[k], max[k]
                ));
            }
        }
        if let Some(k) = &self.known_states {
            k.check(self.layout)?;
        }
        Ok(())
    }

    /// `Ok` when `x` is a state the model knows (see [`crate::known`]), else why not. A
    /// model without the joint check's data is refused: without it a hover that no flight
    /// came near would pass.
    pub fn judge_known(&self, x: &[f64]) -> Result<(), KnownError> {
        match &self.known_states {
            Some(k) => k.judge(self.layout, x).map_err(KnownError::Unknown),
            None => Err(KnownError::NoCheck),
        }
    }

    /// Whether the interval `[lo, hi]` on state channel `k` leaves every trained value
    /// allowed, so that the channel is not restricted by it.
    pub fn unrestricted(&self, k: usize, lo: f64, hi: f64) -> bool {
        lo <= self.state_min[k] && hi >= self.state_max[k]
    }

    /// The first channel of the state `x` outside the region the model was trained on,
    /// each channel's train range widened by [`TRAINED_MARGIN`] of it.
    pub fn outside_trained_region(&self, x: &[f64]) -> Option<usize> {
        let margin = |k: usize| TRAINED_MARGIN * (self.state_max[k] - self.state_min[k]);
        (0..x.len()).find(|&k| x[k] < self.state_min[k] - margin(k) || x[k] > self.state_max[k] + margin(k))
    }

    /// `x` with its attitude quaternion negated when only the negation lies in the trained
    /// range: `q` and `-q` are the same attitude, and the training data holds one of them.
    pub fn with_trained_quaternion_sign(&self, x: &[f64]) -> Vec<f64> {
        let Some(q) = self.layout.quaternion_channels() else { return x.to_vec() };
        let flipped: Vec<f64> = x.iter().enumerate().map(|(k, &v)| if q.contains(&k) { -v } else { v }).collect();
        let quaternion_outside = |x: &[f64]| self.outside_trained_region(x).is_some_and(|k| q.contains(&k));
        if quaternion_outside(x) && !quaternion_outside(&flipped) {
            flipped
        } else {
            x.to_vec()
        }
    }
}

/// Why a state is not taken as one a model knows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KnownError {
    #[error("{0}; the model cannot be trusted there: start from a state like those it was trained on, or fly an identification flight that covers it (`laplass-gcs identify`) and retrain")]
    Unknown(Unknown),
    #[error("the model's metadata has no training states to judge a state by (written before laplass kept them); add them with `laplass upgrade-model DIR`")]
    NoCheck,
}

/// Why a model's files could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: no such model directory; train one with `laplass train --data DIR --out {}`, or pass the committed models/blackbird-full", .0.display(), .0.display())]
    Missing(PathBuf),
    #[error("{}: {message}", .path.display())]
    File { path: PathBuf, message: String },
}

impl ModelError {
    /// An error about the file at `path`.
    pub fn file(path: &Path, message: impl std::fmt::Display) -> ModelError {
        ModelError::File { path: path.to_owned(), message: message.to_string() }
    }
}

/// Reads the metadata of the model in `dir` as `T` (any subset of its fields), and checks the
/// format version that `version` reads from it.
pub fn read_metadata<T: DeserializeOwned>(dir: &Path, version: impl Fn(&T) -> u32) -> Result<T, ModelError> {
    if !dir.is_dir() {
        return Err(ModelError::Missing(dir.to_owned()));
    }
    let path = dir.join(METADATA_FILE);
    let bytes = read_regular_file(&path, METADATA_BYTES)?;
    let meta: T = rmp_serde::from_slice(&bytes).map_err(|e| {
        ModelError::file(&path, format!("not LaPlaSS model metadata ({e}); retrain the model with `laplass train`"))
    })?;
    let found = version(&meta);
    if found != FORMAT_VERSION {
        return Err(ModelError::file(
            &path,
            format!(
                "model format version {found} but this laplass reads version {FORMAT_VERSION}; retrain the model with this version's `laplass train`"
            ),
        ));
    }
    Ok(meta)
}

/// The bytes of the regular file at `path`, at most `limit` of them: a FIFO, a device such as
/// `/dev/zero` or a runaway file in a model directory is refused rather than read forever.
pub fn read_regular_file(path: &Path, limit: u64) -> Result<Vec<u8>, ModelError> {
    check_regular_file(path, limit)?;
    std::fs::read(path).map_err(|e| ModelError::file(path, e))
}

/// Refuses `path` unless it is a regular file of at most `limit` bytes.
pub fn check_regular_file(path: &Path, limit: u64) -> Result<(), ModelError> {
    let meta = std::fs::metadata(path).map_err(|e| ModelError::file(path, e))?;
    if !meta.is_file() {
        return Err(ModelError::file(
            path,
            "not a regular file; a model directory holds the files `laplass train` wrote",
        ));
    }
    if meta.len() > limit {
        return Err(ModelError::file(
            path,
            format!("{} bytes, more than the {limit} a model file may have", meta.len()),
        ));
    }
    Ok(())
}
