//! Repeated closed-loop flights of a mission (the Dubins one unless told otherwise): the
//! issue's "collision rate at most delta, goal reached in at least 90 %" over many runs, not
//! one.
//!
//! Each flight has its own seed for the vehicle's process noise (`sitl-replay --sim --noise`)
//! and for the planner's sampling, so the runs differ the way real flights would. Collisions
//! and the goal are the vehicle's own record (its mission monitor), not the ground station's.
//! Ignored by default (5 to 8 s a flight):
//!
//! ```text
//! cargo test -p laplass-gcs --test repeated_flights -- --ignored --nocapture
//! ```
//!
//! The collision rate is judged by its one-sided 95 % upper confidence bound (Clopper-Pearson),
//! not by the observed share: 0 collisions in N flights bounds the rate below
//! 1 − 0.05^(1/N) (about 3/N, the rule of three), which is below the Dubins mission's
//! delta = 0.1 from N = 29 on; fewer flights cannot show the bound holds, and the test says
//! how many would. The Dubins mission's flights are not collision-free: the flights with
//! seeds 1026 and 1052 graze an obstacle (at most 6 cm deep) in every run so far, and with 2
//! collisions the bound needs about 100 flights to fall below 0.1 (2 in 120: 0.0515). Hence
//! the default N of 120.
//!
//! `LAPLASS_FLIGHTS` (default 120) sets N, `LAPLASS_FLIGHT_NOISE` the noise scale (default 1,
//! sitl-replay's gusty-indoor level), and `LAPLASS_FLIGHT_LOSS` link faults in both directions
//! (loss, duplicates and reordering each with that probability; default 0), which also counts
//! false link losses. `LAPLASS_FLIGHT_MISSION` (default `dubins.yaml`) names another mission
//! in `missions/`: a learned one (`avoid.yaml`, delta 0.05) needs N >= 59 for the bound.
//! `LAPLASS_FLIGHT_SEED` (default 1000) is the first flight's seed (flight `k` has seed
//! `LAPLASS_FLIGHT_SEED + k`), to fly one flight of a series again.
//! `LAPLASS_FLIGHT_GCS_ARGS` adds ground-station flags (split at spaces), e.g.
//! `--replan-period 0.5` for receding-horizon flights; each flight's in-flight replans and
//! the stream as the vehicle received it are printed too.

mod common;

use common::*;
use std::time::Duration;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    match std::env::var(name) {
        Ok(v) => v.parse().unwrap_or_else(|_| panic!("{name}={v} cannot be read")),
        Err(_) => default,
    }
}

/// P(X ≤ k) for X ~ Binomial(n, p).
fn binomial_cdf(k: usize, n: usize, p: f64) -> f64 {
    if p >= 1.0 {
        return if k >= n { 1.0 } else { 0.0 };
    }
    let mut term = (1.0 - p).powi(n as i32);
    let mut sum = term;
    for i in 0..k.min(n) {
        term *= (n - i) as f64 / (i + 1) as f64 * p / (1.0 - p);
        sum += term;
    }
    sum.min(1.0)
}

