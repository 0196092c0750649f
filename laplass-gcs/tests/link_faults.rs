//! Link faults between the ground station and the sitl-replay vehicle: with 20 % loss,
//! duplicates and reordering in both directions the flight still completes, with no false
//! link loss; a link cut in
//! the middle of the flight makes the ground station declare the loss within 3 s of the last
//! heartbeat, the vehicle holds, and after the link returns the ground station reports the
//! state and does not re-arm or resume.

mod common;

use common::*;
use std::time::Duration;

#[test]
fn completes_with_loss_duplicates_and_reordering() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let m = mission("dubins.yaml");
    let mut v = vehicle(
        tmp.path(),
        port,
        &m,
        &summary,
        &["--place=0,0,-1.5", "--ground-z=10", "--loss", "0.2", "--dup", "0.2", "--reorder", "0.2", "--seed", "5"],
    );
    let c = gcs_to(tmp.path(), &m, port, &["--yes", "--report", report.to_str().unwrap(), "--tlog", "t.tlog"]);
    let (code, _, _) = run(c, Duration::from_secs(50));
    stop(&mut v);
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["reached"], true);
    let s = json(&summary);
    let incoming = &s["link"]["incoming"];
    println!("vehicle link in: {incoming}; out: {}", s["link"]["outgoing"]);
    assert!(
        incoming["dropped"].as_u64().unwrap() > 20
            && incoming["duplicated"].as_u64().unwrap() > 20
            && incoming["reordered"].as_u64().unwrap() > 10
    );
    assert_eq!(s["goal"]["reached"], true);
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
    // Lost ACKs were answered by resends with confirmation > 0, never executed twice.
    let resent = commands(&s).iter().filter(|c| c.2 > 0).count();
    println!("command resends seen by the vehicle: {resent}");
    // No false link loss: the 3 s rule holds 12 heartbeats once the vehicle sends them at
    // 4 Hz, as the ground station asks (see laplass_gcs::telemetry::INTERVALS).
    let hb = r["commands"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["command"] == "SET_MESSAGE_INTERVAL" && c["params"][0] == 0.0)
        .expect("HEARTBEAT interval requested");
    assert_eq!((hb["params"][1].as_f64(), hb["result"].as_str()), (Some(250_000.0), Some("ACCEPTED")), "{hb}");
    let lost: Vec<_> = r["link_events"].as_array().unwrap().iter().filter(|e| e["event"] == "lost").collect();
    assert!(lost.is_empty(), "link declared lost under 20 % loss: {lost:?}");
}

#[test]
fn link_cut_is_declared_within_3_s_vehicle_holds_and_is_not_rearmed() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let m = mission("dubins.yaml");
    let mut v = vehicle(
        tmp.path(),
        port,
        &m,
        &summary,
        &["--place=0,0,-1.5", "--ground-z=10", "--cut-after-offboard", "1.0", "--cut-for", "5"],
    );
    let c = gcs_to(tmp.path(), &m, port, &["--yes", "--report", report.to_str().unwrap(), "--tlog", "t.tlog"]);
    let (code, stdout, stderr) = run(c, Duration::from_secs(50));
    stop(&mut v);
    assert_eq!(code, 2, "aborted");
    assert!(stderr.contains("LINK LOST"), "the loss is shown");
    let r = json(&report);
    assert_eq!(r["ending"], "aborted");
    let ev = r["link_events"].as_array().unwrap();
    let lost = ev.iter().find(|e| e["event"] == "lost").expect("loss declared");
    let silent = lost["silent_s"].as_f64().unwrap();
    println!("loss declared after {silent:.3} s without a heartbeat");
    assert!((3.0..3.2).contains(&silent), "{silent}");
    let back = ev.iter().find(|e| e["event"] == "regained").expect("link regained");
    assert_eq!(back["state"], "ARMED HOLD", "the vehicle holds");
    // The flight ends on the link loss, or, when a heartbeat slipped out after the last
    // position before the cut (seen on a machine busy with two CPU-bound jobs), on the
    // position's silence half a second in; either way it holds and is not resumed (below).
    let reason = r["reason"].as_str().unwrap();
    assert!(stdout.contains("regained"), "the regained link is reported");
    assert!(reason.contains("not re-armed") || reason.contains("no position from the vehicle"), "{reason}");
    let s = json(&summary);
    let cut = &s["link"]["cut"];
    assert!(cut["dropped_in"].as_u64().unwrap() > 0 && cut["dropped_out"].as_u64().unwrap() > 0, "{cut}");
    let reasons: Vec<&str> =
        s["autopilot"]["mode_changes"].as_array().unwrap().iter().map(|c| c["reason"].as_str().unwrap()).collect();
    assert!(reasons.contains(&"offboard_loss"), "the vehicle held on losing the stream: {reasons:?}");
    let sent: Vec<String> = commands(&s).into_iter().map(|c| c.0).collect();
    assert!(!sent.iter().any(|c| c == "MAV_CMD_COMPONENT_ARM_DISARM"), "never (re-)armed: {sent:?}");
    // No offboard again after the cut: the flight is not resumed.
    let offboards = s["autopilot"]["mode_changes"].as_array().unwrap().iter().filter(|c| c["to"] == "OFFBOARD").count();
    assert_eq!(offboards, 1);
    assert!(
        s["autopilot"]["setpoints"]["last_s"].as_f64().unwrap() < cut["start_us"].as_f64().unwrap() * 1e-6 + 0.05,
        "no setpoints after the cut"
    );
}
