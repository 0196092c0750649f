//! The command protocol (mavlink.io "Command Protocol"), client side, as a pure state
//! machine: COMMAND_LONG out, COMMAND_ACK back; resent with `confirmation` incremented when
//! no ACK comes in time; MAV_RESULT_IN_PROGRESS switches to a longer wait and stops the
//! resends (the command is running); any other result ends the command.
//!
//! The protocol leaves the timeout to the implementation. [`ACK_TIMEOUT_US`] and
//! [`MAX_RESENDS`] follow the mission protocol's numbers on mavlink.io (1.5 s, 5 retries),
//! which ground stations reuse for commands. Nothing here resends a command that was
//! answered, whatever the answer: a denied arm stays denied until the operator asks again.

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult, COMMAND_ACK_DATA};
use mavlink::MavHeader;
use serde::Serialize;

pub const ACK_TIMEOUT_US: u64 = 1_500_000;
/// Resends after the first transmission.
pub const MAX_RESENDS: u8 = 5;
/// How long to wait for the next word after IN_PROGRESS.
pub const IN_PROGRESS_TIMEOUT_US: u64 = 10_000_000;

/// A command to send.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandSpec {
    pub command: MavCmd,
    pub params: [f32; 7],
    pub target_system: u8,
    pub target_component: u8,
}

impl CommandSpec {
    pub fn new(command: MavCmd, params: [f32; 7], target: (u8, u8)) -> Self {
        CommandSpec { command, params, target_system: target.0, target_component: target.1 }
    }

    /// The COMMAND_LONG that carries it; `confirmation` counts the resends.
    pub fn message(&self, confirmation: u8) -> MavMessage {
        laplass_protocol::messages::command_long(
            self.command,
            self.params,
            (self.target_system, self.target_component),
            confirmation,
        )
    }

    /// The command's name without the `MAV_CMD_` prefix.
    pub fn name(&self) -> String {
        let n = format!("{:?}", self.command);
        n.strip_prefix("MAV_CMD_").unwrap_or(&n).to_owned()
    }
}

/// How a command ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Accepted,
    /// Any final result other than ACCEPTED, with the ACK's `result_param2` (some autopilots
    /// put a reason code there).
    Refused {
        result: MavResult,
        result_param2: i32,
    },
    /// No final answer after every resend.
    NoAnswer {
        transmissions: u8,
    },
}

/// What [`CommandClient::on_ack`] and [`CommandClient::tick`] ask the caller to do.
// One per exchange step, used at once; boxing the message would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Send this (the first transmission or a resend).
    Send(MavMessage),
    /// The vehicle is working on it.
    Progress(u8),
    Done(Outcome),
}

/// One command exchange, as the report records it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandRecord {
    pub command: String,
    pub params: Vec<f32>,
    pub transmissions: u8,
    pub result: String,
    pub t_s: f64,
    pub duration_ms: f64,
}

/// One command in flight.
#[derive(Debug)]
pub struct CommandClient {
    spec: CommandSpec,
    started_us: u64,
    confirmation: u8,
    deadline_us: u64,
    in_progress: bool,
    done: Option<Outcome>,
}

impl CommandClient {
    /// Starts the exchange; returns the client and the first COMMAND_LONG to send.
    pub fn start(now_us: u64, spec: CommandSpec) -> (Self, MavMessage) {
        let msg = spec.message(0);
        (
            CommandClient {
                spec,
                started_us: now_us,
                confirmation: 0,
                deadline_us: now_us + ACK_TIMEOUT_US,
                in_progress: false,
                done: None,
            },
            msg,
        )
    }

    pub fn spec(&self) -> &CommandSpec {
        &self.spec
    }

    pub fn deadline_us(&self) -> u64 {
        self.deadline_us
    }

    pub fn transmissions(&self) -> u8 {
        self.confirmation + 1
    }

    /// A COMMAND_ACK arrived. ACKs for other commands, or addressed to someone else, or
    /// arriving after the end (duplicates from a resend), change nothing.
    pub fn on_ack(&mut self, now_us: u64, from: &MavHeader, ack: &COMMAND_ACK_DATA, us: (u8, u8)) -> Option<Step> {
        if self.done.is_some() || ack.command != self.spec.command || from.system_id as u8 != self.spec.target_system {
            return None;
        }
        // target_system 0 is what MAVLink 1 ACKs (without the extension fields) decode to.
        if ack.target_system != 0 && (ack.target_system, ack.target_component) != us {
            return None;
        }
        if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
            self.in_progress = true;
            self.deadline_us = now_us + IN_PROGRESS_TIMEOUT_US;
            return Some(Step::Progress(ack.progress));
        }
        let outcome = match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => Outcome::Accepted,
            r => Outcome::Refused { result: r, result_param2: ack.result_param2 },
        };
        self.done = Some(outcome.clone());
        Some(Step::Done(outcome))
    }

    /// The time-driven part: a resend when the ACK is late, or the end.
    pub fn tick(&mut self, now_us: u64) -> Option<Step> {
        if self.done.is_some() || now_us < self.deadline_us {
            return None;
        }
        // After IN_PROGRESS the vehicle has the command: resending would restart or update it.
        if self.in_progress || self.confirmation >= MAX_RESENDS {
            let o = Outcome::NoAnswer { transmissions: self.transmissions() };
            self.done = Some(o.clone());
            return Some(Step::Done(o));
        }
        self.confirmation += 1;
        self.deadline_us = now_us + ACK_TIMEOUT_US;
        Some(Step::Send(self.spec.message(self.confirmation)))
    }

    /// The record of a finished exchange (`None` while it runs).
    pub fn record(&self, now_us: u64) -> Option<CommandRecord> {
        let o = self.done.as_ref()?;
        Some(CommandRecord {
            command: self.spec.name(),
            params: self.spec.params.to_vec(),
            transmissions: self.transmissions(),
            result: describe(o),
            t_s: self.started_us as f64 * 1e-6,
            duration_ms: now_us.saturating_sub(self.started_us) as f64 * 1e-3,
        })
    }
}

