//! Fault injection: with 20 % loss, 20 % duplicates and 20 % reordering in both directions,
//! a 20-item mission upload still completes, and downloads back equal. The test's client is
//! the ground-station side of the mavlink.io protocol with its own retries (resend the count
//! when no request comes, resend the item last sent when the next request is late).

mod common;

use common::gcs::*;
use common::*;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
};
use std::time::{Duration, Instant};

const N: u16 = 20;
const RETRY: Duration = Duration::from_millis(250);

fn item(seq: u16) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        // Local frames carry metres × 1e4 in x and y.
        x: seq as i32 * 5_000,
        y: -(seq as i32) * 2_500,
        z: -1.0 - seq as f32 * 0.05,
        target_system: 1,
        target_component: 1,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    }
}

fn is_mission_reply(m: &MavMessage) -> bool {
    matches!(
        m,
        MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
    )
}

/// Uploads `N` items; returns (result, ground-station resends, seconds).
fn upload(g: &mut Gcs) -> (MavMissionResult, u32, f64) {
    let t0 = Instant::now();
    let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: N,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    g.send(&count);
    let mut last: Option<u16> = None;
    let mut resends = 0;
    while t0.elapsed() < Duration::from_secs(30) {
        match g.wait_for(RETRY, is_mission_reply) {
            Some(MavMessage::MISSION_REQUEST_INT(r)) if r.seq < N => {
                g.send(&MavMessage::MISSION_ITEM_INT(item(r.seq)));
                last = Some(r.seq);
            }
            Some(MavMessage::MISSION_ACK(a)) => return (a.mavtype, resends, t0.elapsed().as_secs_f64()),
            Some(_) => {}
            None => {
                resends += 1;
                match last {
                    None => g.send(&count),
                    Some(s) => g.send(&MavMessage::MISSION_ITEM_INT(item(s))),
                }
            }
        }
    }
    panic!("upload did not finish in 30 s");
}

/// Downloads the mission with retries; returns the items by seq.
fn download(g: &mut Gcs) -> Vec<MISSION_ITEM_INT_DATA> {
    let t0 = Instant::now();
    let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let req = |seq| {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    };
    let mut count: Option<u16> = None;
    let mut items: Vec<Option<MISSION_ITEM_INT_DATA>> = Vec::new();
    g.send(&list);
    let mut list_sent = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) {
        match g.wait_for(RETRY, is_mission_reply) {
            Some(MavMessage::MISSION_COUNT(c)) if count.is_none() => {
                count = Some(c.count);
                items = vec![None; c.count as usize];
            }
            Some(MavMessage::MISSION_ITEM_INT(i)) if (i.seq as usize) < items.len() => {
                let k = i.seq as usize;
                items[k] = Some(i);
            }
            Some(_) => {}
            None => {}
        }
        match count {
            // No MISSION_COUNT yet: the request or the answer was lost; ask again.
            None => {
                if list_sent.elapsed() >= RETRY {
                    g.send(&list);
                    list_sent = Instant::now();
                }
            }
            Some(_) => match items.iter().position(Option::is_none) {
                Some(k) => g.send(&req(k as u16)),
                None => {
                    g.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                        target_system: 1,
                        target_component: 1,
                        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                        opaque_id: 0,
                    }));
                    return items.into_iter().map(Option::unwrap).collect();
                }
            },
        }
    }
    panic!("download did not finish in 30 s");
}

#[test]
fn mission_upload_survives_a_lossy_link() {
    let tmp = tempfile::tempdir().unwrap();
    let (log, _) = flight_or_fallback(CLOVER, tmp.path());
    let summary = tmp.path().join("summary.json");
    let mut g = Gcs::new();
    let mut child = spawn_vehicle(
        &log,
        g.port(),
        &[
            "--loop",
            "--loss",
            "0.2",
            "--dup",
            "0.2",
            "--reorder",
            "0.2",
            "--seed",
            "11",
            "--summary",
            summary.to_str().unwrap(),
        ],
    );
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        assert!(g.wait_for(Duration::from_secs(5), |m| matches!(m, MavMessage::HEARTBEAT(_))).is_some());
        let (result, gcs_resends, secs) = upload(&mut g);
        println!("upload of {N} items: {result:?} in {secs:.2} s, {gcs_resends} ground-station resends");
        assert_eq!(result, MavMissionResult::MAV_MISSION_ACCEPTED);
        let back = download(&mut g);
        for (k, it) in back.iter().enumerate() {
            let want = item(k as u16);
            assert_eq!((it.seq, it.x, it.y, it.z, it.command), (want.seq, want.x, want.y, want.z, want.command));
        }
    }));
    stop_vehicle(&mut child);
    if let Err(e) = run {
        std::panic::resume_unwind(e);
    }
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let ups = s["autopilot"]["mission"]["uploads"].as_array().unwrap();
    let up = ups.iter().find(|u| u["result"] == "MAV_MISSION_ACCEPTED").expect("an accepted upload");
    println!(
        "vehicle side: {} retries, {} duplicates, {} out of order, {} count resends, {:.2} s; link in: {}",
        up["retries"],
        up["duplicates"],
        up["out_of_order"],
        up["count_resends"],
        up["duration_s"].as_f64().unwrap(),
        s["link"]["incoming"]
    );
    assert_eq!(up["count"], N);
    assert_eq!(s["autopilot"]["mission"]["items"].as_array().unwrap().len(), N as usize);
    // The faults really happened in both directions.
    assert!(
        s["link"]["incoming"]["dropped"].as_u64().unwrap() > 0
            && s["link"]["outgoing"]["duplicated"].as_u64().unwrap() > 0
    );
}
