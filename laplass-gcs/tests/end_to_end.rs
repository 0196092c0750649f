//! End to end with `--sim`: the ground station starts the sitl-replay vehicle at the Dubins
//! mission's start, plans from its live state, switches it to offboard, streams the plan and
//! reaches the goal box. Checked from both sides: the ground station's report and the
//! vehicle's own summary (mode changes, setpoints as received, goal, collisions), and the
//! tlog read back record by record and as training data. And the same flight with a vehicle that speaks MAVLink 1.

mod common;

use common::*;
use std::time::Duration;

#[test]
fn flies_the_dubins_mission_with_yes() {
    let tmp = tempfile::tempdir().unwrap();
    let (report, summary, tlog) =
        (tmp.path().join("report.json"), tmp.path().join("vehicle.json"), tmp.path().join("gcs.tlog"));
    let m = mission("dubins.yaml");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            m.to_str().unwrap(),
            "--sim",
            "--yes",
            "--report",
            report.to_str().unwrap(),
            "--sim-summary",
            summary.to_str().unwrap(),
            "--tlog",
            tlog.to_str().unwrap(),
        ],
    );
    let (code, stdout, stderr) = run(c, Duration::from_secs(50));
    assert_eq!(code, 0, "exit code");
    assert!(
        stderr.contains("risk") && stderr.contains("clearance") && stderr.contains("[y/N] yes (--yes)"),
        "the plan summary and the question are shown"
    );
    assert!(stdout.contains("goal        reached"));

    let r = json(&report);
    assert_eq!(r["ending"], "reached");
    assert_eq!(r["reached"], true);
    let min_clearance = r["min_clearance_m"].as_f64().unwrap();
    assert!(min_clearance > 0.0, "touched an obstacle: {min_clearance}");
    let plan = &r["plans"][0]["summary"];
    assert!(plan["risk"].as_f64().unwrap() <= plan["risk_bound"].as_f64().unwrap());
    check_timing(&r["plans"][0]["timing"]);
    let sp = &r["setpoints"];
    println!(
        "ground station: {} setpoints at {:.2} Hz, jitter {:.2} ms std, {:.2} ms max",
        sp["count"],
        sp["rate_hz"].as_f64().unwrap(),
        sp["jitter_std_ms"].as_f64().unwrap(),
        sp["jitter_max_ms"].as_f64().unwrap()
    );

    // The vehicle's side (written when the ground station stopped it).
    let s = json(&summary);
    let ap = &s["autopilot"];
    let to_offboard =
        ap["mode_changes"].as_array().unwrap().iter().any(|c| c["to"] == "OFFBOARD" && c["reason"] == "command");
    assert!(to_offboard, "vehicle entered offboard: {}", ap["mode_changes"]);
    let v = &ap["setpoints"];
    let (rate, std, p95, max) = (
        v["rate_hz"].as_f64().unwrap(),
        v["interval_std_ms"].as_f64().unwrap(),
        v["interval_p95_ms"].as_f64().unwrap(),
        v["interval_max_ms"].as_f64().unwrap(),
    );
    println!(
        "vehicle: {} setpoints at {rate:.2} Hz, interval std {std:.2} ms, p95 {p95:.2} ms, max {max:.2} ms",
        v["count"]
    );
    // Behaviour, not timing (the machine may be busy; `laplass-gcs` benchmarks measure the
    // jitter): the stream ran at about its rate and never paused long enough for PX4 to leave
    // offboard (COM_OF_LOSS_T, 1 s).
    assert!(rate > 30.0 && rate < 70.0, "promised 50 Hz, vehicle saw {rate:.2} Hz");
    assert!(max < 1000.0, "the stream paused {max:.0} ms at the vehicle (std {std:.2} ms)");
    assert_eq!(v["rejected"], 0);
    assert_eq!(s["goal"]["reached"], true, "the vehicle's own monitor saw the goal box");
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
    assert_eq!(ap["armed"], true);
    assert_eq!(ap["mode"], "HOLD", "holds at the goal");

    // The tlog: both directions, every record a whole frame.
    let f = std::fs::File::open(&tlog).unwrap();
    let recs: Vec<_> =
        laplass_protocol::tlog::TlogReader::new(std::io::BufReader::new(f)).collect::<Result<_, _>>().unwrap();
    let from = |sys: u8| recs.iter().filter(|r| r.frame[5] == sys).count();
    assert!(from(255) > 100 && from(1) > 100, "ours {} theirs {}", from(255), from(1));
    assert_eq!(recs.len() as u64, r["traffic"]["tlog_records"].as_u64().unwrap());

    // The same tlog as training data (`laplass train --data FILE.tlog`): the vehicle's poses and
    // rotor speeds over the whole run, on its own clock.
    let (flight, read) = laplass_flightlog::read_tlog(&tlog).unwrap();
    println!("tlog as a flight: {read:?}");
    assert_eq!(read.vehicle, Some((1, 1)));
    // (A repeated time stamp is possible: a message requested once beside its stream.)
    assert_eq!((read.non_finite, read.undecodable), (0, 0), "{read:?}");
    let rpm = flight.rpm.as_ref().unwrap();
    let span = |t: &[i64]| (t[t.len() - 1] - t[0]) as f64 * 1e-6;
    let (poses, rotors) =
        (flight.poses.iter().map(|p| p.t_us).collect::<Vec<_>>(), rpm.iter().map(|r| r.t_us).collect::<Vec<_>>());
    assert!(
        span(&poses) > 2.0 && (span(&poses) - span(&rotors)).abs() < 0.5,
        "{} s of poses, {} s of rotor speeds",
        span(&poses),
        span(&rotors)
    );
    // The rotors turn in flight: the hovering Blackbird needs several thousand rpm.
    let mut speeds: Vec<f32> = rpm.iter().flat_map(|r| r.rpm).collect();
    speeds.sort_by(f32::total_cmp);
    assert!(speeds[speeds.len() / 2] > 1000.0, "median rotor speed {} rpm", speeds[speeds.len() / 2]);
}

