//! Mission files: one planning problem (model, start, goal, obstacles, bounds, cost and
//! planner settings) written in YAML, loaded into a checked [`Mission`].
//!
//! [`load`] reads a file and [`parse`] a string. Both check everything a planner would
//! otherwise trip over later (dimensions, intervals, positive definiteness, a start inside
//! an obstacle, ...) and report the first problem as a [`MissionError`] that names the file,
//! the line, the field and what was expected:
//!
//! ```text
//! missions/bad.yaml:7: obstacles[1].matrix: not positive definite (eigenvalues -0.3, 2); ...
//! ```
//!
//! # Format
//!
//! `missions/dubins.yaml`, the paper's Dubins benchmark:
//!
//! ```yaml
//! name: dubins-paper
//! model: {kind: dubins, dt: 0.1, noise: {v: [-0.1, 0.1], theta: [-0.1, 0.1]}}
//! start: {mean: [0.0, 0.0], uniform_halfwidth: [0.1, 0.1]}
//! goal: {box: {min: [0.95, 0.45], max: [1.05, 0.55]}}
//! horizon: 20
//! risk_bound: 0.1
//! obstacles:
//!   - {center: [0.5, 0.25], semi_axes: [0.12, 0.06], angle_deg: 26.57}
//!   - {center: [0.62, 0.48], semi_axes: [0.08, 0.08], angle_deg: 0.0}
//! bounds:
//!   state: {min: [-0.5, -0.5], max: [1.5, 1.0]}
//!   control: {min: [0.0, -3.14159], max: [2.0, 3.14159]}
//! cost: {control_weights: [1.0, 1.0]}
//! planner: {samples: 10000, beta0: 4.6, max_iterations: 20}
//! ```
//!
//! | key | meaning | default |
//! |---|---|---|
//! | `name` | label used in reports | required |
//! | `model` | the vehicle model; its **first** key `kind` selects it (see below) | required |
//! | `start.mean`, `start.uniform_halfwidth` | `x_0` is uniform on the box `mean ± halfwidth` (one entry per state coordinate, halfwidths `>= 0`); the mean must lie inside `bounds.state` and outside every obstacle | required |
//! | `goal.box.min`, `goal.box.max` | the goal region, a box the nominal final state must reach; it must overlap `bounds.state` | required |
//! | `horizon` | number of control steps `T`, at least 1 | required |
//! | `risk_bound` | `delta`, the bound on the probability of any collision, in `(0, 1)` | required |
//! | `obstacles` | list of ellipsoids (see below) | `[]` |
//! | `bounds.state`, `bounds.control` | boxes `{min, max}` on every nominal state and control, `min <= max` | required |
//! | `cost.control_weights` | `J = sum_t sum_i w_i u_{t,i}^2`, one weight `>= 0` per control coordinate | all ones |
//! | `planner.samples` | trajectories the validator samples per candidate (`N`), at least 2 | 10000 |
//! | `planner.screening_samples` | trajectories of a first, screening pass of each validation, 0 for none: a candidate whose collision share less three standard errors already exceeds the bound is judged unsafe from them; a safe verdict always rests on all `planner.samples` (our addition, see [`crate::validator::Validator`]); only with `risk_estimate: samples` | 0 |
//! | `planner.beta0` | initial `beta` of the safety constraints (4.6: the 90 % confidence ellipse in 2-D), `> 0` | 4.6 |
//! | `planner.beta_growth` | factor by which `beta` grows each time a new candidate is still unsafe, `> 1` | 1.5 |
//! | `planner.max_iterations` | generate-and-test iterations before giving up, at least 1 | 20 |
//! | `planner.refine` | after the paper's loop finds a safe plan, back its safety constraints off towards the risk bound (our addition, see [`crate::planner::refine`]); `false` stops at the loop's plan, as the paper does | `true` |
//! | `planner.refine_iterations` | candidates refinement may try, at least 1 | 4 |
//! | `planner.seed` | seed of all sampling | 0 |
//! | `planner.risk_method` | `exact` or `ltz` (Liu-Tang-Zhang, as in the paper), see [`RiskMethod`] | `exact` |
//! | `planner.risk_estimate` | `flow_tube` (the paper's Gaussian tube, steps combined as independent) or `samples` (share of sampled trajectories that collide, plus two standard errors), see [`RiskEstimate`] | `samples` (not the paper's: see below) |
//! | `planner.safety_direction` | `largest_axis` (the paper's rule) or `most_likely_collision`, see [`SafetyDirection`] | `most_likely_collision` (not the paper's: see below) |
//! | `planner.mc_samples` | trajectories of the independent Monte Carlo check of the final plan, at least 1 | 100000 |
//! | `planner.constraint_encoding` | learned models: how the goal, state-bound and safety constraints enter the latent space, `decoder_jacobian` or `bounding_box` (the paper's) | `decoder_jacobian` |
//!
//! Every number must be finite. Keys not listed here are errors, at any depth, so that a
//! misspelt optional key is not silently replaced by its default.
//!
//! The planner's defaults are not all the paper's: `risk_estimate: samples`,
//! `safety_direction: most_likely_collision` and `refine: true` plan within a few per cent
//! of the cost the risk bound forces on `missions/dubins.yaml` (`laplass bench dubins`
//! compares every combination), where the paper's flow tube over-counts the risk and its
//! largest-axis constraints bend the path more than needed. `risk_estimate: flow_tube`,
//! `safety_direction: largest_axis` and `refine: false` give the paper's planner.
//!
//! ## Models
//!
//! `model` is a mapping whose first key is `kind`; the other keys depend on the kind:
//!
//! - `kind: dubins`, the paper's Dubins car: state `(x, y)`, control `(v, theta)` (speed and
//!   heading), `x += dt (v + w_v) cos(theta + w_theta)`, `y += dt (v + w_v) sin(theta + w_theta)`.
//!   `dt > 0` is the time step; `noise.v` and `noise.theta` are the intervals `[low, high]`
//!   (`low <= high`) of the uniform noises `w_v` and `w_theta`. Positions, and so obstacles,
//!   are the 2-D `(x, y)`.
//! - `kind: learned`, a model trained by `laplass train` (`missions/avoid.yaml`):
//!   `path: DIR` is its directory, **relative to the directory of the mission file** (so a
//!   mission plans the same from any working directory; `models/blackbird-full` is
//!   `../models/blackbird-full` from `missions/`). The state is the model's layout: the full
//!   layout `x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r` (13 entries in every state vector),
//!   the pose layout `x, y, z, roll, pitch, yaw` (6). **Positions are NED in metres: x north,
//!   y east, z down** (1.5 m above the origin is `z = -1.5`); velocities NED [m/s], the
//!   quaternion body FRD to NED, rates body [rad/s]. Controls are the four rotor speeds [rpm]
//!   (FL, FR, RR, RL); obstacles are 3-D. The planner plans in the latent space (see
//!   [`crate::planner::latent`]). Checked against the model's metadata:
//!   - the start must lie in the region the model was trained on: every channel within its
//!     train range widened by [`TRAINED_MARGIN`] of it (the quaternion may be given with either
//!     sign), the quaternion of unit norm and its half-widths 0;
//!   - `bounds.control` inside the rotor speeds seen in training;
//!   - the goal box must overlap the trained positions;
//!   - `goal.box` and `bounds.state` must give `[-1, 1]` for the quaternion channels (a box of
//!     quaternion components is not a set of attitudes). A channel whose interval covers its
//!     whole train range does not restrict it (see the latent planner for how such channels
//!     are encoded).
//!
//!   The cost is `w sum_t ||z_u,t - z_u,trim||^2` on the latent controls, `w` the mean of
//!   `cost.control_weights`. `planner.constraint_encoding` (`decoder_jacobian` or `bounding_box`,
//!   see [`ConstraintEncoding`]) applies to learned models only.
//!
//! ## Obstacles
//!
//! An obstacle is the ellipsoid `{x : (x - c)^T Q (x - c) <= 1}` in position space (see
//! [`Ellipsoid`]), with `center: c` (one entry per position coordinate), an optional
//! `name` for reports, and exactly one of:
//!
//! - `semi_axes: [a_1, ..., a_n]` (all `> 0`) with an optional orientation:
//!   - 2-D: `angle_deg`, the angle in degrees from +x to the first semi-axis,
//!     counter-clockwise; default 0;
//!   - 3-D: `rotation_deg: [roll, pitch, yaw]` in degrees, intrinsic Z-Y'-X'' (yaw about z,
//!     then pitch about the new y, then roll about the new x), so the rotation is
//!     `R = Rz(yaw) Ry(pitch) Rx(roll)` and the body axes carrying `a_1, a_2, a_3` are the
//!     columns of `R`; default no rotation.
//! - `matrix: [[q11, q12], [q21, q22]]`: the paper's `Q_k` itself, written row by row as a
//!   list of rows; it must be symmetric and positive definite.
//!
//! # Why serde-saphyr
//!
//! `serde_yaml` is deprecated and unmaintained. Of the maintained crates, `serde-saphyr`
//! (actively developed, on `granit-parser`, a fork of the saphyr parser; it needs Rust 1.89)
//! is the one that gives line numbers for both kinds of error without scanning the text by
//! hand: its own errors
//! (syntax, wrong types, missing and unknown keys) carry a [`serde_saphyr::Location`], and
//! its [`Spanned`] wrapper records where each value came from, which is what the semantic
//! checks below report. `serde_yaml_ng` has positions only for its own errors, and
//! `saphyr`/`yaml-rust2` have marked nodes but no serde support, so every key would have
//! to be read by hand. The field path of a deserialisation error comes from
//! `serde_path_to_error`.

