//! The autopilot over UDP with the closed-loop simulator, driven by a Rust MAVLink ground
//! station: heartbeat, parameters, MAVLink 1 and broken frames, arming, offboard refused
//! without a stream and accepted with one, take-off, a 1 m position step (settling time
//! measured), stream loss → hold, ground-station heartbeat loss → land (NAV_DLL_ACT = 3).
//! Runs in real time, about 20 s.

mod common;

use common::gcs::*;
use common::*;
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavParamType, MavResult, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};
use mavlink::MavHeader;
use std::time::{Duration, Instant};

const OFFBOARD: u32 = 6 << 16;
const HOLD: u32 = (4 << 16) | (3 << 24);
const LAND: u32 = (4 << 16) | (6 << 24);

fn position_sp(p: [f32; 3]) -> MavMessage {
    laplass_protocol::messages::position_setpoint(p, (1, 1))
}

/// LOCAL_POSITION_NED received after `since`: (arrival, [x, y, z]).
fn positions(g: &Gcs, since: Instant) -> Vec<(Instant, [f32; 3])> {
    g.rx.iter()
        .filter(|(t, _)| *t >= since)
        .filter_map(|(t, m)| match m {
            MavMessage::LOCAL_POSITION_NED(p) => Some((*t, [p.x, p.y, p.z])),
            _ => None,
        })
        .collect()
}

/// Seconds from `since` until the position stays within `tol` of `target` for good.
fn settling_time(track: &[(Instant, [f32; 3])], since: Instant, target: [f32; 3], tol: f32) -> Option<f64> {
    let err =
        |p: &[f32; 3]| ((p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2) + (p[2] - target[2]).powi(2)).sqrt();
    let last_out = track.iter().rposition(|(_, p)| err(p) > tol);
    match last_out {
        None => track.first().map(|(t, _)| (*t - since).as_secs_f64()),
        Some(i) if i + 1 < track.len() => Some((track[i + 1].0 - since).as_secs_f64()),
        Some(_) => None,
    }
}

