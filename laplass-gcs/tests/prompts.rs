//! The operator's prompts through a pseudo-terminal (expectrl), as a person at a terminal
//! sees and answers them: the plan summary, "fly?" and, for a vehicle on the ground, "arm?"
//! asked separately after the offboard switch. Any answer but yes is no and never arms (a no
//! to arming puts the vehicle back in its mode before offboard);
//! Ctrl-C at a question leaves the vehicle alone; Ctrl-C or the abort key in flight stops
//! the stream and commands a hold, and the terminal is back in line mode afterwards. Each is
//! checked from both sides: what the terminal showed and the vehicle's own record of what
//! it received.

mod common;

use common::*;
use expectrl::process::unix::WaitStatus;
use expectrl::process::Termios;
use expectrl::session::OsSession;
use expectrl::{ControlCode, Eof, Expect, Session};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const FLY: &str = "Fly this plan (offboard, setpoint stream)? [y/N] ";
const ARM: &str = "Arm the vehicle? [y/N] ";

/// laplass-gcs on a pseudo-terminal, with a transcript of what it showed.
struct Terminal {
    p: OsSession,
    seen: String,
}

impl Terminal {
    fn start(dir: &Path, args: &[&str]) -> Terminal {
        let mut c = Command::new(env!("CARGO_BIN_EXE_laplass-gcs"));
        // A pseudo-terminal is a terminal whatever the caller's TERM says (`dumb` in an editor's
        // shell or some CI consoles hides the progress line these tests read).
        c.args(args).current_dir(dir).env("LAPLASS_SITL_REPLAY", sitl_replay()).env("TERM", "xterm");
        let mut p = Session::spawn(c).expect("start laplass-gcs on a pseudo-terminal");
        p.set_expect_timeout(Some(Duration::from_secs(30)));
        Terminal { p, seen: String::new() }
    }

    fn expect(&mut self, text: &str) {
        match self.p.expect(text) {
            Ok(found) => {
                self.seen.push_str(&String::from_utf8_lossy(found.before()));
                self.seen.push_str(text);
            }
            Err(e) => panic!("waiting for `{text}`: {e}\n--- terminal so far ---\n{}", self.seen),
        }
    }

    fn answer(&mut self, line: &str) {
        self.p.send_line(line).unwrap();
    }

    fn ctrl_c(&mut self) {
        self.p.send(ControlCode::EndOfText).unwrap();
    }

    /// A key press, without Enter.
    fn key(&mut self, k: &str) {
        self.p.send(k).unwrap();
    }

    /// Whether the terminal echoes typed text (line mode does; the abort key's watch not).
    fn echo(&self) -> bool {
        self.p.get_process().is_echo().unwrap()
    }

    /// Reads to the end; returns the exit code and the whole transcript.
    fn finish(mut self) -> (i32, String) {
        self.p.set_expect_timeout(Some(Duration::from_secs(60)));
        match self.p.expect(Eof) {
            Ok(rest) => self.seen.push_str(&String::from_utf8_lossy(rest.as_bytes())),
            Err(e) => panic!("laplass-gcs did not end: {e}\n--- terminal so far ---\n{}", self.seen),
        }
        println!("--- terminal ---\n{}", self.seen);
        let code = match self.p.get_process().wait().unwrap() {
            WaitStatus::Exited(_, code) => code,
            other => panic!("laplass-gcs ended by {other:?}"),
        };
        (code, self.seen)
    }
}

struct Run {
    _tmp: tempfile::TempDir,
    dir: std::path::PathBuf,
    vehicle: std::process::Child,
    port: u16,
}

/// A vehicle on the floor and disarmed (`ground`), or hovering armed at the start.
fn vehicle_at_start(ground: bool) -> Run {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let port = free_port();
    let place: &[&str] =
        if ground { &["--place=0,0,0", "--ground-z=0"] } else { &["--place=0,0,-1.5", "--ground-z=10"] };
    let vehicle = common::vehicle(&dir, port, &mission("dubins.yaml"), &dir.join("vehicle.json"), place);
    Run { _tmp: tmp, dir, vehicle, port }
}

impl Run {
    fn terminal(&self) -> Terminal {
        let m = mission("dubins.yaml");
        let report = self.dir.join("report.json");
        Terminal::start(
            &self.dir,
            &[
                "--mission",
                m.to_str().unwrap(),
                "--connect",
                &format!("udpin:127.0.0.1:{}", self.port),
                "--report",
                report.to_str().unwrap(),
                "--tlog",
                "t.tlog",
            ],
        )
    }

