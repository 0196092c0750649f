//! `laplass risk` end to end: the built binary, its output formats, and its error messages.

use std::process::{Command, Output};

use laplass::flow_tube::Gaussian;
use laplass::risk::collision_probability;
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::RiskMethod;
use nalgebra::{DMatrix, DVector};

/// The example covariance against the ellipse of semi-axes (0.1, 0.05) at 30 degrees
/// centred at (0.2, 0.05) (reference case `2d_cli_example`, gx2: 2.6874692975337375e-05).
const MEAN: &str = "0,0";
const COV: &str = "9e-4,4e-4,4e-4,3.6e-3";
const CENTER: &str = "0.2,0.05";
const MATRIX: &str = "175,-129.90381056766577,-129.90381056766577,325";
const GX2: f64 = 2.6874692975337375e-05;

fn laplass(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_laplass")).arg("risk").args(args).output().expect("run laplass")
}

fn example(extra: &[&str]) -> Output {
    let mut args = vec!["--mean", MEAN, "--cov", COV, "--center", CENTER, "--matrix", MATRIX];
    args.extend_from_slice(extra);
    laplass(&args)
}

fn stdout(o: &Output) -> String {
    assert!(o.status.success(), "failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn library(method: &RiskMethod) -> f64 {
    let g = Gaussian { mean: DVector::zeros(2), cov: DMatrix::from_row_slice(2, 2, &[9e-4, 4e-4, 4e-4, 3.6e-3]) };
    let shape = DMatrix::from_row_slice(2, 2, &[175.0, -129.90381056766577, -129.90381056766577, 325.0]);
    let o = Ellipsoid { center: DVector::from_vec(vec![0.2, 0.05]), shape };
    collision_probability(&g, &o, method).unwrap()
}

#[test]
fn plain_output_is_the_probability_alone() {
    let out = stdout(&example(&[]));
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 1, "{out}");
    let p: f64 = lines[0].trim().parse().unwrap();
    // Printed in shortest round-trip form: exactly the library's value.
    assert_eq!(p, library(&RiskMethod::Exact));
    assert!(((p - GX2) / GX2).abs() < 1e-6, "{p} vs gx2 {GX2}");
}

#[test]
fn json_output_for_each_method() {
    for (method, name) in [("exact", "exact"), ("ltz", "ltz"), ("mc", "mc")] {
        let out = stdout(&example(&["--method", method, "--samples", "200000", "--seed", "9", "--json"]));
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["method"], name);
        assert_eq!(v["dim"], 2);
        let p = v["probability"].as_f64().unwrap();
        let lib = match method {
            "exact" => RiskMethod::Exact,
            "ltz" => RiskMethod::Ltz,
            _ => RiskMethod::MonteCarlo { samples: 200_000, seed: 9 },
        };
        assert_eq!(p, library(&lib), "{method}");
        if method == "mc" {
            assert_eq!(v["samples"], 200_000);
            assert_eq!(v["seed"], 9);
            let se = v["std_error"].as_f64().unwrap();
            // 2.7e-5 with 2e5 samples: about 5 hits; within 5 standard errors of gx2.
            assert!((p - GX2).abs() <= 5.0 * se.max((GX2 / 2e5).sqrt()), "{p} +- {se}");
        }
    }
}

#[test]
fn three_dimensional_input_and_negative_numbers() {
    let out = stdout(&laplass(&[
        "--mean",
        "-0.05,0,0.1",
        "--cov",
        "1e-3,0,0,0,2e-3,0,0,0,5e-4",
        "--center",
        "0,0,0",
        "--matrix",
        "25,0,0,0,25,0,0,0,100",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["dim"], 3);
    let p = v["probability"].as_f64().unwrap();
    let g = Gaussian {
        mean: DVector::from_vec(vec![-0.05, 0.0, 0.1]),
        cov: DMatrix::from_diagonal(&DVector::from_vec(vec![1e-3, 2e-3, 5e-4])),
    };
    let o = Ellipsoid {
        center: DVector::zeros(3),
        shape: DMatrix::from_diagonal(&DVector::from_vec(vec![25.0, 25.0, 100.0])),
    };
    assert_eq!(p, collision_probability(&g, &o, &RiskMethod::Exact).unwrap());
}

fn fails_naming(args: &[&str], flag: &str, words: &[&str]) {
    let o = laplass(args);
    assert!(!o.status.success(), "{args:?} succeeded");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(flag), "{args:?}: `{err}` does not name {flag}");
    for w in words {
        assert!(err.contains(w), "{args:?}: `{err}` does not say `{w}`");
    }
}

#[test]
fn bad_input_names_the_flag_and_what_is_expected() {
    let m = ["--mean", MEAN];
    let c = ["--cov", COV];
    let ce = ["--center", CENTER];
    let e = ["--matrix", MATRIX];
    let with = |over: &[&str]| -> Vec<String> {
        let mut all: Vec<String> = [m, c, ce, e].iter().flatten().map(|s| s.to_string()).collect();
        for pair in over.chunks(2) {
            let i = all.iter().position(|a| a == pair[0]).unwrap();
            all[i + 1] = pair[1].to_string();
        }
        all
    };
    let run = |over: &[&str], flag: &str, words: &[&str]| {
        let args = with(over);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        fails_naming(&refs, flag, words);
    };
    run(&["--cov", "1,0,0"], "--cov", &["expected 4"]);
    run(&["--mean", "0,x"], "--mean", &["not a number"]);
    run(&["--mean", "0,0,0,0"], "--mean", &["2 or 3"]);
    run(&["--center", "0.2"], "--center", &["expected 2"]);
    run(&["--matrix", "175,-100,-129,325"], "--matrix", &["symmetric"]);
    run(&["--matrix", "1,2,2,1"], "--matrix", &["positive definite"]);
    run(&["--cov", "1e-2,2e-2,2e-2,1e-2"], "--cov", &["positive semidefinite"]);
    run(&["--cov", "1e-2,0,0,inf"], "--cov", &["finite"]);
    fails_naming(
        &["--mean", MEAN, "--cov", COV, "--center", CENTER, "--matrix", MATRIX, "--method", "mc", "--samples", "0"],
        "--samples",
        &[],
    );
}
