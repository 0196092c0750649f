//! COMMAND_LONG / COMMAND_INT handling: each command is executed (or refused) and answered
//! with one COMMAND_ACK; the few that ask for a message send it after the ACK.

use super::{Action, Autopilot, CommandRecord, Mode, VehicleView, RESEND_WINDOW_US};
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavProtocolCapability, MavResult, MavSeverity, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA,
    HOME_POSITION_DATA,
};
use mavlink::Message;

/// MAVLink ids of the messages a REQUEST_MESSAGE can ask the autopilot itself for.
const PARAM_VALUE_ID: u32 = 22;
const AUTOPILOT_VERSION_ID: u32 = 148;
const HOME_POSITION_ID: u32 = 242;
/// param2 of a disarm that must happen even in the air (PX4, MAVLink).
const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// A command in either encoding, reduced to what handling needs.
struct Cmd {
    via: &'static str,
    command: MavCmd,
    params: [f32; 7],
    confirmation: u8,
}

impl Autopilot {
    pub(super) fn on_command(
        &mut self,
        now_us: u64,
        from: (u8, u8),
        msg: &MavMessage,
        v: &VehicleView,
        out: &mut Vec<Action>,
    ) {
        let (target_component, cmd) = match msg {
            MavMessage::COMMAND_LONG(c) => (
                c.target_component,
                Cmd {
                    via: "COMMAND_LONG",
                    command: c.command,
                    params: [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7],
                    confirmation: c.confirmation,
                },
            ),
            MavMessage::COMMAND_INT(c) => (
                c.target_component,
                Cmd {
                    via: "COMMAND_INT",
                    command: c.command,
                    params: [c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z],
                    confirmation: 0,
                },
            ),
            _ => return,
        };
        if target_component != 0 && target_component != self.cfg.component_id {
            self.report.not_for_us += 1;
            return;
        }
        let changes_state = matches!(
            cmd.command,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_SET_MODE | MavCmd::MAV_CMD_NAV_LAND
        );
        let key = (from.0, from.1, cmd.command as u32);
        // A resend (confirmation > 0) of a command we already answered: answer the same
        // again without doing it twice (the first ACK was lost on the way back).
        if changes_state && cmd.confirmation > 0 {
            if let Some((params, result, t)) = self.answered.get(&key) {
                if params[..] == cmd.params[..] && now_us.saturating_sub(*t) < RESEND_WINDOW_US {
                    let result = *result;
                    self.record(now_us, from, &cmd, result, true);
                    out.push(ack(cmd.command, result, from));
                    return;
                }
            }
        }
        let mut after = Vec::new();
        let result = self.execute(now_us, &cmd, v, &mut after);
        if changes_state {
            self.answered.insert(key, (cmd.params.to_vec(), result, now_us));
        }
        self.record(now_us, from, &cmd, result, false);
        out.push(ack(cmd.command, result, from));
        out.extend(after);
    }

    fn record(&mut self, now_us: u64, from: (u8, u8), cmd: &Cmd, result: MavResult, duplicate: bool) {
        let t_s = self.secs(now_us);
        self.report.commands.push(CommandRecord {
            t_s,
            via: cmd.via.into(),
            command: format!("{:?}", cmd.command),
            params: cmd.params.to_vec(),
            from: [from.0, from.1],
            confirmation: cmd.confirmation,
            result: format!("{result:?}"),
            duplicate,
        });
    }

