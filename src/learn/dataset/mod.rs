//! Training data for learned dynamics: Blackbird flights aligned onto one fixed time step.
//!
//! # What it does
//!
//! [`load_dataset`] reads one or more flights (Blackbird directories with
//! `blackbird::log::load_flight`, a vehicle's `.tlog` or `.ulg` with `laplass_flightlog`), puts
//! the pose and rotor-rpm streams on one uniform grid, derives velocities, Euler angles and body
//! rates, keeps the in-flight part, splits it by time into train / validation / test and hands
//! out state and control vectors in one of two [`StateLayout`]s. [`Dataset::normalization`]
//! fits per-channel mean / std on the train split only; the result is serde-serialisable so a
//! model's metadata can carry it.
//!
//! # Choices
//!
//! - **Time step: 10 ms** ([`DatasetConfig::dt_us`]). The clover and egg poses are 100 Hz
//!   already (interpolations on the IMU grid, 1 % of steps are 9.999 ms), so 10 ms adds no
//!   information that is not there and throws none away; a 50-step prediction is then 0.5 s.
//!   The grid is `t_k = t_first_pose + k·dt` exactly; poses are interpolated onto it (linear
//!   position, slerp attitude: the drift against the pose stamps is at most a fraction of a ms).
//! - **Rotor rpm: averaged, not sampled.** The rpm stream runs at ~187 Hz with jitter and gaps
//!   up to 16 ms. The control of step k is the time average over `[t_k, t_k + dt)` of the
//!   piecewise-linear interpolant of the rpm samples. This is the zero-order-hold convention
//!   `x_{k+1} = f(x_k, u_k)`: `u_k` is what acted during the step. Averaging uses every sample
//!   (about two per step) and so filters the rpm noise instead of aliasing it, and the linear
//!   interpolant makes it well defined across the stream's gaps. The rpm stamps seem to trail
//!   the IMU by about 15 ms (`shared/blackbird/README.md`); [`DatasetConfig::rpm_shift_us`]
//!   can move them, and defaults to 0 because the lag is a fit, not a documented fact.
//! - **Quaternions** come sign-aligned from the loader; the interpolated grid is aligned again
//!   (a no-op on aligned input, but cheap and it keeps the guarantee local to this module).
//! - **Derived quantities**: NED velocity by central differences of grid positions, body rates
//!   by central differences of grid attitudes (`q_{k-1}* ⊗ q_{k+1}`), Euler angles Z-Y-X
//!   (roll, pitch, yaw) plus the yaw unwrapped along the flight. Central differences carry no
//!   half-step lag, but note that the velocity and rate at k therefore use the pose at k+1:
//!   a 1-step prediction from such a state is easier than it would be from a causal estimate.
//! - **In-flight filter**: a step is kept only when all four averaged rotor speeds exceed
//!   [`DatasetConfig::min_rpm`] (1000 rpm). On the ground the rotors are at 0 and the vehicle
//!   sits on its legs: that is contact dynamics, not the flight dynamics the model must learn.
//!   The clover flight spins 1.3k–15.3k rpm in the air, so 1000 rpm separates the two cleanly.
//! - **Split**: each flight's in-flight span is cut by time into contiguous blocks, train first
//!   (70 %), then validation (15 %), then test (15 %), with [`DatasetConfig::gap_steps`] steps
//!   (default 50, the longest evaluated horizon) dropped between blocks, so no multi-step window
//!   straddles two splits and the central differences at a block's edge never see the next
//!   block. Every flight contributes to every split.
//! - **State layouts**: [`StateLayout::Pose6`] is the paper's `(x, y, z, roll, pitch, yaw)`
//!   with the yaw unwrapped (a wrapped yaw jumps by 2π, which no smooth model can predict).
//!   [`StateLayout::Full`] is position, NED velocity, attitude quaternion `[w, x, y, z]` and
//!   body rates (13 channels). The quaternion, not Euler angles, because it is bounded and has
//!   no wrap or gimbal singularity: the yaw-forward flights turn round and round, so an
//!   unwrapped yaw drifts out of the range seen in training, and a wrapped one jumps.
//! - **Control** ([`DatasetConfig::control`]): the paper's four rotor speeds in rpm, rotors
//!   1–4 (FL, FR, RR, RL), or the position target the vehicle's own controller tracked
//!   ([`ControlLayout::PositionTarget`], from the log's POSITION_TARGET_LOCAL_NED): averaged
//!   over the step like the rpm (the heading as its cosine and sine), then taken relative to
//!   the step's state. A step without targets
//!   on both sides within [`MAX_TARGET_GAP_US`] is not in flight for that layout (before
//!   offboard, or across a gap in the stream), and a flight without any is refused by name.
//! - A flight without rotor rpm is refused ([`DatasetError::NoRpm`]) rather than zero-filled:
//!   zero rpm would teach the model that the vehicle flies with its rotors stopped.

