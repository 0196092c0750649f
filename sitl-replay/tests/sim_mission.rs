//! `sitl-replay synth` and `--sim --mission` end to end: the synthetic flight written by the
//! subcommand, simulated for 2 s at 4x from its start on the ground, with a mission whose
//! obstacle encloses the start and whose goal box does not; the summary reports the
//! collision (still inside at the end), the goal not reached, the path and the default tlog.
//! A mission the planner would refuse is refused by the vehicle too, before it starts.

use std::process::Command;

#[test]
fn synth_then_sim_with_a_mission() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_sitl-replay");
    let out = Command::new(bin).args(["synth", "--out"]).arg(tmp.path()).args(["--seed", "2"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let dir = String::from_utf8(out.stdout).unwrap().trim().to_owned();
    assert!(std::path::Path::new(&dir).join("groundTruthPoses.csv").is_file(), "{dir}");

    // The learned avoid mission with its pillar replaced by a pad round the take-off point;
    // the vehicle reads it with the planner's own mission reader.
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let avoid = std::fs::read_to_string(repo.join("missions/avoid.yaml")).unwrap();
    let model = repo.join("models/blackbird-full").canonicalize().unwrap();
    let text = avoid.replace("path: ../models/blackbird-full", &format!("path: {}", model.display())).replace(
        "  - {name: pillar, center: [-2.8, -1.1, -1.55], semi_axes: [0.25, 0.25, 0.8]}",
        "  - {name: pad, center: [0.0, 0.0, -0.9], semi_axes: [0.5, 0.4, 0.3], rotation_deg: [0, 0, 30]}",
    );
    assert!(text.contains("name: pad") && text.contains(&model.display().to_string()));
    let mission = tmp.path().join("m.yaml");
    std::fs::write(&mission, text).unwrap();
    let summary = tmp.path().join("s.json");
    // Port 9 (discard): nobody answers; the run ends after --duration.
    let st = Command::new(bin)
        .args([
            "--log",
            &dir,
            "--connect",
            "udpout:127.0.0.1:9",
            "--sim",
            "--duration",
            "2",
            "--speed",
            "4",
            "--mission",
        ])
        .arg(&mission)
        .arg("--summary")
        .arg(&summary)
        .status()
        .unwrap();
    assert!(st.success());
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let c = &s["collisions"][0];
    assert_eq!(c["obstacle"], "pad");
    assert_eq!(c["entered_s"], 0.0);
    assert!(c["exited_s"].is_null(), "the disarmed vehicle stays on the pad");
    // The vehicle rests 2 cm below the centre: depth along the ray to the top is 0.3 - 0.02.
    assert!((c["max_penetration_m"].as_f64().unwrap() - 0.28).abs() < 0.01, "{c}");
    assert_eq!(s["goal"]["reached"], false);
    assert!((s["sim"]["sim_seconds"].as_f64().unwrap() - 2.0).abs() < 1e-6);
    assert_eq!(s["path"].as_array().unwrap().len(), 20);
    // The default tlog goes next to the summary.
    let tlog = s["tlog"]["path"].as_str().unwrap();
    assert!(tlog.starts_with(tmp.path().to_str().unwrap()) && tlog.ends_with(".tlog"), "{tlog}");
}

#[test]
fn a_mission_the_planner_refuses_is_refused_before_the_vehicle_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let mission = tmp.path().join("partial.yaml");
    // Only the keys the vehicle's monitor uses: no longer a mission of its own dialect.
    std::fs::write(&mission, "name: t\nobstacles:\n  - {center: [0.0, 0.0, -0.9], semi_axes: [0.5, 0.4, 0.3]}\n")
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_sitl-replay"))
        .args(["--log", "no-such-flight", "--connect", "udpout:127.0.0.1:9", "--sim", "--mission"])
        .arg(&mission)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("partial.yaml") && err.contains("required key missing"), "{err}");
}
