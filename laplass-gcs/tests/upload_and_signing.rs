//! `--upload mission` through the full mission protocol against sitl-replay's mission server,
//! and message signing: a ground station with a key hears nothing from an unsigned vehicle
//! unless told to accept unsigned frames, and then signs what it sends.

mod common;

use common::*;
use std::time::Duration;

#[test]
fn uploads_the_plan_as_a_mission() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let m = mission("dubins.yaml");
    let mut v = vehicle(tmp.path(), port, &m, &summary, &["--place=0,0,-1.5", "--ground-z=10"]);
    let c = gcs_to(
        tmp.path(),
        &m,
        port,
        &["--yes", "--upload", "mission", "--report", report.to_str().unwrap(), "--tlog", "t.tlog"],
    );
    let (code, _, _) = run(c, Duration::from_secs(40));
    stop(&mut v);
    assert_eq!(code, 0);
    let r = json(&report);
    assert_eq!(r["ending"], "uploaded");
    assert!(
        r["mission_upload"].as_str().unwrap().contains("21 waypoints uploaded, MAV_MISSION_ACCEPTED"),
        "{}",
        r["mission_upload"]
    );
    let s = json(&summary);
    let items = s["autopilot"]["mission"]["items"].as_array().unwrap();
    assert_eq!(items.len(), 21, "the vehicle stores every knot");
    assert_eq!(s["autopilot"]["setpoints"]["count"], 0, "nothing streamed");
}

#[test]
fn signing_key_rejects_an_unsigned_vehicle_unless_allowed() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("key.hex");
    std::fs::write(&key, "5a".repeat(32)).unwrap();
    let m = mission("dubins.yaml");
    // Strict: the vehicle's unsigned heartbeats do not count.
    let port = free_port();
    let mut v = vehicle(tmp.path(), port, &m, &tmp.path().join("v1.json"), &["--place=0,0,-1.5", "--ground-z=10"]);
    let c = gcs_to(tmp.path(), &m, port, &["--signing-key", key.to_str().unwrap(), "--wait", "2", "--tlog", "t1.tlog"]);
    let (code, _, stderr) = run(c, Duration::from_secs(20));
    stop(&mut v);
    assert_eq!(code, 1);
    assert!(stderr.contains("no vehicle heard") && stderr.contains("--signing-key"), "{stderr}");
    // Accepting unsigned frames: the vehicle is found, and every frame we sent is signed.
    let port = free_port();
    let mut v = vehicle(tmp.path(), port, &m, &tmp.path().join("v2.json"), &["--place=0,0,-1.5", "--ground-z=10"]);
    let tlog = tmp.path().join("t2.tlog");
    let c = gcs_to(
        tmp.path(),
        &m,
        port,
        &["--signing-key", key.to_str().unwrap(), "--accept-unsigned", "--tlog", tlog.to_str().unwrap()],
    );
    let (code, _, _) = run(c, Duration::from_secs(30));
    stop(&mut v);
    assert_eq!(code, 3, "no terminal, no --yes: declined after planning");
    let f = std::fs::File::open(&tlog).unwrap();
    let recs: Vec<_> =
        laplass_protocol::tlog::TlogReader::new(std::io::BufReader::new(f)).collect::<Result<_, _>>().unwrap();
    let ours: Vec<_> = recs.iter().filter(|r| r.frame[0] == 0xFD && r.frame[5] == 255).collect();
    assert!(!ours.is_empty() && ours.iter().all(|r| r.frame[2] & 1 == 1), "every frame we sent carries a signature");
}
