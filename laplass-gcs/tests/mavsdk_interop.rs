//! Interop with a real MAVLink implementation on the vehicle side: MAVSDK's MissionRawServer
//! (the `mavsdk` wheel from PyPI, run as an autopilot by
//! `sitl-replay/tests/interop/mavsdk_autopilot.py`) takes the plan that `laplass-gcs --upload
//! mission` sends through the mission protocol and answers MAV_MISSION_ACCEPTED. MAVSDK also
//! publishes the position and attitude the ground station plans from, and answers its
//! SET_MESSAGE_INTERVAL requests. If Python or the package cannot be installed, the test says
//! so and passes without running (the Python comes from the shared `venv.rs`).

mod common;

#[path = "../../sitl-replay/tests/interop/venv.rs"]
mod venv;

use common::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn uploads_the_plan_to_a_mavsdk_mission_raw_server() {
    let Some(py) = venv::python_or_skip("MAVSDK interop") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let autopilot = Command::new(&py)
        .arg(Path::new(venv::INTEROP).join("mavsdk_autopilot.py"))
        .arg(port.to_string())
        .arg("40")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the MAVSDK autopilot script");
    let report = tmp.path().join("report.json");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            mission("dubins.yaml").to_str().unwrap(),
            "--connect",
            &format!("udpin:127.0.0.1:{port}"),
            "--yes",
            "--upload",
            "mission",
            "--report",
            report.to_str().unwrap(),
            "--tlog",
            "t.tlog",
        ],
    );
    let (code, _, _) = run(c, Duration::from_secs(40));
    let out = autopilot.wait_with_output().expect("the MAVSDK autopilot script ends after the first mission");
    let text = String::from_utf8_lossy(&out.stdout);
    println!("MAVSDK autopilot: {text}");
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["ending"], "uploaded");
    let note = r["mission_upload"].as_str().unwrap();
    assert!(note.contains("MAV_MISSION_ACCEPTED"), "{note}");
    assert_eq!(r["vehicle"]["autopilot"], "MAV_AUTOPILOT_GENERIC", "the vehicle was MAVSDK, not sitl-replay (PX4)");

    // MAVSDK's side: it stored every waypoint we sent, as sent.
    let m: serde_json::Value =
        serde_json::from_str(text.lines().last().unwrap_or("{}")).expect("the script prints its results as JSON");
    assert!(out.status.success(), "{m}");
    assert_eq!(m["result"], "SUCCESS");
    let n = m["items"].as_u64().unwrap();
    assert!(note.starts_with(&format!("{n} waypoints uploaded")), "MAVSDK got {n} items; we said {note}");
    // MAV_FRAME_LOCAL_NED (1), MAV_CMD_NAV_WAYPOINT (16), from where MAVSDK said the vehicle is.
    let first = m["first"].as_array().unwrap();
    assert_eq!(
        (first[0].as_i64(), first[1].as_i64(), first[3].as_u64(), first[4].as_u64()),
        (Some(0), Some(0), Some(1), Some(16)),
        "{first:?}"
    );
    // The last waypoint is in the Dubins mission's goal box (x 0.95..1.05, y 0.45..0.55 m; ×10⁴).
    let last = m["last"].as_array().unwrap();
    let (x, y) = (last[0].as_i64().unwrap(), last[1].as_i64().unwrap());
    assert!((9_500..=10_500).contains(&x) && (4_500..=5_500).contains(&y), "{last:?}");
}

/// The ground station's .tlog of a flight, read by pymavlink's log reader (the one MAVProxy
/// and mavlogdump.py use): every record parses, both sides of the link are in it, and the
/// message counts add up to the records the ground station says it wrote.
#[test]
fn pymavlink_reads_the_tlog_of_a_flight() {
    let Some(py) = venv::python_or_skip("pymavlink tlog check") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let report = tmp.path().join("report.json");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            mission("dubins.yaml").to_str().unwrap(),
            "--sim",
            "--yes",
            "--report",
            report.to_str().unwrap(),
            "--tlog",
            "t.tlog",
        ],
    );
    let (code, _, _) = run(c, Duration::from_secs(50));
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    let out = Command::new(&py)
        .arg(Path::new(venv::INTEROP).join("read_tlog.py"))
        .arg(tmp.path().join("t.tlog"))
        .output()
        .expect("run read_tlog.py");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    println!("pymavlink: {text}");
    let t: serde_json::Value = serde_json::from_str(text.trim()).expect("read_tlog.py prints JSON");
    assert_eq!(t["bad"], 0, "records pymavlink could not parse");
    assert_eq!(t["total"].as_u64(), r["traffic"]["tlog_records"].as_u64(), "every record is one message");
    assert_eq!(t["systems"], serde_json::json!([1, 255]), "the vehicle's frames and ours");
    let count = |m: &str| t["counts"][m].as_u64().unwrap_or(0);
    assert!(
        count("HEARTBEAT") > 2 && count("LOCAL_POSITION_NED") > 50 && count("SET_POSITION_TARGET_LOCAL_NED") > 50,
        "{}",
        t["counts"]
    );
    assert!(count("COMMAND_LONG") > 0 && count("COMMAND_ACK") > 0, "{}", t["counts"]);
}
