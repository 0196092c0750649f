//! The autopilot side of the MAVLink protocols, as a pure state machine (no sockets, no
//! clock): [`Autopilot::handle`] takes a decoded message, its header and the time, and
//! returns what to send and what to change; [`Autopilot::tick`] does the time-driven part
//! (mission retries, offboard and data-link failsafes). The runner owns the socket and the
//! vehicle (replayed log or simulator) and tells the autopilot where the vehicle is
//! ([`VehicleView`]); in `--sim` it flies [`Autopilot::guidance`].
//!
//! Behaviour follows PX4 where a ground station can tell the difference:
//! - heartbeats of a ground station (`MAV_TYPE_GCS`) are tracked; when they stop for
//!   `COM_DL_LOSS_T` (5 s) an armed vehicle does `NAV_DLL_ACT` (1 hold, 3 land);
//! - COMMAND_LONG and COMMAND_INT are answered with COMMAND_ACK ([`commands`]): arm/disarm,
//!   DO_SET_MODE with PX4 custom modes (offboard, position, hold, land), NAV_LAND,
//!   SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, GET_HOME_POSITION,
//!   REQUEST_AUTOPILOT_CAPABILITIES; anything else gets `MAV_RESULT_UNSUPPORTED`; a resent
//!   state-changing command (`confirmation > 0`) gets the first answer again and is not
//!   executed twice;
//! - the parameter protocol over [`params::ParamSet`]; the mission protocol in [`mission`];
//! - offboard ([`offboard`]): entering it needs a setpoint stream above 2 Hz (else DENIED
//!   and a STATUSTEXT saying why); when the stream stops for `COM_OF_LOSS_T` (0.5 s) the
//!   vehicle holds position;
//! - FILE_TRANSFER_PROTOCOL (MAVProxy asks for the parameter file) gets a NAK, so the ground
//!   station falls back to PARAM_REQUEST_LIST.
//!
//! Every decision is also recorded ([`AutopilotReport`]) for the JSON summary.

pub mod commands;
pub mod mission;
pub mod offboard;
pub mod params;

use blackbird::frames::yaw_of;
use blackbird::quadrotor::{PositionTarget, Setpoint};
use mavlink::dialects::ardupilotmega::{
    MavMessage, MavModeFlag, MavSeverity, MavState, MavType, FILE_TRANSFER_PROTOCOL_DATA, STATUSTEXT_DATA,
};
use mavlink::{MavHeader, Message};
use nalgebra::{UnitQuaternion, Vector3};
use offboard::{SetpointStats, SetpointStream};
use params::ParamSet;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, HashMap};

use laplass_protocol::Mode;

/// What the autopilot needs to know about the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleView {
    /// Position [m, NED].
    pub position: Vector3<f64>,
    /// Attitude, body FRD → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Standing on the ground (landed).
    pub on_ground: bool,
}

/// What the runner must do besides sending.
// Actions are short-lived and few per message; boxing the message would only add allocations.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send this message to the ground station.
    Send(MavMessage),
    /// Change the rate of a telemetry stream (SET_MESSAGE_INTERVAL): `interval_us` > 0 is the
    /// new interval in wall time, 0 restores the default, -1 stops the stream.
    SetInterval { message_id: u32, interval_us: i64 },
    /// Send the current value of a telemetry stream once (REQUEST_MESSAGE).
    SendNow { message_id: u32 },
}

/// Configuration of an [`Autopilot`].
#[derive(Debug, Clone)]
pub struct AutopilotConfig {
    pub system_id: u8,
    pub component_id: u8,
    /// Message ids of the telemetry streams (SET_MESSAGE_INTERVAL / REQUEST_MESSAGE targets).
    pub streams: BTreeSet<u32>,
    /// Top rotor speed [rpm], the scale of SET_ACTUATOR_CONTROL_TARGET.
    pub rpm_max: f64,
    /// Take SET_ACTUATOR_CONTROL_TARGET and say so in AUTOPILOT_VERSION
    /// ([`offboard::CAPABILITY_SET_ACTUATOR_TARGET`]); false: neither, as most autopilots.
    pub actuator_targets: bool,
    /// Home (where the run starts) [m, NED].
    pub home: Vector3<f64>,
    /// Armed and mode at start.
    pub armed: bool,
    pub mode: Mode,
    /// The time origin of the records [µs].
    pub t0_us: u64,
    /// Refuse every arming command with this reason (a vehicle failing its pre-arm checks),
    /// so ground stations can be tested against a denial.
    pub deny_arming: Option<String>,
    /// Answer arming with ACCEPTED and stay disarmed: what a spoofed or stale COMMAND_ACK
    /// looks like to a ground station, which must check the heartbeat.
    pub false_arm_ack: bool,
}

