//! Interop with a real MAVLink implementation: MAVSDK (the `mavsdk` wheel from PyPI, v4: the
//! native binding with the MAVSDK C++ library inside, no separate server) as the ground
//! station against `sitl-replay --sim`. The Python side is `tests/interop/mavsdk_gcs.py`:
//! it connects, receives position and attitude, uploads and downloads a mission, arms, and
//! starts offboard. The Python comes from `tests/interop/venv.rs` (a virtual environment in
//! `target/interop-venv`); if Python or the package cannot be installed, the test says so and
//! passes without running.

mod common;

use common::gcs::{spawn_vehicle, stop_vehicle};
use common::synthetic_flight;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[path = "interop/venv.rs"]
mod venv;

use venv::{python_or_skip, INTEROP};

#[test]
fn mavsdk_connects_uploads_arms_and_starts_offboard() {
    let Some(py) = python_or_skip("MAVSDK interop") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let log = synthetic_flight(tmp.path());
    // A free UDP port for MAVSDK to listen on.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let summary = tmp.path().join("summary.json");
    // 20 s into the synthetic flight the vehicle is in the air, so it starts armed-capable
    // and hovering where the log was.
    let mut vehicle = spawn_vehicle(&log, port, &["--sim", "--start-at", "20", "--summary", summary.to_str().unwrap()]);
    let t0 = Instant::now();
    let mut gcs = Command::new(&py)
        .arg(Path::new(INTEROP).join("mavsdk_gcs.py"))
        .arg(port.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the MAVSDK script");
    let status = loop {
        if let Some(s) = gcs.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(45) {
            let _ = gcs.kill();
            stop_vehicle(&mut vehicle);
            panic!("the MAVSDK script did not finish within 45 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    stop_vehicle(&mut vehicle);
    let mut out = String::new();
    std::io::Read::read_to_string(gcs.stdout.as_mut().unwrap(), &mut out).unwrap();
    println!("MAVSDK: {out} ({:.1} s)", t0.elapsed().as_secs_f64());
    let r: serde_json::Value =
        serde_json::from_str(out.lines().last().unwrap_or("{}")).expect("the script prints its results as JSON");
    assert!(status.success(), "{r}");
    assert_eq!(r["mission_downloaded"], 5);
    assert_eq!(r["armed"], true);
    assert_eq!(r["flight_mode"], "OFFBOARD");
    // Telemetry is the simulated state: the start pose, then 0.5 m higher after offboard.
    let before = r["position_ned"][2].as_f64().unwrap();
    let after = r["position_after_offboard"][2].as_f64().unwrap();
    assert!((after - (before - 0.5)).abs() < 0.15, "climbed from {before} to {after}");

    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let ap = &s["autopilot"];
    let up = &ap["mission"]["uploads"][0];
    assert_eq!((up["count"].as_u64(), up["result"].as_str()), (Some(5), Some("MAV_MISSION_ACCEPTED")));
    let accepted = |cmd: &str| {
        ap["commands"].as_array().unwrap().iter().any(|c| c["command"] == cmd && c["result"] == "MAV_RESULT_ACCEPTED")
    };
    assert!(accepted("MAV_CMD_COMPONENT_ARM_DISARM") && accepted("MAV_CMD_DO_SET_MODE"), "{}", ap["commands"]);
    assert!(ap["setpoints"]["rate_hz"].as_f64().unwrap() > 2.0, "{}", ap["setpoints"]);
}
