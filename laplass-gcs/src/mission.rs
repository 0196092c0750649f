//! Mission upload (mavlink.io "Mission Protocol"), ground-station side, as a pure state
//! machine: MISSION_COUNT, then one MISSION_ITEM_INT per MISSION_REQUEST_INT (or the
//! deprecated MISSION_REQUEST), until MISSION_ACK.
//!
//! Timeouts as mavlink.io gives them: 1500 ms for the answer to MISSION_COUNT and for the
//! final ACK, 250 ms for the next request after an item, at most 5 resends of the same
//! message before the upload fails.

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
};
use mavlink::MavHeader;

pub const COUNT_TIMEOUT_US: u64 = 1_500_000;
pub const ITEM_TIMEOUT_US: u64 = 250_000;
pub const MAX_RESENDS: u32 = 5;

/// How an upload ended.
#[derive(Debug, Clone, PartialEq)]
pub enum UploadResult {
    Accepted,
    /// The vehicle's MISSION_ACK with an error.
    Rejected(MavMissionResult),
    /// Nothing useful came back after every resend; `waiting_for` says what for.
    TimedOut {
        waiting_for: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Waiting {
    /// For the first request (after MISSION_COUNT).
    First,
    /// For the request after item `seq` (or the ACK after the last).
    After(u16),
}

/// One upload.
#[derive(Debug)]
pub struct MissionUpload {
    items: Vec<MISSION_ITEM_INT_DATA>,
    target: (u8, u8),
    waiting: Waiting,
    deadline_us: u64,
    resends: u32,
    /// Resends of the whole upload, for the report.
    pub total_resends: u32,
    done: Option<UploadResult>,
}

impl MissionUpload {
    /// Starts an upload of `items` (their `seq` is set here); returns the MISSION_COUNT to send.
    pub fn start(now_us: u64, mut items: Vec<MISSION_ITEM_INT_DATA>, target: (u8, u8)) -> (Self, MavMessage) {
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16;
            it.target_system = target.0;
            it.target_component = target.1;
            it.mission_type = MavMissionType::MAV_MISSION_TYPE_MISSION;
        }
        let u = MissionUpload {
            items,
            target,
            waiting: Waiting::First,
            deadline_us: now_us + COUNT_TIMEOUT_US,
            resends: 0,
            total_resends: 0,
            done: None,
        };
        let count = u.count();
        (u, count)
    }

    fn count(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.items.len() as u16,
            target_system: self.target.0,
            target_component: self.target.1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        })
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    pub fn deadline_us(&self) -> u64 {
        self.deadline_us
    }

    pub fn result(&self) -> Option<&UploadResult> {
        self.done.as_ref()
    }

    /// A message from the vehicle; returns what to send back, if anything.
    pub fn on_message(&mut self, now_us: u64, from: &MavHeader, msg: &MavMessage) -> Option<MavMessage> {
        if self.done.is_some() || from.system_id as u8 != self.target.0 {
            return None;
        }
        #[allow(deprecated)] // older autopilots ask with the float form; the answer is the same
        let (seq, mission_type) = match msg {
            MavMessage::MISSION_REQUEST_INT(r) => (r.seq, r.mission_type),
            MavMessage::MISSION_REQUEST(r) => (r.seq, r.mission_type),
            MavMessage::MISSION_ACK(a) => {
                if a.mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
                    return None;
                }
                // An ACCEPTED before every item went out would be a confused peer; only an
                // error ends the upload early.
                let last_sent = matches!(self.waiting, Waiting::After(s) if s as usize + 1 == self.items.len())
                    || self.items.is_empty();
                match a.mavtype {
                    MavMissionResult::MAV_MISSION_ACCEPTED if last_sent => self.done = Some(UploadResult::Accepted),
                    MavMissionResult::MAV_MISSION_ACCEPTED => {}
                    r => self.done = Some(UploadResult::Rejected(r)),
                }
                return None;
            }
            _ => return None,
        };
        if mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION || seq as usize >= self.items.len() {
            return None;
        }
        // A request for an earlier item again (our item was lost or a request duplicated) is
        // answered too: the vehicle decides the order.
        self.waiting = Waiting::After(seq);
        self.resends = 0;
        self.deadline_us =
            now_us + if seq as usize + 1 == self.items.len() { COUNT_TIMEOUT_US } else { ITEM_TIMEOUT_US };
        Some(MavMessage::MISSION_ITEM_INT(self.items[seq as usize].clone()))
    }

    /// The time-driven part: resend what the vehicle seems not to have got, or fail.
    pub fn tick(&mut self, now_us: u64) -> Option<MavMessage> {
        if self.done.is_some() || now_us < self.deadline_us {
            return None;
        }
        if self.resends >= MAX_RESENDS {
            let waiting_for = match self.waiting {
                Waiting::First => "the first MISSION_REQUEST_INT after MISSION_COUNT".to_owned(),
                Waiting::After(s) if s as usize + 1 == self.items.len() => "MISSION_ACK after the last item".to_owned(),
                Waiting::After(s) => format!("MISSION_REQUEST_INT for item {}", s + 1),
            };
            self.done = Some(UploadResult::TimedOut { waiting_for });
            return None;
        }
        self.resends += 1;
        self.total_resends += 1;
        Some(match self.waiting {
            Waiting::First => {
                self.deadline_us = now_us + COUNT_TIMEOUT_US;
                self.count()
            }
            Waiting::After(s) => {
                let last = s as usize + 1 == self.items.len();
                self.deadline_us = now_us + if last { COUNT_TIMEOUT_US } else { ITEM_TIMEOUT_US };
                MavMessage::MISSION_ITEM_INT(self.items[s as usize].clone())
            }
        })
    }
}