/// One command and what became of it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CommandRecord {
    pub t_s: f64,
    /// COMMAND_LONG or COMMAND_INT.
    pub via: String,
    pub command: String,
    pub params: Vec<f32>,
    pub from: [u8; 2],
    pub confirmation: u8,
    pub result: String,
    /// A resend answered from the first answer, not executed again.
    pub duplicate: bool,
}

/// A mode or arming change.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModeChange {
    pub t_s: f64,
    pub from: String,
    pub to: String,
    pub armed: bool,
    /// `command`, `offboard_loss`, `gcs_loss`, `landed`.
    pub reason: String,
}

/// A STATUSTEXT sent.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StatusRecord {
    pub t_s: f64,
    pub severity: String,
    pub text: String,
}

/// A parameter changed by PARAM_SET.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ParamRecord {
    pub t_s: f64,
    pub name: String,
    pub value: f64,
    pub accepted: bool,
}

/// The ground station's heartbeat as seen by the vehicle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GcsRecord {
    pub system_id: u8,
    pub component_id: u8,
    pub heartbeats: u64,
    pub first_s: f64,
    pub last_s: f64,
    /// When the link was declared lost and regained [s].
    pub lost_s: Vec<f64>,
    pub regained_s: Vec<f64>,
}

/// The mission section of the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MissionReport {
    pub uploads: Vec<mission::UploadRecord>,
    /// The mission stored at exit.
    pub items: Vec<mission::ItemRecord>,
    pub downloads: u32,
    pub items_sent: u32,
    pub clears: u32,
}

/// Everything the autopilot did, for the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AutopilotReport {
    pub commands: Vec<CommandRecord>,
    pub mode_changes: Vec<ModeChange>,
    pub statustext: Vec<StatusRecord>,
    pub params_set: Vec<ParamRecord>,
    pub setpoints: SetpointStats,
    pub mission: MissionReport,
    pub gcs: Option<GcsRecord>,
    /// FILE_TRANSFER_PROTOCOL requests answered with a NAK.
    pub ftp_naks: u64,
    /// Messages addressed to another system (ignored).
    pub not_for_us: u64,
    /// Final state.
    pub armed: bool,
    pub mode: String,
}

struct Gcs {
    record: GcsRecord,
    last_us: u64,
    lost: bool,
}

/// A command per sender: (system, component, command id).
type CommandKey = (u8, u8, u32);
/// The parameters of the command answered, the answer, and when [µs].
type Answered = (Vec<f32>, mavlink::dialects::ardupilotmega::MavResult, u64);

/// The autopilot. See the module documentation.
pub struct Autopilot {
    cfg: AutopilotConfig,
    params: ParamSet,
    mission: mission::MissionServer,
    stream: SetpointStream,
    mode: Mode,
    armed: bool,
    /// Where Hold/Position hold and Land descends [m, NED] and the heading [rad].
    hold: (Vector3<f64>, f64),
    gcs: Option<Gcs>,
    /// The last answer to each state-changing command, per sender, for resends.
    answered: HashMap<CommandKey, Answered>,
    /// Whether a ground station has changed arming or mode (before that, a replay's log
    /// decides what HEARTBEAT says).
    commanded: bool,
    statustext_id: u16,
    report: AutopilotReport,
}

/// How long a state-changing command is remembered to answer its resends [µs].
const RESEND_WINDOW_US: u64 = 5_000_000;