use blackbird::RotorSpeeds;
use std::path::{Path, PathBuf};

use blackbird::frames::wrap_pi;
use blackbird::log::{Flight, LoadError, Pose};
use laplass_problem::layout::{ControlLayout, StateLayout};
use serde::{Deserialize, Serialize};

mod align;
mod normalization;
pub mod symmetry;

use align::build_flight;
pub use normalization::Normalization;
pub use symmetry::{Area, Symmetry};

/// A position target counts for a step only with target samples on both sides of it within
/// this [µs] (the station streams at 50 Hz, the vehicle reports at 50 Hz).
pub const MAX_TARGET_GAP_US: i64 = 100_000;

/// How flights are turned into samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetConfig {
    /// Grid step in µs (10 000 = 10 ms, the pose rate).
    pub dt_us: i64,
    /// A step is in flight when all four rotors exceed this speed [rpm].
    pub min_rpm: f64,
    /// Shares of the in-flight span for train, validation and test, in time order.
    pub fractions: [f64; 3],
    /// Steps dropped between consecutive splits.
    pub gap_steps: usize,
    /// Added to every rpm stamp before alignment [µs] (0: use the stamps as recorded).
    pub rpm_shift_us: i64,
    /// Pose gaps longer than this are not interpolated across: the grid breaks there [µs].
    pub max_pose_gap_us: i64,
    /// The control vector; left out of a model's metadata when it is the default.
    #[serde(default, skip_serializing_if = "ControlLayout::is_rotor_speeds")]
    pub control: ControlLayout,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            dt_us: 10_000,
            min_rpm: 1000.0,
            fractions: [0.70, 0.15, 0.15],
            gap_steps: 50,
            rpm_shift_us: 0,
            // a few pose periods; the 120 Hz picasso stream has gaps of 16.7 ms at most
            max_pose_gap_us: 50_000,
            control: ControlLayout::RotorSpeeds,
        }
    }
}

impl DatasetConfig {
    fn dt_s(&self) -> f64 {
        self.dt_us as f64 * 1e-6
    }

    fn check(&self) -> Result<(), DatasetError> {
        let bad = |message: String| Err(DatasetError::Config { message });
        if self.dt_us <= 0 {
            return bad(format!("dt_us must be positive, got {}", self.dt_us));
        }
        if self.fractions.iter().any(|f| !f.is_finite() || *f <= 0.0) {
            return bad(format!("split fractions must be positive, got {:?}", self.fractions));
        }
        if !self.min_rpm.is_finite() || self.min_rpm < 0.0 {
            return bad(format!("min_rpm must be >= 0, got {}", self.min_rpm));
        }
        Ok(())
    }
}

/// One of the three time-ordered blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Split {
    Train,
    Validation,
    Test,
}

impl Split {
    /// The three splits in time order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Validation, Split::Test];
}

/// One grid step of one flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Grid time (Unix µs).
    pub t_us: i64,
    /// Position [m], NED.
    pub position_ned: [f64; 3],
    /// Velocity [m/s], NED, central differences of the grid positions.
    pub velocity_ned: [f64; 3],
    /// Attitude `[w, x, y, z]` body FRD -> NED, sign-continuous along the flight.
    pub quaternion: [f64; 4],
    /// `[roll, pitch, yaw]` [rad], Z-Y-X, yaw wrapped to (-π, π].
    pub euler: [f64; 3],
    /// Yaw [rad] unwrapped along the flight (continuous, may leave (-π, π]).
    pub yaw_unwrapped: f64,
    /// Body angular velocity [rad/s], FRD, central differences of the grid attitudes.
    pub body_rates: [f64; 3],
    /// Rotor speeds [rpm] averaged over `[t, t + dt)`: the control acting during this step.
    pub rpm: RotorSpeeds,
    /// The controller's position target averaged over `[t, t + dt)`, where the flight has
    /// targets covering the step.
    pub target: Option<TargetControl>,
}

