//! `laplass-flightlog`: a vehicle's own telemetry logs (MAVLink `.tlog`, PX4 `.ulg`) read into the [`Flight`] form that
//! LaPlaSS aligns and trains on (the form the Blackbird flights are read into), so that a
//! model can be learned from the vehicle that is flown.
//!
//! [`read_tlog`] reads a MAVLink telemetry log (`.tlog`: records of an 8-byte big-endian Unix
//! time stamp in µs and one frame, as QGroundControl, MAVProxy and `laplass-gcs` write them):
//!
//! - **Which sender**: the autopilot that sent the most LOCAL_POSITION_NED frames (a log also
//!   holds the ground station's own frames, and may hold other vehicles').
//! - **Streams**: poses from LOCAL_POSITION_NED (position, NED) with the attitude of
//!   ATTITUDE_QUATERNION (body FRD to NED, `[w, x, y, z]`) interpolated onto each position's
//!   time by slerp; rotor speeds from ESC_STATUS (`index` 0, the first four ESCs, rpm); and,
//!   where the vehicle sends them, the position targets its controller tracks from
//!   POSITION_TARGET_LOCAL_NED (position, velocity and heading in the local NED frame; a
//!   target whose mask leaves out its position, velocity or heading is not one a model of the
//!   vehicle under its position controller can take, and is skipped, counted).
//! - **Clock**: the vehicle's boot clock in each message (`time_boot_ms`, `time_usec`), not the
//!   log's reception stamps, which carry the link's jitter. [`Flight`] times are then µs since
//!   boot, which alignment uses only as differences.
//! - **Damage**: frames are put in time order, and repeats of one time stamp (duplicated or
//!   replayed frames) are dropped; non-finite values are dropped; frames this dialect does not
//!   decode are skipped. Each is counted in [`LogSummary`]. A record that does not start a
//!   MAVLink frame, or a log that ends inside one, is an error with its byte offset.
//! - **Refused**: a log without positions, attitudes or rotor speeds from the chosen vehicle,
//!   by name: a model of the rotor speeds cannot be learned without them.
//!
//! [`read_ulog`] reads a PX4 ULog (`.ulg`, through the `yule_log` crate) the same way, from
//! the topics `vehicle_local_position`, `vehicle_attitude` and `esc_status` (`esc_rpm` of the
//! first four ESCs), on the log's own clock.

use blackbird::frames::slerp;
use blackbird::log::{align_quaternion_signs, Flight, Pose, RotorRpm, Target};
use laplass_protocol::signing;
use laplass_protocol::tlog::TlogReader;
use mavlink::dialects::ardupilotmega::{MavAutopilot, MavFrame, MavMessage, PositionTargetTypemask};
use std::collections::BTreeMap;
use std::io::{BufReader, ErrorKind};
use std::path::{Path, PathBuf};

/// Attitudes further apart than this are not interpolated across: a pose needs an attitude
/// on both sides within it [µs].
pub const MAX_ATTITUDE_GAP_US: i64 = 100_000;

/// Why a log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    #[error("cannot read {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The record framing is broken (truncated or corrupt).
    #[error("{}: {what} at byte {offset}; the log is damaged there (a tlog is records of an 8-byte time stamp and one MAVLink frame)", .path.display())]
    Damaged { path: PathBuf, offset: u64, what: String },
    /// No autopilot sent positions.
    #[error("{}: no LOCAL_POSITION_NED from any autopilot in {records} records; log the vehicle's local position (laplass-gcs requests it at 50 Hz)", .path.display())]
    NoVehicle { path: PathBuf, records: u64 },
    /// The ULog parser stopped.
    #[error("{}: not a readable ULog file ({source}); `laplass train` reads PX4 .ulg logs and MAVLink .tlog logs", .path.display())]
    Ulog {
        path: PathBuf,
        #[source]
        source: yule_log::errors::ULogError,
    },
    /// A ULog without a topic that training needs.
    #[error("{}: no {topic} ({what}); training needs it: log it on the vehicle (PX4's SDLOG_PROFILE)", .path.display())]
    MissingTopic { path: PathBuf, topic: &'static str, what: &'static str },
    /// The vehicle did not send a stream that training needs.
    #[error("{}: system {system} sent no {message} ({what}); training needs it: request it from the vehicle (laplass-gcs asks for it with SET_MESSAGE_INTERVAL)", .path.display())]
    Missing { path: PathBuf, system: u32, message: &'static str, what: &'static str },
}

