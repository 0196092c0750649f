//! The ground station's own failure in flight: a panic (injected with
//! `LAPLASS_GCS_TEST_PANIC`, honoured by debug builds only) after arming leaves the vehicle
//! holding, by the vehicle's own record, not in OFFBOARD with the stream gone.

mod common;

use common::*;
use std::time::Duration;

#[test]
fn a_panic_in_flight_commands_a_hold_before_the_station_exits() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = vehicle(tmp.path(), port, &mission("dubins.yaml"), &summary, &["--place=0,0,-1.5", "--ground-z=10"]);
    let mut c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    c.env("LAPLASS_GCS_TEST_PANIC", "1");
    let (code, _, stderr) = run(c, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(500));
    stop(&mut v);
    assert_eq!(code, 101, "a panic's exit status");
    assert!(stderr.contains("LAPLASS_GCS_TEST_PANIC is set"), "{stderr}");
    assert!(stderr.contains("setpoints stopped, HOLD commanded"), "{stderr}");
    // Before the panic message, which may take long to print (a backtrace).
    assert!(stderr.find("HOLD commanded") < stderr.find("LAPLASS_GCS_TEST_PANIC is set"), "{stderr}");
    let s = json(&summary);
    let ap = &s["autopilot"];
    let changes = ap["mode_changes"].as_array().unwrap();
    let last = changes.last().expect("mode changes");
    assert_eq!((last["to"].as_str(), last["reason"].as_str()), (Some("HOLD"), Some("command")), "{changes:?}");
    assert_eq!(ap["mode"], "HOLD");
    // It flew before the panic (offboard was entered), and the stream ended with the hold.
    assert!(changes.iter().any(|c| c["to"] == "OFFBOARD"), "{changes:?}");
    let hold_t = last["t_s"].as_f64().unwrap();
    assert!(ap["setpoints"]["last_s"].as_f64().unwrap() <= hold_t + 0.1, "{}", ap["setpoints"]);
    assert_eq!(s["goal"]["reached"], false, "the panic came mid-flight");
}
