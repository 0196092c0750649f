//! Helpers for the ground-station tests: the sitl-replay vehicle (built once, optimised, with
//! the test profile), the ground-station command, free loopback ports and JSON files.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Builds `sitl-replay` (another package, so cargo does not build it for these tests) and
/// returns its path.
pub fn sitl_replay() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let out = Command::new(cargo)
            .args(["build", "--profile", "test", "-p", "sitl-replay", "--bin", "sitl-replay", "--message-format=json"])
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
            .stderr(Stdio::inherit())
            .output()
            .expect("run cargo build -p sitl-replay");
        assert!(out.status.success(), "building sitl-replay failed");
        let text = String::from_utf8_lossy(&out.stdout);
        text.lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find_map(|v| v["executable"].as_str().map(PathBuf::from))
            .expect("cargo reported the sitl-replay executable")
    })
    .clone()
}

pub fn mission(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../missions")).join(name)
}

/// The Blackbird clover flight if present, else (and not under CI) a synthetic flight written
/// under `tmp`, saying so.
pub fn flight(tmp: &Path) -> PathBuf {
    blackbird::fixtures::clover_or_synthetic(tmp).0
}

pub fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `laplass-gcs` with `args`, run in `dir`, finding sitl-replay for --sim.
pub fn gcs(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_laplass-gcs"));
    c.args(args).current_dir(dir).env("LAPLASS_SITL_REPLAY", sitl_replay()).stdin(Stdio::null());
    c
}

/// [`gcs`] flying `mission` with the vehicle on loopback `port` (`udpin`), then `args`.
pub fn gcs_to(dir: &Path, mission: &Path, port: impl std::fmt::Display, args: &[&str]) -> Command {
    let mut c = gcs(dir, &["--mission", mission.to_str().unwrap(), "--connect", &format!("udpin:127.0.0.1:{port}")]);
    c.args(args);
    c
}

/// The vehicle on loopback sending to `port`, monitoring `mission`, summary to `summary`.
pub fn vehicle(tmp: &Path, port: u16, mission: &Path, summary: &Path, args: &[&str]) -> Child {
    let mut all = vec!["--mission", mission.to_str().unwrap()];
    all.extend_from_slice(args);
    bare_vehicle(tmp, port, summary, &all)
}

/// [`vehicle`] without a mission to monitor (an identification flight has none); its tlog of
/// what it received is `tmp/vehicle.tlog`.
pub fn bare_vehicle(tmp: &Path, port: u16, summary: &Path, args: &[&str]) -> Child {
    Command::new(sitl_replay())
        .arg("--log")
        .arg(flight(tmp))
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg("--sim")
        .arg("--summary")
        .arg(summary)
        .arg("--tlog")
        .arg(tmp.join("vehicle.tlog"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start sitl-replay")
}

/// SIGTERM (the vehicle then writes its summary) and wait.
pub fn stop(child: &mut Child) {
    assert!(
        laplass_protocol::process::terminate(child, Duration::from_secs(10)),
        "sitl-replay did not exit on SIGTERM"
    );
}

pub fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// Runs the ground station to its end (killed after `limit`); returns (exit code, stdout,
/// stderr), printing both.
pub fn run(c: Command, limit: Duration) -> (i32, String, String) {
    let (code, so, se) = run_quietly(c, limit);
    println!("--- laplass-gcs stdout ---\n{so}--- stderr ---\n{se}");
    (code.expect("laplass-gcs ran past its time limit"), so, se)
}

/// [`run`] without printing; the exit code is None when it ran past `limit`.
pub fn run_quietly(c: Command, limit: Duration) -> (Option<i32>, String, String) {
    run_with_lines(c, limit, |_| {})
}

/// [`run_quietly`], calling `on_line` for each line of stderr as it comes (a test that acts
/// at a point of the flight).
pub fn run_with_lines(
    mut c: Command,
    limit: Duration,
    on_line: impl Fn(&str) + Send + 'static,
) -> (Option<i32>, String, String) {
    use std::io::{BufRead, Read};
    let mut child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("start laplass-gcs");
    let mut so = child.stdout.take().unwrap();
    let se = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = so.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufReader::new(se).lines().map_while(Result::ok) {
            on_line(&line);
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let end = Instant::now() + limit;
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break Some(st);
        }
        if Instant::now() >= end {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (so, se) = (t_out.join().unwrap(), t_err.join().unwrap());
    (status.map(|s| s.code().unwrap_or(-1)), so, se)
}

/// The vehicle's recorded commands: (command, result).
pub fn commands(summary: &serde_json::Value) -> Vec<(String, String, u64)> {
    summary["autopilot"]["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["command"].as_str().unwrap().to_owned(),
                c["result"].as_str().unwrap().to_owned(),
                c["confirmation"].as_u64().unwrap(),
            )
        })
        .collect()
}