/// "ACCEPTED", "DENIED", "no answer after 6 transmissions".
pub fn describe(o: &Outcome) -> String {
    match o {
        Outcome::Accepted => "ACCEPTED".into(),
        Outcome::Refused { result, .. } => {
            let n = format!("{result:?}");
            n.strip_prefix("MAV_RESULT_").unwrap_or(&n).to_owned()
        }
        Outcome::NoAnswer { transmissions } => format!("no answer after {transmissions} transmissions"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const V: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
    const US: (u8, u8) = (255, 190);

    fn arm() -> CommandSpec {
        CommandSpec::new(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (1, 1))
    }

    fn ack(command: MavCmd, result: MavResult) -> COMMAND_ACK_DATA {
        COMMAND_ACK_DATA { command, result, progress: 0, result_param2: 0, target_system: 255, target_component: 190 }
    }

    fn confirmation(m: &MavMessage) -> u8 {
        match m {
            MavMessage::COMMAND_LONG(c) => c.confirmation,
            _ => panic!("{m:?}"),
        }
    }

    #[test]
    fn resends_with_confirmation_incremented_then_gives_up() {
        let (mut c, first) = CommandClient::start(0, arm());
        assert_eq!(confirmation(&first), 0);
        assert_eq!(c.tick(ACK_TIMEOUT_US - 1), None);
        let mut t = ACK_TIMEOUT_US;
        for k in 1..=MAX_RESENDS {
            match c.tick(t) {
                Some(Step::Send(m)) => assert_eq!(confirmation(&m), k),
                s => panic!("{s:?}"),
            }
            t += ACK_TIMEOUT_US;
        }
        assert_eq!(c.tick(t), Some(Step::Done(Outcome::NoAnswer { transmissions: MAX_RESENDS + 1 })));
        assert_eq!(c.tick(t + ACK_TIMEOUT_US), None, "ends once");
        assert!(c.record(t).unwrap().result.contains("no answer after 6"));
    }

    #[test]
    fn denial_ends_it_and_is_never_resent() {
        let (mut c, _) = CommandClient::start(0, arm());
        // An ACK for another command, or for another ground station, is not ours.
        assert_eq!(c.on_ack(10, &V, &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED), US), None);
        let mut other = ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED);
        other.target_system = 254;
        assert_eq!(c.on_ack(10, &V, &other, US), None);
        let denied = Step::Done(Outcome::Refused { result: MavResult::MAV_RESULT_DENIED, result_param2: 0 });
        assert_eq!(
            c.on_ack(20, &V, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_DENIED), US),
            Some(denied)
        );
        // Nothing more goes out, however long we wait, and a late duplicate ACK changes nothing.
        assert_eq!(c.tick(100 * ACK_TIMEOUT_US), None);
        assert_eq!(
            c.on_ack(30, &V, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED), US),
            None
        );
        assert_eq!(c.record(30).unwrap().result, "DENIED");
    }

    #[test]
    fn in_progress_waits_longer_without_resending() {
        let (mut c, _) = CommandClient::start(0, arm());
        let mut p = ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_IN_PROGRESS);
        p.progress = 40;
        assert_eq!(c.on_ack(1_000, &V, &p, US), Some(Step::Progress(40)));
        assert_eq!(c.tick(1_000 + ACK_TIMEOUT_US), None, "no resend while it runs");
        assert_eq!(
            c.on_ack(5_000_000, &V, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED), US),
            Some(Step::Done(Outcome::Accepted))
        );
        // Without the final word the long wait ends in NoAnswer, still without a resend.
        let (mut c, _) = CommandClient::start(0, arm());
        c.on_ack(0, &V, &p, US);
        assert_eq!(c.tick(IN_PROGRESS_TIMEOUT_US), Some(Step::Done(Outcome::NoAnswer { transmissions: 1 })));
    }

    #[test]
    fn mavlink1_ack_without_target_is_accepted() {
        let (mut c, _) = CommandClient::start(0, arm());
        let mut a = ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED);
        a.target_system = 0;
        a.target_component = 0;
        assert_eq!(c.on_ack(1, &V, &a, US), Some(Step::Done(Outcome::Accepted)));
    }
}