    /// Stops the vehicle; returns (the report, the vehicle's summary).
    fn end(mut self) -> (serde_json::Value, serde_json::Value) {
        std::thread::sleep(Duration::from_millis(300));
        stop(&mut self.vehicle);
        (json(&self.dir.join("report.json")), json(&self.dir.join("vehicle.json")))
    }
}

impl Run {
    /// The ground station up to its first question, having shown the plan summary the
    /// operator decides on.
    fn at_fly_question(&self) -> Terminal {
        let mut t = self.terminal();
        for line in [
            "risk        ",
            "cost        ",
            "duration    ",
            "planning time",
            "clearance   obstacle 0",
            "clearance   obstacle 1",
            FLY,
        ] {
            t.expect(line);
        }
        t
    }
}

/// Nothing went to the vehicle but telemetry requests: no mode change, no setpoint.
fn assert_untouched(s: &serde_json::Value) {
    let sent: Vec<String> = commands(s).into_iter().map(|c| c.0).collect();
    assert!(sent.iter().all(|c| c == "MAV_CMD_SET_MESSAGE_INTERVAL"), "only telemetry requests: {sent:?}");
    assert_eq!(s["autopilot"]["setpoints"]["count"], 0);
}

#[test]
fn enter_at_the_fly_question_means_no_and_nothing_moves() {
    let run = vehicle_at_start(true);
    let mut t = run.at_fly_question();
    // Just Enter: the default is no.
    t.answer("");
    let (code, seen) = t.finish();
    let (r, s) = run.end();
    assert_eq!(code, 3, "declined");
    assert!(!seen.contains(ARM), "arming is never asked after a no");
    assert_eq!(r["ending"], "declined");
    assert_untouched(&s);
    assert_eq!(s["autopilot"]["armed"], false);
}

#[test]
fn yes_to_fly_and_no_to_arm_never_arms() {
    let run = vehicle_at_start(true);
    let mut t = run.at_fly_question();
    t.answer("y");
    // Arming is its own question, after the vehicle took the offboard switch.
    t.expect("vehicle in OFFBOARD");
    t.expect(ARM);
    t.answer("n");
    let (code, _) = t.finish();
    let (r, s) = run.end();
    assert_eq!(code, 3);
    assert_eq!(r["ending"], "declined");
    assert!(r["reason"].as_str().unwrap().contains("did not confirm arming"), "{}", r["reason"]);
    let sent = commands(&s);
    assert!(
        sent.iter().any(|c| c.0 == "MAV_CMD_DO_SET_MODE" && c.1 == "MAV_RESULT_ACCEPTED"),
        "offboard was commanded: {sent:?}"
    );
    assert!(!sent.iter().any(|c| c.0 == "MAV_CMD_COMPONENT_ARM_DISARM"), "no arming command: {sent:?}");
    assert_eq!(s["autopilot"]["armed"], false);
    // Not left disarmed in OFFBOARD: back in the mode it was in (the simulated vehicle waits
    // on the ground in HOLD), by its own record.
    assert_eq!(s["autopilot"]["mode"], "HOLD", "{sent:?}");
    assert!(r["reason"].as_str().unwrap().contains("back in HOLD"), "{}", r["reason"]);
    // The hold stream ran for the offboard switch (PX4 takes offboard only with a stream).
    let sp = &s["autopilot"]["setpoints"];
    assert!(sp["count"].as_u64().unwrap() > 10, "{sp}");
}

#[test]
fn yes_and_yes_takes_off_and_flies_to_the_goal() {
    let run = vehicle_at_start(true);
    let mut t = run.at_fly_question();
    t.answer("y");
    t.expect(ARM);
    t.answer("yes");
    let (code, seen) = t.finish();
    let (r, s) = run.end();
    assert_eq!(code, 0, "{}", r["reason"]);
    assert!(seen.contains("goal        reached"));
    assert_eq!(r["reached"], true);
    let arms: Vec<_> = commands(&s).into_iter().filter(|c| c.0 == "MAV_CMD_COMPONENT_ARM_DISARM").collect();
    assert_eq!(arms.len(), 1, "armed once: {arms:?}");
    assert_eq!(arms[0].1, "MAV_RESULT_ACCEPTED");
    assert_eq!(s["goal"]["reached"], true);
    assert_eq!(s["collisions"].as_array().unwrap().len(), 0);
    // The operator's time is measured apart from the ground station's.
    let timing = &r["plans"][0]["timing"];
    assert!(
        timing["operator_ms"].as_f64().unwrap() > 0.0 && timing["vehicle_setup_ms"].as_f64().unwrap() > 0.0,
        "{timing}"
    );
}

