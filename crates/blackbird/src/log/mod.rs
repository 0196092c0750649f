//! Reader and writer for flights in the MIT Blackbird UAV dataset's official file layout.
//!
//! A flight lives in `<traj>/<yaw>/maxSpeed<X>p<Y>/` (for example
//! `clover/yawForward/maxSpeed5p0/`) and holds:
//!
//! | file | content | required |
//! |---|---|---|
//! | `groundTruthPoses.csv` | mocap poses: `t_us, px, py, pz, qw, qx, qy, qz`, no header, LF | yes |
//! | `csv/blackbird_slash_rotor_rpm.csv` | rotor speeds, ROS-bag CSV (21-field header, 17-field rows), CRLF | no |
//! | `csv/blackbird_slash_imu.csv` | raw IMU, ROS-bag CSV (23 fields), IMU frame, CRLF | no |
//! | `flightNormalizationOffset.csv` | one `x,y,z` row, LF | no |
//!
//! Positions are metres in the mocap NED frame; quaternions are `[w, x, y, z]`, the attitude of
//! the body FRD frame relative to NED (they rotate body vectors into NED). The IMU frame is the
//! body frame turned +90 deg about z ([`imu_to_body`]). `shared/blackbird/README.md` describes the
//! formats and their quirks in full.
//!
//! The fake vehicle replays flights read here, and the learned-dynamics training in `laplass`
//! learns from them. [`load_flight`] reads a flight (its CSV readers are in `read.rs`),
//! [`write_flight`] writes one byte-compatibly with the official formats (`write.rs`; the
//! synthetic-flight generator uses it so that machines without the real fixtures get a flight
//! in the same layout).

use crate::frames::{imu_to_body, quat_conj, quat_mul};
use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// File name of the pose stream inside a flight directory.
pub const POSES_FILE: &str = "groundTruthPoses.csv";
/// File name of the rotor-speed stream, relative to the flight directory.
pub const RPM_FILE: &str = "csv/blackbird_slash_rotor_rpm.csv";
/// File name of the IMU stream, relative to the flight directory.
pub const IMU_FILE: &str = "csv/blackbird_slash_imu.csv";
/// File name of the normalisation offset, relative to the flight directory.
pub const OFFSET_FILE: &str = "flightNormalizationOffset.csv";

/// Header of the rotor-rpm CSV as the official `bagToCsv.py` writes it (21 fields).
pub const RPM_HEADER: &str = "rosbagTimestamp,header,seq,stamp,secs,nsecs,frame_id,sample_stamp,-,secs,nsecs,-,secs,nsecs,-,secs,nsecs,-,secs,nsecs,rpm";
/// Header of the IMU CSV as the official `bagToCsv.py` writes it (23 fields).
pub const IMU_HEADER: &str = "rosbagTimestamp,header,seq,stamp,secs,nsecs,frame_id,orientation,x,y,z,w,orientation_covariance,angular_velocity,x,y,z,angular_velocity_covariance,linear_acceleration,x,y,z,linear_acceleration_covariance";

/// Number of fields in a rotor-rpm data row: the header's four `-` names carry no value.
const RPM_ROW_FIELDS: usize = 17;
/// Number of fields in an IMU row (header and data alike).
const IMU_ROW_FIELDS: usize = 23;
/// How deep [`find_flight_dir`] searches: `<root>/<traj>/<yaw>/maxSpeedXpY` is three levels.
const SEARCH_DEPTH: usize = 4;

/// One mocap pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Unix time in microseconds.
    pub t_us: i64,
    /// Position in metres, mocap NED frame (z down).
    pub position_ned: [f64; 3],
    /// Attitude `[w, x, y, z]` of the body FRD frame relative to NED (body -> world).
    pub q_body_to_ned: [f64; 4],
}

/// One rotor-speed sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorRpm {
    /// Unix time in microseconds (the ROS header stamp).
    pub t_us: i64,
    /// Rotor speeds in rev/min, rotors 1-4 (front-left, front-right, rear-right, rear-left).
    pub rpm: [f32; 4],
}

/// One position target the vehicle's own controller tracked (MAVLink
/// POSITION_TARGET_LOCAL_NED): the control of a model of the vehicle under that controller.
/// The Blackbird logs have none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Time in microseconds, on the clock of the flight's poses.
    pub t_us: i64,
    /// Position [m], NED.
    pub position_ned: [f64; 3],
    /// Velocity feed-forward [m/s], NED.
    pub velocity_ned: [f64; 3],
    /// Heading [rad].
    pub yaw: f64,
}

