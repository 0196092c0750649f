//! What the vehicle tells us: position, attitude and rotor speeds ([`VehicleState`]), the
//! telemetry rates to ask for ([`INTERVALS`]), and STATUSTEXT reassembled from its chunks
//! ([`StatusTexts`]). Pure: messages and times in, state out.

use blackbird::RotorSpeeds;
use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use serde::Serialize;

/// Message id and interval [µs] requested with MAV_CMD_SET_MESSAGE_INTERVAL: position fast
/// enough to watch a 50 Hz setpoint stream, attitude likewise, rotor speeds for the model.
///
/// And the vehicle's HEARTBEAT at 4 Hz: the link counts as lost after 3 s without one
/// ([`crate::link::LOSS_TIMEOUT_US`]). At the usual 1 Hz that is two or three heartbeats,
/// and a lossy radio link (20 % frame loss) loses two in a row once in 25 and three once in
/// 125, so a flight of a minute would see a false loss more often than not. At 4 Hz the 3 s
/// window holds 12 heartbeats, all 12 lost with probability 0.2^12 ≈ 4e-9. A vehicle that
/// refuses keeps its 1 Hz (a warning says so) and the 3 s rule stays as it is.
pub const INTERVALS: [(u32, &str, f32); 4] = [
    (0, "HEARTBEAT", 250_000.0),
    (32, "LOCAL_POSITION_NED", 20_000.0),
    (31, "ATTITUDE_QUATERNION", 20_000.0),
    (291, "ESC_STATUS", 40_000.0),
];

/// The rates of an identification flight ([`crate::identify`]): [`INTERVALS`], rotor speeds
/// at 50 Hz, the IMU (HIGHRES_IMU: body rates and specific force as measured) at 50 Hz and
/// the position target the vehicle's controller tracks (POSITION_TARGET_LOCAL_NED, on the
/// vehicle's clock: the control of a model of the vehicle under its own position controller)
/// at 50 Hz, so that the `.tlog` holds everything a model is learned from. A vehicle without
/// one of the last two refuses it; the flight goes on without it.
pub const IDENTIFICATION_INTERVALS: [(u32, &str, f32); 6] = [
    INTERVALS[0],
    INTERVALS[1],
    INTERVALS[2],
    (291, "ESC_STATUS", 20_000.0),
    (105, "HIGHRES_IMU", 20_000.0),
    (85, "POSITION_TARGET_LOCAL_NED", 20_000.0),
];

/// Telemetry older than this does not count as current [µs].
pub const STALE_US: u64 = 1_000_000;

/// The vehicle's state from its telemetry, each part with its arrival time [µs].
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VehicleState {
    /// NED position [m] and velocity [m/s] (LOCAL_POSITION_NED).
    pub position: Option<([f64; 3], [f64; 3], u64)>,
    /// Attitude quaternion w, x, y, z (ATTITUDE_QUATERNION, or ATTITUDE's Euler angles).
    pub attitude: Option<([f64; 4], u64)>,
    /// Body angular velocity [rad/s] (ATTITUDE_QUATERNION's or ATTITUDE's roll, pitch and
    /// yaw speeds).
    pub body_rates: Option<([f64; 3], u64)>,
    /// Rotor speeds [rpm] (ESC_STATUS, first four).
    pub rotor_rpm: Option<(RotorSpeeds, u64)>,
}