/// One-sided upper confidence bound (level 1 − `alpha`) on a rate from `k` events in `n`
/// trials, Clopper-Pearson: the p at which seeing `k` or fewer has probability `alpha`.
/// For k = 0 it is 1 − alpha^(1/n).
fn clopper_pearson_upper(k: usize, n: usize, alpha: f64) -> f64 {
    if k >= n {
        return 1.0;
    }
    let (mut lo, mut hi) = (k as f64 / n as f64, 1.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if binomial_cdf(k, n, mid) > alpha {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// The fewest flights with no collision whose upper bound is below `delta`.
fn flights_to_bound(delta: f64, alpha: f64) -> usize {
    (alpha.ln() / (1.0 - delta).ln()).floor() as usize + 1
}

#[test]
fn upper_bounds_of_a_rate() {
    assert!((clopper_pearson_upper(0, 30, 0.05) - (1.0 - 0.05f64.powf(1.0 / 30.0))).abs() < 1e-9);
    assert!((clopper_pearson_upper(0, 30, 0.05) - 0.0950).abs() < 1e-4, "about the rule of three, 3/30");
    // 1 of 30: (1 − p)^30 + 30 p (1 − p)^29 = 0.05 at p = 0.1486.
    assert!((clopper_pearson_upper(1, 30, 0.05) - 0.1486).abs() < 1e-3);
    assert_eq!(clopper_pearson_upper(5, 5, 0.05), 1.0);
    assert_eq!(flights_to_bound(0.1, 0.05), 29);
    assert!(clopper_pearson_upper(0, 29, 0.05) < 0.1 && clopper_pearson_upper(0, 28, 0.05) > 0.1);
}

/// Wilson score interval (95 %) for `k` of `n`.
fn wilson(k: usize, n: usize) -> (f64, f64) {
    let (k, n, z) = (k as f64, n as f64, 1.96f64);
    let p = k / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / (1.0 + z * z / n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[test]
#[ignore = "minutes: run with --ignored"]
fn collision_rate_and_goal_share_over_repeated_flights() {
    let n: usize = env_or("LAPLASS_FLIGHTS", 120);
    assert!(n > 0, "LAPLASS_FLIGHTS must be at least 1");
    let noise: f64 = env_or("LAPLASS_FLIGHT_NOISE", 1.0);
    let loss: f64 = env_or("LAPLASS_FLIGHT_LOSS", 0.0);
    let name: String = env_or("LAPLASS_FLIGHT_MISSION", "dubins.yaml".to_string());
    let extra: String = env_or("LAPLASS_FLIGHT_GCS_ARGS", String::new());
    let seed0: usize = env_or("LAPLASS_FLIGHT_SEED", 1000);
    let m = mission(&name);
    let loaded = laplass_problem::mission::load(&m).unwrap();
    let delta = loaded.risk_bound;
    // A learned mission starts in flight, in its start state, held until offboard (as
    // `laplass-gcs --sim` places it); a 2-D one at rest 1.5 m up at the origin.
    let place = match &loaded.model {
        laplass_problem::mission::ModelSpec::Learned(_) => {
            format!("--place={}", loaded.start.mean.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","))
        }
        laplass_problem::mission::ModelSpec::Dubins { .. } => "--place=0,0,-1.5".to_string(),
    };
    // As `--sim` does: the vehicle is sitl-replay's Blackbird, so the planned rotor speeds go
    // out as SET_ACTUATOR_CONTROL_TARGET on its scale.
    let rpm_max = blackbird::quadrotor::params::QuadrotorParams::blackbird().rpm_max.to_string();
    let (mut collided, mut reached, mut false_losses) = (0, 0, 0);
    let mut overheads = Vec::new();
    let (mut spliced, mut requested, mut stream_std, mut stream_max) = (0, 0, Vec::new(), Vec::new());
    println!("{n} flights of {name}, noise {noise}, link faults {loss}, risk bound {delta}, flags {extra:?}");
    println!("flight  ending       vehicle-goal  collisions  min-clearance  link-losses  overhead-ms (state age)  replans (spliced)  stream std/max ms");
    for k in 0..n {
        let tmp = tempfile::tempdir().unwrap();
        let port = free_port();
        let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
        let seed = (seed0 + k).to_string();
        let (noise, loss) = (noise.to_string(), loss.to_string());
        let mut gcs_args = vec![
            "--yes",
            "--seed",
            &seed,
            "--report",
            report.to_str().unwrap(),
            "--tlog",
            "t.tlog",
            "--rotor-rpm-max",
            &rpm_max,
        ];
        gcs_args.extend(extra.split_whitespace());
        let mut args = vec![place.as_str(), "--ground-z=10", "--noise", &noise, "--seed", &seed];
        if loaded.model.position_dim() == 3 {
            args.push("--pause-until-offboard");
        }
        if loss != "0" {
            args.extend(["--loss", &loss, "--dup", &loss, "--reorder", &loss]);
        }
        let mut v = vehicle(tmp.path(), port, &m, &summary, &args);
        let c = gcs_to(tmp.path(), &m, port, &gcs_args);
        let (code, _, stderr) = run_quietly(c, Duration::from_secs(90));
        stop(&mut v);
        let s = json(&summary);
        let r = json(&report);
        let hit = !s["collisions"].as_array().unwrap().is_empty();
        let goal = s["goal"]["reached"].as_bool().unwrap();
        let losses = r["link_events"].as_array().unwrap().iter().filter(|e| e["event"] == "lost").count();
        let overhead = r["plans"][0]["timing"]["overhead_ms"].as_f64();
        let state_age = r["plans"][0]["timing"]["state_age_ms"].as_f64();
        let replans = r["in_flight_replans"].as_array().unwrap();
        let spliced_here = replans.iter().filter(|x| x["outcome"] == "spliced").count();
        let sp = &s["autopilot"]["setpoints"];
        let (std, max) =
            (sp["interval_std_ms"].as_f64().unwrap_or(f64::NAN), sp["interval_max_ms"].as_f64().unwrap_or(f64::NAN));
        (spliced, requested) = (spliced + spliced_here, requested + replans.len());
        stream_std.push(std);
        stream_max.push(max);
        collided += usize::from(hit);
        reached += usize::from(goal);
        false_losses += losses;
        overheads.extend(overhead);
        println!(
            "{k:>6}  {:<11}  {:<12}  {:<10}  {:>13}  {losses:>11}  {:>11} ({})  {:>7} ({spliced_here})  {std:.2}/{max:.1}",
            r["ending"].as_str().unwrap_or("?"),
            goal,
            s["collisions"].as_array().unwrap().len(),
            r["min_clearance_m"].as_f64().map_or("-".into(), |c| format!("{c:.3}")),
            overhead.map_or("-".into(), |o| format!("{o:.1}")),
            state_age.map_or("-".into(), |o| format!("{o:.1}")),
            replans.len()
        );
        for stop in r["stops"].as_array().into_iter().flatten() {
            println!(
                "        seed {seed}: left the tube, stopped {} (predicted clearance along the plan {:.3} m, in place {:.3} m)",
                stop["kind"], stop["along_plan_clearance_m"], stop["in_place_clearance_m"]
            );
        }
        // A collision, or a replan that was not spliced: what became of each replan.
        if hit || spliced_here < replans.len() {
            let outcomes: Vec<String> = replans
                .iter()
                .map(|x| format!("{}@{}:{}", x["outcome"].as_str().unwrap_or("?"), x["handover_knot"], x["horizon"]))
                .collect();
            println!(
                "        seed {seed}: hold replans {}, in flight {outcomes:?}; vehicle collisions {}",
                r["replans"], s["collisions"]
            );
        }
        if code != Some(0) {
            println!(
                "        exit {code:?}: {}\n        {}",
                r["reason"],
                stderr.lines().rev().take(3).collect::<Vec<_>>().join(" | ")
            );
        }
    }
    let (c_lo, c_hi) = wilson(collided, n);
    let c_upper = clopper_pearson_upper(collided, n, 0.05);
    let (g_lo, g_hi) = wilson(reached, n);
    overheads.sort_by(f64::total_cmp);
    println!(
        "collision rate {collided}/{n} = {:.3} (95 % {c_lo:.3}..{c_hi:.3}); risk bound {delta}",
        collided as f64 / n as f64
    );
    println!(
        "collision rate one-sided 95 % upper bound (Clopper-Pearson) {c_upper:.4} {} delta {delta}",
        if c_upper <= delta { "<=" } else { ">" }
    );
    println!(
        "goal reached   {reached}/{n} = {:.3} (95 % {g_lo:.3}..{g_hi:.3}); required 0.9",
        reached as f64 / n as f64
    );
    println!("link losses declared: {false_losses}");
    println!("in-flight replans: {requested} requested, {spliced} spliced");
    for v in [&mut stream_std, &mut stream_max] {
        v.sort_by(f64::total_cmp);
    }
    println!(
        "stream at the vehicle: interval std median {:.2} ms (worst {:.2}), largest gap median {:.1} ms (worst {:.1})",
        stream_std[n / 2],
        stream_std[n - 1],
        stream_max[n / 2],
        stream_max[n - 1]
    );
    if let (Some(lo), Some(hi)) = (overheads.first(), overheads.last()) {
        println!(
            "state-to-setpoint overhead beyond planning: {lo:.1}..{hi:.1} ms, median {:.1} ms",
            overheads[overheads.len() / 2]
        );
    }
    assert!(collided as f64 / n as f64 <= delta, "collision rate above the risk bound");
    assert!(
        c_upper <= delta,
        "{collided} collisions in {n} flights do not bound the collision rate below delta {delta} (95 % upper bound {c_upper:.4}); with no collision that takes at least {} flights (LAPLASS_FLIGHTS)",
        flights_to_bound(delta, 0.05)
    );
    assert!(reached as f64 / n as f64 >= 0.9, "goal reached in fewer than 90 % of flights");
}