impl Autopilot {
    pub fn new(cfg: AutopilotConfig) -> Self {
        Autopilot {
            params: ParamSet::new(cfg.system_id),
            mission: mission::MissionServer::new(cfg.system_id, cfg.component_id, cfg.t0_us),
            stream: SetpointStream::default(),
            mode: cfg.mode,
            armed: cfg.armed,
            hold: (cfg.home, 0.0),
            gcs: None,
            answered: HashMap::new(),
            commanded: false,
            statustext_id: 0,
            report: AutopilotReport::default(),
            cfg,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    /// The stored mission.
    pub fn mission(&self) -> &mission::MissionServer {
        &self.mission
    }

    /// True once a ground station changed arming or mode (or a failsafe did).
    pub fn commanded(&self) -> bool {
        self.commanded
    }

    /// Base mode, custom mode and system state for HEARTBEAT.
    pub fn heartbeat_fields(&self) -> (MavModeFlag, u32, MavState) {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let state = if self.armed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY };
        (base, self.mode.custom_mode(), state)
    }

    fn secs(&self, now_us: u64) -> f64 {
        now_us.saturating_sub(self.cfg.t0_us) as f64 * 1e-6
    }

    /// STATUSTEXT, in 50-character chunks when longer (with an id, as MAVLink 2 allows).
    fn say(&mut self, now_us: u64, severity: MavSeverity, text: &str, out: &mut Vec<Action>) {
        tracing::info!("STATUSTEXT: {text}");
        self.report.statustext.push(StatusRecord {
            t_s: self.secs(now_us),
            severity: format!("{severity:?}"),
            text: text.to_owned(),
        });
        let bytes = text.as_bytes();
        if bytes.len() <= 50 {
            out.push(Action::Send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: text.into(),
                id: 0,
                chunk_seq: 0,
            })));
            return;
        }
        self.statustext_id = self.statustext_id.wrapping_add(1).max(1);
        let mut chunks: Vec<&[u8]> = bytes.chunks(50).collect();
        // A final chunk of exactly 50 bytes has no terminator; an empty chunk ends the text.
        if chunks.last().is_some_and(|c| c.len() == 50) {
            chunks.push(&[]);
        }
        for (i, c) in chunks.iter().enumerate() {
            let mut data = [0u8; 50];
            data[..c.len()].copy_from_slice(c);
            out.push(Action::Send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: data.into(),
                id: self.statustext_id,
                chunk_seq: i as u8,
            })));
        }
    }

    fn set_mode(&mut self, now_us: u64, mode: Mode, v: &VehicleView, reason: &str) {
        if mode == self.mode {
            return;
        }
        if matches!(mode, Mode::Hold | Mode::Position | Mode::Land) {
            self.hold = (v.position, yaw_of(&v.attitude));
        }
        self.report.mode_changes.push(ModeChange {
            t_s: self.secs(now_us),
            from: self.mode.name().into(),
            to: mode.name().into(),
            armed: self.armed,
            reason: reason.into(),
        });
        self.mode = mode;
        self.commanded = true;
    }

    fn set_armed(&mut self, now_us: u64, armed: bool, v: &VehicleView, reason: &str) {
        if armed == self.armed {
            return;
        }
        self.armed = armed;
        self.commanded = true;
        if armed {
            self.hold = (v.position, yaw_of(&v.attitude));
        }
        self.report.mode_changes.push(ModeChange {
            t_s: self.secs(now_us),
            from: self.mode.name().into(),
            to: self.mode.name().into(),
            armed,
            reason: reason.into(),
        });
    }

    /// Handles one message from the ground station.
    pub fn handle(&mut self, now_us: u64, header: &MavHeader, msg: &MavMessage, v: &VehicleView) -> Vec<Action> {
        let mut out = Vec::new();
        if let Some(t) = msg.target_system_id() {
            if t != 0 && t != self.cfg.system_id {
                self.report.not_for_us += 1;
                return out;
            }
        }
        let from = (header.system_id as u8, header.component_id);
        match msg {
            MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_GCS => {
                self.on_gcs_heartbeat(now_us, from, &mut out)
            }
            MavMessage::COMMAND_LONG(_) | MavMessage::COMMAND_INT(_) => self.on_command(now_us, from, msg, v, &mut out),
            MavMessage::PARAM_REQUEST_LIST(_) => {
                out.extend(
                    (0..self.params.len()).map(|i| Action::Send(MavMessage::PARAM_VALUE(self.params.value_msg(i)))),
                );
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let i = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|&i| i < self.params.len())
                } else {
                    self.params.index_of(r.param_id.to_str().unwrap_or(""))
                };
                // PX4 stays silent on an unknown parameter; the ground station times out.
                if let Some(i) = i {
                    out.push(Action::Send(MavMessage::PARAM_VALUE(self.params.value_msg(i))));
                }
            }
            MavMessage::PARAM_SET(s) => {
                let name = s.param_id.to_str().unwrap_or("").to_owned();
                let t_s = self.secs(now_us);
                match self.params.set_from_wire(&name, s.param_value) {
                    Ok(i) => {
                        let value = self.params.iter().nth(i).map(|p| p.value).unwrap_or_default();
                        self.report.params_set.push(ParamRecord { t_s, name, value, accepted: true });
                        out.push(Action::Send(MavMessage::PARAM_VALUE(self.params.value_msg(i))));
                    }
                    Err(e) => {
                        let value = params::decode(s.param_value, s.param_type);
                        self.report.params_set.push(ParamRecord { t_s, name: name.clone(), value, accepted: false });
                        // Echo the unchanged value so the ground station sees the set failed.
                        if let Some(i) = self.params.index_of(&name) {
                            out.push(Action::Send(MavMessage::PARAM_VALUE(self.params.value_msg(i))));
                        }
                        self.say(
                            now_us,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("PARAM_SET refused: {e}"),
                            &mut out,
                        );
                    }
                }
            }
            #[allow(deprecated)] // the float forms, for older ground stations
            MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_)
            | MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_ACK(_) => {
                out.extend(self.mission.handle(now_us, from, msg).into_iter().map(Action::Send));
                self.drain_mission_notes(now_us, &mut out);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => match offboard::position_target(m) {
                Ok(mut t) => {
                    let vmax = self.params.get(params::MPC_XY_VEL_MAX);
                    if let Some(vel) = &mut t.velocity {
                        let xy = vel.xy().norm();
                        if xy > vmax {
                            let k = vmax / xy;
                            vel.x *= k;
                            vel.y *= k;
                        }
                    }
                    self.stream.push(now_us, "SET_POSITION_TARGET_LOCAL_NED", Setpoint::Position(t));
                }
                Err(e) => self.reject_setpoint(now_us, "SET_POSITION_TARGET_LOCAL_NED", &e, &mut out),
            },
            MavMessage::SET_ATTITUDE_TARGET(m) => match offboard::attitude_target(m, v.attitude) {
                Ok(t) => self.stream.push(now_us, "SET_ATTITUDE_TARGET", Setpoint::Attitude(t)),
                Err(e) => self.reject_setpoint(now_us, "SET_ATTITUDE_TARGET", &e, &mut out),
            },
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(_) if !self.cfg.actuator_targets => {
                let e = offboard::Rejected::Mask(
                    "actuator targets are not taken by this vehicle (see AUTOPILOT_VERSION)".into(),
                );
                self.reject_setpoint(now_us, "SET_ACTUATOR_CONTROL_TARGET", &e, &mut out);
            }
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(m) => {
                match offboard::rotor_feed_forward(&m.controls, self.cfg.rpm_max) {
                    Ok(ff) => self.stream.push_rotor_ff(now_us, ff),
                    Err(e) => self.reject_setpoint(now_us, "SET_ACTUATOR_CONTROL_TARGET", &e, &mut out),
                }
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(f) => {
                self.report.ftp_naks += 1;
                out.push(Action::Send(MavMessage::FILE_TRANSFER_PROTOCOL(ftp_nak(f, from))));
            }
            _ => {}
        }
        out
    }

    fn reject_setpoint(&mut self, now_us: u64, what: &str, e: &offboard::Rejected, out: &mut Vec<Action>) {
        self.stream.reject();
        // Once per kind of problem is enough: a stream of bad setpoints must not flood the link.
        let text = format!("{what} ignored: {e}");
        if !self.report.statustext.iter().any(|s| s.text == text) {
            self.say(now_us, MavSeverity::MAV_SEVERITY_WARNING, &text, out);
        }
    }

    fn on_gcs_heartbeat(&mut self, now_us: u64, from: (u8, u8), out: &mut Vec<Action>) {
        let t_s = self.secs(now_us);
        match &mut self.gcs {
            None => {
                self.gcs = Some(Gcs {
                    record: GcsRecord {
                        system_id: from.0,
                        component_id: from.1,
                        heartbeats: 1,
                        first_s: t_s,
                        last_s: t_s,
                        ..Default::default()
                    },
                    last_us: now_us,
                    lost: false,
                });
                let text = format!("Ground station {}/{} connected", from.0, from.1);
                self.say(now_us, MavSeverity::MAV_SEVERITY_INFO, &text, out);
            }
            // Only the first ground station is tracked for the failsafe (as PX4 tracks its
            // data link, not each client).
            Some(g) if (g.record.system_id, g.record.component_id) == from => {
                g.record.heartbeats += 1;
                g.record.last_s = t_s;
                g.last_us = now_us;
                if g.lost {
                    g.lost = false;
                    g.record.regained_s.push(t_s);
                    self.say(now_us, MavSeverity::MAV_SEVERITY_INFO, "Data link regained", out);
                }
            }
            Some(_) => {}
        }
    }

    fn drain_mission_notes(&mut self, now_us: u64, out: &mut Vec<Action>) {
        for (sev, text) in std::mem::take(&mut self.mission.notes) {
            self.say(now_us, sev, &text, out);
        }
    }

    /// The vehicle changes mode on its own, as a failsafe does (`--hold-after-offboard`):
    /// recorded with `reason` and said in a STATUSTEXT.
    pub fn own_mode_change(&mut self, now_us: u64, mode: Mode, v: &VehicleView, reason: &str) -> Vec<Action> {
        let mut out = Vec::new();
        if mode == self.mode {
            return out;
        }
        self.set_mode(now_us, mode, v, reason);
        self.say(
            now_us,
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("Failsafe: switching to {} ({reason})", mode.name()),
            &mut out,
        );
        out
    }

    /// The time-driven part; call it often (every few milliseconds, or at
    /// [`next_deadline`](Self::next_deadline)).
    pub fn tick(&mut self, now_us: u64, v: &VehicleView) -> Vec<Action> {
        let mut out: Vec<Action> = self.mission.tick(now_us).into_iter().map(Action::Send).collect();
        self.drain_mission_notes(now_us, &mut out);

        let loss_us = (self.params.get(params::COM_OF_LOSS_T) * 1e6) as u64;
        if self.mode == Mode::Offboard && self.stream.age_us(now_us).is_some_and(|a| a > loss_us) {
            self.set_mode(now_us, Mode::Hold, v, "offboard_loss");
            let text = format!("Offboard setpoints lost for {:.1} s: holding position", loss_us as f64 * 1e-6);
            self.say(now_us, MavSeverity::MAV_SEVERITY_WARNING, &text, &mut out);
        }

        let dl_us = (self.params.get(params::COM_DL_LOSS_T) * 1e6) as u64;
        let gcs_lost = match &mut self.gcs {
            Some(g) if !g.lost && now_us.saturating_sub(g.last_us) > dl_us => {
                g.lost = true;
                g.record.lost_s.push(now_us.saturating_sub(self.cfg.t0_us) as f64 * 1e-6);
                true
            }
            _ => false,
        };
        if gcs_lost {
            let secs = dl_us as f64 * 1e-6;
            let action = self.params.get(params::NAV_DLL_ACT) as i32;
            if !self.armed {
                self.say(
                    now_us,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Data link lost for {secs:.0} s (disarmed: no action)"),
                    &mut out,
                );
            } else {
                let (mode, what) = match action {
                    0 => (None, "no action (NAV_DLL_ACT 0)"),
                    3 => (Some(Mode::Land), "landing"),
                    2 => (Some(Mode::Hold), "holding (return is not simulated)"),
                    _ => (Some(Mode::Hold), "holding position"),
                };
                if let Some(m) = mode {
                    if v.on_ground && m == Mode::Land {
                        self.set_armed(now_us, false, v, "gcs_loss");
                    } else {
                        self.set_mode(now_us, m, v, "gcs_loss");
                    }
                }
                self.say(
                    now_us,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Data link lost for {secs:.0} s: {what}"),
                    &mut out,
                );
            }
        }

        if self.mode == Mode::Land && self.armed && v.on_ground {
            self.set_armed(now_us, false, v, "landed");
            self.say(now_us, MavSeverity::MAV_SEVERITY_INFO, "Landed: disarmed", &mut out);
        }
        out
    }

    /// The earliest time [`tick`](Self::tick) may change something [µs] (the runner may
    /// also just call it every few milliseconds).
    pub fn next_deadline(&self) -> Option<u64> {
        self.mission.next_deadline()
    }

    /// What the vehicle should fly now.
    pub fn guidance(&self, now_us: u64, v: &VehicleView) -> Setpoint {
        if !self.armed {
            return Setpoint::motors_off();
        }
        let hold = || Setpoint::Position(PositionTarget::hold(self.hold.0, self.hold.1));
        match self.mode {
            Mode::Offboard => {
                let loss_us = (self.params.get(params::COM_OF_LOSS_T) * 1e6) as u64;
                self.stream.current(now_us, loss_us).unwrap_or_else(hold)
            }
            // Armed on the ground outside offboard: stay landed (PX4 idles the motors; this
            // model has no idle spin, so the rotors stop).
            _ if v.on_ground => Setpoint::motors_off(),
            Mode::Hold | Mode::Position => hold(),
            Mode::Land => Setpoint::Position(PositionTarget {
                velocity: Some(Vector3::new(0.0, 0.0, self.params.get(params::MPC_LAND_SPEED))),
                yaw: Some(self.hold.1),
                ..Default::default()
            }),
        }
    }

    /// The report so far (setpoint statistics and mission computed now).
    pub fn report(&self) -> AutopilotReport {
        let mut r = self.report.clone();
        r.setpoints = self.stream.stats(self.cfg.t0_us);
        r.mission = MissionReport {
            uploads: self.mission.uploads.clone(),
            items: self.mission.item_records(),
            downloads: self.mission.downloads,
            items_sent: self.mission.items_sent,
            clears: self.mission.clears,
        };
        r.gcs = self.gcs.as_ref().map(|g| g.record.clone());
        r.armed = self.armed;
        r.mode = self.mode.name().into();
        r
    }
}

