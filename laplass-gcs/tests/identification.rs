//! An identification flight (`laplass-gcs identify`) against sitl-replay on loopback with
//! `--yes`: the vehicle enters offboard, every setpoint it received and every position it flew
//! lies inside the box (its own tlog and summary), the flight has a hover after braking and a
//! fast stretch, the ground station's tlog reads back as training data with poses and rotor
//! speeds over the flight and the IMU at the requested rate, and the flight ends holding.
//! A link cut mid-program ends it as a mission's: the vehicle holds, is not re-armed, the
//! program is not resumed. Bad boxes and speed limits are refused before anything connects.

mod common;

use common::*;
use std::path::Path;
use std::time::Duration;

const BOX: ([f64; 3], [f64; 3]) = ([-3.0, -3.0, -3.5], [3.0, 3.0, -0.5]);

fn inside(p: [f64; 3]) -> bool {
    (0..3).all(|i| BOX.0[i] <= p[i] && p[i] <= BOX.1[i])
}

/// `laplass-gcs identify` for 20 s in [`BOX`] at up to 3 m/s, with the vehicle on loopback
/// `port`, `--yes`, then `extra`.
fn identify(dir: &Path, port: u16, report: &Path, tlog: &Path, extra: &[&str]) -> std::process::Command {
    let connect = format!("udpin:127.0.0.1:{port}");
    let mut args = vec!["identify", "--box=-3,-3,-3.5,3,3,-0.5", "--speed-max", "3", "--duration", "20"];
    args.extend(["--connect", &connect, "--yes", "--report", report.to_str().unwrap()]);
    args.extend(["--tlog", tlog.to_str().unwrap()]);
    args.extend_from_slice(extra);
    gcs(dir, &args)
}

/// Every frame of a tlog, decoded.
fn messages(tlog: &Path) -> Vec<(mavlink::MavHeader, mavlink::dialects::ardupilotmega::MavMessage)> {
    let f = std::fs::File::open(tlog).unwrap();
    let recs: Vec<_> =
        laplass_protocol::tlog::TlogReader::new(std::io::BufReader::new(f)).collect::<Result<_, _>>().unwrap();
    recs.iter()
        .flat_map(|r| laplass_protocol::signing::split_frames(&r.frame).0)
        .filter_map(|raw| laplass_protocol::signing::decode(&raw).ok())
        .collect()
}

#[test]
fn flies_a_short_identification_program_inside_its_box() {
    use mavlink::dialects::ardupilotmega::MavMessage;
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report, tlog) =
        (tmp.path().join("vehicle.json"), tmp.path().join("report.json"), tmp.path().join("gcs.tlog"));
    // At rest in the air at the box's centre, as --sim places it.
    let mut v = bare_vehicle(tmp.path(), port, &summary, &["--place=0,0,-2", "--ground-z=10"]);
    let c = identify(tmp.path(), port, &report, &tlog, &["--seed", "7"]);
    let (code, stdout, stderr) = run(c, Duration::from_secs(120));
    stop(&mut v);
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["ending"], "flown", "{}", r["reason"]);
    assert!(stderr.contains("Fly this identification program") && stderr.contains("[y/N] yes (--yes)"), "{stderr}");
    assert!(stdout.contains("maneuvers"), "the report shows the program");
    let program = &r["identification"];
    let flown_s = program["duration_s"].as_f64().unwrap();
    assert!((20.0..60.0).contains(&flown_s), "{program}");

    // The vehicle's own record: offboard by command, every setpoint it took and every
    // position it flew inside the box, holding at the end.
    let s = json(&summary);
    let ap = &s["autopilot"];
    assert!(
        ap["mode_changes"].as_array().unwrap().iter().any(|c| c["to"] == "OFFBOARD" && c["reason"] == "command"),
        "{}",
        ap["mode_changes"]
    );
    assert_eq!(ap["mode"], "HOLD", "the flight ends holding");
    assert_eq!(ap["setpoints"]["rejected"], 0);
    let received = messages(&tmp.path().join("vehicle.tlog"));
    let setpoints: Vec<[f64; 3]> = received
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => Some([t.x as f64, t.y as f64, t.z as f64]),
            _ => None,
        })
        .collect();
    assert!(setpoints.len() as f64 > 20.0 * flown_s, "{} setpoints in {flown_s} s", setpoints.len());
    assert!(
        setpoints.iter().all(|&p| inside(p)),
        "a setpoint outside the box: {:?}",
        setpoints.iter().find(|&&p| !inside(p))
    );
    let path = s["path"].as_array().unwrap();
    assert!(path.len() as f64 > 5.0 * flown_s, "{} path points", path.len());
    for q in path {
        let p = ["x", "y", "z"].map(|k| q[k].as_f64().unwrap());
        assert!(inside(p), "the vehicle flew outside the box: {q}");
    }

    // The ground station's tlog as training data: poses and rotor speeds over the flight.
    let (flight, read) = laplass_flightlog::read_tlog(&tlog).unwrap();
    println!("tlog as a flight: {read:?}");
    assert_eq!((read.non_finite, read.undecodable), (0, 0), "{read:?}");
    let rpm = flight.rpm.as_ref().expect("rotor speeds in the tlog");
    let span = |a: i64, b: i64| (b - a) as f64 * 1e-6;
    let poses_s = span(flight.poses[0].t_us, flight.poses.last().unwrap().t_us);
    let rpm_s = span(rpm[0].t_us, rpm.last().unwrap().t_us);
    assert!(poses_s > flown_s && (poses_s - rpm_s).abs() < 1.0, "{poses_s} s of poses, {rpm_s} s of rotor speeds");
    // The targets the vehicle's controller tracked, on the vehicle's clock over the program:
    // each one a setpoint the station sent, so inside the box.
    let targets = flight.targets.as_ref().expect("position targets in the tlog");
    let targets_s = span(targets[0].t_us, targets.last().unwrap().t_us);
    assert!(targets_s > 0.9 * flown_s, "{targets_s} s of targets over {flown_s} s of program");
    assert!(targets.iter().all(|t| inside(t.position_ned)), "a target outside the box");
    let mut speeds: Vec<f32> = rpm.iter().flat_map(|r| r.rpm).collect();
    speeds.sort_by(f32::total_cmp);
    assert!(speeds[speeds.len() / 2] > 1000.0, "the rotors turn in flight");
    // A fast stretch, and after it (braking) a hover: below 0.1 m/s for at least a second.
    let v: Vec<(i64, f64)> = flight
        .velocities_ned()
        .iter()
        .zip(&flight.poses)
        .map(|(v, p)| (p.t_us, (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()))
        .collect();
    let fastest = v.iter().map(|x| x.1).fold(0.0, f64::max);
    assert!(fastest > 1.8, "fastest {fastest:.2} m/s of a 3 m/s limit");
    let fast_at = v.iter().position(|x| x.1 > 1.5).unwrap();
    let mut still_since = None;
    let hovered = v[fast_at..].iter().any(|&(t, speed)| {
        if speed >= 0.1 {
            still_since = None;
            return false;
        }
        span(*still_since.get_or_insert(t), t) >= 1.0
    });
    assert!(hovered, "no hover after the fast stretch");
    // The IMU at the rate asked for (50 Hz), beside the other streams.
    let imu =
        messages(&tlog).iter().filter(|(h, m)| h.system_id == 1 && matches!(m, MavMessage::HIGHRES_IMU(_))).count();
    assert!(imu as f64 > 25.0 * flown_s, "{imu} HIGHRES_IMU in {flown_s} s");
}