/// The position target a vehicle's controller tracked, averaged over a step: the
/// [`ControlLayout::PositionTarget`] control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetControl {
    /// Position [m], NED.
    pub position_ned: [f64; 3],
    /// Velocity [m/s], NED.
    pub velocity_ned: [f64; 3],
    /// `[cos, sin]` of the heading: averaging the angle itself would fail across ±π.
    pub heading: [f64; 2],
}

impl TargetControl {
    /// Position, velocity, heading's cosine and sine: the channels averaged over a step.
    pub(super) fn from_array(m: [f64; 8]) -> Self {
        TargetControl { position_ned: [m[0], m[1], m[2]], velocity_ned: [m[3], m[4], m[5]], heading: [m[6], m[7]] }
    }

    /// A logged target in the form it is averaged in.
    pub(super) fn from_target(t: &blackbird::log::Target) -> Self {
        let (s, c) = t.yaw.sin_cos();
        TargetControl { position_ned: t.position_ned, velocity_ned: t.velocity_ned, heading: [c, s] }
    }

    pub(super) fn to_array(self) -> [f64; 8] {
        let (p, v, h) = (self.position_ned, self.velocity_ned, self.heading);
        [p[0], p[1], p[2], v[0], v[1], v[2], h[0], h[1]]
    }

    /// The mean of `targets`; `None` if any is missing.
    fn mean(targets: impl ExactSizeIterator<Item = Option<TargetControl>>) -> Option<TargetControl> {
        let n = targets.len() as f64;
        let mut sum = [0.0; 8];
        for t in targets {
            for (acc, v) in sum.iter_mut().zip(t?.to_array()) {
                *acc += v;
            }
        }
        Some(TargetControl::from_array(sum.map(|v| v / n)))
    }
}

impl Sample {
    /// The control vector of this step in `layout`.
    ///
    /// # Panics
    /// For [`ControlLayout::PositionTarget`] on a sample without a target: a dataset of that
    /// layout keeps only steps with one.
    pub fn control(&self, layout: ControlLayout) -> Vec<f64> {
        match layout {
            ControlLayout::RotorSpeeds => self.rpm.as_slice().to_vec(),
            ControlLayout::PositionTarget => {
                let t = self.target.expect("a position-target dataset keeps only steps with a target");
                let (p, v) = (self.position_ned, self.velocity_ned);
                let yaw = wrap_pi(t.heading[1].atan2(t.heading[0]) - self.euler[2]);
                vec![
                    t.position_ned[0] - p[0],
                    t.position_ned[1] - p[1],
                    t.position_ned[2] - p[2],
                    t.velocity_ned[0] - v[0],
                    t.velocity_ned[1] - v[1],
                    t.velocity_ned[2] - v[2],
                    yaw,
                ]
            }
        }
    }

    /// The state vector of this step in `layout`.
    pub fn state(&self, layout: StateLayout) -> Vec<f64> {
        let p = self.position_ned;
        match layout {
            StateLayout::Pose6 => vec![p[0], p[1], p[2], self.euler[0], self.euler[1], self.yaw_unwrapped],
            StateLayout::Full => {
                let (v, q, w) = (self.velocity_ned, self.quaternion, self.body_rates);
                vec![p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3], w[0], w[1], w[2]]
            }
        }
    }
}

/// A run of consecutive grid steps of one flight, all in flight and in one split.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Flight name (`<traj>/<yaw>/<maxSpeed>`).
    pub flight: String,
    /// Which split the segment belongs to.
    pub split: Split,
    /// Grid index of the first sample within its flight's grid.
    pub first_step: usize,
    /// Samples [`Dataset::dt_s`] apart.
    pub samples: Vec<Sample>,
}