impl VehicleState {
    /// Takes what a telemetry message says; returns true if it was telemetry.
    pub fn update(&mut self, now_us: u64, msg: &MavMessage) -> bool {
        match msg {
            MavMessage::LOCAL_POSITION_NED(p) => {
                let f = |x: f32| x as f64;
                self.position = Some(([f(p.x), f(p.y), f(p.z)], [f(p.vx), f(p.vy), f(p.vz)], now_us));
            }
            MavMessage::ATTITUDE_QUATERNION(q) => {
                self.attitude = Some(([q.q1 as f64, q.q2 as f64, q.q3 as f64, q.q4 as f64], now_us));
                self.body_rates = Some(([q.rollspeed as f64, q.pitchspeed as f64, q.yawspeed as f64], now_us));
            }
            MavMessage::ATTITUDE(a) => {
                let q = nalgebra::UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64);
                self.attitude = Some(([q.w, q.i, q.j, q.k], now_us));
                self.body_rates = Some(([a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64], now_us));
            }
            MavMessage::ESC_STATUS(e) if e.index == 0 => {
                self.rotor_rpm = Some((RotorSpeeds(std::array::from_fn(|i| e.rpm[i] as f64)), now_us));
            }
            _ => return false,
        }
        true
    }

    fn fresh<T>(now_us: u64, x: &Option<T>, t: impl Fn(&T) -> u64) -> bool {
        x.as_ref().is_some_and(|v| now_us.saturating_sub(t(v)) <= STALE_US)
    }

    /// What is still missing at `now_us` (empty: ready), rotor speeds only if `need_rpm`.
    pub fn missing(&self, now_us: u64, need_rpm: bool) -> Vec<&'static str> {
        let mut m = Vec::new();
        if !Self::fresh(now_us, &self.position, |p| p.2) {
            m.push("position (LOCAL_POSITION_NED)");
        }
        if !Self::fresh(now_us, &self.attitude, |a| a.1) {
            m.push("attitude (ATTITUDE_QUATERNION or ATTITUDE)");
        }
        if need_rpm && !Self::fresh(now_us, &self.rotor_rpm, |r| r.1) {
            m.push("rotor speeds (ESC_STATUS)");
        }
        m
    }

    pub fn has_rpm(&self, now_us: u64) -> bool {
        Self::fresh(now_us, &self.rotor_rpm, |r| r.1)
    }

    pub fn position_ned(&self) -> Option<[f64; 3]> {
        self.position.map(|p| p.0)
    }

    pub fn speed(&self) -> Option<f64> {
        self.position.map(|p| p.1.iter().map(|v| v * v).sum::<f64>().sqrt())
    }
}

/// A STATUSTEXT, whole.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusText {
    pub t_s: f64,
    pub severity: String,
    pub text: String,
}

impl StatusText {
    /// Emergency to warning: what an operator must see.
    pub fn is_problem(&self) -> bool {
        ["EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING"].iter().any(|s| self.severity.ends_with(s))
    }
}

/// Reassembles STATUSTEXT: a text of more than 50 bytes comes in chunks with one `id` and
/// increasing `chunk_seq`, the last shorter than 50 bytes (or empty); id 0 is a single chunk.
#[derive(Debug, Default)]
pub struct StatusTexts {
    partial: Option<(u16, MavSeverity, String, u8)>,
    pub all: Vec<StatusText>,
}

fn chunk_text(s: &STATUSTEXT_DATA) -> (String, bool) {
    let bytes: Vec<u8> = s.text.iter().copied().take_while(|b| *b != 0).collect();
    let last = bytes.len() < 50;
    (String::from_utf8_lossy(&bytes).into_owned(), last)
}

impl StatusTexts {
    /// A chunk arrived; returns the text when it is complete. A chunk lost on the way ends
    /// the text early (shown with "…"), since it is not resent.
    pub fn on_chunk(&mut self, now_us: u64, s: &STATUSTEXT_DATA) -> Option<StatusText> {
        let (text, last) = chunk_text(s);
        let t_s = now_us as f64 * 1e-6;
        let done = |sev: MavSeverity, text: String| StatusText {
            t_s,
            severity: format!("{sev:?}").trim_start_matches("MAV_SEVERITY_").to_owned(),
            text,
        };
        let mut out = None;
        if s.id == 0 {
            out = Some(done(s.severity, text));
        } else {
            match self.partial.take() {
                Some((id, sev, mut acc, seq)) if id == s.id && s.chunk_seq == seq.wrapping_add(1) => {
                    acc.push_str(&text);
                    if last {
                        out = Some(done(sev, acc));
                    } else {
                        self.partial = Some((id, sev, acc, s.chunk_seq));
                    }
                }
                prev => {
                    if let Some((_, sev, acc, _)) = prev {
                        self.all.push(done(sev, acc + "…"));
                    }
                    if last && s.chunk_seq == 0 {
                        out = Some(done(s.severity, text));
                    } else {
                        self.partial = Some((s.id, s.severity, text, s.chunk_seq));
                    }
                }
            }
        }
        if let Some(t) = &out {
            self.all.push(t.clone());
        }
        out
    }

