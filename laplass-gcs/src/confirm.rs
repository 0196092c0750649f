//! The vehicle's answers checked against what it then reports, as pure state machines.
//!
//! A COMMAND_ACK alone is not believed: an acknowledgement is one frame, easily lost,
//! duplicated or (on an unsigned link) made up, while the vehicle's heartbeat says what it
//! is doing several times a second. So after an accepted arm or mode change
//! [`Confirmation`] waits, bounded by [`CONFIRM_TIMEOUT_US`], for a heartbeat that arrived
//! after the acknowledgement and shows the change; and in flight [`ModeGuard`] holds the
//! state the ground station put the vehicle in, so that any other state in a heartbeat is
//! the vehicle's own doing (a failsafe, a pilot, a reboot) and ends the flight.
//!
//! Times are microseconds on the session's clock; no I/O.

use crate::link::VehicleStatus;
use laplass_protocol::Mode;

/// How long an accepted command has to show in the vehicle's heartbeat: the link-loss
/// timeout, so at 4 Hz a dozen heartbeats and at the protocol's 1 Hz at least two.
pub const CONFIRM_TIMEOUT_US: u64 = crate::link::LOSS_TIMEOUT_US;

/// What the heartbeat must show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Want {
    Armed,
    Mode(Mode),
}

impl Want {
    fn met_by(self, s: &VehicleStatus) -> bool {
        match self {
            Want::Armed => s.armed,
            Want::Mode(m) => s.mode() == Some(m),
        }
    }

    fn describe(self) -> String {
        match self {
            Want::Armed => "ARMED".into(),
            Want::Mode(m) => m.name().into(),
        }
    }
}

/// Where a confirmation stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Check {
    Met,
    Waiting,
    /// The time is up: the vehicle never showed it. The text says what it shows instead.
    NotShown(String),
}

/// One accepted command waiting for the vehicle's heartbeat to show it.
#[derive(Debug, Clone)]
pub struct Confirmation {
    want: Want,
    accepted_us: u64,
    deadline_us: u64,
}

impl Confirmation {
    /// The command was acknowledged as accepted at `accepted_us`.
    pub fn new(accepted_us: u64, want: Want) -> Self {
        Confirmation { want, accepted_us, deadline_us: accepted_us + CONFIRM_TIMEOUT_US }
    }

    pub fn deadline_us(&self) -> u64 {
        self.deadline_us
    }

    /// `status` is the vehicle's last heartbeat and when it arrived. Only a heartbeat after
    /// the acknowledgement counts: one from before says nothing about the command.
    pub fn check(&self, now_us: u64, status: Option<(VehicleStatus, u64)>) -> Check {
        let fresh = status.filter(|(_, t)| *t >= self.accepted_us);
        if fresh.is_some_and(|(s, _)| self.want.met_by(&s)) {
            return Check::Met;
        }
        if now_us < self.deadline_us {
            return Check::Waiting;
        }
        let seen = match (fresh, status) {
            (Some((s, _)), _) => format!("its heartbeat still says {}", s.describe()),
            (None, Some((s, _))) => format!("no heartbeat came (the last said {})", s.describe()),
            (None, None) => "no heartbeat came at all".into(),
        };
        Check::NotShown(format!(
            "{seen} {:.0} s after the vehicle acknowledged {}",
            CONFIRM_TIMEOUT_US as f64 * 1e-6,
            self.want.describe()
        ))
    }
}

/// The vehicle changed its state on its own in flight.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Takeover {
    pub t_s: f64,
    /// What the ground station had put it in, and what it reports.
    pub expected: String,
    pub seen: String,
    pub disarmed: bool,
}

impl Takeover {
    /// The report's reason.
    pub fn reason(&self) -> String {
        let what = if self.disarmed {
            "the vehicle disarmed or restarted on its own"
        } else {
            "the vehicle changed mode on its own (a failsafe, a pilot or another ground station)"
        };
        format!(
            "{what}: at {:.2} s it reported {} instead of {}; setpoints stopped, and its own mode was left in charge (not overridden); plan not flown to the end",
            self.t_s, self.seen, self.expected
        )
    }
}

/// What the vehicle must keep reporting while the ground station flies it.
#[derive(Debug, Clone, Default)]
pub struct ModeGuard {
    expected: Option<(bool, Mode)>,
}

impl ModeGuard {
    /// From now on the vehicle must report `armed` and `mode` (the ground station has seen
    /// it do so).
    pub fn expect(&mut self, armed: bool, mode: Mode) {
        self.expected = Some((armed, mode));
    }

    /// The ground station is about to change the state itself (or the flight is over).
    pub fn release(&mut self) {
        self.expected = None;
    }

    pub fn is_watching(&self) -> bool {
        self.expected.is_some()
    }