use crate::learn::dataset::{StateLayout, CONTROL_NAMES};
use crate::learn::model::ModelMetadata;
use crate::obstacle::Ellipsoid;
pub use crate::planner::latent::ConstraintEncoding;
use crate::polytope::Polytope;
pub use crate::risk::RiskMethod;
use crate::validator::{RiskEstimate, SafetyDirection};
use nalgebra::{DMatrix, DVector, Rotation3, SymmetricEigen};
use serde::de::{self, value::MapAccessDeserializer, Deserializer, MapAccess, Visitor};
use serde::Deserialize;
use serde_path_to_error::Segment;
use serde_saphyr::{ExternalMessageSource, Location, MessageFormatter, Spanned, UserMessageFormatter};
use std::fmt;
use std::path::{Path, PathBuf};

/// One planning problem, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    pub name: String,
    /// Where the mission came from (the path given to [`load`], or `parse`'s `origin`), for
    /// messages.
    pub origin: String,
    pub model: ModelSpec,
    pub start: Start,
    pub goal: Goal,
    /// Number of control steps `T`.
    pub horizon: usize,
    /// `delta`: the bound on the probability of colliding with any obstacle at any step.
    pub risk_bound: f64,
    pub obstacles: Vec<Obstacle>,
    /// Box on every nominal state.
    pub state_bounds: AxisBox,
    /// Box on every control.
    pub control_bounds: AxisBox,
    /// `w` in the cost `sum_t sum_i w_i u_{t,i}^2`.
    pub control_weights: Vec<f64>,
    pub planner: PlannerSettings,
}

/// The vehicle model named by `model.kind`, with its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelSpec {
    /// The paper's Dubins car: state `(x, y)`, control `(v, theta)`, uniform noise on `v`
    /// and `theta` on the given intervals `(low, high)`.
    Dubins { dt: f64, noise_v: (f64, f64), noise_theta: (f64, f64) },
    /// A model learned from flight logs (`laplass train`), planned in its latent space.
    Learned(LearnedSpec),
}

/// What a mission needs to know of a learned model: where it is and what it was trained on
/// (from its metadata; the weights are loaded by the planner).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedSpec {
    /// The model directory, resolved against the mission file's directory.
    pub dir: PathBuf,
    pub layout: StateLayout,
    /// Model step [s].
    pub dt: f64,
    /// Per-channel range of the train states: the region the model knows.
    pub state_min: Vec<f64>,
    pub state_max: Vec<f64>,
    /// Per-rotor range of the train rotor speeds [rpm].
    pub control_min: Vec<f64>,
    pub control_max: Vec<f64>,
}