/// What reading a log found, for the user and the model's metadata.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LogSummary {
    pub records: u64,
    /// The vehicle's system and component ids (a `.tlog`; a ULog is one vehicle's own).
    pub vehicle: Option<(u32, u8)>,
    pub positions: usize,
    pub attitudes: usize,
    pub rotor_speeds: usize,
    /// POSITION_TARGET_LOCAL_NED frames taken as position targets.
    pub targets: usize,
    /// POSITION_TARGET_LOCAL_NED frames skipped: another frame, or position, velocity or
    /// heading masked out.
    pub targets_skipped: usize,
    /// Positions without an attitude on both sides within [`MAX_ATTITUDE_GAP_US`].
    pub poses_without_attitude: usize,
    /// Frames with a time stamp already seen for their stream, dropped.
    pub repeated: usize,
    /// Frames out of time order (put in order).
    pub out_of_order: usize,
    /// Frames with a NaN or infinite value, dropped.
    pub non_finite: usize,
    /// Frames the dialect does not decode, skipped.
    pub undecodable: u64,
}

/// One stream's samples: time [µs since boot] and value, as received.
#[derive(Debug)]
pub(crate) struct Stream<T> {
    samples: Vec<(i64, T)>,
    out_of_order: usize,
}

impl<T> Default for Stream<T> {
    fn default() -> Self {
        Stream { samples: Vec::new(), out_of_order: 0 }
    }
}

impl<T> Stream<T> {
    pub(crate) fn push(&mut self, t_us: i64, v: T) {
        if self.samples.last().is_some_and(|(last, _)| t_us < *last) {
            self.out_of_order += 1;
        }
        self.samples.push((t_us, v));
    }

    /// In time order, one sample per time stamp (the first received); returns the repeats.
    pub(crate) fn ordered(&mut self) -> usize {
        self.samples.sort_by_key(|s| s.0);
        let before = self.samples.len();
        self.samples.dedup_by_key(|s| s.0);
        before - self.samples.len()
    }
}

#[derive(Debug, Default)]
struct Sender {
    positions: Stream<[f64; 3]>,
    attitudes: Stream<[f64; 4]>,
    rpm: Stream<[f32; 4]>,
    targets: Stream<([f64; 3], [f64; 3], f64)>,
    targets_skipped: usize,
    non_finite: usize,
    autopilot: bool,
}