/// What was made of one flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightSummary {
    /// Flight name.
    pub name: String,
    /// Flight directory as given.
    pub dir: PathBuf,
    /// Steps on the grid (where poses and rpm overlap).
    pub grid_steps: usize,
    /// Steps with all rotors above `min_rpm`.
    pub in_flight_steps: usize,
    /// Steps per split (train, validation, test), after the gaps.
    pub split_steps: [usize; 3],
    /// Grid index ranges `[start, end)` of the three splits.
    pub split_ranges: [(usize, usize); 3],
}

/// Aligned, split samples of one or more flights.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The settings used.
    pub config: DatasetConfig,
    /// One entry per flight, in the order given.
    pub flights: Vec<FlightSummary>,
    /// All segments, grouped by flight, in time order.
    pub segments: Vec<Segment>,
    /// Grid steps per model step (1 unless [`Dataset::with_model_step`] made it coarser).
    pub model_step: usize,
}

/// Why a dataset could not be built.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The loader failed (its message names the file and, for bad rows, the line).
    #[error("cannot load the Blackbird flight at {}: {source}", .dir.display())]
    Load {
        dir: PathBuf,
        #[source]
        source: LoadError,
    },
    /// A telemetry log could not be read.
    #[error(transparent)]
    Telemetry { source: laplass_flightlog::FlightLogError },
    /// The flight has no controller targets, the position-target model's control input.
    #[error("flight {flight} ({}) has no position targets: a model with --control position-target learns the vehicle under its own position controller, from the targets it tracked (POSITION_TARGET_LOCAL_NED, which laplass-gcs identify requests); fly an identification flight with laplass-gcs identify, or train with --control rotor-speeds", .dir.display())]
    NoTargets { flight: String, dir: PathBuf },
    /// The flight has no rotor-rpm stream, hence no control input.
    #[error("flight {flight} ({}) has no rotor rpm ({}): training needs the rotor speeds as the control input, and only the clover flight (clover/yawForward/maxSpeed5p0) in shared/blackbird has them; pass that flight (the egg and picasso flights have poses only)", .dir.display(), blackbird::RPM_FILE)]
    NoRpm { flight: String, dir: PathBuf },
    /// Poses and rpm do not overlap enough to make a grid, or too little of it is in flight.
    #[error("flight {flight} ({}): {reason}", .dir.display())]
    TooShort { flight: String, dir: PathBuf, reason: String },
    /// No flight was given.
    #[error("no flight given: pass at least one Blackbird flight directory (for example shared/blackbird/clover/yawForward/maxSpeed5p0)")]
    NoFlights,
    /// The configuration is unusable.
    #[error("invalid dataset settings: {message}")]
    Config { message: String },
}

/// Loads every flight in `paths` and builds the dataset. A path is a vehicle's telemetry log
/// (a MAVLink `.tlog` or a PX4 `.ulg`, read by `laplass_flightlog`) or a Blackbird flight
/// directory (or one directory above exactly one flight).
pub fn load_dataset<P: AsRef<Path>>(paths: &[P], config: &DatasetConfig) -> Result<Dataset, DatasetError> {
    let mut flights = Vec::with_capacity(paths.len());
    for path in paths {
        let path = path.as_ref();
        let telemetry = |source| DatasetError::Telemetry { source };
        let flight = match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("tlog") => laplass_flightlog::read_tlog(path).map_err(telemetry)?.0,
            Some("ulg") => laplass_flightlog::read_ulog(path).map_err(telemetry)?.0,
            _ => blackbird::load_flight(path).map_err(|source| DatasetError::Load { dir: path.to_owned(), source })?,
        };
        flights.push((path.to_owned(), flight));
    }
    Dataset::from_flights(&flights, config)
}

impl Dataset {
    /// Builds the dataset from flights already loaded, each with the directory it came from
    /// (used in messages).
    pub fn from_flights(flights: &[(PathBuf, Flight)], config: &DatasetConfig) -> Result<Dataset, DatasetError> {
        config.check()?;
        if flights.is_empty() {
            return Err(DatasetError::NoFlights);
        }
        let mut summaries = Vec::new();
        let mut segments = Vec::new();
        for (dir, flight) in flights {
            let (summary, mut segs) = build_flight(dir, flight, config)?;
            summaries.push(summary);
            segments.append(&mut segs);
        }
        Ok(Dataset { config: config.clone(), flights: summaries, segments, model_step: 1 })
    }