impl LearnedSpec {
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

impl ModelSpec {
    /// The `model.kind` that selects this model.
    pub fn kind(&self) -> &'static str {
        match self {
            ModelSpec::Dubins { .. } => "dubins",
            ModelSpec::Learned(_) => "learned",
        }
    }

    /// Names of the state coordinates.
    pub fn state_names(&self) -> &'static [&'static str] {
        match self {
            ModelSpec::Dubins { .. } => &["x", "y"],
            ModelSpec::Learned(l) => l.layout.channel_names(),
        }
    }

    /// Names of the control coordinates.
    pub fn control_names(&self) -> &'static [&'static str] {
        match self {
            ModelSpec::Dubins { .. } => &["v", "theta"],
            ModelSpec::Learned(_) => &CONTROL_NAMES,
        }
    }

    /// Indices within the state of the position coordinates, the space obstacles live in.
    pub fn position_indices(&self) -> &'static [usize] {
        match self {
            ModelSpec::Dubins { .. } => &[0, 1],
            ModelSpec::Learned(_) => &[0, 1, 2],
        }
    }

    /// Time step [s].
    pub fn dt(&self) -> f64 {
        match self {
            ModelSpec::Dubins { dt, .. } => *dt,
            ModelSpec::Learned(l) => l.dt,
        }
    }

    pub fn state_dim(&self) -> usize {
        self.state_names().len()
    }

    pub fn control_dim(&self) -> usize {
        self.control_names().len()
    }

    pub fn position_dim(&self) -> usize {
        self.position_indices().len()
    }
}

/// The initial state `x_0`, uniform on the box `mean ± uniform_halfwidth`.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    pub mean: Vec<f64>,
    pub uniform_halfwidth: Vec<f64>,
}

/// An axis-aligned box `min <= x <= max`.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisBox {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl AxisBox {
    pub fn contains(&self, x: &[f64]) -> bool {
        x.iter().zip(&self.min).zip(&self.max).all(|((v, lo), hi)| lo <= v && v <= hi)
    }
}

/// The goal region, which the nominal final state must reach.
#[derive(Debug, Clone, PartialEq)]
pub struct Goal {
    /// The region as the planner constrains it, `{x : A x <= b}`.
    pub region: Polytope,
    /// Its axis-aligned bounding box (the box the file gave), for plots.
    pub aabb: AxisBox,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub name: Option<String>,
    pub ellipsoid: Ellipsoid,
}

/// The `planner` section.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerSettings {
    /// Trajectories sampled per validation (`N`).
    pub samples: usize,
    /// Trajectories of the validator's screening pass (0: none).
    pub screening_samples: usize,
    /// Initial `beta` of the safety constraints.
    pub beta0: f64,
    /// Factor by which `beta` grows each time a new candidate is still unsafe.
    pub beta_growth: f64,
    pub max_iterations: usize,
    /// Whether the refinement post-step runs after the paper's loop.
    pub refine: bool,
    /// Candidates the refinement post-step may try.
    pub refine_iterations: usize,
    pub seed: u64,
    pub risk_method: RiskMethod,
    /// How the validator builds safety constraints.
    pub safety_direction: SafetyDirection,
    /// What the validator's path risk is computed from.
    pub risk_estimate: RiskEstimate,
    /// Trajectories of the independent Monte Carlo check of the final plan.
    pub mc_samples: usize,
    /// How a learned model's planner puts safety constraints into the latent space.
    pub constraint_encoding: ConstraintEncoding,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            samples: 10_000,
            screening_samples: 0,
            beta0: 4.6,
            beta_growth: 1.5,
            max_iterations: 20,
            refine: true,
            refine_iterations: 4,
            seed: 0,
            risk_method: RiskMethod::Exact,
            safety_direction: SafetyDirection::MostLikelyCollision,
            risk_estimate: RiskEstimate::Samples,
            mc_samples: 100_000,
            constraint_encoding: ConstraintEncoding::default(),
        }
    }
}

/// How far beyond the trained range of a channel, as a share of that range, a learned
/// model's start may lie: a network extrapolates a little way, not far.
pub const TRAINED_MARGIN: f64 = 0.1;

/// Why a mission could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error("{}: cannot read the mission file: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Bad YAML, or a value the problem cannot have. `field` is the path of the offending
    /// key, like `obstacles[1].matrix`, or empty for a syntax error outside any key.
    #[error("{origin}:{line}: {}{message}", field_prefix(field))]
    Invalid { origin: String, line: u64, field: String, message: String },
}

/// `field: `, or nothing for an error outside any key.
fn field_prefix(field: &str) -> String {
    if field.is_empty() {
        String::new()
    } else {
        format!("{field}: ")
    }
}

/// Reads and checks the mission file at `path`.
pub fn load(path: &Path) -> Result<Mission, MissionError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| MissionError::Read { path: path.to_path_buf(), source })?;
    parse(&text, &path.display().to_string())
}

/// Parses and checks a mission; `origin` names the text in messages (usually its path).
pub fn parse(text: &str, origin: &str) -> Result<Mission, MissionError> {
    let mut path = None;
    let raw = serde_saphyr::with_deserializer_from_str(text, |de| {
        serde_path_to_error::deserialize::<_, RawMission>(de).map_err(|e| {
            path = Some(e.path().clone());
            e.into_inner()
        })
    })
    .map_err(|e| yaml_error(origin, &e, path.as_ref()))?;
    let base = Path::new(origin).parent().unwrap_or(Path::new(""));
    Checker { origin, base }.mission(raw)
}

// The file as written. Every value a semantic check may reject is `Spanned`, so that the
// check can report its line.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMission {
    name: String,
    model: RawModel,
    start: RawStart,
    goal: RawGoal,
    horizon: Spanned<usize>,
    risk_bound: Spanned<f64>,
    #[serde(default)]
    obstacles: Vec<Spanned<RawObstacle>>,
    bounds: RawBounds,
    #[serde(default)]
    cost: RawCost,
    #[serde(default)]
    planner: RawPlanner,
}

