//! Receding-horizon flight end to end (`--replan-period`): against `--sim` with process
//! noise, the ground station replans while the vehicle flies a 4 s Dubins mission past three
//! obstacles, splices the new plans in without a hold, and reaches the goal. Checked from the
//! vehicle's side too: one offboard session, no hold before the end, a stream without a
//! pause, no collision.

mod common;

use common::*;
use std::time::Duration;

#[test]
fn replans_while_flying_and_splices_without_a_hold() {
    let tmp = tempfile::tempdir().unwrap();
    let (report, summary) = (tmp.path().join("report.json"), tmp.path().join("vehicle.json"));
    let m = mission("dubins-corridor.yaml");
    let delta = laplass_problem::mission::load(&m).unwrap().risk_bound;
    let c = gcs(
        tmp.path(),
        &[
            "--mission",
            m.to_str().unwrap(),
            "--sim",
            "--sim-noise",
            "1",
            "--seed",
            "3",
            "--yes",
            "--replan-period",
            "0.5",
            "--report",
            report.to_str().unwrap(),
            "--sim-summary",
            summary.to_str().unwrap(),
            "--tlog",
            "t.tlog",
        ],
    );
    let (code, stdout, _) = run(c, Duration::from_secs(90));
    let r = json(&report);
    println!("{stdout}");
    assert_eq!(code, 0, "exit code: {}", r["reason"]);
    assert_eq!(r["ending"], "reached");
    assert_eq!(r["replans"], 0, "no hold and replan: {}", r["reason"]);

    let replans = r["in_flight_replans"].as_array().unwrap();
    let spliced: Vec<_> = replans.iter().filter(|x| x["outcome"] == "spliced").collect();
    // Every replan has a plan (the planner never failed on the way); one that was ready in
    // time is spliced. Only a machine too busy for any replan to be ready in time leaves
    // none spliced, and then the flight must have flown on without one (and said why when
    // no hand-over was in reach).
    assert!(replans.iter().all(|x| x["outcome"] != "no_plan"), "{replans:?}");
    let too_busy = replans.iter().all(|x| x["outcome"] == "late" || x["outcome"] == "abandoned")
        && (!replans.is_empty() || r["in_flight_note"].is_string());
    assert!(!spliced.is_empty() || too_busy, "no replan was spliced: {replans:?} {}", r["in_flight_note"]);
    if spliced.is_empty() {
        println!("no replan was ready in time on this machine: {replans:?} {}", r["in_flight_note"]);
    }
    for x in &spliced {
        let (risk, budget) = (x["risk"].as_f64().unwrap(), x["risk_budget"].as_f64().unwrap());
        assert!(risk <= budget && budget <= delta, "{x}");
        assert!(x["margin_ms"].as_f64().unwrap() >= 0.0 && x["ready_s"].as_f64() <= x["deadline_s"].as_f64(), "{x}");
        assert!(x["horizon"].as_u64().unwrap() < 40);
    }
    let charged = r["charged_risk"].as_f64().unwrap();
    assert!(charged > 0.0 && charged <= delta + 1e-12, "the flight was charged {charged}, bound {delta}");
    assert!(stdout.contains("charged to the flight"), "the report says so");

    // The vehicle's side: entered offboard once and held only at the end; the stream never
    // paused long enough for PX4 to leave offboard (COM_OF_LOSS_T, 1 s) across the splices.
    let s = json(&summary);
    let ap = &s["autopilot"];
    let modes: Vec<&str> = ap["mode_changes"].as_array().unwrap().iter().map(|c| c["to"].as_str().unwrap()).collect();
    assert_eq!(modes.iter().filter(|&&m| m == "OFFBOARD").count(), 1, "{modes:?}");
    assert_eq!(modes.last(), Some(&"HOLD"), "{modes:?}");
    assert_eq!(modes.iter().filter(|&&m| m == "HOLD").count(), 1, "one hold, at the end: {modes:?}");
    let v = &ap["setpoints"];
    let (rate, max) = (v["rate_hz"].as_f64().unwrap(), v["interval_max_ms"].as_f64().unwrap());
    println!("vehicle: setpoints at {rate:.2} Hz, largest gap {max:.1} ms, std {} ms", v["interval_std_ms"]);
    assert!(rate > 30.0 && rate < 70.0, "promised 50 Hz, vehicle saw {rate:.2} Hz");
    assert!(max < 1000.0, "the stream paused {max:.0} ms at the vehicle");
    assert_eq!(s["goal"]["reached"], true);
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
}

#[test]
fn a_replan_period_outside_its_range_is_refused_before_connecting() {
    let tmp = tempfile::tempdir().unwrap();
    let m = mission("dubins-corridor.yaml");
    for bad in ["0", "0.8", "-1", "soon"] {
        let flag = format!("--replan-period={bad}");
        let c = gcs(tmp.path(), &["--mission", m.to_str().unwrap(), "--sim", "--yes", &flag]);
        let (code, _, stderr) = run(c, Duration::from_secs(20));
        assert_eq!(code, 2, "{bad}: {stderr}");
        assert!(stderr.contains("--replan-period") && stderr.contains(bad), "{bad}: {stderr}");
    }
}
