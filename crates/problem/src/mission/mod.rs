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
//! | `planner.screening_samples` | trajectories of a first, screening pass of each validation, 0 for none: a candidate whose collision share less three standard errors already exceeds the bound is judged unsafe from them; a safe verdict always rests on all `planner.samples` (our addition, see `laplass::validator::Validator`); only with `risk_estimate: samples` | 0 |
//! | `planner.beta0` | initial `beta` of the safety constraints (4.6: the 90 % confidence ellipse in 2-D), `> 0` | 4.6 |
//! | `planner.beta_growth` | factor by which `beta` grows each time a new candidate is still unsafe, `> 1` | 1.5 |
//! | `planner.max_iterations` | generate-and-test iterations before giving up, at least 1 | 20 |
//! | `planner.refine` | after the paper's loop finds a safe plan, back its safety constraints off towards the risk bound (our addition, see `laplass::planner::refine`); `false` stops at the loop's plan, as the paper does | `true` |
//! | `planner.refine_iterations` | candidates refinement may try, at least 1 | 4 |
//! | `planner.refine_min_gain` | refinement runs only when the loop's plan costs more than this share above its route's first candidate, `>= 0`: a refined plan costs about no less than that candidate, which has none of the safety constraints, so the gap is about what refinement can gain, and a smaller one is not worth its validations (0.05: refine only where 5 % or more is at stake); 0 refines every plan the loop constrained | 0 |
//! | `planner.margin_fallback` | Dubins missions: a route whose loop ends infeasible or at the iteration limit is planned again around every obstacle inflated by a uniform margin, the smallest the validator calls safe, where its first candidate costs at least 10 % less than the plan found (our addition, see `laplass::plan::MissionPlanner::plan`); `false` leaves the route failed, as the paper's loop does. The latent planner has no fallback | `true` |
//! | `planner.seed` | seed of all sampling | 0 |
//! | `planner.risk_method` | `exact` or `ltz` (Liu-Tang-Zhang, as in the paper), see [`RiskMethod`](crate::settings::RiskMethod) | `exact` |
//! | `planner.risk_estimate` | `flow_tube` (the paper's Gaussian tube, steps combined as independent) or `samples` (share of sampled trajectories that collide, plus two standard errors), see [`RiskEstimate`](crate::settings::RiskEstimate) | `samples` (not the paper's: see below) |
//! | `planner.safety_direction` | `largest_axis` (the paper's rule) or `most_likely_collision`, see [`SafetyDirection`](crate::settings::SafetyDirection) | `most_likely_collision` (not the paper's: see below) |
//! | `planner.mc_samples` | trajectories of the independent Monte Carlo check of the final plan, at least 1 | 100000 |
//! | `planner.safety_constraints` | which risky steps get a safety constraint in one iteration: `riskiest` (the paper's: one) or `every_risky` (each obstacle over its share of the bound, at up to three of its riskiest steps), see [`SafetyConstraints`](crate::settings::SafetyConstraints) | `every_risky` |
//! | `planner.safety_form` | what a safety constraint asks of the real-space (Dubins) planner's nominal path: `half_space` (the paper's: beyond the validator's hyperplane) or `distance` (at least the constraint's offset from the obstacle at its step and the steps next to it, relinearised as the path moves), see [`SafetyForm`](crate::settings::SafetyForm); the latent planner takes half-spaces | `distance` |
//! | `planner.routes` | routes past the obstacles (a side of each obstacle the obstacle-free path passes within `route_clearance` of, see `laplass::planner::routes`) the planner starts from together, keeping the cheapest safe plan; when none of them gives one, the next as many are tried, up to four batches; 1 is the paper's single start | 4 |
//! | `planner.route_clearance` | an obstacle the obstacle-free path passes within this distance of gets a side choice, `>= 0` (position units) | 0.3 |
//! | `planner.stopping_tail` | learned models of position targets: model steps after the horizon in which the vehicle is held at the plan's last target (zero velocity), sampled and charged to the risk bound with the plan, so that its stop is a checked manoeuvre; 0 for none, at most the horizon limit. Other models cannot be told to hold, and take none | 10 (1 s at 0.1 s); 0 for other models |
//! | `planner.constraint_encoding` | learned models: how the goal, state-bound and safety constraints enter the latent space, `decoder_jacobian` or `bounding_box` (the paper's) | `decoder_jacobian` |
//!
//! Every number must be finite and at most 10^6 in magnitude. Keys not listed here are
//! errors, at any depth, so that a misspelt optional key is not silently replaced by its
//! default; so is `key: null` (leave the key out to take the default). Names are kept with
//! their control characters escaped (`\u{1b}`), so that printing them cannot drive the
//! operator's terminal.
//!
//! ## Limits
//!
//! Checked before anything is allocated or started (see [`limits`]): a ground station must not
//! be taken down by a typo such as `samples: 1000000000000`.
//!
//! | what | at most |
//! |---|---|
//! | the file | 1 MiB, a regular file |
//! | `horizon` | 1000 |
//! | `planner.samples`, `planner.screening_samples` | 10^6 |
//! | `planner.samples x (horizon + 1)` | 5 x 10^7 (the sampled positions a validation holds: 1.2 GB in 3-D) |
//! | `planner.mc_samples`, `risk_method: {mc: {samples}}` | 10^7 (rolled out in chunks of 10^4) |
//! | `planner.max_iterations`, `planner.refine_iterations` | 1000 |
//! | `planner.routes` | 64 |
//! | `obstacles` | 100 |
//! | `name`, obstacle names | 200 characters |
//!
//! The planner's defaults are not all the paper's: `risk_estimate: samples`,
//! `safety_direction: most_likely_collision` and `refine: true` plan within a few per cent
//! of the cost the risk bound forces on `missions/dubins.yaml` (`laplass bench dubins`
//! compares every combination), where the paper's flow tube over-counts the risk and its
//! largest-axis constraints bend the path more than needed. `risk_estimate: flow_tube`,
//! `safety_direction: largest_axis`, `refine: false`, `routes: 1`, `safety_constraints:
//! riskiest`, `safety_form: half_space` and `margin_fallback: false` give the paper's
//! planner.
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
//!   quaternion body FRD to NED, rates body [rad/s]. Controls are the model's: the four rotor
//!   speeds [rpm] (FL, FR, RR, RL), or for a model of the vehicle under its own controller
//!   (`laplass train --control position-target`) the position target it is sent, `x, y, z`
//!   [m], `vx, vy, vz` [m/s], `cos yaw, sin yaw` (8 entries); obstacles are 3-D. The planner plans in the latent space (see
//!   `laplass::planner::latent`). Checked against the model's metadata:
//!   - the start must lie in the region the model was trained on: every channel within its
//!     train range widened by [`TRAINED_MARGIN`](crate::trained::TRAINED_MARGIN) of it (the quaternion may be given with either
//!     sign), the quaternion of unit norm and its half-widths 0;
//!   - `bounds.control` inside the controls seen in training;
//!   - the goal box must overlap the trained positions;
//!   - `goal.box` and `bounds.state` must give `[-1, 1]` for the quaternion channels (a box of
//!     quaternion components is not a set of attitudes). A channel whose interval covers its
//!     whole train range does not restrict it (see the latent planner for how such channels
//!     are encoded).
//!
//!   The cost is `w sum_t ||z_u,t - z_u,trim||^2` on the latent controls, `w` the mean of
//!   `cost.control_weights`. `planner.constraint_encoding` (`decoder_jacobian` or `bounding_box`,
//!   see [`ConstraintEncoding`](crate::settings::ConstraintEncoding)) applies to learned models only.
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

