//! Training data for learned dynamics: Blackbird flights aligned onto one fixed time step.
//!
//! # What it does
//!
//! [`load_dataset`] reads one or more flights with `sitl_replay::blackbird::load_flight`, puts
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
//! - **Control**: the four rotor speeds in rpm, rotors 1–4 (FL, FR, RR, RL).
//! - A flight without rotor rpm is refused ([`DatasetError::NoRpm`]) rather than zero-filled:
//!   zero rpm would teach the model that the vehicle flies with its rotors stopped.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sitl_replay::blackbird::{self, Flight, LoadError, Pose, RotorRpm};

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

/// Which state vector the models see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
pub enum StateLayout {
    /// The paper's pose: `x, y, z` [m, NED], `roll, pitch, yaw` [rad], yaw unwrapped.
    Pose6,
    /// `x, y, z` [m], `vx, vy, vz` [m/s, NED], `qw, qx, qy, qz` (body->NED), `p, q, r` [rad/s].
    Full,
}

impl StateLayout {
    /// Both layouts.
    pub const ALL: [StateLayout; 2] = [StateLayout::Pose6, StateLayout::Full];

    /// Number of channels.
    pub fn dim(self) -> usize {
        match self {
            StateLayout::Pose6 => 6,
            StateLayout::Full => 13,
        }
    }

    /// Channel names with units, in vector order.
    pub fn channel_names(self) -> &'static [&'static str] {
        match self {
            StateLayout::Pose6 => &["x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_unwrapped_rad"],
            StateLayout::Full => &[
                "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz", "p_radps", "q_radps",
                "r_radps",
            ],
        }
    }

    /// The state vector of a sample.
    pub fn state(self, s: &Sample) -> Vec<f64> {
        let p = s.position_ned;
        match self {
            StateLayout::Pose6 => vec![p[0], p[1], p[2], s.euler[0], s.euler[1], s.yaw_unwrapped],
            StateLayout::Full => {
                let (v, q, w) = (s.velocity_ned, s.quaternion, s.body_rates);
                vec![p[0], p[1], p[2], v[0], v[1], v[2], q[0], q[1], q[2], q[3], w[0], w[1], w[2]]
            }
        }
    }

    /// Position [m, NED] of a state vector of this layout.
    pub fn position(self, x: &[f64]) -> [f64; 3] {
        [x[0], x[1], x[2]]
    }

    /// Unit attitude quaternion `[w, x, y, z]` (body->NED) of a state vector of this layout.
    /// A predicted quaternion need not have unit norm; it is normalised here.
    pub fn attitude(self, x: &[f64]) -> [f64; 4] {
        match self {
            StateLayout::Pose6 => euler_to_quat([x[3], x[4], x[5]]),
            StateLayout::Full => {
                let q = [x[6], x[7], x[8], x[9]];
                let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                if n > 0.0 && n.is_finite() {
                    q.map(|c| c / n)
                } else {
                    // a diverged prediction: report it as the largest possible error, not NaN
                    [0.0, 0.0, 0.0, 0.0]
                }
            }
        }
    }

    /// Indices of the attitude quaternion channels, where the layout has them.
    pub fn quaternion_channels(self) -> Option<[usize; 4]> {
        match self {
            StateLayout::Pose6 => None,
            StateLayout::Full => Some([6, 7, 8, 9]),
        }
    }

    /// Indices of the NED velocity channels, where the layout has them.
    pub fn velocity_channels(self) -> Option<[usize; 3]> {
        match self {
            StateLayout::Pose6 => None,
            StateLayout::Full => Some([3, 4, 5]),
        }
    }
}

/// Names of the control channels (rotor speeds, rotors 1–4: FL, FR, RR, RL).
pub const CONTROL_NAMES: [&str; 4] = ["rpm1_fl", "rpm2_fr", "rpm3_rr", "rpm4_rl"];
/// Number of control channels.
pub const CONTROL_DIM: usize = 4;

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
    pub rpm: [f64; 4],
}