/// The report's account of the time from the vehicle's state to the first setpoint adds up
/// and runs forward (what it is, not how fast: timing is printed, not asserted).
fn check_timing(t: &serde_json::Value) {
    let f = |k: &str| t[k].as_f64().unwrap_or_else(|| panic!("timing.{k} missing: {t}"));
    println!(
        "state to first setpoint: {:.1} ms = planning {:.1} + operator {:.1} + vehicle setup {:.1} + ground station {:.1} (state age {:.1}, stream start {:.1})",
        f("total_ms"), f("planning_ms"), f("operator_ms"), f("vehicle_setup_ms"), f("overhead_ms"), f("state_age_ms"), f("stream_wait_ms")
    );
    assert!(
        f("state_s") <= f("plan_start_s")
            && f("plan_start_s") <= f("plan_end_s")
            && f("plan_end_s") <= f("first_setpoint_s"),
        "{t}"
    );
    assert!(((f("first_setpoint_s") - f("state_s")) * 1e3 - f("total_ms")).abs() < 1e-2, "{t}");
    assert!(((f("plan_end_s") - f("plan_start_s")) * 1e3 - f("planning_ms")).abs() < 1e-2, "{t}");
    let parts = f("planning_ms") + f("operator_ms") + f("vehicle_setup_ms") + f("overhead_ms");
    assert!((parts - f("total_ms")).abs() < 1e-2, "the parts add up to the total: {t}");
    assert!(f("overhead_ms") >= f("state_age_ms") + f("stream_wait_ms") - 1e-2 && f("stream_wait_ms") >= 0.0, "{t}");
    assert!(((f("plan_start_s") - f("state_s")) * 1e3 - f("state_age_ms")).abs() < 1e-2, "{t}");
    // The vehicle hovered in the air: offboard switch only, no arming or climb, and --yes.
    assert!(f("vehicle_setup_ms") > 0.0, "{t}");
}

#[test]
fn flies_with_a_mavlink1_vehicle() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report, tlog) =
        (tmp.path().join("vehicle.json"), tmp.path().join("report.json"), tmp.path().join("gcs.tlog"));
    let m = mission("dubins.yaml");
    let mut v = vehicle(tmp.path(), port, &m, &summary, &["--place=0,0,-1.5", "--ground-z=10", "--mavlink", "1"]);
    let c = gcs_to(
        tmp.path(),
        &m,
        port,
        &["--yes", "--report", report.to_str().unwrap(), "--tlog", tlog.to_str().unwrap()],
    );
    let (code, _, _) = run(c, Duration::from_secs(50));
    stop(&mut v);
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["reached"], true);
    assert_eq!(r["vehicle"]["mavlink_version"], 1);
    let s = json(&summary);
    assert_eq!(s["replay"]["mavlink_version"], 1);
    assert!(s["replay"]["v2_only_not_sent"].as_u64().unwrap() > 0, "ODOMETRY and ESC_STATUS have no MAVLink 1 form");
    assert_eq!(s["goal"]["reached"], true);
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
    assert!(s["autopilot"]["setpoints"]["rate_hz"].as_f64().unwrap() > 30.0);
    // Every frame from the vehicle was MAVLink 1 (0xFE), every one of ours MAVLink 2 (0xFD).
    let f = std::fs::File::open(&tlog).unwrap();
    let recs: Vec<_> =
        laplass_protocol::tlog::TlogReader::new(std::io::BufReader::new(f)).collect::<Result<_, _>>().unwrap();
    let theirs: Vec<_> = recs.iter().filter(|r| r.frame[0] == 0xFE).collect();
    assert!(
        theirs.len() > 100 && theirs.iter().all(|r| r.frame[3] == 1),
        "{} MAVLink 1 frames, all from system 1",
        theirs.len()
    );
    assert!(
        recs.iter().filter(|r| r.frame[0] == 0xFD).all(|r| r.frame[5] == 255),
        "no MAVLink 2 frame came from the vehicle"
    );
}