    /// The latest problem text at or after `since_s`: the reason a command was refused,
    /// which autopilots send next to the ACK.
    pub fn latest_problem_since(&self, since_s: f64) -> Option<&StatusText> {
        self.all.iter().rev().take_while(|t| t.t_s >= since_s).find(|t| t.is_problem())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{ESC_STATUS_DATA, LOCAL_POSITION_NED_DATA};

    fn chunk(id: u16, seq: u8, text: &str, sev: MavSeverity) -> STATUSTEXT_DATA {
        let mut data = [0u8; 50];
        data[..text.len()].copy_from_slice(text.as_bytes());
        STATUSTEXT_DATA { severity: sev, text: data.into(), id, chunk_seq: seq }
    }

    #[test]
    fn readiness_needs_fresh_position_and_attitude_and_rpm_when_asked() {
        let mut s = VehicleState::default();
        assert_eq!(s.missing(0, true).len(), 3);
        s.update(
            10,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x: 1.0, vx: 3.0, vy: 4.0, ..Default::default() }),
        );
        s.update(10, &MavMessage::ATTITUDE(Default::default()));
        assert_eq!(s.missing(20, false), Vec::<&str>::new());
        assert_eq!(s.missing(20, true), vec!["rotor speeds (ESC_STATUS)"]);
        assert_eq!(s.attitude.unwrap().0, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(s.speed(), Some(5.0));
        s.update(
            30,
            &MavMessage::ESC_STATUS(ESC_STATUS_DATA { rpm: [10_000, 10_100, 9_900, 10_050], ..Default::default() }),
        );
        assert!(s.missing(40, true).is_empty() && s.has_rpm(40));
        assert_eq!(s.missing(10 + STALE_US + 1, false).len(), 2, "stale telemetry is missing");
    }

    #[test]
    fn chunked_statustext_is_reassembled_and_reasons_found() {
        let mut st = StatusTexts::default();
        let w = MavSeverity::MAV_SEVERITY_WARNING;
        let a = "x".repeat(50);
        assert_eq!(st.on_chunk(0, &chunk(7, 0, &a, w)), None);
        let whole = st.on_chunk(1, &chunk(7, 1, "tail", w)).unwrap();
        assert_eq!(whole.text, format!("{a}tail"));
        assert_eq!(whole.severity, "WARNING");
        let info =
            st.on_chunk(2_000_000, &chunk(0, 0, "Armed by ground station", MavSeverity::MAV_SEVERITY_INFO)).unwrap();
        assert!(!info.is_problem());
        st.on_chunk(3_000_000, &chunk(0, 0, "Arming denied: battery", MavSeverity::MAV_SEVERITY_CRITICAL));
        assert_eq!(st.latest_problem_since(2.5).unwrap().text, "Arming denied: battery");
        assert!(st.latest_problem_since(3.5).is_none());
        // A lost middle chunk: the start is kept, marked as cut.
        st.on_chunk(4_000_000, &chunk(9, 0, &a, w));
        st.on_chunk(4_000_001, &chunk(9, 2, "end", w));
        assert!(st.all.iter().any(|t| t.text.ends_with('…')));
    }
}