    /// Time between consecutive samples of a segment, in seconds: the grid step times
    /// [`Dataset::model_step`].
    pub fn dt_s(&self) -> f64 {
        self.config.dt_s() * self.model_step as f64
    }

    /// The same data seen by a model that steps `step` grid steps at a time.
    ///
    /// Why: a planner with a horizon of seconds needs a model step much longer than the 10 ms
    /// alignment grid (30 steps of 100 ms for 3 s), and the derived velocities and body rates
    /// must still come from the fine grid, where a central difference looks only one grid step
    /// ahead. Each segment is decimated into `step` segments, one per phase (samples
    /// `p, p + step, p + 2·step, ...`), so no sample is thrown away; the control of a coarse
    /// sample is the mean of the `step` fine controls it spans (each fine control is already
    /// the time average over its grid step, so this is the average over the coarse step), and
    /// a coarse sample is kept only when all of them exist. Splits are inherited, so the
    /// train / validation / test separation and the gaps between them are unchanged.
    pub fn with_model_step(&self, step: usize) -> Dataset {
        let step = step.max(1);
        let mut segments = Vec::new();
        for seg in &self.segments {
            for phase in 0..step.min(seg.samples.len()) {
                let samples: Vec<Sample> = (phase..)
                    .step_by(step)
                    .take_while(|&j| j + step <= seg.samples.len())
                    .map(|j| {
                        let span = &seg.samples[j..j + step];
                        let mut s = span[0];
                        for c in 0..4 {
                            s.rpm[c] = span.iter().map(|q| q.rpm[c]).sum::<f64>() / step as f64;
                        }
                        s.target = TargetControl::mean(span.iter().map(|q| q.target));
                        s
                    })
                    .collect();
                if samples.len() >= 2 {
                    segments.push(Segment {
                        flight: seg.flight.clone(),
                        split: seg.split,
                        first_step: seg.first_step + phase * self.model_step,
                        samples,
                    });
                }
            }
        }
        Dataset {
            config: self.config.clone(),
            flights: self.flights.clone(),
            segments,
            model_step: self.model_step * step,
        }
    }

    /// The same flights, every segment taken as test data: for flights a model was not
    /// trained on, evaluated whole. Build them with `gap_steps` 0, so no step is left out.
    pub fn held_out(mut self) -> Dataset {
        for seg in &mut self.segments {
            seg.split = Split::Test;
        }
        self
    }

    /// Segments of one split.
    pub fn segments(&self, split: Split) -> impl Iterator<Item = &Segment> {
        self.segments.iter().filter(move |s| s.split == split)
    }

    /// Number of samples in one split.
    pub fn len(&self, split: Split) -> usize {
        self.segments(split).map(|s| s.samples.len()).sum()
    }

    /// All windows of `len` consecutive steps (states and controls) of one split, normalised
    /// with `norm`, in flat row-major `f32` arrays ready for a tensor library. A window never
    /// crosses a segment, hence never a split or a break in flight. `stride` is the distance
    /// between window starts (1: every window).
    pub fn windows(&self, split: Split, norm: &Normalization, len: usize, stride: usize) -> Windows {
        self.collect_windows(split, norm, len, stride, |_| None)
    }

    /// [`Dataset::windows`], each window moved by its own random [`Symmetry`] that starts it
    /// in `area` (see [`symmetry`]).
    pub fn moved_windows(
        &self,
        split: Split,
        norm: &Normalization,
        len: usize,
        stride: usize,
        rng: &mut impl rand::Rng,
        area: &Area,
    ) -> Windows {
        self.collect_windows(split, norm, len, stride, |start| Some(Symmetry::draw(rng, start, area)))
    }

    /// The horizontal extent of one split's positions.
    pub fn area(&self, split: Split) -> Option<Area> {
        Area::of(self.segments(split).flat_map(|s| &s.samples))
    }