    /// A heartbeat from the vehicle at `now_us`. Some once it differs from what is
    /// expected; the guard then stops watching.
    pub fn on_status(&mut self, now_us: u64, s: &VehicleStatus) -> Option<Takeover> {
        let (armed, mode) = self.expected?;
        if s.armed == armed && s.mode() == Some(mode) {
            return None;
        }
        self.expected = None;
        let expected = VehicleStatus { armed, custom_mode: mode.custom_mode(), system_status: s.system_status };
        Some(Takeover {
            t_s: now_us as f64 * 1e-6,
            expected: expected.describe(),
            seen: s.describe(),
            disarmed: armed && !s.armed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::MavState;

    fn status(armed: bool, mode: Mode) -> VehicleStatus {
        VehicleStatus { armed, custom_mode: mode.custom_mode(), system_status: MavState::MAV_STATE_ACTIVE }
    }

    #[test]
    fn an_ack_is_believed_only_once_a_later_heartbeat_shows_it() {
        let c = Confirmation::new(1_000_000, Want::Armed);
        // A heartbeat from before the ACK, even one that says armed, does not count.
        assert_eq!(c.check(1_100_000, Some((status(true, Mode::Offboard), 900_000))), Check::Waiting);
        assert_eq!(c.check(1_200_000, Some((status(false, Mode::Offboard), 1_150_000))), Check::Waiting);
        assert_eq!(c.check(1_300_000, Some((status(true, Mode::Offboard), 1_250_000))), Check::Met);
        // Never armed: a clear failure once the time is up, saying what the vehicle reports.
        let end = 1_000_000 + CONFIRM_TIMEOUT_US;
        assert_eq!(c.deadline_us(), end);
        assert_eq!(c.check(end - 1, Some((status(false, Mode::Offboard), end - 10))), Check::Waiting);
        let Check::NotShown(why) = c.check(end, Some((status(false, Mode::Offboard), end - 10))) else {
            panic!("not failed")
        };
        assert_eq!(why, "its heartbeat still says DISARMED OFFBOARD 3 s after the vehicle acknowledged ARMED");
        let Check::NotShown(why) = c.check(end, Some((status(false, Mode::Hold), 10))) else { panic!() };
        assert!(why.starts_with("no heartbeat came (the last said DISARMED HOLD)"), "{why}");
        assert!(matches!(c.check(end, None), Check::NotShown(w) if w.starts_with("no heartbeat came at all")));
    }

    #[test]
    fn a_mode_is_confirmed_by_the_mode_alone() {
        let c = Confirmation::new(0, Want::Mode(Mode::Offboard));
        assert_eq!(
            c.check(10, Some((status(false, Mode::Offboard), 5))),
            Check::Met,
            "disarmed in offboard is offboard"
        );
        assert_eq!(c.check(10, Some((status(true, Mode::Hold), 5))), Check::Waiting);
        let Check::NotShown(why) = c.check(CONFIRM_TIMEOUT_US, Some((status(true, Mode::Hold), 5))) else { panic!() };
        assert_eq!(why, "its heartbeat still says ARMED HOLD 3 s after the vehicle acknowledged OFFBOARD");
    }

    #[test]
    fn the_guard_ends_the_flight_on_a_mode_or_arming_change_it_did_not_command() {
        let mut g = ModeGuard::default();
        // Not watching: nothing is a takeover.
        assert_eq!(g.on_status(0, &status(false, Mode::Hold)), None);
        g.expect(true, Mode::Offboard);
        assert!(g.is_watching());
        assert_eq!(g.on_status(1_000_000, &status(true, Mode::Offboard)), None);
        // The vehicle's own failsafe: HOLD.
        let t = g.on_status(2_500_000, &status(true, Mode::Hold)).expect("a takeover");
        assert_eq!((t.expected.as_str(), t.seen.as_str(), t.disarmed), ("ARMED OFFBOARD", "ARMED HOLD", false));
        assert!(t.reason().contains("changed mode on its own") && t.reason().contains("not overridden"));
        assert!(!g.is_watching() && g.on_status(2_600_000, &status(true, Mode::Hold)).is_none(), "reported once");
        // A reboot: disarmed.
        g.expect(true, Mode::Offboard);
        let t = g.on_status(3_000_000, &status(false, Mode::Offboard)).unwrap();
        assert!(t.disarmed && t.reason().starts_with("the vehicle disarmed or restarted on its own"), "{t:?}");
        // An unknown mode is a change too.
        g.expect(true, Mode::Offboard);
        let odd = VehicleStatus { custom_mode: 0x0004_0000, ..status(true, Mode::Offboard) };
        assert_eq!(g.on_status(4_000_000, &odd).unwrap().seen, "ARMED mode 0x00040000");
        // Released before a commanded change: the change is not a takeover.
        g.expect(true, Mode::Offboard);
        g.release();
        assert_eq!(g.on_status(5_000_000, &status(true, Mode::Hold)), None);
    }
}