/// Reads a MAVLink telemetry log (see the crate documentation) into a [`Flight`] named after
/// the file.
pub fn read_tlog(path: &Path) -> Result<(Flight, LogSummary), FlightLogError> {
    let io = |source| FlightLogError::Io { path: path.to_owned(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    if !file.metadata().map_err(io)?.is_file() {
        return Err(io(std::io::Error::new(ErrorKind::InvalidInput, "not a regular file")));
    }
    let mut reader = TlogReader::new(BufReader::new(file));
    let mut senders: BTreeMap<(u32, u8), Sender> = BTreeMap::new();
    let mut summary = LogSummary::default();
    let mut offset = 0u64;
    loop {
        let record = match reader.next_record() {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(e) if matches!(e.kind(), ErrorKind::InvalidData | ErrorKind::UnexpectedEof) => {
                let what = if e.kind() == ErrorKind::UnexpectedEof {
                    "the log ends inside a record".to_owned()
                } else {
                    e.to_string()
                };
                return Err(FlightLogError::Damaged { path: path.to_owned(), offset, what });
            }
            Err(e) => return Err(io(e)),
        };
        offset += 8 + record.frame.len() as u64;
        summary.records += 1;
        let (frames, _) = signing::split_frames(&record.frame);
        let Some(raw) = frames.first() else {
            summary.undecodable += 1;
            continue;
        };
        let Ok((header, msg)) = signing::decode(raw) else {
            summary.undecodable += 1;
            continue;
        };
        let s = senders.entry((header.system_id, header.component_id)).or_default();
        take(s, &msg);
    }
    let Some((&vehicle, _)) = senders
        .iter()
        .filter(|(_, s)| s.autopilot && !s.positions.samples.is_empty())
        .max_by_key(|(_, s)| s.positions.samples.len())
    else {
        return Err(FlightLogError::NoVehicle { path: path.to_owned(), records: summary.records });
    };
    let mut s = senders.remove(&vehicle).expect("chosen above");
    let missing = |message, what| FlightLogError::Missing { path: path.to_owned(), system: vehicle.0, message, what };
    if s.attitudes.samples.is_empty() {
        return Err(missing("ATTITUDE_QUATERNION", "the attitude"));
    }
    if s.rpm.samples.is_empty() {
        return Err(missing("ESC_STATUS", "the rotor speeds, the model's control input"));
    }
    summary.vehicle = Some(vehicle);
    summary.out_of_order =
        s.positions.out_of_order + s.attitudes.out_of_order + s.rpm.out_of_order + s.targets.out_of_order;
    summary.repeated = s.positions.ordered() + s.attitudes.ordered() + s.rpm.ordered() + s.targets.ordered();
    summary.non_finite = s.non_finite;
    summary.positions = s.positions.samples.len();
    summary.attitudes = s.attitudes.samples.len();
    summary.rotor_speeds = s.rpm.samples.len();
    summary.targets = s.targets.samples.len();
    summary.targets_skipped = s.targets_skipped;

    let mut flight = assemble(path, &s.positions.samples, &s.attitudes.samples, &s.rpm.samples, &mut summary);
    if !s.targets.samples.is_empty() {
        let targets = s.targets.samples.iter();
        flight.targets = Some(
            targets
                .map(|&(t_us, (position_ned, velocity_ned, yaw))| Target { t_us, position_ned, velocity_ned, yaw })
                .collect(),
        );
    }
    Ok((flight, summary))
}

/// The [`Flight`] of a log's streams, in time order and without repeats: poses at the
/// positions' times with the attitude interpolated onto them, named after the file.
fn assemble(
    path: &Path,
    positions: &[(i64, [f64; 3])],
    attitudes: &[(i64, [f64; 4])],
    rpm: &[(i64, [f32; 4])],
    summary: &mut LogSummary,
) -> Flight {
    let mut poses: Vec<Pose> = positions
        .iter()
        .filter_map(|&(t_us, position_ned)| {
            let q = attitude_at(attitudes, t_us)?;
            Some(Pose { t_us, position_ned, q_body_to_ned: q })
        })
        .collect();
    summary.poses_without_attitude = positions.len() - poses.len();
    align_quaternion_signs(&mut poses);
    let rpm = rpm.iter().map(|&(t_us, rpm)| RotorRpm { t_us, rpm }).collect();
    let name = path.file_stem().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    Flight { name, poses, rpm: Some(rpm), imu: None, targets: None, offset: None }
}

/// Adds a decoded message to its sender's streams.
fn take(s: &mut Sender, msg: &MavMessage) {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    match msg {
        MavMessage::HEARTBEAT(h) => s.autopilot |= h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID,
        MavMessage::LOCAL_POSITION_NED(p) => {
            let v = [p.x, p.y, p.z].map(f64::from);
            if finite(&v) {
                s.positions.push(i64::from(p.time_boot_ms) * 1000, v);
            } else {
                s.non_finite += 1;
            }
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            let q = [a.q1, a.q2, a.q3, a.q4].map(f64::from);
            let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            if finite(&q) && norm > 0.5 {
                s.attitudes.push(i64::from(a.time_boot_ms) * 1000, q.map(|c| c / norm));
            } else {
                s.non_finite += 1;
            }
        }
        MavMessage::POSITION_TARGET_LOCAL_NED(t) => {
            let needed = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
            if t.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED || t.type_mask.intersects(needed) {
                s.targets_skipped += 1;
                return;
            }
            let (p, v) = ([t.x, t.y, t.z].map(f64::from), [t.vx, t.vy, t.vz].map(f64::from));
            let yaw = f64::from(t.yaw);
            if finite(&p) && finite(&v) && yaw.is_finite() {
                s.targets.push(i64::from(t.time_boot_ms) * 1000, (p, v, yaw));
            } else {
                s.non_finite += 1;
            }
        }
        MavMessage::ESC_STATUS(e) if e.index == 0 => {
            // time_usec fits i64 for 292 000 years of uptime.
            s.rpm.push(e.time_usec as i64, e.rpm.map(|r| r as f32));
        }
        _ => {}
    }
}

/// The attitude at `t_us` by slerp between the samples around it, when both are within
/// [`MAX_ATTITUDE_GAP_US`] of each other; exact at a sample's own time.
fn attitude_at(attitudes: &[(i64, [f64; 4])], t_us: i64) -> Option<[f64; 4]> {
    let j = attitudes.partition_point(|a| a.0 < t_us);
    if attitudes.get(j).is_some_and(|a| a.0 == t_us) {
        return Some(attitudes[j].1);
    }
    let (a, b) = (attitudes.get(j.checked_sub(1)?)?, attitudes.get(j)?);
    if b.0 - a.0 > MAX_ATTITUDE_GAP_US {
        return None;
    }
    Some(slerp(a.1, b.1, (t_us - a.0) as f64 / (b.0 - a.0) as f64))
}

mod ulog;
pub use ulog::read_ulog;

#[cfg(test)]
mod tests;