/// One raw IMU sample, in the IMU frame (see [`imu_to_body`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imu {
    /// Unix time in microseconds.
    pub t_us: i64,
    /// Angular velocity [rad/s], IMU frame.
    pub gyro_imu: [f64; 3],
    /// Specific force [m/s^2], IMU frame (z points down: about -9.8 at hover).
    pub accel_imu: [f64; 3],
}

impl Imu {
    /// Angular velocity in the body FRD frame.
    pub fn gyro_body(&self) -> [f64; 3] {
        imu_to_body(self.gyro_imu)
    }
    /// Specific force in the body FRD frame.
    pub fn accel_body(&self) -> [f64; 3] {
        imu_to_body(self.accel_imu)
    }
}

/// A whole flight: the pose stream and whatever optional streams the directory has.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    /// `<traj>/<yaw>/<maxSpeed>` taken from the directory path (for example
    /// `clover/yawForward/maxSpeed5p0`), or the directory's own name when the path is shorter.
    pub name: String,
    /// Poses in time order, quaternion signs made continuous.
    pub poses: Vec<Pose>,
    /// Rotor speeds in time order, if the flight has them.
    pub rpm: Option<Vec<RotorRpm>>,
    /// Raw IMU samples in time order, if the flight has them.
    pub imu: Option<Vec<Imu>>,
    /// The controller's position targets in time order, if the log has them.
    pub targets: Option<Vec<Target>>,
    /// The official `flightNormalizationOffset.csv` value `[x, y, z]` (NED metres), if present.
    pub offset: Option<[f64; 3]>,
}

/// Why a flight could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// A file or directory could not be opened or read.
    #[error("cannot read {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// A row of a file is malformed. `line` is 1-based; `field` is the 0-based field index
    /// (the numbering the Blackbird README uses) when one field is at fault.
    #[error("{}:{line}: {}{message}", .path.display(), field_label(.field, .field_name))]
    Parse { path: PathBuf, line: u64, field: Option<usize>, field_name: &'static str, message: String },
    /// A file has a header but no data rows, or no rows at all.
    #[error("{}: no data rows; the file is empty or truncated, regenerate or re-copy it", .path.display())]
    Empty { path: PathBuf },
    /// No flight directory was found.
    #[error("no Blackbird flight under {}: expected a directory holding {POSES_FILE} (official layout <traj>/<yaw>/maxSpeedXpY/), or a directory above exactly one such flight", .dir.display())]
    NotFound { dir: PathBuf },
    /// Several flights were found where one was expected.
    #[error("{} holds {} flights ({}); pass the one to use", .dir.display(), .flights.len(), list_paths(.flights))]
    Ambiguous { dir: PathBuf, flights: Vec<PathBuf> },
}

fn field_label(field: &Option<usize>, name: &str) -> String {
    match *field {
        Some(i) if name.is_empty() => format!("field {i}: "),
        Some(i) => format!("field {i} ({name}): "),
        None => String::new(),
    }
}

fn list_paths(paths: &[PathBuf]) -> String {
    paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
}

/// Why a flight could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A file or directory could not be created or written.
    #[error("cannot write {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// A value cannot be represented in the official format (the readers would reject it).
    #[error("cannot write {}: {what} of row {index} is {value}; the official format needs finite values and non-negative, increasing timestamps", .path.display())]
    Invalid { path: PathBuf, what: &'static str, index: usize, value: String },
}

// ---------------------------------------------------------------------------------------------
// Finding and loading a flight
// ---------------------------------------------------------------------------------------------