impl Sample {
    /// The control vector (rotor speeds in rpm) of this step.
    pub fn control(&self) -> [f64; 4] {
        self.rpm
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

/// Loads every flight in `dirs` (each a flight directory, or one directory above exactly one
/// flight) and builds the dataset.
pub fn load_dataset<P: AsRef<Path>>(dirs: &[P], config: &DatasetConfig) -> Result<Dataset, DatasetError> {
    let mut flights = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let dir = dir.as_ref();
        let flight =
            blackbird::load_flight(dir).map_err(|source| DatasetError::Load { dir: dir.to_owned(), source })?;
        flights.push((dir.to_owned(), flight));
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
                        let mut s = span[0].clone();
                        for c in 0..CONTROL_DIM {
                            s.rpm[c] = span.iter().map(|q| q.rpm[c]).sum::<f64>() / step as f64;
                        }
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

    /// Segments of one split.
    pub fn segments(&self, split: Split) -> impl Iterator<Item = &Segment> {
        self.segments.iter().filter(move |s| s.split == split)
    }

    /// Number of samples in one split.
    pub fn len(&self, split: Split) -> usize {
        self.segments(split).map(|s| s.samples.len()).sum()
    }

    /// Per-channel mean and std of states and controls over the train split only.
    pub fn normalization(&self, layout: StateLayout) -> Normalization {
        let mut states = ChannelStats::new(layout.dim());
        let mut controls = ChannelStats::new(CONTROL_DIM);
        for seg in self.segments(Split::Train) {
            for s in &seg.samples {
                states.add(&layout.state(s));
                controls.add(&s.control());
            }
        }
        let (state_mean, state_std) = states.finish();
        let (control_mean, control_std) = controls.finish();
        Normalization {
            layout,
            state_channels: layout.channel_names().iter().map(|s| s.to_string()).collect(),
            state_mean,
            state_std,
            control_channels: CONTROL_NAMES.iter().map(|s| s.to_string()).collect(),
            control_mean,
            control_std,
            dt_s: self.dt_s(),
            train_samples: states.n,
        }
    }

    /// All windows of `len` consecutive steps (states and controls) of one split, normalised
    /// with `norm`, in flat row-major `f32` arrays ready for a tensor library. A window never
    /// crosses a segment, hence never a split or a break in flight. `stride` is the distance
    /// between window starts (1: every window).
    pub fn windows(&self, split: Split, norm: &Normalization, len: usize, stride: usize) -> Windows {
        let layout = norm.layout;
        let (dx, du) = (layout.dim(), CONTROL_DIM);
        let mut w =
            Windows { layout, len, state_dim: dx, control_dim: du, count: 0, states: Vec::new(), controls: Vec::new() };
        if len == 0 {
            return w;
        }
        let stride = stride.max(1);
        for seg in self.segments(split) {
            let n = seg.samples.len();
            if n < len {
                continue;
            }
            let xs: Vec<Vec<f64>> = seg.samples.iter().map(|s| norm.normalize_state(&layout.state(s))).collect();
            let us: Vec<Vec<f64>> = seg.samples.iter().map(|s| norm.normalize_control(&s.control())).collect();
            for start in (0..=n - len).step_by(stride) {
                for k in start..start + len {
                    w.states.extend(xs[k].iter().map(|&v| v as f32));
                    w.controls.extend(us[k].iter().map(|&v| v as f32));
                }
                w.count += 1;
            }
        }
        w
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

/// Per-channel normalisation `(v - mean) / std`, fitted on the train split; what a model's
/// metadata must carry to be applied to new data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub layout: StateLayout,
    pub state_channels: Vec<String>,
    pub state_mean: Vec<f64>,
    pub state_std: Vec<f64>,
    pub control_channels: Vec<String>,
    pub control_mean: Vec<f64>,
    pub control_std: Vec<f64>,
    /// Grid step the data was aligned to [s].
    pub dt_s: f64,
    /// Number of train samples the statistics come from.
    pub train_samples: usize,
}

impl Normalization {
    pub fn normalize_state(&self, x: &[f64]) -> Vec<f64> {
        scale(x, &self.state_mean, &self.state_std)
    }
    pub fn denormalize_state(&self, z: &[f64]) -> Vec<f64> {
        unscale(z, &self.state_mean, &self.state_std)
    }
    pub fn normalize_control(&self, u: &[f64]) -> Vec<f64> {
        scale(u, &self.control_mean, &self.control_std)
    }
    pub fn denormalize_control(&self, z: &[f64]) -> Vec<f64> {
        unscale(z, &self.control_mean, &self.control_std)
    }
}

fn scale(v: &[f64], mean: &[f64], std: &[f64]) -> Vec<f64> {
    v.iter().zip(mean).zip(std).map(|((v, m), s)| (v - m) / s).collect()
}

fn unscale(z: &[f64], mean: &[f64], std: &[f64]) -> Vec<f64> {
    z.iter().zip(mean).zip(std).map(|((z, m), s)| z * s + m).collect()
}

/// Running mean / variance (Welford: one pass, no cancellation on channels like Unix-time-sized
/// offsets or 10^4 rpm).
struct ChannelStats {
    n: usize,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl ChannelStats {
    fn new(dim: usize) -> Self {
        ChannelStats { n: 0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }
    fn add(&mut self, v: &[f64]) {
        self.n += 1;
        let n = self.n as f64;
        for (c, &x) in v.iter().enumerate() {
            let d = x - self.mean[c];
            self.mean[c] += d / n;
            self.m2[c] += d * (x - self.mean[c]);
        }
    }
    /// Mean and population std. A constant channel gets std 1 (it carries no information, and
    /// dividing by ~0 would blow its noise up to order 1).
    fn finish(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.n.max(1) as f64;
        let std = self
            .m2
            .iter()
            .zip(&self.mean)
            .map(|(m2, m)| {
                let s = (m2 / n).sqrt();
                if s > 1e-9 * m.abs().max(1.0) {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        (self.mean.clone(), std)
    }
}

// ---------------------------------------------------------------------------------------------
// Alignment
// ---------------------------------------------------------------------------------------------

fn build_flight(
    dir: &Path,
    flight: &Flight,
    cfg: &DatasetConfig,
) -> Result<(FlightSummary, Vec<Segment>), DatasetError> {
    let too_short =
        |reason: String| DatasetError::TooShort { flight: flight.name.clone(), dir: dir.to_owned(), reason };
    let rpm = match &flight.rpm {
        Some(r) if !r.is_empty() => r,
        _ => return Err(DatasetError::NoRpm { flight: flight.name.clone(), dir: dir.to_owned() }),
    };
    let rpm_t: Vec<i64> = rpm.iter().map(|r| r.t_us + cfg.rpm_shift_us).collect();
    let poses = &flight.poses;
    if poses.len() < 3 {
        return Err(too_short(format!("{} poses; at least 3 are needed for central differences", poses.len())));
    }

    // The grid: pose-stream start, only where rpm covers the whole step [t, t + dt].
    let t0 = poses[0].t_us;
    let t_end = poses[poses.len() - 1].t_us.min(rpm_t[rpm_t.len() - 1] - cfg.dt_us);
    let k_first = if rpm_t[0] > t0 { (rpm_t[0] - t0 + cfg.dt_us - 1) / cfg.dt_us } else { 0 };
    if t_end < t0 + k_first * cfg.dt_us {
        return Err(too_short(
            "the pose and rotor-rpm streams do not overlap in time; check that both files belong to the same flight"
                .into(),
        ));
    }
    let k_last = (t_end - t0) / cfg.dt_us;
    let n = (k_last - k_first + 1) as usize;

    // Poses on the grid, with a validity flag where the bracketing poses are close enough.
    let mut grid_poses = Vec::with_capacity(n);
    let mut valid = Vec::with_capacity(n);
    for k in 0..n {
        let t = t0 + (k_first + k as i64) * cfg.dt_us;
        let (pose, ok) = interpolate_pose(poses, t, cfg.max_pose_gap_us);
        grid_poses.push(pose);
        valid.push(ok);
    }
    // The loader already sign-aligned the source, and slerp between aligned neighbours keeps
    // the sign, so this normally changes nothing; it makes the guarantee hold here regardless.
    blackbird::align_quaternion_signs(&mut grid_poses);
    let velocities = blackbird::velocities_ned(&grid_poses);
    let rates = blackbird::body_rates(&grid_poses);

    let mut samples = Vec::with_capacity(n);
    let mut yaw_prev: Option<(f64, f64)> = None; // (wrapped, unwrapped)
    for k in 0..n {
        let p = &grid_poses[k];
        let euler = blackbird::quat_to_euler(p.q_body_to_ned);
        let yaw_unwrapped = match yaw_prev {
            None => euler[2],
            Some((w, u)) => u + wrap_pi(euler[2] - w),
        };
        yaw_prev = Some((euler[2], yaw_unwrapped));
        let rpm_avg = average_rpm(rpm, &rpm_t, p.t_us, p.t_us + cfg.dt_us);
        samples.push(Sample {
            t_us: p.t_us,
            position_ned: p.position_ned,
            velocity_ned: velocities[k],
            quaternion: p.q_body_to_ned,
            euler,
            yaw_unwrapped,
            body_rates: rates[k],
            rpm: rpm_avg,
        });
    }
    // A step is usable when its pose was interpolated within a short gap, the neighbours used
    // by the central differences were too, and every rotor is above the in-flight threshold.
    let usable: Vec<bool> = (0..n)
        .map(|k| {
            let neighbours_ok = (k == 0 || valid[k - 1]) && (k + 1 == n || valid[k + 1]);
            valid[k] && neighbours_ok && samples[k].rpm.iter().all(|&r| r > cfg.min_rpm)
        })
        .collect();
    let in_flight_steps = usable.iter().filter(|&&u| u).count();
    let (first, last) = match (usable.iter().position(|&u| u), usable.iter().rposition(|&u| u)) {
        (Some(a), Some(b)) => (a, b),
        _ => {
            return Err(too_short(format!(
                "no step has all four rotors above {} rpm; the rotors never spin up in this recording",
                cfg.min_rpm
            )))
        }
    };

    // Split the in-flight span by time, with gaps between blocks.
    let span = last + 1 - first;
    let gaps = 2 * cfg.gap_steps;
    let need = gaps + 3 * 2;
    if span < need {
        return Err(too_short(format!(
            "the in-flight span is {span} steps of {} ms; with gaps of {} steps between the splits at least {need} are needed; pass a longer flight or lower the gap",
            cfg.dt_us as f64 / 1000.0,
            cfg.gap_steps
        )));
    }
    let usable_span = (span - gaps) as f64;
    let total: f64 = cfg.fractions.iter().sum();
    let n_train = ((cfg.fractions[0] / total) * usable_span).round() as usize;
    let n_val = ((cfg.fractions[1] / total) * usable_span).round() as usize;
    let train = (first, first + n_train);
    let val = (train.1 + cfg.gap_steps, train.1 + cfg.gap_steps + n_val);
    let test = (val.1 + cfg.gap_steps, last + 1);
    let ranges = [train, val, test];

    let mut segments = Vec::new();
    let mut split_steps = [0usize; 3];
    for (i, (split, &(a, b))) in Split::ALL.iter().zip(&ranges).enumerate() {
        let mut k = a;
        while k < b {
            if !usable[k] {
                k += 1;
                continue;
            }
            let start = k;
            while k < b && usable[k] {
                k += 1;
            }
            // a single step makes no transition; nothing can be learnt or evaluated from it
            if k - start >= 2 {
                split_steps[i] += k - start;
                segments.push(Segment {
                    flight: flight.name.clone(),
                    split: *split,
                    first_step: start,
                    samples: samples[start..k].to_vec(),
                });
            }
        }
    }
    if split_steps.contains(&0) {
        return Err(too_short(format!(
            "a split is empty (train/validation/test steps {split_steps:?}); the flight is too short or too broken up for a time split"
        )));
    }
    let summary = FlightSummary {
        name: flight.name.clone(),
        dir: dir.to_owned(),
        grid_steps: n,
        in_flight_steps,
        split_steps,
        split_ranges: ranges,
    };
    Ok((summary, segments))
}

/// Pose at `t_us` by linear interpolation of position and slerp of attitude between the
/// bracketing poses; the flag is false where those are more than `max_gap_us` apart.
fn interpolate_pose(poses: &[Pose], t_us: i64, max_gap_us: i64) -> (Pose, bool) {
    let j = poses.partition_point(|p| p.t_us <= t_us);
    if j == 0 {
        return (Pose { t_us, ..poses[0] }, false);
    }
    if j == poses.len() {
        let last = poses[j - 1];
        return (Pose { t_us, ..last }, last.t_us == t_us);
    }
    let (a, b) = (&poses[j - 1], &poses[j]);
    let span = b.t_us - a.t_us;
    let s = (t_us - a.t_us) as f64 / span as f64;
    let pos = [0, 1, 2].map(|i| a.position_ned[i] + s * (b.position_ned[i] - a.position_ned[i]));
    let q = slerp(a.q_body_to_ned, b.q_body_to_ned, s);
    (Pose { t_us, position_ned: pos, q_body_to_ned: q }, span <= max_gap_us)
}

/// Spherical interpolation of unit quaternions along the shorter arc.
fn slerp(a: [f64; 4], b: [f64; 4], s: f64) -> [f64; 4] {
    let mut dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    let b = if dot < 0.0 {
        dot = -dot;
        b.map(|c| -c)
    } else {
        b
    };
    let (wa, wb) = if dot > 1.0 - 1e-10 {
        // nearly equal: the linear blend is exact to rounding and avoids 0/0
        (1.0 - s, s)
    } else {
        let th = dot.min(1.0).acos();
        let sin = th.sin();
        (((1.0 - s) * th).sin() / sin, (s * th).sin() / sin)
    };
    let q = [0, 1, 2, 3].map(|i| wa * a[i] + wb * b[i]);
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / n)
}

/// Time average over `[a, b]` of the piecewise-linear interpolant of the rpm samples (held
/// constant beyond the first and last sample; the grid keeps `[a, b]` inside the stream).
fn average_rpm(rpm: &[RotorRpm], t: &[i64], a: i64, b: i64) -> [f64; 4] {
    let value = |tq: i64| -> [f64; 4] {
        let j = t.partition_point(|&x| x <= tq);
        if j == 0 {
            return rpm[0].rpm.map(f64::from);
        }
        if j == t.len() {
            return rpm[j - 1].rpm.map(f64::from);
        }
        let (ta, tb) = (t[j - 1], t[j]);
        let s = if tb > ta { (tq - ta) as f64 / (tb - ta) as f64 } else { 0.0 };
        let (ra, rb) = (rpm[j - 1].rpm, rpm[j].rpm);
        [0, 1, 2, 3].map(|i| f64::from(ra[i]) + s * (f64::from(rb[i]) - f64::from(ra[i])))
    };
    // breakpoints: the ends and every sample strictly inside; the interpolant is linear between
    // consecutive breakpoints, so the trapezoid rule is exact
    let mut knots = vec![a];
    let lo = t.partition_point(|&x| x <= a);
    let hi = t.partition_point(|&x| x < b);
    knots.extend_from_slice(&t[lo..hi.max(lo)]);
    knots.push(b);
    let mut acc = [0.0; 4];
    let mut prev = value(knots[0]);
    for w in knots.windows(2) {
        let next = value(w[1]);
        let h = (w[1] - w[0]) as f64;
        for i in 0..4 {
            acc[i] += 0.5 * h * (prev[i] + next[i]);
        }
        prev = next;
    }
    let len = (b - a) as f64;
    acc.map(|v| v / len)
}

fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

/// Quaternion `[w, x, y, z]` of Z-Y-X Euler angles `[roll, pitch, yaw]` (inverse of
/// `sitl_replay::blackbird::quat_to_euler`).
pub fn euler_to_quat(e: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (0.5 * e[0]).sin_cos();
    let (sp, cp) = (0.5 * e[1]).sin_cos();
    let (sy, cy) = (0.5 * e[2]).sin_cos();
    [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
}

/// Angle [rad] of the rotation between two unit quaternions (sign-independent).
pub fn attitude_error_rad(a: [f64; 4], b: [f64; 4]) -> f64 {
    let dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    2.0 * dot.abs().min(1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip() {
        for &e in &[[0.1, -0.2, 0.3], [-1.0, 0.5, 3.0], [0.0, 0.0, -3.1]] {
            let back = blackbird::quat_to_euler(euler_to_quat(e));
            for i in 0..3 {
                assert!((back[i] - e[i]).abs() < 1e-12, "{e:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn rpm_average_of_linear_signal_is_its_midpoint_value() {
        // samples at irregular times of r(t) = 1000 + t/10 (t in µs): the average over any
        // interval inside is the value at its midpoint
        let ts = [0i64, 4_000, 9_500, 15_000, 21_000, 26_000];
        let rpm: Vec<RotorRpm> = ts.iter().map(|&t| RotorRpm { t_us: t, rpm: [1000.0 + t as f32 / 10.0; 4] }).collect();
        let avg = average_rpm(&rpm, &ts, 3_000, 13_000);
        assert!((avg[0] - (1000.0 + 8_000.0 / 10.0)).abs() < 1e-9, "{avg:?}");
    }

    #[test]
    fn slerp_halfway_and_wrap() {
        let a = euler_to_quat([0.0, 0.0, 0.0]);
        let b = euler_to_quat([0.0, 0.0, 1.0]);
        let m = slerp(a, b.map(|c| -c), 0.5);
        assert!((blackbird::quat_to_euler(m)[2] - 0.5).abs() < 1e-12);
        // 3π is π or -π depending on rounding; either is the same angle
        assert!((wrap_pi(3.0 * std::f64::consts::PI).abs() - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-7.0) - (-7.0 + 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
    }
}
