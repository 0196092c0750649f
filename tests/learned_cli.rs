//! `laplass train`, `laplass eval-model` and `laplass bench sampler` from the command line,
//! on the committed model and the clover flight (or its synthetic stand-in, see
//! `tests/common`).

use std::path::Path;
use std::process::Command;

mod common;
use common::{clover_dir, temp_dir};

fn laplass() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_laplass"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

const COMMITTED: &str = "models/blackbird-full";

#[test]
fn eval_model_reports_every_model_and_horizon_as_json() {
    let out = laplass()
        .args(["eval-model", "--model", COMMITTED, "--json", "--data"])
        .arg(&clover_dir().0)
        .output()
        .expect("run laplass");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    for m in ["accurate", "latent_linear", "arx", "constant_velocity"] {
        let h = v[m]["horizons"].as_array().unwrap_or_else(|| panic!("{m} horizons"));
        let steps: Vec<u64> = h.iter().map(|h| h["steps"].as_u64().unwrap()).collect();
        assert_eq!(steps, [1, 10, 30, 50], "{m}");
        assert!(h.iter().all(|h| h["position_rms_m"].as_f64().unwrap() >= 0.0));
    }
    let shares: Vec<f64> = v["calibration"].as_array().unwrap().iter().map(|c| c["share"].as_f64().unwrap()).collect();
    assert!(shares.iter().all(|s| (0.0..=1.0).contains(s)), "{shares:?}");
    if clover_dir().1 {
        // the committed model's claims (models/README.md), on the real test split: one step
        // ahead too, where the decoded position's reconstruction error once put it 8 times
        // behind ARX (see laplass::learn::kinematics)
        let rms = |m: &str, k: usize| v[m]["horizons"][k]["position_rms_m"].as_f64().unwrap();
        for k in 0..4 {
            assert!(rms("accurate", k) < rms("arx", k) && rms("accurate", k) < rms("constant_velocity", k), "{k}");
        }
        assert!((0.80..=0.97).contains(&shares[0]), "1-step calibration {}", shares[0]);
    }
}

#[test]
fn a_missing_model_is_an_error_that_says_what_to_do() {
    let out = laplass()
        .args(["eval-model", "--model", "models/no-such-model", "--data"])
        .arg(&clover_dir().0)
        .output()
        .expect("run laplass");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("models/no-such-model") && err.contains("laplass train"), "{err}");
}

#[test]
fn train_refuses_a_model_step_off_the_grid_and_writes_nothing() {
    let dir = temp_dir("cli-train").join("m");
    let out = laplass()
        .args(["train", "--step-ms", "15", "--out"])
        .arg(&dir)
        .arg("--data")
        .arg(&clover_dir().0)
        .output()
        .expect("run laplass");
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--step-ms 15"));
    assert!(!dir.exists());
}

/// Two processes, because libtorch's generator is global: two trainings running at once in
/// one process (as parallel tests do) draw from it in turn.
#[test]
fn train_is_reproducible_from_the_seed() {
    let run = |tag: &str| {
        let dir = temp_dir(tag).join("m");
        let out = laplass()
            .args([
                "train",
                "--epochs",
                "2",
                "--linear-epochs",
                "1",
                "--width",
                "16",
                "--horizon",
                "5",
                "--seed",
                "9",
                "--out",
            ])
            .arg(&dir)
            .arg("--data")
            .arg(&clover_dir().0)
            .output()
            .expect("run laplass");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        std::fs::read(dir.join("accurate.safetensors")).expect("weights written")
    };
    assert!(run("seed-a") == run("seed-b"), "two runs with the same seed wrote different weights");
}

#[test]
fn bench_sampler_prints_rates() {
    assert!(Path::new(env!("CARGO_MANIFEST_DIR")).join(COMMITTED).is_dir());
    // the committed model, and an untrained one of another architecture
    for extra in [&[][..], &["--layers", "3", "--width", "40"][..]] {
        let out = laplass()
            .args([
                "bench",
                "sampler",
                "--model",
                COMMITTED,
                "--samples",
                "500",
                "--steps",
                "5",
                "--repeats",
                "1",
                "--json",
            ])
            .args(extra)
            .output()
            .expect("run laplass");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        assert!(v["matmul_gflops"].as_f64().unwrap() > 0.0);
        let backends = v["backends"].as_array().expect("one timing per backend");
        let names: Vec<&str> = backends.iter().map(|b| b["backend"].as_str().unwrap()).collect();
        assert_eq!(names, ["tch", "cpu"]);
        for b in backends {
            assert!(b["trajectory_steps_per_s"].as_f64().unwrap() > 0.0);
            assert!(b["percent_of_matmul"].as_f64().unwrap() > 0.0);
        }
        let width = if extra.is_empty() { 64 } else { 40 };
        assert_eq!(v["layer_shape"], serde_json::json!([500, width, width]), "{v}");
    }
}