/// `model`, tagged by its first key `kind`. Serde's own internally tagged enums buffer the
/// mapping and so lose every location inside it; reading `kind` first and handing the rest
/// of the mapping straight to the variant keeps them.
enum RawModel {
    Dubins(RawDubins),
    Learned(RawLearned),
}

const MODEL_KINDS: &str = "dubins, learned";

impl<'de> Deserialize<'de> for RawModel {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ModelVisitor;

        impl<'de> Visitor<'de> for ModelVisitor {
            type Value = RawModel;

            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a mapping whose first key is `kind` (one of: {MODEL_KINDS})")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RawModel, A::Error> {
                if map.next_key::<String>()?.as_deref() != Some("kind") {
                    return Err(de::Error::custom(format!(
                        "the first key of `model` must be `kind` (one of: {MODEL_KINDS})"
                    )));
                }
                let kind: String = map.next_value()?;
                let rest = MapAccessDeserializer::new(map);
                match kind.as_str() {
                    "dubins" => RawDubins::deserialize(rest).map(RawModel::Dubins),
                    "learned" => RawLearned::deserialize(rest).map(RawModel::Learned),
                    other => {
                        Err(de::Error::custom(format!("unknown model kind `{other}` (known kinds: {MODEL_KINDS})")))
                    }
                }
            }
        }

        deserializer.deserialize_map(ModelVisitor)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDubins {
    dt: Spanned<f64>,
    noise: RawDubinsNoise,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLearned {
    path: Spanned<PathBuf>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDubinsNoise {
    v: Spanned<(f64, f64)>,
    theta: Spanned<(f64, f64)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStart {
    mean: Spanned<Vec<f64>>,
    uniform_halfwidth: Spanned<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGoal {
    #[serde(rename = "box")]
    bbox: Spanned<RawBox>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    min: Spanned<Vec<f64>>,
    max: Spanned<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBounds {
    state: RawBox,
    control: RawBox,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObstacle {
    name: Option<String>,
    center: Spanned<Vec<f64>>,
    semi_axes: Option<Spanned<Vec<f64>>>,
    angle_deg: Option<Spanned<f64>>,
    rotation_deg: Option<Spanned<Vec<f64>>>,
    matrix: Option<Spanned<Vec<Vec<f64>>>>,
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCost {
    control_weights: Option<Spanned<Vec<f64>>>,
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlanner {
    samples: Option<Spanned<usize>>,
    screening_samples: Option<Spanned<usize>>,
    beta0: Option<Spanned<f64>>,
    beta_growth: Option<Spanned<f64>>,
    max_iterations: Option<Spanned<usize>>,
    refine: Option<bool>,
    refine_iterations: Option<Spanned<usize>>,
    seed: Option<u64>,
    risk_method: Option<RiskMethod>,
    safety_direction: Option<SafetyDirection>,
    risk_estimate: Option<RiskEstimate>,
    mc_samples: Option<Spanned<usize>>,
    constraint_encoding: Option<Spanned<ConstraintEncoding>>,
}

/// A syntax or type error from the YAML reader, with the path `serde_path_to_error`
/// recorded up to it (none when the error came after the document was read).
fn yaml_error(origin: &str, err: &serde_saphyr::Error, path: Option<&serde_path_to_error::Path>) -> MissionError {
    let err = err.without_snippet();
    // `Spanned` reads its content through a field named `value`, and a key not yet read
    // shows as `?`; neither is a key of the file (no key of the format is called `value`).
    // An unknown key is the last segment of its own path and is named again below.
    let mut segments: Vec<&Segment> = path.map(|p| p.iter().collect()).unwrap_or_default();
    if matches!(err, serde_saphyr::Error::SerdeUnknownField { .. }) {
        segments.pop();
    }
    let mut field = String::new();
    for segment in segments {
        match segment {
            Segment::Seq { index } => field.push_str(&format!("[{index}]")),
            Segment::Map { key } if key != "value" => push_key(&mut field, key),
            Segment::Enum { variant } => push_key(&mut field, variant),
            Segment::Map { .. } | Segment::Unknown => {}
        }
    }
    let message = match err {
        serde_saphyr::Error::SerdeUnknownField { field: key, expected, .. } => {
            push_key(&mut field, key);
            let allowed: Vec<String> = expected.iter().map(|k| format!("`{k}`")).collect();
            format!("unknown key; the keys allowed here are {}", allowed.join(", "))
        }
        serde_saphyr::Error::SerdeMissingField { field: key, .. } => {
            let parent = if field.is_empty() { "the top level".to_string() } else { format!("`{field}`") };
            push_key(&mut field, key);
            format!("required key missing from {parent}")
        }
        serde_saphyr::Error::ExternalMessage { source, msg, .. }
            if matches!(**source, ExternalMessageSource::Parser(_)) =>
        {
            format!("YAML syntax error: {}", msg.replace(char::is_control, " "))
        }
        serde_saphyr::Error::InvalidScalar { ty, .. } => match *ty {
            "floating point" => "expected a number".to_string(),
            ty if ty.starts_with('u') => "expected a whole number >= 0".to_string(),
            ty => format!("expected a value of type {ty}"),
        },
        other => {
            let text = UserMessageFormatter.format_message(other).replace(char::is_control, " ");
            if field.is_empty() {
                format!("{text}; a mission file is a mapping with keys such as `name:` and `model:`")
            } else {
                text
            }
        }
    };
    MissionError::Invalid { origin: origin.to_string(), line: err.location().map_or(1, |l| l.line()), field, message }
}

fn push_key(field: &mut String, key: &str) {
    if !field.is_empty() {
        field.push('.');
    }
    field.push_str(key);
}

/// The coordinates a vector is given in: their names, and what they are for messages.
struct Space {
    names: Vec<&'static str>,
    what: String,
}

/// The semantic checks, each reporting the line of the value it rejects.
struct Checker<'a> {
    origin: &'a str,
    /// What relative paths in the mission are resolved against: the file's directory.
    base: &'a Path,
}

impl Checker<'_> {
    fn error(&self, at: &Location, field: &str, message: impl Into<String>) -> MissionError {
        MissionError::Invalid {
            origin: self.origin.to_string(),
            line: at.line(),
            field: field.to_string(),
            message: message.into(),
        }
    }

    fn mission(&self, raw: RawMission) -> Result<Mission, MissionError> {
        let model = self.model(&raw.model)?;
        let kind = model.kind();
        let state = Space { names: model.state_names().to_vec(), what: format!("the {kind} state") };
        let control = Space { names: model.control_names().to_vec(), what: format!("the {kind} control") };
        let position = Space {
            names: model.position_indices().iter().map(|&i| model.state_names()[i]).collect(),
            what: format!("a {kind} position"),
        };

        let state_bounds = self.axis_box(&raw.bounds.state, "bounds.state", &state)?;
        let control_bounds = self.axis_box(&raw.bounds.control, "bounds.control", &control)?;

        let mean = self.vector(&raw.start.mean, "start.mean", &state)?;
        if !state_bounds.contains(&mean) {
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!("{mean:?} lies outside bounds.state; move the start inside the state bounds"),
            ));
        }
        let halfwidth = self.vector(&raw.start.uniform_halfwidth, "start.uniform_halfwidth", &state)?;
        if let Some(i) = halfwidth.iter().position(|&h| h < 0.0) {
            return Err(self.error(
                &raw.start.uniform_halfwidth.referenced,
                "start.uniform_halfwidth",
                format!("the {} half-width is {}; half-widths must be >= 0", state.names[i], halfwidth[i]),
            ));
        }

        let goal_box = self.axis_box(&raw.goal.bbox.value, "goal.box", &state)?;
        if let Some(i) = (0..goal_box.min.len())
            .find(|&i| goal_box.max[i] < state_bounds.min[i] || goal_box.min[i] > state_bounds.max[i])
        {
            return Err(self.error(
                &raw.goal.bbox.referenced,
                "goal.box",
                format!(
                    "lies entirely outside bounds.state: its {} range [{}, {}] misses the state \
                     range [{}, {}]; the goal must overlap the state bounds",
                    state.names[i], goal_box.min[i], goal_box.max[i], state_bounds.min[i], state_bounds.max[i]
                ),
            ));
        }

        let obstacles = raw
            .obstacles
            .iter()
            .enumerate()
            .map(|(k, o)| self.obstacle(k, o, &position))
            .collect::<Result<Vec<_>, _>>()?;
        let start_position =
            DVector::from_iterator(model.position_dim(), model.position_indices().iter().map(|&i| mean[i]));
        if let Some((k, o)) = obstacles.iter().enumerate().find(|(_, o)| o.ellipsoid.contains(&start_position)) {
            let which = match &o.name {
                Some(name) => format!("obstacle `{}` (obstacles[{k}])", name.replace(char::is_control, " ")),
                None => format!("obstacles[{k}]"),
            };
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!("{mean:?} lies inside {which}; move the start or the obstacle"),
            ));
        }

        let horizon = self.checked(
            &raw.horizon,
            "horizon",
            |t| t >= 1,
            "must be at least 1 (it is the number of control steps)",
        )?;
        let risk_bound = self.checked(
            &raw.risk_bound,
            "risk_bound",
            |d| d > 0.0 && d < 1.0,
            "must lie strictly between 0 and 1 (it bounds the probability of a collision)",
        )?;

        let control_weights = match &raw.cost.control_weights {
            Some(w) => {
                let weights = self.vector(w, "cost.control_weights", &control)?;
                if let Some(i) = weights.iter().position(|&x| x < 0.0) {
                    return Err(self.error(
                        &w.referenced,
                        "cost.control_weights",
                        format!("the {} weight is {}; weights must be >= 0", control.names[i], weights[i]),
                    ));
                }
                weights
            }
            None => vec![1.0; model.control_dim()],
        };

        let planner = self.planner(&raw.planner)?;
        if let (Some(e), ModelSpec::Dubins { .. }) = (&raw.planner.constraint_encoding, &model) {
            return Err(self.error(
                &e.referenced,
                "planner.constraint_encoding",
                "applies to `kind: learned` models only (how safety constraints enter the latent space); a Dubins mission plans in real space",
            ));
        }
        let mission = Mission {
            name: raw.name.clone(),
            origin: self.origin.to_string(),
            start: Start { mean, uniform_halfwidth: halfwidth },
            goal: Goal { region: Polytope::from_box(&goal_box.min, &goal_box.max), aabb: goal_box },
            horizon,
            risk_bound,
            obstacles,
            state_bounds,
            control_bounds,
            control_weights,
            planner,
            model,
        };
        if let ModelSpec::Learned(spec) = &mission.model {
            self.learned_checks(spec, &raw, &mission)?;
        }
        Ok(mission)
    }

    fn model(&self, raw: &RawModel) -> Result<ModelSpec, MissionError> {
        match raw {
            RawModel::Dubins(m) => Ok(ModelSpec::Dubins {
                dt: self.checked(&m.dt, "model.dt", |dt| dt.is_finite() && dt > 0.0, "the time step must be > 0")?,
                noise_v: self.interval(&m.noise.v, "model.noise.v")?,
                noise_theta: self.interval(&m.noise.theta, "model.noise.theta")?,
            }),
            RawModel::Learned(m) => {
                let dir = self.base.join(&m.path.value);
                let meta = ModelMetadata::read(&dir)
                    .map_err(|e| self.error(&m.path.referenced, "model.path", e.to_string()))?;
                Ok(ModelSpec::Learned(LearnedSpec {
                    dir,
                    layout: meta.layout,
                    dt: meta.dt_s,
                    state_min: meta.state_min,
                    state_max: meta.state_max,
                    control_min: meta.control_min,
                    control_max: meta.control_max,
                }))
            }
        }
    }

    /// What a learned model cannot take: a start outside the region it was trained on (with
    /// a margin of [`TRAINED_MARGIN`] of each channel's range), a spread on quaternion
    /// components, rotor speeds it has never seen, a box on quaternion components, a goal
    /// outside the trained positions.
    fn learned_checks(&self, spec: &LearnedSpec, raw: &RawMission, m: &Mission) -> Result<(), MissionError> {
        let names = spec.layout.channel_names();
        let quaternion = spec.layout.quaternion_channels();
        let margin = |k: usize| TRAINED_MARGIN * (spec.state_max[k] - spec.state_min[k]);
        let outside = |x: &[f64]| spec.outside_trained_region(x);
        let mut start = m.start.mean.clone();
        if let Some(q) = quaternion {
            let norm = q.iter().map(|&i| start[i] * start[i]).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-3 {
                return Err(self.error(
                    &raw.start.mean.referenced,
                    "start.mean",
                    format!(
                        "the attitude quaternion (qw, qx, qy, qz) has norm {norm:.4}; it must be a unit quaternion"
                    ),
                ));
            }
            start = spec.with_trained_quaternion_sign(&start);
            if let Some(&k) = q.iter().find(|&&k| m.start.uniform_halfwidth[k] != 0.0) {
                return Err(self.error(
                    &raw.start.uniform_halfwidth.referenced,
                    "start.uniform_halfwidth",
                    format!("the {} half-width is {}; a spread on quaternion components leaves the unit sphere, so quaternion half-widths must be 0", names[k], m.start.uniform_halfwidth[k]),
                ));
            }
        }
        if let Some(k) = outside(&start) {
            return Err(self.error(
                &raw.start.mean.referenced,
                "start.mean",
                format!(
                    "{} = {} lies outside the region the model was trained on ([{}, {}] plus a margin of {:.0} % of that range); the model cannot be trusted there: start inside the trained region or retrain on data that covers it",
                    names[k], start[k], short(spec.state_min[k]), short(spec.state_max[k]), 100.0 * TRAINED_MARGIN
                ),
            ));
        }
        let c = &m.control_bounds;
        for k in 0..c.min.len() {
            if c.min[k] < spec.control_min[k] || c.max[k] > spec.control_max[k] {
                return Err(self.error(
                    &raw.bounds.control.min.referenced,
                    "bounds.control",
                    format!(
                        "{} range [{}, {}] rpm goes outside the rotor speeds seen in training ([{}, {}] rpm); the model has never seen those rotor speeds: keep the bounds inside that range",
                        CONTROL_NAMES[k], c.min[k], c.max[k], short(spec.control_min[k]), short(spec.control_max[k])
                    ),
                ));
            }
        }
        if let Some(q) = quaternion {
            for (field, b, at) in [
                ("goal.box", &m.goal.aabb, &raw.goal.bbox.referenced),
                ("bounds.state", &m.state_bounds, &raw.bounds.state.min.referenced),
            ] {
                if let Some(&k) = q.iter().find(|&&k| b.min[k] > -1.0 || b.max[k] < 1.0) {
                    return Err(self.error(
                        at,
                        field,
                        format!("restricts {} to [{}, {}]; a box on quaternion components is not a set of attitudes, so give [-1, 1] for qw, qx, qy and qz", names[k], b.min[k], b.max[k]),
                    ));
                }
            }
        }
        let g = &m.goal.aabb;
        if let Some(k) =
            (0..3).find(|&k| g.max[k] < spec.state_min[k] - margin(k) || g.min[k] > spec.state_max[k] + margin(k))
        {
            return Err(self.error(
                &raw.goal.bbox.referenced,
                "goal.box",
                format!(
                    "its {} range [{}, {}] lies outside the positions the model was trained on ([{}, {}] plus a {:.0} % margin); move the goal inside the trained region",
                    names[k], g.min[k], g.max[k], short(spec.state_min[k]), short(spec.state_max[k]), 100.0 * TRAINED_MARGIN
                ),
            ));
        }
        Ok(())
    }

    fn planner(&self, raw: &RawPlanner) -> Result<PlannerSettings, MissionError> {
        let defaults = PlannerSettings::default();
        Ok(PlannerSettings {
            samples: self.setting(
                &raw.samples,
                "planner.samples",
                defaults.samples,
                |n| n >= 2,
                "must be at least 2 (a covariance needs two samples)",
            )?,
            screening_samples: self.setting(
                &raw.screening_samples,
                "planner.screening_samples",
                defaults.screening_samples,
                |n| n == 0 || n >= 2,
                "must be 0 (no screening) or at least 2",
            )?,
            beta0: self.setting(
                &raw.beta0,
                "planner.beta0",
                defaults.beta0,
                |b| b.is_finite() && b > 0.0,
                "must be > 0",
            )?,
            beta_growth: self.setting(
                &raw.beta_growth,
                "planner.beta_growth",
                defaults.beta_growth,
                |g| g.is_finite() && g > 1.0,
                "must be > 1, or beta would never grow past an unsafe candidate",
            )?,
            max_iterations: self.setting(
                &raw.max_iterations,
                "planner.max_iterations",
                defaults.max_iterations,
                |n| n >= 1,
                "must be at least 1",
            )?,
            refine: raw.refine.unwrap_or(defaults.refine),
            refine_iterations: self.setting(
                &raw.refine_iterations,
                "planner.refine_iterations",
                defaults.refine_iterations,
                |n| n >= 1,
                "must be at least 1 (`refine: false` switches refinement off)",
            )?,
            seed: raw.seed.unwrap_or(defaults.seed),
            risk_method: raw.risk_method.unwrap_or(defaults.risk_method),
            safety_direction: raw.safety_direction.unwrap_or(defaults.safety_direction),
            risk_estimate: raw.risk_estimate.unwrap_or(defaults.risk_estimate),
            mc_samples: self.setting(
                &raw.mc_samples,
                "planner.mc_samples",
                defaults.mc_samples,
                |n| n >= 1,
                "must be at least 1",
            )?,
            constraint_encoding: raw.constraint_encoding.as_ref().map_or(defaults.constraint_encoding, |e| e.value),
        })
    }

    fn obstacle(&self, k: usize, raw: &Spanned<RawObstacle>, position: &Space) -> Result<Obstacle, MissionError> {
        let field = format!("obstacles[{k}]");
        let o = &raw.value;
        let center = DVector::from_vec(self.vector(&o.center, &format!("{field}.center"), position)?);
        let dim = center.len();
        let ellipsoid = match (&o.semi_axes, &o.matrix) {
            (Some(axes), None) => self.oriented_ellipsoid(o, &field, center, axes, position)?,
            (None, Some(matrix)) => {
                let orientation = o.angle_deg.as_ref().map(|a| (&a.referenced, "angle_deg"));
                let orientation = orientation.or(o.rotation_deg.as_ref().map(|r| (&r.referenced, "rotation_deg")));
                if let Some((at, key)) = orientation {
                    return Err(self.error(
                        at,
                        &format!("{field}.{key}"),
                        "does not apply to a `matrix` obstacle, whose matrix fixes its orientation",
                    ));
                }
                Ellipsoid::from_matrix(center, self.shape_matrix(matrix, &format!("{field}.matrix"), dim)?)
            }
            _ => {
                return Err(self.error(
                    &raw.referenced,
                    &field,
                    "give exactly one of `semi_axes` (with `angle_deg` in 2-D or `rotation_deg` \
                     in 3-D) or `matrix`",
                ));
            }
        };
        Ok(Obstacle { name: o.name.clone(), ellipsoid })
    }

    /// An obstacle given by `semi_axes` and its optional orientation.
    fn oriented_ellipsoid(
        &self,
        o: &RawObstacle,
        field: &str,
        center: DVector<f64>,
        axes: &Spanned<Vec<f64>>,
        position: &Space,
    ) -> Result<Ellipsoid, MissionError> {
        let dim = center.len();
        let axes_field = format!("{field}.semi_axes");
        let lengths = self.vector(axes, &axes_field, position)?;
        if let Some(i) = lengths.iter().position(|&a| a <= 0.0) {
            return Err(self.error(
                &axes.referenced,
                &axes_field,
                format!("semi_axes[{i}] is {}; semi-axis lengths must be > 0", lengths[i]),
            ));
        }
        if let Some(angle) = o.angle_deg.as_ref().filter(|_| dim != 2) {
            return Err(self.error(
                &angle.referenced,
                &format!("{field}.angle_deg"),
                format!(
                    "orients 2-D obstacles only, and this one is {dim}-D; \
                     orient a 3-D obstacle with rotation_deg: [roll, pitch, yaw]"
                ),
            ));
        }
        if let Some(rotation) = o.rotation_deg.as_ref().filter(|_| dim != 3) {
            return Err(self.error(
                &rotation.referenced,
                &format!("{field}.rotation_deg"),
                format!(
                    "orients 3-D obstacles only, and this one is {dim}-D; \
                     orient a 2-D obstacle with angle_deg"
                ),
            ));
        }
        Ok(match (&o.angle_deg, &o.rotation_deg) {
            (Some(angle), _) => {
                let angle =
                    self.checked(angle, &format!("{field}.angle_deg"), f64::is_finite, "must be a finite number")?;
                Ellipsoid::planar([center[0], center[1]], [lengths[0], lengths[1]], angle.to_radians())
            }
            (None, Some(rotation)) => {
                let angles = Space { names: vec!["roll", "pitch", "yaw"], what: "a rotation".to_string() };
                let rpy = self.vector(rotation, &format!("{field}.rotation_deg"), &angles)?;
                let r = Rotation3::from_euler_angles(rpy[0].to_radians(), rpy[1].to_radians(), rpy[2].to_radians());
                let r = DMatrix::from_column_slice(3, 3, r.matrix().as_slice());
                Ellipsoid::from_semi_axes(center, &lengths, &r)
            }
            (None, None) => Ellipsoid::from_semi_axes(center, &lengths, &DMatrix::identity(dim, dim)),
        })
    }

    /// The paper's `Q`: `dim x dim`, symmetric and positive definite.
    fn shape_matrix(
        &self,
        raw: &Spanned<Vec<Vec<f64>>>,
        field: &str,
        dim: usize,
    ) -> Result<DMatrix<f64>, MissionError> {
        let at = &raw.referenced;
        let rows = &raw.value;
        if rows.len() != dim || rows.iter().any(|r| r.len() != dim) {
            return Err(self.error(
                at,
                field,
                format!(
                    "must be {dim}x{dim}, written as a list of {dim} rows of {dim} numbers \
                     (e.g. [[a, b], [b, c]] in 2-D)"
                ),
            ));
        }
        if rows.iter().flatten().any(|x| !x.is_finite()) {
            return Err(self.error(at, field, "every entry must be a finite number"));
        }
        let q = DMatrix::from_fn(dim, dim, |i, j| rows[i][j]);
        let tolerance = 1e-9 * q.amax().max(1.0);
        for i in 0..dim {
            for j in i + 1..dim {
                if (q[(i, j)] - q[(j, i)]).abs() > tolerance {
                    return Err(self.error(
                        at,
                        field,
                        format!(
                            "not symmetric: row {i} column {j} is {} but row {j} column {i} \
                             is {}; Q must equal its transpose",
                            q[(i, j)],
                            q[(j, i)]
                        ),
                    ));
                }
            }
        }
        let q = (&q + q.transpose()) * 0.5;
        let mut eigenvalues: Vec<f64> = SymmetricEigen::new(q.clone()).eigenvalues.iter().copied().collect();
        eigenvalues.sort_by(f64::total_cmp);
        if eigenvalues[0] <= 0.0 {
            let listed: Vec<String> = eigenvalues.iter().map(|&l| short(l)).collect();
            return Err(self.error(
                at,
                field,
                format!(
                    "not positive definite (eigenvalues {}); all eigenvalues must be > 0 \
                     for (x - c)^T Q (x - c) <= 1 to be a bounded ellipsoid",
                    listed.join(", ")
                ),
            ));
        }
        Ok(q)
    }

    /// A box in `space` with `min <= max`.
    fn axis_box(&self, raw: &RawBox, field: &str, space: &Space) -> Result<AxisBox, MissionError> {
        let min = self.vector(&raw.min, &format!("{field}.min"), space)?;
        let max = self.vector(&raw.max, &format!("{field}.max"), space)?;
        if let Some(i) = (0..min.len()).find(|&i| min[i] > max[i]) {
            return Err(self.error(
                &raw.min.referenced,
                field,
                format!(
                    "min is above max in {} ({} > {}); every min must be <= its max",
                    space.names[i], min[i], max[i]
                ),
            ));
        }
        Ok(AxisBox { min, max })
    }

    /// A vector of one finite number per coordinate of `space`.
    fn vector(&self, raw: &Spanned<Vec<f64>>, field: &str, space: &Space) -> Result<Vec<f64>, MissionError> {
        let names = &space.names;
        if raw.value.len() != names.len() {
            return Err(self.error(
                &raw.referenced,
                field,
                format!(
                    "has {} entries but {} has {} ({}); give one number per coordinate",
                    raw.value.len(),
                    space.what,
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        if let Some(i) = raw.value.iter().position(|x| !x.is_finite()) {
            return Err(self.error(&raw.referenced, field, format!("the {} entry must be a finite number", names[i])));
        }
        Ok(raw.value.clone())
    }

    /// An interval `[low, high]` of finite numbers with `low <= high`.
    fn interval(&self, raw: &Spanned<(f64, f64)>, field: &str) -> Result<(f64, f64), MissionError> {
        let (low, high) = raw.value;
        if !(low.is_finite() && high.is_finite()) {
            return Err(self.error(&raw.referenced, field, "both ends must be finite numbers"));
        }
        if low > high {
            return Err(self.error(
                &raw.referenced,
                field,
                format!("[{low}, {high}] has negative width; give [low, high] with low <= high"),
            ));
        }
        Ok(raw.value)
    }

    /// An optional setting: `default` when absent, else as [`Self::checked`].
    fn setting<T: Copy + fmt::Display>(
        &self,
        raw: &Option<Spanned<T>>,
        field: &str,
        default: T,
        valid: impl Fn(T) -> bool,
        rule: &str,
    ) -> Result<T, MissionError> {
        raw.as_ref().map_or(Ok(default), |v| self.checked(v, field, valid, rule))
    }

    /// `raw`'s value if `valid` holds for it, else an error that quotes it and states `rule`.
    fn checked<T: Copy + fmt::Display>(
        &self,
        raw: &Spanned<T>,
        field: &str,
        valid: impl Fn(T) -> bool,
        rule: &str,
    ) -> Result<T, MissionError> {
        if valid(raw.value) {
            Ok(raw.value)
        } else {
            Err(self.error(&raw.referenced, field, format!("is {}; {rule}", raw.value)))
        }
    }
}

/// `x` to at most six decimals, without trailing zeros.
fn short(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Builds an obstacle the way a mission with `names` positions would.
    fn obstacle(yaml: &str, names: &[&'static str]) -> Result<Obstacle, MissionError> {
        let raw: Spanned<RawObstacle> = serde_saphyr::from_str(yaml).unwrap();
        let space = Space { names: names.to_vec(), what: "a test position".to_string() };
        Checker { origin: "test", base: Path::new("") }.obstacle(0, &raw, &space)
    }

    #[test]
    fn rotation_deg_is_intrinsic_zyx() {
        let (roll, pitch, yaw) = (30f64.to_radians(), 20f64.to_radians(), 10f64.to_radians());
        let o = obstacle("{center: [1, 2, 3], semi_axes: [3, 2, 1], rotation_deg: [30, 20, 10]}", &["x", "y", "z"])
            .unwrap();
        let (lengths, dirs) = o.ellipsoid.axes();
        let ((sr, cr), (sp, cp), (sy, cy)) = (roll.sin_cos(), pitch.sin_cos(), yaw.sin_cos());
        let rz = DMatrix::from_row_slice(3, 3, &[cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0]);
        let ry = DMatrix::from_row_slice(3, 3, &[cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp]);
        let rx = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr]);
        let r = rz * ry * rx;
        for i in 0..3 {
            assert!((lengths[i] - [3.0, 2.0, 1.0][i]).abs() < 1e-12);
            assert!((dirs.column(i).dot(&r.column(i)).abs() - 1.0).abs() < 1e-12, "axis {i}");
        }
        assert_eq!(o.ellipsoid.center, DVector::from_vec(vec![1.0, 2.0, 3.0]));
    }

    #[test]
    fn yaw_of_ninety_degrees_turns_the_first_axis_onto_y() {
        let o =
            obstacle("{center: [0, 0, 0], semi_axes: [3, 2, 1], rotation_deg: [0, 0, 90]}", &["x", "y", "z"]).unwrap();
        let (_, dirs) = o.ellipsoid.axes();
        assert!((dirs[(1, 0)].abs() - 1.0).abs() < 1e-12);
        assert!((dirs[(0, 1)].abs() - 1.0).abs() < 1e-12);
        assert!((dirs[(2, 2)].abs() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn orientation_keys_must_match_the_dimension() {
        let err = obstacle("{center: [0, 0, 0], semi_axes: [3, 2, 1], angle_deg: 10}", &["x", "y", "z"]).unwrap_err();
        assert!(err.to_string().starts_with("test:1: obstacles[0].angle_deg: orients 2-D obstacles only"), "{err}");
        let err = obstacle("{center: [0, 0], semi_axes: [3, 2], rotation_deg: [0, 0, 10]}", &["x", "y"]).unwrap_err();
        assert!(err.to_string().starts_with("test:1: obstacles[0].rotation_deg: orients 3-D obstacles only"), "{err}");
        let err = obstacle("{center: [0, 0], matrix: [[1, 0], [0, 1]], angle_deg: 10}", &["x", "y"]).unwrap_err();
        assert!(err.to_string().contains("obstacles[0].angle_deg: does not apply to a `matrix` obstacle"), "{err}");
    }

    #[test]
    fn short_numbers() {
        assert_eq!(short(-0.3), "-0.3");
        assert_eq!(short(2.0), "2");
        assert_eq!(short(-1e-12), "0");
    }
}