/// Returns the flight directory for `path`: `path` itself when it holds `groundTruthPoses.csv`,
/// else the single directory below it (searched a few levels down) that does.
pub fn find_flight_dir(path: &Path) -> Result<PathBuf, LoadError> {
    let meta = std::fs::metadata(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
    if !meta.is_dir() {
        return Err(LoadError::NotFound { dir: path.to_owned() });
    }
    if path.join(POSES_FILE).is_file() {
        return Ok(path.to_owned());
    }
    let mut found = Vec::new();
    search_flights(path, SEARCH_DEPTH, &mut found)?;
    found.sort();
    match found.len() {
        0 => Err(LoadError::NotFound { dir: path.to_owned() }),
        1 => Ok(found.pop().expect("one element")),
        _ => Err(LoadError::Ambiguous { dir: path.to_owned(), flights: found }),
    }
}

/// Every flight directory at or below `path` (at most a few levels down), sorted.
pub fn list_flight_dirs(path: &Path) -> Result<Vec<PathBuf>, LoadError> {
    let mut found = Vec::new();
    if path.join(POSES_FILE).is_file() {
        found.push(path.to_owned());
    } else {
        search_flights(path, SEARCH_DEPTH, &mut found)?;
    }
    found.sort();
    Ok(found)
}

fn search_flights(dir: &Path, depth: usize, found: &mut Vec<PathBuf>) -> Result<(), LoadError> {
    if depth == 0 {
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(|source| LoadError::Io { path: dir.to_owned(), source })?;
    for entry in entries {
        let entry = entry.map_err(|source| LoadError::Io { path: dir.to_owned(), source })?;
        let p = entry.path();
        // `is_dir` follows symlinks, so a linked-in flight is found too.
        if !p.is_dir() {
            continue;
        }
        if p.join(POSES_FILE).is_file() {
            found.push(p);
        } else {
            search_flights(&p, depth - 1, found)?;
        }
    }
    Ok(())
}

/// Reads a flight: `path` is the flight directory or a directory above exactly one flight.
///
/// The pose stream is required; the rpm, IMU and offset files are read when present. Quaternion
/// signs are made continuous ([`align_quaternion_signs`]) because the official data flips
/// q <-> -q between some rows, which would break differencing and interpolation.
pub fn load_flight(path: &Path) -> Result<Flight, LoadError> {
    let dir = find_flight_dir(path)?;
    let mut poses = read_poses(&dir.join(POSES_FILE))?;
    align_quaternion_signs(&mut poses);
    let rpm_path = dir.join(RPM_FILE);
    let rpm = rpm_path.is_file().then(|| read_rotor_rpm(&rpm_path)).transpose()?;
    let imu_path = dir.join(IMU_FILE);
    let imu = imu_path.is_file().then(|| read_imu(&imu_path)).transpose()?;
    let offset_path = dir.join(OFFSET_FILE);
    let offset = offset_path.is_file().then(|| read_offset(&offset_path)).transpose()?;
    Ok(Flight { name: flight_name(&dir), poses, rpm, imu, targets: None, offset })
}

impl Flight {
    /// Same as [`load_flight`].
    pub fn load(path: &Path) -> Result<Flight, LoadError> {
        load_flight(path)
    }
}

/// `<traj>/<yaw>/<maxSpeed>` from the last three components of a flight directory.
fn flight_name(dir: &Path) -> String {
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_owned());
    let parts: Vec<String> = dir
        .components()
        .filter_map(|c| match c {
            std::path::Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
            _ => None,
        })
        .collect();
    let is_speed = parts.last().is_some_and(|s| s.starts_with("maxSpeed"));
    let take = if is_speed { 3.min(parts.len()) } else { 1.min(parts.len()) };
    parts[parts.len() - take..].join("/")
}

/// A Blackbird CSV file in memory with the offsets of its line ends, so errors can name the
/// line. (The csv crate's own line counter lags by one on CRLF files, so lines are computed
/// from byte offsets instead.) The largest official file is a few tens of MB.
mod read;
mod write;
pub use read::*;
pub use write::*;

// Quaternions and frames
// ---------------------------------------------------------------------------------------------

/// Makes the quaternion stream sign-continuous (q and -q are the same attitude): each
/// quaternion is negated where needed so that it points the same way as its predecessor.
/// Returns the number of sign flips found in the input (55 for the clover fixture, 16 for egg).
pub fn align_quaternion_signs(poses: &mut [Pose]) -> usize {
    let mut flips = 0;
    let mut negate = false;
    for i in 1..poses.len() {
        // Compare the raw values: the predecessor may already have been negated.
        let prev = if negate { poses[i - 1].q_body_to_ned.map(|c| -c) } else { poses[i - 1].q_body_to_ned };
        let dot: f64 = (0..4).map(|k| prev[k] * poses[i].q_body_to_ned[k]).sum();
        if dot < 0.0 {
            flips += 1;
            negate = !negate;
        }
        if negate {
            poses[i].q_body_to_ned = poses[i].q_body_to_ned.map(|c| -c);
        }
    }
    flips
}

// Derived quantities the replay needs
// ---------------------------------------------------------------------------------------------

/// The two neighbours used for the central difference at `i` (one-sided at the ends).
fn neighbours(n: usize, i: usize) -> (usize, usize) {
    if n < 2 {
        (i, i)
    } else if i == 0 {
        (0, 1)
    } else if i == n - 1 {
        (n - 2, n - 1)
    } else {
        (i - 1, i + 1)
    }
}

/// `diff(pose_a, pose_b, dt)` at every pose over its [`neighbours`] `a`, `b` (`dt` = `t_b - t_a`
/// [s]); zero for a single pose.
fn central_differences(poses: &[Pose], diff: impl Fn(&Pose, &Pose, f64) -> [f64; 3]) -> Vec<[f64; 3]> {
    (0..poses.len())
        .map(|i| {
            let (a, b) = neighbours(poses.len(), i);
            if a == b {
                return [0.0; 3];
            }
            let dt = (poses[b].t_us - poses[a].t_us) as f64 * 1e-6;
            diff(&poses[a], &poses[b], dt)
        })
        .collect()
}

/// NED velocity [m/s] at every pose by central differences of position (one-sided at the
/// ends; zero for a single pose). Central differences are centred on the sample time, so the
/// velocity carries no half-step lag.
pub fn velocities_ned(poses: &[Pose]) -> Vec<[f64; 3]> {
    central_differences(poses, |a, b, dt| {
        let (pa, pb) = (a.position_ned, b.position_ned);
        [(pb[0] - pa[0]) / dt, (pb[1] - pa[1]) / dt, (pb[2] - pa[2]) / dt]
    })
}

/// Body-frame angular velocity [rad/s] at every pose from central differences of attitude:
/// ω = axis·angle of `q_a* ⊗ q_b` over `t_b - t_a`. Robust to sign flips (the shorter rotation
/// is taken).
pub fn body_rates(poses: &[Pose]) -> Vec<[f64; 3]> {
    central_differences(poses, |a, b, dt| {
        let mut dq = quat_mul(quat_conj(a.q_body_to_ned), b.q_body_to_ned);
        if dq[0] < 0.0 {
            dq = dq.map(|c| -c);
        }
        let s = (dq[1] * dq[1] + dq[2] * dq[2] + dq[3] * dq[3]).sqrt();
        if s < 1e-12 {
            return [0.0; 3];
        }
        let angle = 2.0 * s.atan2(dq[0]);
        let k = angle / (s * dt);
        [dq[1] * k, dq[2] * k, dq[3] * k]
    })
}

/// Index of the last sample whose time is at or before `t_us`, given the sorted times.
fn index_at<T>(samples: &[T], t_us: i64, time: impl Fn(&T) -> i64) -> Option<usize> {
    let n = samples.partition_point(|s| time(s) <= t_us);
    n.checked_sub(1)
}

impl Flight {
    /// Time of the first pose (Unix µs).
    pub fn start_us(&self) -> i64 {
        self.poses.first().map_or(0, |p| p.t_us)
    }
    /// Time of the last pose (Unix µs).
    pub fn end_us(&self) -> i64 {
        self.poses.last().map_or(0, |p| p.t_us)
    }
    /// Span of the pose stream in µs.
    pub fn duration_us(&self) -> i64 {
        self.end_us() - self.start_us()
    }
    /// NED velocity at every pose ([`velocities_ned`]).
    pub fn velocities_ned(&self) -> Vec<[f64; 3]> {
        velocities_ned(&self.poses)
    }
    /// Body angular velocity at every pose ([`body_rates`]).
    pub fn body_rates(&self) -> Vec<[f64; 3]> {
        body_rates(&self.poses)
    }
    /// Index of the last pose at or before `t_us`.
    pub fn pose_index_at(&self, t_us: i64) -> Option<usize> {
        index_at(&self.poses, t_us, |p| p.t_us)
    }
    /// Index of the last rpm sample at or before `t_us`.
    pub fn rpm_index_at(&self, t_us: i64) -> Option<usize> {
        self.rpm.as_deref().and_then(|r| index_at(r, t_us, |s| s.t_us))
    }
    /// Index of the last IMU sample at or before `t_us`.
    pub fn imu_index_at(&self, t_us: i64) -> Option<usize> {
        self.imu.as_deref().and_then(|r| index_at(r, t_us, |s| s.t_us))
    }
    /// Rotor speeds at `t_us`, linearly interpolated between the two bracketing samples; `None`
    /// without rpm data or outside its time span.
    pub fn rpm_at(&self, t_us: i64) -> Option<[f32; 4]> {
        let rpm = self.rpm.as_deref()?;
        let i = index_at(rpm, t_us, |s| s.t_us)?;
        let a = &rpm[i];
        if a.t_us == t_us {
            return Some(a.rpm);
        }
        let b = rpm.get(i + 1)?;
        let w = (t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
        Some(std::array::from_fn(|k| (a.rpm[k] as f64 + w * (b.rpm[k] as f64 - a.rpm[k] as f64)) as f32))
    }
    /// The flight with `offset` subtracted from every position (the official normalisation);
    /// unchanged when the flight has no offset.
    pub fn normalized(&self) -> Flight {
        let mut f = self.clone();
        if let Some(o) = self.offset {
            for p in &mut f.poses {
                for (c, o) in p.position_ned.iter_mut().zip(o) {
                    *c -= o;
                }
            }
        }
        f
    }
}

// ---------------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------------

/// Writes `flight` into the flight directory `dir` (created if missing) in the official
/// formats: `groundTruthPoses.csv` always, the rpm, IMU and offset files when the flight has
/// them. To get the official layout pass `root.join(&flight.name)` with a name like
/// `clover/yawForward/maxSpeed5p0`. Poses are written as given (a flight read with
#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::*;

    #[test]
    fn python_float_formatting() {
        assert_eq!(py_repr(11580.7763671875), "11580.7763671875");
        assert_eq!(py_repr(0.0), "0.0");
        assert_eq!(py_repr(1e-5), "1e-05");
        assert_eq!(py_repr(1.5e16), "1.5e+16");
        assert_eq!(py_repr(1e15), "1000000000000000.0");
        assert_eq!(py_repr(0.0001), "0.0001");
        assert_eq!(py_repr(-2.5), "-2.5");
        assert_eq!(py2_str(-0.300667780533), "-0.300667780533");
        assert_eq!(py2_str(2.60571901177), "2.60571901177");
        assert_eq!(py2_str(0.1 + 0.2), "0.3");
        assert_eq!(py2_str(1e11), "100000000000.0");
        assert_eq!(py2_str(123456789012345.0), "1.23456789012e+14");
        assert_eq!(py2_str(0.00001234), "1.234e-05");
        assert_eq!(py2_str(-9.8), "-9.8");
    }

    #[test]
    fn euler_and_rotation_agree() {
        // 30 deg yaw: body x (forward) points 30 deg east of north.
        let h = 15f64.to_radians();
        let q = [h.cos(), 0.0, 0.0, h.sin()];
        let e = quat_to_euler(q);
        assert!((e[2] - 30f64.to_radians()).abs() < 1e-12 && e[0].abs() < 1e-12);
        let v = quat_rotate(q, [1.0, 0.0, 0.0]);
        assert!((v[0] - 30f64.to_radians().cos()).abs() < 1e-12);
        assert!((v[1] - 30f64.to_radians().sin()).abs() < 1e-12);
        let back = ned_to_body(q, v);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
    }

    fn pose(t_us: i64, x: f64, yaw: f64) -> Pose {
        Pose { t_us, position_ned: [x, 0.0, -1.0], q_body_to_ned: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()] }
    }

    #[test]
    fn derivatives_from_poses() {
        // x = 2 t^2 (so v = 4 t), yaw rate 0.5 rad/s, 100 Hz, with sign flips sprinkled in.
        let mut poses: Vec<Pose> = (0..101)
            .map(|i| {
                let t = i as f64 * 0.01;
                let mut p = pose(i * 10_000, 2.0 * t * t, 0.5 * t);
                if i % 7 == 3 {
                    p.q_body_to_ned = p.q_body_to_ned.map(|c| -c);
                }
                p
            })
            .collect();
        let flips = align_quaternion_signs(&mut poses);
        assert!(flips > 0);
        assert!(poses.iter().all(|p| p.q_body_to_ned[0] > 0.0));
        let v = velocities_ned(&poses);
        assert!((v[50][0] - 4.0 * 0.5).abs() < 1e-9, "{:?}", v[50]);
        let w = body_rates(&poses);
        for r in &w {
            assert!((r[2] - 0.5).abs() < 1e-9 && r[0].abs() < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn rpm_interpolation_and_lookup() {
        let f = Flight {
            name: "t".into(),
            poses: vec![pose(0, 0.0, 0.0)],
            rpm: Some(vec![
                RotorRpm { t_us: 100, rpm: [1000.0, 2000.0, 3000.0, 4000.0] },
                RotorRpm { t_us: 200, rpm: [2000.0, 2000.0, 1000.0, 4000.0] },
            ]),
            imu: None,
            targets: None,
            offset: None,
        };
        assert_eq!(f.rpm_at(99), None);
        assert_eq!(f.rpm_at(100), Some([1000.0, 2000.0, 3000.0, 4000.0]));
        assert_eq!(f.rpm_at(150), Some([1500.0, 2000.0, 2000.0, 4000.0]));
        assert_eq!(f.rpm_at(200), Some([2000.0, 2000.0, 1000.0, 4000.0]));
        assert_eq!(f.rpm_at(201), None);
        assert_eq!(f.rpm_index_at(199), Some(0));
        assert_eq!(f.pose_index_at(-1), None);
    }
}