#[test]
fn a_link_cut_mid_program_ends_it_holding() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = bare_vehicle(
        tmp.path(),
        port,
        &summary,
        &["--place=0,0,-2", "--ground-z=10", "--cut-after-offboard", "3", "--cut-for", "5"],
    );
    let c = identify(tmp.path(), port, &report, &tmp.path().join("gcs.tlog"), &[]);
    let (code, _, stderr) = run(c, Duration::from_secs(120));
    stop(&mut v);
    let r = json(&report);
    assert_eq!((code, r["ending"].as_str()), (2, Some("aborted")), "{}", r["reason"]);
    assert!(stderr.contains("LINK LOST"), "the loss is shown");
    assert!(r["reason"].as_str().unwrap().contains("not re-armed, flight not resumed"), "{}", r["reason"]);
    let s = json(&summary);
    assert_eq!(s["autopilot"]["mode"], "HOLD");
    let offboards = s["autopilot"]["mode_changes"].as_array().unwrap().iter().filter(|c| c["to"] == "OFFBOARD").count();
    assert_eq!(offboards, 1, "the program is not resumed after the cut");
}

#[test]
fn bad_boxes_and_speed_limits_are_refused_before_connecting() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["--box=3,-3,-3.5,-3,3,-0.5", "--speed-max", "3"], "--box: the north extent 3 .. -3 is inverted"),
        (&["--box=-3,-3,-3.5,3,3,-3.5", "--speed-max", "3"], "--box: the down extent -3.5 .. -3.5 is empty"),
        (&["--box=-3,-3,NaN,3,3,-0.5", "--speed-max", "3"], "--box: NaN is not a finite number"),
        (&["--box=-0.5,-3,-3.5,0.5,3,-0.5", "--speed-max", "3"], "too small to fly in"),
        (&["--box=-3,-3,-3.5,3,3,-0.5", "--speed-max", "0"], "--speed-max must be a speed above 0"),
        (&["--speed-max", "3"], "--box is required"),
    ];
    let port = free_port().to_string();
    for (args, want) in cases {
        let tlog = tmp.path().join("never.tlog");
        let mut all = vec!["identify", "--connect", &port, "--yes", "--tlog", tlog.to_str().unwrap()];
        all.extend_from_slice(args);
        let (code, _, stderr) = run(gcs(tmp.path(), &all), Duration::from_secs(20));
        assert_eq!(code, 1, "{args:?}");
        assert!(stderr.contains(want), "wanted `{want}` in {stderr}");
        assert!(!tlog.exists(), "nothing was opened for {args:?}");
    }
}
