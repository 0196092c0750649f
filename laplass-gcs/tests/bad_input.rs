//! Bad input stops the ground station with an error that says what to do, before anything
//! is sent that should not be: a broken mission file (nothing connects), no vehicle on the
//! address, a vehicle that refuses to arm (one arming command, no retry, stream stopped),
//! and no terminal without --yes (nothing armed, no mode change, no setpoints); and a tlog
//! that cannot be written is reported without stopping anything (it is a record, not a
//! safety function).

mod common;

use common::*;
use std::time::Duration;

#[test]
fn broken_mission_file_is_named_before_connecting() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.yaml");
    let text = std::fs::read_to_string(mission("dubins.yaml"))
        .unwrap()
        .replace("semi_axes: [0.12, 0.06]", "semi_axes: [0.12, -0.06]");
    std::fs::write(&bad, text).unwrap();
    let tlog = tmp.path().join("never.tlog");
    let port = free_port().to_string();
    let c = gcs_to(tmp.path(), &bad, port, &["--yes", "--tlog", tlog.to_str().unwrap()]);
    let (code, _, stderr) = run(c, Duration::from_secs(20));
    assert_eq!(code, 1);
    let line = std::fs::read_to_string(&bad).unwrap().lines().position(|l| l.contains("-0.06")).unwrap() + 1;
    let want = format!("{}:{line}: obstacles[0].semi_axes", bad.display());
    assert!(stderr.contains(&want), "wanted `{want}` in {stderr}");
    assert!(!tlog.exists(), "nothing was opened");
}

#[test]
fn a_negative_sim_noise_is_refused_before_the_vehicle_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let tlog = tmp.path().join("never.tlog");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            mission("dubins.yaml").to_str().unwrap(),
            "--sim",
            "--sim-noise=-1",
            "--yes",
            "--tlog",
            tlog.to_str().unwrap(),
        ],
    );
    let (code, _, stderr) = run(c, Duration::from_secs(20));
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--sim-noise must be a scale >= 0"), "{stderr}");
    assert!(!tlog.exists(), "nothing was opened");
}

#[test]
fn no_vehicle_says_where_it_listened() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let addr = format!("udpin:127.0.0.1:{port}");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            mission("dubins.yaml").to_str().unwrap(),
            "--connect",
            &addr,
            "--yes",
            "--wait",
            "1.5",
            "--tlog",
            "t.tlog",
        ],
    );
    let (code, _, stderr) = run(c, Duration::from_secs(20));
    assert_eq!(code, 1);
    assert!(stderr.contains(&format!("no vehicle heard on {addr}")), "{stderr}");
}

#[test]
fn arming_denied_is_reported_and_not_retried() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let summary = tmp.path().join("vehicle.json");
    let m = mission("dubins.yaml");
    // On the floor and disarmed, failing its pre-arm checks.
    let mut v = vehicle(
        tmp.path(),
        port,
        &m,
        &summary,
        &["--place=0,0,0", "--ground-z=0", "--deny-arming", "battery critically low"],
    );
    let c = gcs_to(tmp.path(), &m, port, &["--yes", "--tlog", "t.tlog"]);
    let (code, _, stderr) = run(c, Duration::from_secs(40));
    std::thread::sleep(Duration::from_millis(700));
    stop(&mut v);
    assert_eq!(code, 1);
    assert!(
        stderr.contains("arming refused")
            && stderr.contains("DENIED")
            && stderr.contains("battery critically low")
            && stderr.contains("does not retry"),
        "{stderr}"
    );
    let s = json(&summary);
    let arms: Vec<_> = commands(&s).into_iter().filter(|c| c.0 == "MAV_CMD_COMPONENT_ARM_DISARM").collect();
    assert_eq!(
        arms,
        vec![("MAV_CMD_COMPONENT_ARM_DISARM".to_owned(), "MAV_RESULT_DENIED".to_owned(), 0)],
        "one arming command, never resent"
    );
    assert_eq!(s["autopilot"]["armed"], false);
    // The stream stopped with the denial: the last setpoint came within 0.1 s of the command.
    let arm_t = s["autopilot"]["commands"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["command"] == "MAV_CMD_COMPONENT_ARM_DISARM")
        .unwrap()["t_s"]
        .as_f64()
        .unwrap();
    let last_sp = s["autopilot"]["setpoints"]["last_s"].as_f64().unwrap();
    assert!(last_sp < arm_t + 0.1, "setpoints went on after the denial: last {last_sp:.3} s, arm {arm_t:.3} s");
}

#[test]
fn without_terminal_or_yes_nothing_is_armed_or_flown() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let summary = tmp.path().join("vehicle.json");
    let m = mission("dubins.yaml");
    let mut v = vehicle(tmp.path(), port, &m, &summary, &["--place=0,0,-1.5", "--ground-z=10"]);
    // stdin is not a terminal (null) and there is no --yes.
    let c = gcs_to(tmp.path(), &m, port, &["--tlog", "t.tlog"]);
    let (code, _, stderr) = run(c, Duration::from_secs(40));
    stop(&mut v);
    assert_eq!(code, 3);
    assert!(stderr.contains("no terminal to ask on and no --yes"), "{stderr}");
    let s = json(&summary);
    let sent: Vec<String> = commands(&s).into_iter().map(|c| c.0).collect();
    assert!(sent.iter().all(|c| c == "MAV_CMD_SET_MESSAGE_INTERVAL"), "only telemetry requests: {sent:?}");
    assert_eq!(s["autopilot"]["setpoints"]["count"], 0);
}

#[test]
fn a_tlog_that_cannot_be_written_is_reported_and_stops_nothing() {
    // /dev/full takes the file's creation and fails every write (no space left).
    if !std::path::Path::new("/dev/full").exists() {
        println!("SKIPPED: no /dev/full on this system");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let m = mission("dubins.yaml");
    let mut v = vehicle(tmp.path(), port, &m, &summary, &["--place=0,0,-1.5", "--ground-z=10"]);
    // No terminal and no --yes: it plans from the vehicle's state, then declines.
    let c = gcs_to(tmp.path(), &m, port, &["--tlog", "/dev/full", "--report", report.to_str().unwrap()]);
    let (code, stdout, _) = run(c, Duration::from_secs(40));
    stop(&mut v);
    let r = json(&report);
    assert_eq!(code, 3, "declined as usual, not failed: {}", r["reason"]);
    let e = r["traffic"]["tlog_error"].as_str().unwrap_or_else(|| panic!("{}", r["traffic"]));
    assert!(e.contains("/dev/full"), "{e}");
    assert!(stdout.contains("tlog        INCOMPLETE"), "{stdout}");
}