/// The learned quadrotor mission with `--sim`: the vehicle is placed in flight in the
/// mission's start state (a logged clover-flight state) and held there until offboard; the
/// ground station plans in the latent space from its live state, streams the planned states
/// with the planned rotor speeds, watches the flight, and the vehicle (the simulator's
/// physics, not the learned model) reaches the goal box without touching the pillar and
/// ends holding. Over many flights with noise: `tests/repeated_flights.rs`.
#[test]
fn flies_the_learned_avoid_mission_from_a_state_in_flight_to_the_goal() {
    let tmp = tempfile::tempdir().unwrap();
    let (report, summary) = (tmp.path().join("report.json"), tmp.path().join("vehicle.json"));
    let m = mission("avoid.yaml");
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            m.to_str().unwrap(),
            "--sim",
            "--yes",
            "--report",
            report.to_str().unwrap(),
            "--sim-summary",
            summary.to_str().unwrap(),
        ],
    );
    let (code, _stdout, stderr) = run(c, Duration::from_secs(90));
    assert!(stderr.contains("latent-space (learned quadrotor model)"), "{stderr}");
    let r = json(&report);
    println!(
        "ending {} ({}); min clearance {}; tracking {}",
        r["ending"], r["reason"], r["min_clearance_m"], r["flight"]
    );
    assert_eq!(r["ending"], "reached", "{}", r["reason"]);
    assert_eq!(code, 0);
    assert!(r["min_clearance_m"].as_f64().unwrap() > 0.0, "the ground station saw the vehicle inside an obstacle");
    let plan = &r["plans"][0]["summary"];
    assert_eq!(plan["status"], "safe");
    assert!(plan["risk"].as_f64().unwrap() <= plan["risk_bound"].as_f64().unwrap());
    // Planned from the live state: where the vehicle was placed, in flight.
    let start = &plan["start"];
    let placed = &laplass_problem::mission::load(&m).unwrap().start.mean;
    assert!(
        (start[0].as_f64().unwrap() - placed[0]).abs() < 0.01 && (start[1].as_f64().unwrap() - placed[1]).abs() < 0.01,
        "{start}"
    );
    check_timing(&r["plans"][0]["timing"]);

    let s = json(&summary);
    let ap = &s["autopilot"];
    assert!(
        ap["mode_changes"].as_array().unwrap().iter().any(|c| c["to"] == "OFFBOARD" && c["reason"] == "command"),
        "{}",
        ap["mode_changes"]
    );
    let v = &ap["setpoints"];
    let (rate, std, max) = (
        v["rate_hz"].as_f64().unwrap(),
        v["interval_std_ms"].as_f64().unwrap(),
        v["interval_max_ms"].as_f64().unwrap(),
    );
    println!("vehicle: {} setpoints at {rate:.2} Hz, interval std {std:.2} ms, max {max:.2} ms", v["count"]);
    assert!(rate > 30.0 && rate < 70.0 && max < 1000.0, "{v}");
    assert!(
        v["by_type"]["SET_ACTUATOR_CONTROL_TARGET"].as_u64().unwrap_or(0) > 0,
        "the planned rotor speeds went out: {v}"
    );
    assert_eq!(ap["mode"], "HOLD", "the flight ends holding");
    assert!(s["collisions"].as_array().unwrap().is_empty(), "the vehicle touched an obstacle: {}", s["collisions"]);
    assert_eq!(s["goal"]["reached"], true, "the vehicle's own record: {}", s["goal"]);
}