    /// Does the command; returns the ACK result. Messages to send after the ACK (and
    /// STATUSTEXT) go to `out`.
    fn execute(&mut self, now_us: u64, cmd: &Cmd, v: &VehicleView, out: &mut Vec<Action>) -> MavResult {
        let p = cmd.params;
        match cmd.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let arm = p[0] >= 0.5;
                if arm {
                    if let (false, Some(reason)) = (self.armed, self.cfg.deny_arming.clone()) {
                        self.say(now_us, MavSeverity::MAV_SEVERITY_CRITICAL, &format!("Arming denied: {reason}"), out);
                        return MavResult::MAV_RESULT_DENIED;
                    }
                    // The fault: the answer a ground station must not believe on its own.
                    if !self.armed && self.cfg.false_arm_ack {
                        return MavResult::MAV_RESULT_ACCEPTED;
                    }
                    if !self.armed {
                        self.set_armed(now_us, true, v, "command");
                        self.say(now_us, MavSeverity::MAV_SEVERITY_INFO, "Armed by ground station", out);
                    }
                    MavResult::MAV_RESULT_ACCEPTED
                } else if !self.armed {
                    MavResult::MAV_RESULT_ACCEPTED
                } else if !v.on_ground && p[1] != FORCE_DISARM_MAGIC {
                    self.say(
                        now_us,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Disarm refused: in the air. Land first, or force with param2 = 21196",
                        out,
                    );
                    MavResult::MAV_RESULT_DENIED
                } else {
                    self.set_armed(now_us, false, v, "command");
                    let text =
                        if v.on_ground { "Disarmed by ground station" } else { "Forced disarm in the air: motors off" };
                    self.say(now_us, MavSeverity::MAV_SEVERITY_WARNING, text, out);
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                // param1: base mode, which must select custom modes; param2/3: PX4 main/sub.
                if (p[0] as u32) & 1 == 0 {
                    self.say(
                        now_us,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Set mode refused: set MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and give a PX4 custom mode",
                        out,
                    );
                    return MavResult::MAV_RESULT_DENIED;
                }
                let (main, sub) = (p[1] as u8, p[2] as u8);
                let Some(mode) = Mode::from_px4(main, sub) else {
                    let text =
                        format!("Mode {main}/{sub} not supported: use OFFBOARD 6, POSCTL 3, HOLD 4/3 or LAND 4/6");
                    self.say(now_us, MavSeverity::MAV_SEVERITY_WARNING, &text, out);
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                };
                self.request_mode(now_us, mode, v, out)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.request_mode(now_us, Mode::Land, v, out),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                if !self.cfg.streams.contains(&id) {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                let interval = p[1];
                if !(interval == -1.0 || interval >= 0.0) {
                    return MavResult::MAV_RESULT_DENIED;
                }
                out.push(Action::SetInterval { message_id: id, interval_us: interval as i64 });
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                match id {
                    AUTOPILOT_VERSION_ID => out.push(Action::Send(self.autopilot_version())),
                    HOME_POSITION_ID => out.push(Action::Send(self.home_position())),
                    PARAM_VALUE_ID => {
                        let i = p[1] as usize;
                        if p[1] < 0.0 || i >= self.params.len() {
                            return MavResult::MAV_RESULT_DENIED;
                        }
                        out.push(Action::Send(MavMessage::PARAM_VALUE(self.params.value_msg(i))));
                    }
                    _ if self.cfg.streams.contains(&id) => out.push(Action::SendNow { message_id: id }),
                    _ => return MavResult::MAV_RESULT_UNSUPPORTED,
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            // Superseded by REQUEST_MESSAGE but still sent by MAVProxy and QGC.
            #[allow(deprecated)]
            MavCmd::MAV_CMD_GET_HOME_POSITION => {
                out.push(Action::Send(self.home_position()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(Action::Send(self.autopilot_version()));
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn request_mode(&mut self, now_us: u64, mode: Mode, v: &VehicleView, out: &mut Vec<Action>) -> MavResult {
        if mode == Mode::Offboard {
            let rate = self.stream.recent_rate_hz(now_us);
            let loss_us = (self.params.get(super::params::COM_OF_LOSS_T) * 1e6) as u64;
            let fresh = self.stream.age_us(now_us).is_some_and(|a| a <= loss_us);
            if !(rate > super::offboard::MIN_RATE_HZ && fresh) {
                let text = format!(
                    "Offboard denied: setpoints at {rate:.1} Hz, need > 2 Hz. Stream SET_POSITION_TARGET_LOCAL_NED or SET_ATTITUDE_TARGET first"
                );
                self.say(now_us, MavSeverity::MAV_SEVERITY_WARNING, &text, out);
                return MavResult::MAV_RESULT_DENIED;
            }
        }
        if mode != self.mode {
            self.set_mode(now_us, mode, v, "command");
            let text = format!("Mode {}", mode.name());
            self.say(now_us, MavSeverity::MAV_SEVERITY_INFO, &text, out);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn home_position(&self) -> MavMessage {
        let h = self.cfg.home;
        // No global position is known (the flights are motion-capture logs): latitude,
        // longitude and altitude are 0, the local position is the start of the run.
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: 0,
            longitude: 0,
            altitude: 0,
            x: h.x as f32,
            y: h.y as f32,
            z: h.z as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
            time_usec: 0,
        })
    }

    fn autopilot_version(&self) -> MavMessage {
        use MavProtocolCapability as C;
        // The protocol behaviour imitates PX4 1.15; version fields say so, so that ground
        // stations pick PX4's conventions (bytewise parameters, custom modes).
        let px4 = (1u32 << 24) | (15 << 16) | 255; // 1.15.0, release
        let mut custom = [0u8; 8];
        custom[..8].copy_from_slice(b"sitlrepl");
        let actuator =
            if self.cfg.actuator_targets { laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET } else { C::empty() };
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: actuator
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            uid: 0x5349_544c_0000_0000 | self.cfg.system_id as u64,
            flight_sw_version: px4,
            middleware_sw_version: px4,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: custom,
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        })
    }
}

fn ack(command: MavCmd, result: MavResult, to: (u8, u8)) -> Action {
    Action::Send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    }))
}

/// Message id of a message, for tests and the runner.
pub fn id_of(m: &MavMessage) -> u32 {
    m.message_id()
}