    fn collect_windows(
        &self,
        split: Split,
        norm: &Normalization,
        len: usize,
        stride: usize,
        mut moved: impl FnMut(&Sample) -> Option<Symmetry>,
    ) -> Windows {
        let layout = norm.layout;
        let control = self.config.control;
        let (dx, du) = (layout.dim(), control.dim());
        let mut w =
            Windows { layout, len, state_dim: dx, control_dim: du, count: 0, states: Vec::new(), controls: Vec::new() };
        if len == 0 {
            return w;
        }
        let stride = stride.max(1);
        let state = |s: &Sample| norm.normalize_state(&s.state(layout));
        for seg in self.segments(split) {
            let n = seg.samples.len();
            if n < len {
                continue;
            }
            let xs: Vec<Vec<f64>> = seg.samples.iter().map(state).collect();
            let input = |s: &Sample| norm.normalize_control(&s.control(control));
            let us: Vec<Vec<f64>> = seg.samples.iter().map(input).collect();
            for start in (0..=n - len).step_by(stride) {
                let sym = moved(&seg.samples[start]);
                for k in start..start + len {
                    let f32s = |v: Vec<f64>| v.into_iter().map(|v| v as f32);
                    match &sym {
                        None => {
                            w.states.extend(xs[k].iter().map(|&v| v as f32));
                            w.controls.extend(us[k].iter().map(|&v| v as f32));
                        }
                        Some(sym) => {
                            let s = sym.apply(&seg.samples[k]);
                            w.states.extend(f32s(state(&s)));
                            w.controls.extend(f32s(input(&s)));
                        }
                    }
                }
                w.count += 1;
            }
        }
        w
    }
}

/// The specific thrust of the rotors: acceleration without gravity [m/s²] per squared rotor
/// speed summed over the rotors [rpm²], fitted on a vehicle's own flights
/// ([`Dataset::thrust_fit`]). What a plan's rotor speeds are checked against
/// (`crate::plan::consistency`), without assuming any physical parameter of the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThrustFit {
    pub per_rpm2: f64,
    /// RMS of the fit's residual [m/s²]: drag, rotor lag and the averaging over a step.
    pub residual_rms_mps2: f64,
    /// Model steps it was fitted on.
    pub steps: usize,
}

/// Standard gravity [m/s²], along NED `+z`.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The specific thrust [m/s², NED] that takes a vehicle from velocity `v0` to `v1` in `dt`
/// seconds: the mean acceleration over the step with gravity removed. What the rotors must
/// give, both for the thrust fit and for a plan's consistency check.
pub fn specific_thrust(v0: [f64; 3], v1: [f64; 3], dt: f64) -> [f64; 3] {
    std::array::from_fn(|i| (v1[i] - v0[i]) / dt - if i == 2 { STANDARD_GRAVITY } else { 0.0 })
}

impl Dataset {
    /// The least-squares [`ThrustFit`] over every pair of consecutive train samples: the
    /// magnitude of the mean acceleration over the step with gravity removed, against
    /// the step's `Σ ω²`. `None` without such a pair.
    pub fn thrust_fit(&self) -> Option<ThrustFit> {
        let dt = self.dt_s();
        let mut pairs = Vec::new();
        for seg in self.segments(Split::Train) {
            for w in seg.samples.windows(2) {
                let f = specific_thrust(w[0].velocity_ned, w[1].velocity_ned, dt);
                let need = f.iter().map(|c| c * c).sum::<f64>().sqrt();
                pairs.push((need, w[0].rpm.as_slice().iter().map(|r| r * r).sum::<f64>()));
            }
        }
        let den: f64 = pairs.iter().map(|(_, s)| s * s).sum();
        if pairs.is_empty() || den.is_nan() || den <= 0.0 {
            return None;
        }
        let c = pairs.iter().map(|(n, s)| n * s).sum::<f64>() / den;
        let rms = (pairs.iter().map(|(n, s)| (n - c * s).powi(2)).sum::<f64>() / pairs.len() as f64).sqrt();
        Some(ThrustFit { per_rpm2: c, residual_rms_mps2: rms, steps: pairs.len() })
    }
}

/// Fixed-length windows of normalised states and controls. Window `i`, step `k`, channel `c`
/// of the states is `states[(i * len + k) * state_dim + c]`; controls likewise. The control
/// at step k acts between states k and k+1.
#[derive(Debug, Clone, PartialEq)]
pub struct Windows {
    pub layout: StateLayout,
    pub len: usize,
    pub state_dim: usize,
    pub control_dim: usize,
    pub count: usize,
    pub states: Vec<f32>,
    pub controls: Vec<f32>,
}