mod check;
mod raw;

/// The largest mission a planner takes (see the format's table). Each is far above what a plan
/// at online speed uses (the paper: 10^4 samples, 30 steps), and low enough that memory and
/// time stay bounded on a ground station's computer.
pub mod limits {
    /// Size of a mission file [bytes].
    pub const FILE_BYTES: u64 = 1 << 20;
    pub const HORIZON: usize = 1000;
    /// Trajectories of one validation.
    pub const SAMPLES: usize = 1_000_000;
    /// Sampled positions one validation holds: samples x (horizon + 1).
    pub const SAMPLE_STEPS: usize = 50_000_000;
    /// Trajectories of the Monte Carlo check.
    pub const MC_SAMPLES: usize = 10_000_000;
    /// Generate-and-test or refinement iterations.
    pub const ITERATIONS: usize = 1000;
    pub const OBSTACLES: usize = 100;
    /// Routes the planner starts from (each a generate-and-test run at worst).
    pub const ROUTES: usize = 64;
    /// Magnitude of any number in a mission.
    pub const MAGNITUDE: f64 = 1e6;
    /// Characters of a name.
    pub const NAME_CHARS: usize = 200;
}

use crate::layout::ControlLayout;
use crate::obstacle::Ellipsoid;
use crate::polytope::Polytope;
use crate::settings::PlannerSettings;
use crate::trained::TrainedRegion;
use blackbird::ROTOR_NAMES;
use check::Checker;
use raw::{yaml_error, RawMission};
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

/// A learned model named by a mission: where it is, and the region it was trained on (from
/// its metadata; the weights are loaded by the planner).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedSpec {
    /// The model directory, resolved against the mission file's directory.
    pub dir: PathBuf,
    pub region: TrainedRegion,
}

impl ModelSpec {
    /// The `model.kind` that selects this model.
    pub fn kind(&self) -> &'static str {
        match self {
            ModelSpec::Dubins { .. } => "dubins",
            ModelSpec::Learned(_) => "learned",
        }
    }

    /// Whether the model can be told to hold (a learned model of position targets), so that
    /// its plans can carry a stopping tail (`planner.stopping_tail`).
    pub fn holds(&self) -> bool {
        matches!(self, ModelSpec::Learned(l) if l.region.control == ControlLayout::PositionTarget)
    }

    /// Names of the state coordinates.
    pub fn state_names(&self) -> &'static [&'static str] {
        match self {
            ModelSpec::Dubins { .. } => &["x", "y"],
            ModelSpec::Learned(l) => l.region.layout.channel_names(),
        }
    }

    /// Names of the control coordinates.
    pub fn control_names(&self) -> &'static [&'static str] {
        match self {
            ModelSpec::Dubins { .. } => &["v", "theta"],
            ModelSpec::Learned(l) => match l.region.control {
                ControlLayout::RotorSpeeds => &ROTOR_NAMES,
                c => c.channel_names(),
            },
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
            ModelSpec::Learned(l) => l.region.dt_s,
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

/// Reads and checks the mission file at `path`: a regular file (not a FIFO or a device, which
/// could block or never end) of at most [`limits::FILE_BYTES`].
pub fn load(path: &Path) -> Result<Mission, MissionError> {
    let error = |source| MissionError::Read { path: path.to_path_buf(), source };
    let invalid = |message: String| error(std::io::Error::new(std::io::ErrorKind::InvalidData, message));
    let meta = std::fs::metadata(path).map_err(error)?;
    if !meta.is_file() {
        return Err(invalid("not a regular file; give the path of a mission YAML file".into()));
    }
    if meta.len() > limits::FILE_BYTES {
        return Err(invalid(format!("{} bytes; a mission file is at most {} bytes", meta.len(), limits::FILE_BYTES)));
    }
    let text = std::fs::read_to_string(path).map_err(error)?;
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
