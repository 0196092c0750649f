//! The vehicle side of the MAVLink mission protocol (<https://mavlink.io/en/services/mission.html>):
//! upload (MISSION_COUNT → MISSION_REQUEST_INT / MISSION_ITEM_INT pairs → MISSION_ACK),
//! download (MISSION_REQUEST_LIST → MISSION_COUNT → items → the ground station's MISSION_ACK)
//! and MISSION_CLEAR_ALL. Pure: messages and the time in, messages out.
//!
//! On a lossy link the vehicle drives the upload: it requests the lowest item it does not
//! have, resends that request when no item came within [`ITEM_TIMEOUT_US`] (250 ms), and gives
//! up with `MAV_MISSION_OPERATION_CANCELLED` after [`MAX_RETRIES`] resends of the same request.
//! Items may arrive twice (ignored) or out of order (kept, so fewer round trips are needed), and
//! a resent MISSION_COUNT, or an item arriving after the upload finished, means the other side
//! missed our last message, which is then sent again. Download is served statelessly (any
//! valid request is answered), so the ground station's own retries just work; only the
//! mission type `MISSION` holds items, fence and rally plans are empty.
//!
//! The deprecated float forms (MISSION_ITEM, MISSION_REQUEST) are still answered, since older
//! ground stations (pymavlink's waypoint loader) send them.
#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult, MavMissionType, MavSeverity, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
};
use serde::{Deserialize, Serialize};

/// How long the vehicle waits for a requested item before asking again [µs] (mavlink.io).
pub const ITEM_TIMEOUT_US: u64 = 250_000;
/// The default protocol timeout [µs] (mavlink.io): a download nobody continues for this long
/// is considered over, and a late duplicate item after a finished upload is still answered
/// with the ACK within this window (times the retries).
pub const DEFAULT_TIMEOUT_US: u64 = 1_500_000;
/// Resends of one request before the upload is abandoned (mavlink.io).
pub const MAX_RETRIES: u32 = 5;
/// Largest mission accepted (PX4's default storage holds a few hundred items).
pub const MAX_ITEMS: u16 = 1000;

/// A (system, component) pair on the other end of a transfer.
pub type Partner = (u8, u8);

/// What became of one upload, for the run summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UploadRecord {
    /// When MISSION_COUNT arrived [s since start].
    pub started_s: f64,
    /// Until the final MISSION_ACK went out [s].
    pub duration_s: f64,
    pub count: u16,
    /// MAV_MISSION_RESULT name of the final ACK.
    pub result: String,
    /// Requests sent again after a timeout.
    pub retries: u32,
    /// Items received that we already had.
    pub duplicates: u32,
    /// Items received before the one requested.
    pub out_of_order: u32,
    /// MISSION_COUNT messages received again during the upload.
    pub count_resends: u32,
}

/// One stored mission item, for the run summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ItemRecord {
    pub seq: u16,
    pub command: String,
    pub frame: String,
    pub x: i32,
    pub y: i32,
    pub z: f32,
    pub params: [f32; 4],
}

struct Upload {
    partner: Partner,
    count: u16,
    items: Vec<Option<MISSION_ITEM_INT_DATA>>,
    /// The seq last requested and when.
    requested: u16,
    last_request_us: u64,
    retries_current: u32,
    record: UploadRecord,
    started_us: u64,
}

/// The mission store and the transfer state machine.
pub struct MissionServer {
    system_id: u8,
    component_id: u8,
    items: Vec<MISSION_ITEM_INT_DATA>,
    upload: Option<Upload>,
    /// The last finished upload: partner, count, final result and when, to re-ACK late items.
    finished: Option<(Partner, u16, MavMissionResult, u64)>,
    /// Finished uploads (the summary's "mission" section).
    pub uploads: Vec<UploadRecord>,
    /// MISSION_REQUEST_LIST messages answered.
    pub downloads: u32,
    /// Items sent in answer to requests.
    pub items_sent: u32,
    /// MISSION_CLEAR_ALL received.
    pub clears: u32,
    /// Operator messages for STATUSTEXT, drained by the autopilot.
    pub notes: Vec<(MavSeverity, String)>,
    t0_us: u64,
}