/// A NAK for an FTP request (opcode 129, error in data[0]): "file not found" for opens and
/// listings (so MAVProxy falls back to the parameter protocol), "unknown command" otherwise;
/// session resets are acknowledged.
fn ftp_nak(req: &FILE_TRANSFER_PROTOCOL_DATA, to: (u8, u8)) -> FILE_TRANSFER_PROTOCOL_DATA {
    const ACK: u8 = 128;
    const NAK: u8 = 129;
    const ERR_UNKNOWN_COMMAND: u8 = 7;
    const ERR_FILE_NOT_FOUND: u8 = 10;
    let p = &req.payload;
    let seq = u16::from_le_bytes([p[0], p[1]]).wrapping_add(1);
    let opcode = p[3];
    let mut payload = [0u8; 251];
    payload[0..2].copy_from_slice(&seq.to_le_bytes());
    payload[2] = p[2]; // session
    payload[5] = opcode; // req_opcode
    match opcode {
        // TerminateSession, ResetSessions: nothing to do, say done.
        1 | 2 => {
            payload[3] = ACK;
            payload[4] = 0;
        }
        // ListDirectory, OpenFileRO, CreateFile, OpenFileWO, CalcFileCRC32.
        3 | 4 | 6 | 11 | 14 => {
            payload[3] = NAK;
            payload[4] = 1;
            payload[12] = ERR_FILE_NOT_FOUND;
        }
        _ => {
            payload[3] = NAK;
            payload[4] = 1;
            payload[12] = ERR_UNKNOWN_COMMAND;
        }
    }
    FILE_TRANSFER_PROTOCOL_DATA { target_network: 0, target_system: to.0, target_component: to.1, payload }
}

#[cfg(test)]
mod tests;
