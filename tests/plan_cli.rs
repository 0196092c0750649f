//! `laplass plan` from the outside: the JSON a script reads, the SVG an operator looks at,
//! and what bad input does.

use std::path::{Path, PathBuf};
use std::process::Command;

fn laplass() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_laplass"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("plan_cli");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

#[test]
fn plan_json_and_svg() {
    let svg = scratch("dubins.svg");
    let out = laplass()
        .args(["plan", "--mission", "missions/dubins.yaml", "--json", "--seed", "3", "--svg"])
        .arg(&svg)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "safe");
    let delta = v["risk_bound"].as_f64().unwrap();
    assert!(v["risk"].as_f64().unwrap() <= delta);
    let (mc, se) = (v["mc_risk"].as_f64().unwrap(), v["mc_std_error"].as_f64().unwrap());
    assert!(mc <= delta + 3.0 * se);
    assert!(v["mc_samples"].as_u64().unwrap() >= 100_000);
    assert_ne!(v["mc_seed"], v["seed"]);
    assert!(v["cost"].as_f64().unwrap() > 0.0);
    // The floor: the same problem without obstacles costs less.
    assert!(v["floor_cost"].as_f64().unwrap() < v["cost"].as_f64().unwrap());
    // Refinement ran after the loop's safe plan and says what it tried.
    let refinement = &v["refinement"];
    let tried = v["refine_iterations"].as_u64().unwrap();
    assert_eq!(refinement["trials"].as_array().unwrap().len() as u64, tried);
    assert!(tried >= 1 && refinement["unrefined_cost"].as_f64().unwrap() >= v["cost"].as_f64().unwrap());
    let scale = refinement["scale"].as_f64().unwrap();
    assert!(scale > 0.0 && scale <= 1.0);
    assert!(v["iterations"].as_u64().unwrap() >= 1);
    assert!(v["plan_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(v["controls"].as_array().unwrap().len(), 20);
    assert_eq!(v["states"].as_array().unwrap().len(), 21);
    assert_eq!(v["flow_tube"].as_array().unwrap().len(), 21);
    assert_eq!(v["goal_reached"], true);
    // Every iteration but the last, safe one added at least one safety constraint.
    let added = v["safety_constraints"].as_array().unwrap().iter().filter(|c| !c["iteration"].is_null()).count();
    assert!(added + 1 >= v["iterations"].as_u64().unwrap() as usize);

    let drawing = std::fs::read_to_string(&svg).unwrap();
    assert!(drawing.starts_with("<svg"));
    assert!(drawing.contains("obstacle 0") && drawing.contains("obstacle 1"));
}

#[test]
fn plan_summary_is_readable() {
    let out = laplass().args(["plan", "--mission", "missions/dubins.yaml"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for line in ["status      safe", "mc risk", "cost", "iterations", "plan time", "clearance"] {
        assert!(text.contains(line), "missing {line:?} in\n{text}");
    }
}

#[test]
fn bad_mission_fails_with_file_and_line_and_writes_nothing() {
    let bad = scratch("bad.yaml");
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml")).unwrap();
    std::fs::write(&bad, text.replace("risk_bound: 0.1", "risk_bound: 1.5")).unwrap();
    let svg = scratch("never.svg");
    let out = laplass().args(["plan", "--mission"]).arg(&bad).arg("--svg").arg(&svg).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    let line = text.lines().position(|l| l.starts_with("risk_bound")).unwrap() + 1;
    assert!(err.contains(&format!("bad.yaml:{line}: risk_bound")), "{err}");
    assert!(!svg.exists());
    assert!(out.stdout.is_empty());
}

#[test]
fn infeasible_plan_exits_2_with_the_reason() {
    let m = scratch("slow.yaml");
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml")).unwrap();
    std::fs::write(&m, text.replace("max: [2.0, 3.14159]", "max: [0.2, 3.14159]")).unwrap();
    let out = laplass().args(["plan", "--json", "--mission"]).arg(&m).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "infeasible");
    assert!(v["reason"].as_str().unwrap().contains("goal"));
}

#[test]
fn refine_false_leaves_the_loops_plan() {
    let m = scratch("no_refine.yaml");
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/dubins.yaml")).unwrap();
    std::fs::write(&m, text.replace("max_iterations: 20}", "max_iterations: 20, refine: false}")).unwrap();
    let out = laplass().args(["plan", "--json", "--seed", "3", "--mission"]).arg(&m).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["refine_iterations"], 0);
    assert!(v["refinement"].is_null());
    // The plan is the loop's last candidate.
    let history = v["history"].as_array().unwrap();
    assert_eq!(history.last().unwrap()["cost"], v["cost"]);
}