impl MissionServer {
    /// An empty mission. `t0_us` is the time origin of the records.
    pub fn new(system_id: u8, component_id: u8, t0_us: u64) -> Self {
        MissionServer {
            system_id,
            component_id,
            items: Vec::new(),
            upload: None,
            finished: None,
            uploads: Vec::new(),
            downloads: 0,
            items_sent: 0,
            clears: 0,
            notes: Vec::new(),
            t0_us,
        }
    }

    /// The stored mission.
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.items
    }

    /// The stored mission as summary records.
    pub fn item_records(&self) -> Vec<ItemRecord> {
        self.items
            .iter()
            .map(|i| ItemRecord {
                seq: i.seq,
                command: format!("{:?}", i.command),
                frame: format!("{:?}", i.frame),
                x: i.x,
                y: i.y,
                z: i.z,
                params: [i.param1, i.param2, i.param3, i.param4],
            })
            .collect()
    }

    /// True while an upload is in progress.
    pub fn uploading(&self) -> bool {
        self.upload.is_some()
    }

    fn ack(&self, to: Partner, result: MavMissionResult, mission_type: MavMissionType) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: result,
            mission_type,
            opaque_id: 0,
        })
    }

    fn request(&self, to: Partner, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: to.0,
            target_component: to.1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    }

    fn secs(&self, now_us: u64) -> f64 {
        now_us.saturating_sub(self.t0_us) as f64 * 1e-6
    }

    /// Handles a mission-protocol message from `from`; other messages are ignored.
    pub fn handle(&mut self, now_us: u64, from: Partner, msg: &MavMessage) -> Vec<MavMessage> {
        match msg {
            MavMessage::MISSION_COUNT(m) => self.on_count(now_us, from, m),
            MavMessage::MISSION_ITEM_INT(m) => self.on_item(now_us, from, m.clone()),
            MavMessage::MISSION_ITEM(m) => self.on_item(now_us, from, item_from_float(m)),
            MavMessage::MISSION_REQUEST_LIST(m) => {
                self.downloads += 1;
                let count = if m.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION {
                    self.items.len() as u16
                } else {
                    0
                };
                vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: from.0,
                    target_component: from.1,
                    mission_type: m.mission_type,
                    opaque_id: 0,
                })]
            }
            MavMessage::MISSION_REQUEST_INT(m) => self.serve(from, m.seq, m.mission_type, true),
            MavMessage::MISSION_REQUEST(m) => self.serve(from, m.seq, m.mission_type, false),
            MavMessage::MISSION_CLEAR_ALL(m) => {
                self.clears += 1;
                if matches!(
                    m.mission_type,
                    MavMissionType::MAV_MISSION_TYPE_MISSION | MavMissionType::MAV_MISSION_TYPE_ALL
                ) {
                    if self.upload.take().is_some() {
                        self.notes
                            .push((MavSeverity::MAV_SEVERITY_WARNING, "Mission upload cancelled by clear".into()));
                    }
                    self.items.clear();
                }
                vec![self.ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, m.mission_type)]
            }
            // The ground station's ACK ends a download; nothing to answer.
            _ => Vec::new(),
        }
    }

    fn serve(&mut self, to: Partner, seq: u16, mission_type: MavMissionType, int: bool) -> Vec<MavMessage> {
        let Some(item) =
            (mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION).then(|| self.items.get(seq as usize)).flatten()
        else {
            return vec![self.ack(to, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, mission_type)];
        };
        let mut item = item.clone();
        item.target_system = to.0;
        item.target_component = to.1;
        self.items_sent += 1;
        if int {
            vec![MavMessage::MISSION_ITEM_INT(item)]
        } else {
            vec![MavMessage::MISSION_ITEM(item_to_float(&item))]
        }
    }

    fn on_count(&mut self, now_us: u64, from: Partner, m: &MISSION_COUNT_DATA) -> Vec<MavMessage> {
        if m.mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
            // Empty fence/rally plans are fine (QGC sends them); real ones are not simulated.
            let r = if m.count == 0 {
                MavMissionResult::MAV_MISSION_ACCEPTED
            } else {
                MavMissionResult::MAV_MISSION_UNSUPPORTED
            };
            return vec![self.ack(from, r, m.mission_type)];
        }
        if let Some(up) = &mut self.upload {
            if up.partner == from && up.count == m.count {
                // Our first request was lost: ask again for what we still need.
                up.record.count_resends += 1;
                up.last_request_us = now_us;
                let seq = up.requested;
                return vec![self.request(from, seq)];
            }
            if up.partner != from {
                self.notes.push((
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!(
                        "Mission upload from {}/{} refused: busy with {}/{}",
                        from.0, from.1, up.partner.0, up.partner.1
                    ),
                ));
                return vec![self.ack(from, MavMissionResult::MAV_MISSION_DENIED, m.mission_type)];
            }
            // Same partner, new count: it started over.
            self.upload = None;
        }
        if m.count == 0 {
            self.items.clear();
            self.finished = Some((from, 0, MavMissionResult::MAV_MISSION_ACCEPTED, now_us));
            return vec![self.ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, m.mission_type)];
        }
        if m.count > MAX_ITEMS {
            self.notes.push((
                MavSeverity::MAV_SEVERITY_ERROR,
                format!("Mission of {} items refused: at most {MAX_ITEMS}", m.count),
            ));
            return vec![self.ack(from, MavMissionResult::MAV_MISSION_NO_SPACE, m.mission_type)];
        }
        self.finished = None;
        self.upload = Some(Upload {
            partner: from,
            count: m.count,
            items: vec![None; m.count as usize],
            requested: 0,
            last_request_us: now_us,
            retries_current: 0,
            record: UploadRecord { started_s: self.secs(now_us), count: m.count, ..Default::default() },
            started_us: now_us,
        });
        vec![self.request(from, 0)]
    }

    fn on_item(&mut self, now_us: u64, from: Partner, item: MISSION_ITEM_INT_DATA) -> Vec<MavMessage> {
        if item.mission_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
            return Vec::new();
        }
        let Some(up) = self.upload.as_mut().filter(|u| u.partner == from) else {
            // A late copy of an item of the upload that just finished: our ACK was lost.
            if let Some((p, count, result, t)) = self.finished {
                if p == from
                    && item.seq < count
                    && now_us.saturating_sub(t) < DEFAULT_TIMEOUT_US * (MAX_RETRIES as u64 + 1)
                {
                    return vec![self.ack(from, result, item.mission_type)];
                }
            }
            return Vec::new();
        };
        let seq = item.seq as usize;
        if seq >= up.items.len() {
            // Not part of this mission; keep waiting for the one requested.
            return Vec::new();
        }
        if up.items[seq].is_some() {
            up.record.duplicates += 1;
            return Vec::new();
        }
        if item.seq != up.requested {
            up.record.out_of_order += 1;
        }
        up.items[seq] = Some(item);
        match up.items.iter().position(Option::is_none) {
            None => {
                let up = self.upload.take().expect("upload in progress");
                self.items = up.items.into_iter().map(|i| i.expect("all received")).collect();
                let mut rec = up.record;
                rec.duration_s = now_us.saturating_sub(up.started_us) as f64 * 1e-6;
                rec.result = "MAV_MISSION_ACCEPTED".into();
                self.notes.push((MavSeverity::MAV_SEVERITY_INFO, format!("Mission of {} items uploaded", up.count)));
                self.uploads.push(rec);
                self.finished = Some((from, up.count, MavMissionResult::MAV_MISSION_ACCEPTED, now_us));
                vec![self.ack(from, MavMissionResult::MAV_MISSION_ACCEPTED, MavMissionType::MAV_MISSION_TYPE_MISSION)]
            }
            Some(missing) if up.items[up.requested as usize].is_some() => {
                // What we asked for is in: ask for the next gap.
                up.requested = missing as u16;
                up.last_request_us = now_us;
                up.retries_current = 0;
                vec![self.request(from, missing as u16)]
            }
            // An early item: the requested one is still on its way (or lost, then the timer
            // asks again).
            Some(_) => Vec::new(),
        }
    }

    /// Time-driven part: resends a request whose item is overdue, or abandons the upload.
    pub fn tick(&mut self, now_us: u64) -> Vec<MavMessage> {
        let Some(up) = self.upload.as_mut() else { return Vec::new() };
        if now_us.saturating_sub(up.last_request_us) < ITEM_TIMEOUT_US {
            return Vec::new();
        }
        if up.retries_current >= MAX_RETRIES {
            let up = self.upload.take().expect("upload in progress");
            let mut rec = up.record;
            rec.duration_s = now_us.saturating_sub(up.started_us) as f64 * 1e-6;
            rec.result = "MAV_MISSION_OPERATION_CANCELLED".into();
            self.notes.push((
                MavSeverity::MAV_SEVERITY_ERROR,
                format!("Mission upload failed: no item {} after {} requests", up.requested, MAX_RETRIES + 1),
            ));
            self.uploads.push(rec);
            self.finished = Some((up.partner, up.count, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED, now_us));
            return vec![self.ack(
                up.partner,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                MavMissionType::MAV_MISSION_TYPE_MISSION,
            )];
        }
        up.retries_current += 1;
        up.record.retries += 1;
        up.last_request_us = now_us;
        let (p, s) = (up.partner, up.requested);
        vec![self.request(p, s)]
    }

    /// When [`tick`](Self::tick) next has something to do [µs], if ever.
    pub fn next_deadline(&self) -> Option<u64> {
        self.upload.as_ref().map(|u| u.last_request_us + ITEM_TIMEOUT_US)
    }

    /// Our ids (for messages built by the caller).
    pub fn ids(&self) -> Partner {
        (self.system_id, self.component_id)
    }
}