/// Waypoints in the local NED frame: MAV_FRAME_LOCAL_NED carries x and y as metres × 10⁴
/// in the integer fields (MISSION_ITEM_INT), z as metres. The first is the current item.
pub fn waypoints(points: &[[f64; 3]], acceptance_radius_m: f32) -> Vec<MISSION_ITEM_INT_DATA> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| MISSION_ITEM_INT_DATA {
            param2: acceptance_radius_m,
            x: (p[0] * 1e4).round() as i32,
            y: (p[1] * 1e4).round() as i32,
            z: p[2] as f32,
            seq: i as u16,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            current: u8::from(i == 0),
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MISSION_ACK_DATA, MISSION_REQUEST_INT_DATA};

    const V: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

    fn req(seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 255,
            target_component: 190,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    }

    fn ack(r: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: r,
            target_system: 255,
            target_component: 190,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        })
    }

    fn seq_of(m: &MavMessage) -> u16 {
        match m {
            MavMessage::MISSION_ITEM_INT(i) => i.seq,
            _ => panic!("{m:?}"),
        }
    }

    #[test]
    fn full_exchange_with_a_lost_item() {
        let items = waypoints(&[[0.0, 0.0, -1.0], [1.0, 0.5, -1.0], [1.23456, -2.0, -1.5]], 0.1);
        assert_eq!((items[2].x, items[2].y, items[0].current, items[1].current), (12_346, -20_000, 1, 0));
        let (mut u, count) = MissionUpload::start(0, items, (1, 1));
        assert!(matches!(count, MavMessage::MISSION_COUNT(c) if c.count == 3));
        assert_eq!(u.on_message(10, &V, &req(0)).map(|m| seq_of(&m)), Some(0));
        // Item 0 lost: after 250 ms it goes again.
        assert_eq!(u.tick(10 + ITEM_TIMEOUT_US - 1), None);
        assert_eq!(u.tick(10 + ITEM_TIMEOUT_US).map(|m| seq_of(&m)), Some(0));
        assert_eq!(u.on_message(300_000, &V, &req(1)).map(|m| seq_of(&m)), Some(1));
        // A duplicated request is answered again.
        assert_eq!(u.on_message(300_001, &V, &req(1)).map(|m| seq_of(&m)), Some(1));
        assert_eq!(u.on_message(310_000, &V, &req(2)).map(|m| seq_of(&m)), Some(2));
        // The last item waits 1.5 s for the ACK.
        assert_eq!(u.tick(310_000 + ITEM_TIMEOUT_US), None);
        u.on_message(400_000, &V, &ack(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(u.result(), Some(&UploadResult::Accepted));
        assert_eq!(u.total_resends, 1);
    }

    #[test]
    fn count_resent_then_timeout_names_what_was_missing() {
        let (mut u, _) = MissionUpload::start(0, waypoints(&[[0.0; 3]; 2], 0.1), (1, 1));
        let mut t = COUNT_TIMEOUT_US;
        for _ in 0..MAX_RESENDS {
            assert!(matches!(u.tick(t), Some(MavMessage::MISSION_COUNT(_))));
            t += COUNT_TIMEOUT_US;
        }
        assert_eq!(u.tick(t), None);
        assert!(
            matches!(u.result(), Some(UploadResult::TimedOut { waiting_for }) if waiting_for.contains("first MISSION_REQUEST_INT"))
        );
    }

    #[test]
    fn error_ack_and_early_accept() {
        let (mut u, _) = MissionUpload::start(0, waypoints(&[[0.0; 3]; 2], 0.1), (1, 1));
        u.on_message(1, &V, &req(0));
        // An ACCEPTED before the last item is not the end.
        u.on_message(2, &V, &ack(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(u.result(), None);
        u.on_message(3, &V, &ack(MavMissionResult::MAV_MISSION_NO_SPACE));
        assert_eq!(u.result(), Some(&UploadResult::Rejected(MavMissionResult::MAV_MISSION_NO_SPACE)));
        // Out-of-range requests and other systems are ignored.
        let (mut u, _) = MissionUpload::start(0, waypoints(&[[0.0; 3]; 2], 0.1), (1, 1));
        assert_eq!(u.on_message(1, &V, &req(7)), None);
        assert_eq!(u.on_message(1, &MavHeader { system_id: 9, ..V }, &req(0)), None);
    }
}