#[test]
fn gcs_session_in_closed_loop() {
    let tmp = tempfile::tempdir().unwrap();
    // The synthetic flight starts on the ground (z -0.88), so the vehicle starts disarmed
    // and must take off in offboard.
    let log = synthetic_flight(tmp.path());
    let summary = tmp.path().join("summary.json");
    let tlog = tmp.path().join("rx.tlog");
    let mut g = Gcs::new();
    let mut child = spawn_vehicle(
        &log,
        g.port(),
        &[
            "--sim",
            "--noise",
            "0.5",
            "--seed",
            "3",
            "--summary",
            summary.to_str().unwrap(),
            "--tlog",
            tlog.to_str().unwrap(),
        ],
    );
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        // Connect: the vehicle's heartbeat, disarmed in HOLD on the ground.
        assert!(
            g.wait_for(Duration::from_secs(5), |m| matches!(m, MavMessage::HEARTBEAT(_))).is_some(),
            "no heartbeat"
        );
        assert_eq!(g.last_heartbeat(), Some((false, HOLD)));
        assert!(g
            .wait_for(
                Duration::from_secs(2),
                |m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("connected"))
            )
            .is_some());

        // Parameters: the whole list, then one by name in a MAVLink 1 frame.
        g.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 1 }));
        let mut names = std::collections::BTreeSet::new();
        let mut count = 0;
        while let Some(MavMessage::PARAM_VALUE(v)) =
            g.wait_for(Duration::from_millis(500), |m| matches!(m, MavMessage::PARAM_VALUE(_)))
        {
            names.insert(v.param_id.to_str().unwrap().to_owned());
            count = v.param_count as usize;
            if names.len() == count {
                break;
            }
        }
        assert!(count >= 5 && names.len() == count, "{names:?}");
        assert!(names.contains("COM_OF_LOSS_T") && names.contains("NAV_DLL_ACT") && names.contains("SYSID_THISMAV"));
        let mut v1 = Vec::new();
        let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "SYSID_THISMAV".into(),
        });
        mavlink::write_v1_msg(&mut v1, MavHeader { system_id: 255, component_id: 190, sequence: 0 }, &read).unwrap();
        g.send_raw(&v1);
        let v = g.wait_for(
            Duration::from_secs(1),
            |m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_id.to_str() == Ok("SYSID_THISMAV")),
        );
        assert!(
            matches!(v, Some(MavMessage::PARAM_VALUE(p)) if p.param_value.to_bits() == 1),
            "MAVLink 1 request answered, bytewise INT32"
        );
        // Broken frames: garbage, wrong CRC, truncated; all dropped and counted.
        let mut hb = Vec::new();
        mavlink::write_v2_msg(&mut hb, MavHeader { system_id: 255, component_id: 190, sequence: 9 }, &gcs_heartbeat())
            .unwrap();
        let mut bad_crc = hb.clone();
        *bad_crc.last_mut().unwrap() ^= 0x55;
        g.send_raw(&bad_crc);
        g.send_raw(&hb[..hb.len() - 4]);
        g.send_raw(b"\xfd\x09 definitely not mavlink");
        // Land on data-link loss (checked at the end).
        g.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: f32::from_bits(3),
            target_system: 1,
            target_component: 1,
            param_id: "NAV_DLL_ACT".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }));
        let echo = g.wait_for(
            Duration::from_secs(1),
            |m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_id.to_str() == Ok("NAV_DLL_ACT")),
        );
        assert!(matches!(echo, Some(MavMessage::PARAM_VALUE(p)) if p.param_value.to_bits() == 3));

        // Arm; offboard without a stream is refused with a reason.
        assert_eq!(
            g.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(g.set_mode(6, 0), MavResult::MAV_RESULT_DENIED);
        // The reason follows the ACK.
        g.pump(Duration::from_millis(200));
        assert!(g.texts().iter().any(|t| t.contains("Offboard denied")), "{:?}", g.texts());

        // Stream at 20 Hz; then offboard is accepted and the vehicle takes off to 1 m.
        let start = [0.0f32, 0.0, -1.88];
        let home = positions(&g, Instant::now() - Duration::from_secs(60)).last().unwrap().1;
        let hover = [home[0] + start[0], home[1] + start[1], start[2]];
        g.stream = Some((position_sp(hover), Duration::from_millis(50)));
        g.pump(Duration::from_millis(600));
        assert_eq!(g.set_mode(6, 0), MavResult::MAV_RESULT_ACCEPTED);
        let t_takeoff = Instant::now();
        g.pump(Duration::from_secs(5));
        let track = positions(&g, t_takeoff);
        let climb = settling_time(&track, t_takeoff, hover, 0.1);
        println!("take-off to 1 m: within 10 cm after {climb:?} s");
        assert!(climb.is_some_and(|s| s < 5.0), "did not settle at the hover point: {:?}", track.last());
        assert_eq!(g.last_heartbeat(), Some((true, OFFBOARD)));

        // A 1 m step north.
        let step = [hover[0] + 1.0, hover[1], hover[2]];
        g.stream = Some((position_sp(step), Duration::from_millis(50)));
        let t_step = Instant::now();
        g.pump(Duration::from_secs(5));
        let track = positions(&g, t_step);
        let settle = settling_time(&track, t_step, step, 0.1);
        let overshoot = track.iter().map(|(_, p)| p[0] - step[0]).fold(f32::MIN, f32::max);
        println!("1 m step: within 10 cm after {settle:?} s, overshoot {overshoot:.3} m");
        assert!(settle.is_some_and(|s| s < 4.0), "step did not settle: {:?}", track.last());

        // Stream stops: hold after 0.5 s, said in STATUSTEXT.
        g.stream = None;
        let t_stop = Instant::now();
        // The 0.5 s count from the last setpoint sent, up to one stream period before t_stop.
        let last_sent = *g.stream_sent.last().expect("setpoints were streamed");
        let hold = g.wait_for(
            Duration::from_secs(3),
            |m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("holding")),
        );
        let dt = last_sent.elapsed().as_secs_f64();
        println!("last setpoint -> hold STATUSTEXT after {dt:.3} s");
        assert!(hold.is_some() && (0.45..1.5).contains(&dt), "{dt}");
        g.pump(Duration::from_millis(1200));
        assert_eq!(g.last_heartbeat(), Some((true, HOLD)));
        let p = positions(&g, t_stop).last().unwrap().1;
        assert!((p[0] - step[0]).abs() < 0.3, "holds near where it was: {p:?}");

        // Heartbeats stop: after 5 s the data-link failsafe lands (NAV_DLL_ACT = 3).
        g.heartbeats = false;
        let t_silent = Instant::now();
        let lost = g.wait_for(
            Duration::from_secs(8),
            |m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("Data link lost")),
        );
        let dt = t_silent.elapsed().as_secs_f64();
        println!("heartbeat stop -> data-link failsafe after {dt:.3} s");
        // 5 s from the last heartbeat, which went out up to one 1 Hz period before t_silent.
        assert!(lost.is_some() && (3.9..6.5).contains(&dt), "{dt}");
        assert!(lost.is_some_and(
            |m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("landing"))
        ));
        g.pump(Duration::from_millis(1100));
        assert_eq!(g.last_heartbeat().map(|h| h.1), Some(LAND));
        let landed = g.wait_for(
            Duration::from_secs(6),
            |m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("Landed")),
        );
        assert!(landed.is_some(), "did not land: {:?}", positions(&g, t_silent).last());
    }));
    stop_vehicle(&mut child);
    if let Err(e) = run {
        std::panic::resume_unwind(e);
    }

    // The summary records it all.
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let ap = &s["autopilot"];
    let sp = &ap["setpoints"];
    println!(
        "setpoints: {} at {:.2} Hz, interval mean {:.2} ms, std {:.2} ms, p95 {:.2} ms, max {:.2} ms",
        sp["count"],
        sp["rate_hz"].as_f64().unwrap(),
        sp["interval_mean_ms"].as_f64().unwrap(),
        sp["interval_std_ms"].as_f64().unwrap(),
        sp["interval_p95_ms"].as_f64().unwrap(),
        sp["interval_max_ms"].as_f64().unwrap()
    );
    assert!(sp["rate_hz"].as_f64().unwrap() > 15.0, "{sp}");
    assert_eq!(
        sp["count"].as_u64().unwrap() as usize,
        g.stream_sent.len(),
        "every setpoint sent was received (clean link)"
    );
    let reasons: Vec<&str> =
        ap["mode_changes"].as_array().unwrap().iter().map(|m| m["reason"].as_str().unwrap()).collect();
    assert!(
        reasons.contains(&"offboard_loss") && reasons.contains(&"gcs_loss") && reasons.contains(&"landed"),
        "{reasons:?}"
    );
    let results: Vec<(String, String)> = ap["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["command"].as_str().unwrap().to_owned(), c["result"].as_str().unwrap().to_owned()))
        .collect();
    assert!(results.contains(&("MAV_CMD_DO_SET_MODE".into(), "MAV_RESULT_DENIED".into())));
    assert!(results.contains(&("MAV_CMD_DO_SET_MODE".into(), "MAV_RESULT_ACCEPTED".into())));
    assert!(s["received"]["malformed_datagrams"].as_u64().unwrap() >= 3, "{}", s["received"]);
    assert!(s["path"].as_array().unwrap().len() > 100);
    assert_eq!(s["sim"]["start"]["on_ground"], true);
    assert!(s["tlog"]["records"].as_u64().unwrap() > 100);
    assert_eq!(s["autopilot"]["gcs"]["lost_s"].as_array().unwrap().len(), 1);
}