/// MISSION_ITEM (float lat/lon in degrees for global frames) as MISSION_ITEM_INT.
fn item_from_float(m: &MISSION_ITEM_DATA) -> MISSION_ITEM_INT_DATA {
    let global = is_global(m.frame);
    let conv = |v: f32| if global { (v as f64 * 1e7).round() as i32 } else { (v as f64 * 1e4).round() as i32 };
    MISSION_ITEM_INT_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: conv(m.x),
        y: conv(m.y),
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

/// Inverse of [`item_from_float`] (local frames carry x, y as metres × 1e4 in the INT form).
fn item_to_float(m: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    let scale = if is_global(m.frame) { 1e-7 } else { 1e-4 };
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: (m.x as f64 * scale) as f32,
        y: (m.y as f64 * scale) as f32,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

fn is_global(f: mavlink::dialects::ardupilotmega::MavFrame) -> bool {
    format!("{f:?}").contains("GLOBAL")
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MavCmd, MavFrame};

    const GCS: Partner = (255, 190);

    fn count(n: u16) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        })
    }

    fn item(seq: u16) -> MavMessage {
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x: 473_977_000 + seq as i32,
            y: 85_456_000,
            z: 10.0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        })
    }

    fn requested(out: &[MavMessage]) -> Vec<u16> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                _ => None,
            })
            .collect()
    }

    fn acked(out: &[MavMessage]) -> Option<MavMissionResult> {
        out.iter().find_map(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
    }

    #[test]
    fn clean_upload_and_download() {
        let mut s = MissionServer::new(1, 1, 0);
        assert_eq!(requested(&s.handle(0, GCS, &count(3))), vec![0]);
        assert_eq!(requested(&s.handle(10, GCS, &item(0))), vec![1]);
        assert_eq!(requested(&s.handle(20, GCS, &item(1))), vec![2]);
        assert_eq!(acked(&s.handle(30, GCS, &item(2))), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(s.items().len(), 3);
        assert_eq!(s.uploads[0].retries, 0);
        // Download.
        let list = MavMessage::MISSION_REQUEST_LIST(mavlink::dialects::ardupilotmega::MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        assert!(matches!(&s.handle(40, GCS, &list)[0], MavMessage::MISSION_COUNT(c) if c.count == 3));
        let req = |seq| {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            })
        };
        assert!(
            matches!(&s.handle(50, GCS, &req(2))[0], MavMessage::MISSION_ITEM_INT(i) if i.seq == 2 && i.x == 473_977_002 && i.target_system == 255)
        );
        assert_eq!(acked(&s.handle(60, GCS, &req(3))), Some(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE));
        // Clear.
        let clear = MavMessage::MISSION_CLEAR_ALL(mavlink::dialects::ardupilotmega::MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        assert_eq!(acked(&s.handle(70, GCS, &clear)), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert!(s.items().is_empty());
    }

    #[test]
    fn duplicates_reordering_and_lost_messages() {
        let mut s = MissionServer::new(1, 1, 0);
        s.handle(0, GCS, &count(4));
        // The request for 0 was lost; the GCS resends its count.
        assert_eq!(requested(&s.handle(100_000, GCS, &count(4))), vec![0]);
        // Item 2 arrives early, then 0 (twice), then 1: requests follow the gaps.
        assert!(requested(&s.handle(110_000, GCS, &item(2))).is_empty());
        assert_eq!(requested(&s.handle(120_000, GCS, &item(0))), vec![1]);
        assert!(s.handle(121_000, GCS, &item(0)).is_empty());
        assert_eq!(requested(&s.handle(130_000, GCS, &item(1))), vec![3], "2 is already here");
        // Item 3 is lost: the timer asks again after 250 ms.
        assert!(s.tick(130_000 + ITEM_TIMEOUT_US - 1).is_empty());
        assert_eq!(requested(&s.tick(130_000 + ITEM_TIMEOUT_US)), vec![3]);
        assert_eq!(acked(&s.handle(400_000, GCS, &item(3))), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        let r = &s.uploads[0];
        assert_eq!((r.retries, r.duplicates, r.out_of_order, r.count_resends), (1, 1, 1, 1));
        // Our ACK was lost: the GCS resends the last item and gets the ACK again.
        assert_eq!(acked(&s.handle(700_000, GCS, &item(3))), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert_eq!(s.uploads.len(), 1);
    }

    #[test]
    fn gives_up_after_five_retries() {
        let mut s = MissionServer::new(1, 1, 0);
        s.handle(0, GCS, &count(2));
        let mut t = 0;
        for _ in 0..MAX_RETRIES {
            t += ITEM_TIMEOUT_US;
            assert_eq!(requested(&s.tick(t)), vec![0]);
        }
        t += ITEM_TIMEOUT_US;
        assert_eq!(acked(&s.tick(t)), Some(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED));
        assert!(!s.uploading());
        assert_eq!(s.uploads[0].result, "MAV_MISSION_OPERATION_CANCELLED");
        assert!(s.notes.iter().any(|(_, n)| n.contains("failed")));
    }

    #[test]
    fn other_types_and_partners() {
        let mut s = MissionServer::new(1, 1, 0);
        let fence = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 3,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
            ..Default::default()
        });
        assert_eq!(acked(&s.handle(0, GCS, &fence)), Some(MavMissionResult::MAV_MISSION_UNSUPPORTED));
        s.handle(0, GCS, &count(2));
        assert_eq!(acked(&s.handle(1, (254, 1), &count(2))), Some(MavMissionResult::MAV_MISSION_DENIED));
        assert_eq!(acked(&s.handle(2, GCS, &count(0))), Some(MavMissionResult::MAV_MISSION_ACCEPTED));
        assert!(!s.uploading());
    }
}