#[test]
fn ctrl_c_at_a_question_leaves_the_vehicle_alone() {
    let run = vehicle_at_start(true);
    let mut t = run.at_fly_question();
    t.ctrl_c();
    let (code, _) = t.finish();
    let (r, s) = run.end();
    assert_eq!(code, 2, "aborted");
    assert_eq!(r["ending"], "aborted");
    assert!(r["reason"].as_str().unwrap().contains("before the flight"), "{}", r["reason"]);
    // No hold either, for a vehicle we never moved.
    assert_untouched(&s);
}

#[test]
fn ctrl_c_in_flight_stops_the_stream_and_commands_a_hold() {
    let run = vehicle_at_start(false);
    let mut t = run.at_fly_question();
    t.answer("y");
    t.expect("vehicle already armed");
    // Into the 2 s plan, well before the goal.
    std::thread::sleep(Duration::from_millis(700));
    t.ctrl_c();
    let (code, seen) = t.finish();
    let (r, s) = run.end();
    assert_eq!(code, 2, "aborted");
    assert!(seen.contains("interrupted: stopping the stream and commanding a hold"));
    assert_eq!(r["ending"], "aborted");
    assert_eq!(r["reached"], false);
    assert!(
        r["reason"].as_str().unwrap().contains("interrupted by the operator; setpoints stopped, hold commanded"),
        "{}",
        r["reason"]
    );
    // The vehicle's side: a HOLD by command after the offboard flight, no setpoint after it.
    let ap = &s["autopilot"];
    let changes = ap["mode_changes"].as_array().unwrap();
    let last = changes.last().unwrap();
    assert_eq!((last["to"].as_str(), last["reason"].as_str()), (Some("HOLD"), Some("command")), "{changes:?}");
    let hold_t = last["t_s"].as_f64().unwrap();
    let last_sp = ap["setpoints"]["last_s"].as_f64().unwrap();
    assert!(last_sp <= hold_t, "setpoint at {last_sp:.3} s after the hold at {hold_t:.3} s");
    assert_eq!(s["goal"]["reached"], false);
    assert_eq!(ap["mode"], "HOLD");
}

#[test]
fn abort_key_in_flight_stops_the_stream_and_commands_a_hold() {
    // The whole flow with --sim: the ground station starts the vehicle itself.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let m = mission("dubins.yaml");
    let (report, summary) = (dir.join("report.json"), dir.join("vehicle.json"));
    let mut t = Terminal::start(
        dir,
        &[
            "--mission",
            m.to_str().unwrap(),
            "--sim",
            "--sim-summary",
            summary.to_str().unwrap(),
            "--report",
            report.to_str().unwrap(),
            "--tlog",
            "t.tlog",
        ],
    );
    // expectrl starts its terminal without echo; a person's terminal echoes, and the watch
    // must give that back.
    t.p.get_process_mut().set_echo(true).unwrap();
    t.expect(FLY);
    assert!(t.echo(), "line mode at the question");
    t.answer("y");
    t.expect("press a or Esc to abort");
    t.expect("vehicle already armed");
    assert!(!t.echo(), "the watch reads single keys in flight");
    // Into the 2 s plan, well before the goal.
    std::thread::sleep(Duration::from_millis(700));
    t.key("a");
    t.expect("aborted: stopping the stream and commanding a hold");
    t.expect("== laplass-gcs report");
    assert!(t.echo(), "the terminal is back in line mode once the flight ends");
    let (code, seen) = t.finish();
    assert_eq!(code, 2, "aborted");
    assert!(seen.contains("[a or Esc: abort]"), "the progress line names the key");
    let (r, s) = (json(&report), json(&summary));
    assert_eq!(r["ending"], "aborted");
    assert_eq!(r["reached"], false);
    assert!(
        r["reason"].as_str().unwrap().contains("aborted by the operator (a or Esc); setpoints stopped, hold commanded"),
        "{}",
        r["reason"]
    );
    // The vehicle's side: a HOLD by command after the offboard flight, no setpoint after it.
    let ap = &s["autopilot"];
    let changes = ap["mode_changes"].as_array().unwrap();
    assert!(changes.iter().any(|c| c["to"] == "OFFBOARD"), "{changes:?}");
    let last = changes.last().unwrap();
    assert_eq!((last["to"].as_str(), last["reason"].as_str()), (Some("HOLD"), Some("command")), "{changes:?}");
    let hold_t = last["t_s"].as_f64().unwrap();
    let last_sp = ap["setpoints"]["last_s"].as_f64().unwrap();
    assert!(last_sp <= hold_t, "setpoint at {last_sp:.3} s after the hold at {hold_t:.3} s");
    assert_eq!(s["goal"]["reached"], false);
    assert_eq!(ap["mode"], "HOLD");
}
