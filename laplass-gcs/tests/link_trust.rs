//! Nothing from the network is taken on trust: an attacker socket on loopback beside the
//! ground station and the sitl-replay vehicle, sending garbage and made-up MAVLink frames.
//!
//! - the hijack: a byte per millisecond and frames posing as the vehicle while a mission
//!   flies: the flight completes and the attacker receives nothing, setpoints least of all;
//! - spoofed positions from another socket in flight: no hold, no replan;
//! - a spoofed COMMAND_ACK for arming: not taken, and an acknowledgement the vehicle's
//!   heartbeat never bears out is not believed; the vehicle is not left armed;
//! - another autopilot heard before the vehicle: `--system-id` takes the right one, without
//!   it a clear refusal listing both;
//! - the vehicle switching itself to HOLD in flight ends the stream, reported as such;
//! - a signed link end to end (sitl-replay signs too), with unsigned frames ignored.

mod common;

use common::*;
use laplass_protocol::signing;
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA,
};
use mavlink::{MavHeader, Message};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const OFFBOARD: u32 = 6 << 16;

fn frame(system_id: u32, component_id: u8, msg: &MavMessage) -> Vec<u8> {
    let h = MavHeader { system_id, component_id, sequence: 0 };
    signing::encode_v2(None, h, msg).raw_bytes().to_vec()
}

/// A PX4 quadrotor's heartbeat, armed in offboard (what a hijacker would claim).
fn px4_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: OFFBOARD,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A position 3 m off every plan (far outside any flow tube).
fn far_position() -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x: 3.0, y: -3.0, z: -1.5, ..Default::default() })
}

fn arm_accepted() -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        result: MavResult::MAV_RESULT_ACCEPTED,
        progress: 0,
        result_param2: 0,
        target_system: 255,
        target_component: 190,
    })
}

/// A socket on loopback sending to the ground station's port until dropped: `bytes` one
/// byte per millisecond, and `frames` every 20 ms once `go` is set. It counts, by name,
/// every frame it receives.
struct Attacker {
    stop: Arc<AtomicBool>,
    go: Arc<AtomicBool>,
    received: Arc<Mutex<BTreeMap<String, u64>>>,
    thread: Option<JoinHandle<()>>,
}

impl Attacker {
    fn start(port: u16, bytes: bool, frames: Vec<Vec<u8>>) -> Attacker {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_nonblocking(true).unwrap();
        let (stop, go) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let received = Arc::new(Mutex::new(BTreeMap::new()));
        let (s, g, r) = (stop.clone(), go.clone(), received.clone());
        let thread = std::thread::spawn(move || {
            let to = ("127.0.0.1", port);
            let mut next_frames = Instant::now();
            let mut buf = [0u8; 65_536];
            let mut k = 0u8;
            while !s.load(Ordering::SeqCst) {
                // Errors (nobody listening yet) are what UDP does; keep sending.
                if bytes {
                    let _ = sock.send_to(&[k], to);
                    k = k.wrapping_add(37);
                }
                if g.load(Ordering::SeqCst) && Instant::now() >= next_frames {
                    for f in &frames {
                        let _ = sock.send_to(f, to);
                    }
                    next_frames += Duration::from_millis(20);
                }
                while let Ok((n, _)) = sock.recv_from(&mut buf) {
                    for raw in signing::split_frames(&buf[..n]).0 {
                        if let Ok(m) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                            *r.lock().unwrap().entry(m.message_name().to_owned()).or_default() += 1;
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Attacker { stop, go, received, thread: Some(thread) }
    }

    /// Starts sending the frames.
    fn go(&self) {
        self.go.store(true, Ordering::SeqCst);
    }

    /// Stops; returns what it received.
    fn finish(mut self) -> BTreeMap<String, u64> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().unwrap().join().unwrap();
        self.received.lock().unwrap().clone()
    }
}

impl Drop for Attacker {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs the ground station to its end, calling `on_line` for each line of its stderr as it
/// comes; returns (exit code, stdout, stderr), printed.
fn run_watching(c: Command, limit: Duration, on_line: impl Fn(&str) + Send + 'static) -> (i32, String, String) {
    let (code, so, se) = run_with_lines(c, limit, on_line);
    println!("--- laplass-gcs stdout ---\n{so}--- stderr ---\n{se}");
    (code.expect("laplass-gcs ran past its time limit"), so, se)
}

/// Waits until the vehicle sending to `port` is up (a datagram arrives there), so that a
/// test can order what the ground station hears first.
fn wait_for_vehicle(port: u16) {
    let probe = UdpSocket::bind(("127.0.0.1", port)).unwrap();
    probe.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut buf = [0u8; 2048];
    probe.recv_from(&mut buf).expect("the vehicle sends");
}

/// The vehicle's (mode to, reason) changes.
fn mode_changes(s: &serde_json::Value) -> Vec<(String, String)> {
    s["autopilot"]["mode_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["to"].as_str().unwrap().to_owned(), c["reason"].as_str().unwrap().to_owned()))
        .collect()
}

fn hovering(dir: &Path, port: u16, summary: &Path, extra: &[&str]) -> std::process::Child {
    let mut args = vec!["--place=0,0,-1.5", "--ground-z=10"];
    args.extend_from_slice(extra);
    vehicle(dir, port, &mission("dubins.yaml"), summary, &args)
}

#[test]
fn a_hijacker_flooding_bytes_and_posing_as_the_vehicle_gets_nothing_and_the_flight_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = hovering(tmp.path(), port, &summary, &[]);
    // Bytes from the start; frames as vehicle 1/1 (heartbeat, far-off position) once the
    // vehicle is found, so they cannot be a candidate of the discovery.
    let attacker = Arc::new(Attacker::start(
        port,
        true,
        vec![frame(1, 1, &px4_heartbeat()), frame(1, 1, &far_position()), frame(1, 1, &arm_accepted())],
    ));
    let a = attacker.clone();
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    let (code, _, stderr) = run_watching(c, Duration::from_secs(60), move |l| {
        if l.contains("found") {
            a.go();
        }
    });
    stop(&mut v);
    let got = Arc::into_inner(attacker).unwrap().finish();
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["reached"], true);
    assert_eq!(r["replans"], 0, "the made-up position was not flown from");
    assert!(got.is_empty(), "the attacker received {got:?}");
    // The impostor was seen and said, and its frames counted as ignored.
    assert!(r["link_events"].as_array().unwrap().iter().any(|e| e["event"] == "impostor"), "{}", r["link_events"]);
    assert!(stderr.contains("also come from") && stderr.contains("NOT AUTHENTICATED"), "{stderr}");
    assert!(r["link_ignored"]["other_address"].as_u64().unwrap() > 10, "{}", r["link_ignored"]);
    assert!(r["traffic"]["garbage_bytes"].as_u64().unwrap() > 100, "{}", r["traffic"]);
    let s = json(&summary);
    assert_eq!(s["goal"]["reached"], true);
    assert!(s["autopilot"]["setpoints"]["count"].as_u64().unwrap() > 50, "the vehicle got the setpoints");
}

#[test]
fn spoofed_positions_in_flight_from_another_socket_and_component_change_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = hovering(tmp.path(), port, &summary, &[]);
    let attacker = Arc::new(Attacker::start(
        port,
        false,
        vec![frame(1, 1, &far_position()), frame(1, 42, &far_position()), frame(1, 0, &far_position())],
    ));
    let a = attacker.clone();
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    // From the moment the stream starts: in flight.
    let (code, _, stderr) = run_watching(c, Duration::from_secs(60), move |l| {
        if l.contains("vehicle in OFFBOARD") {
            a.go();
        }
    });
    stop(&mut v);
    let got = Arc::into_inner(attacker).unwrap().finish();
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!((r["reached"].as_bool(), r["replans"].as_u64()), (Some(true), Some(0)), "{}", r["reason"]);
    assert!(!stderr.contains("left the flow tube"), "{stderr}");
    assert!(r["link_ignored"]["other_address"].as_u64().unwrap() > 10, "{}", r["link_ignored"]);
    assert!(got.is_empty(), "{got:?}");
    assert_eq!(json(&summary)["goal"]["reached"], true);
}

#[test]
fn a_spoofed_arm_ack_is_not_taken_and_an_ack_the_heartbeat_never_shows_is_not_believed() {
    // 1. The vehicle refuses arming; the attacker says ACCEPTED from another socket all along.
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let summary = tmp.path().join("vehicle.json");
    let on_floor = ["--place=0,0,0", "--ground-z=0"];
    let mut args = on_floor.to_vec();
    args.extend(["--deny-arming", "battery low"]);
    let mut v = vehicle(tmp.path(), port, &mission("dubins.yaml"), &summary, &args);
    let attacker = Arc::new(Attacker::start(port, false, vec![frame(1, 1, &arm_accepted())]));
    let a = attacker.clone();
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes"]);
    let (code, _, stderr) = run_watching(c, Duration::from_secs(60), move |l| {
        if l.contains("found") {
            a.go();
        }
    });
    std::thread::sleep(Duration::from_millis(500));
    stop(&mut v);
    drop(attacker);
    assert_eq!(code, 1);
    assert!(stderr.contains("arming refused") && stderr.contains("DENIED"), "the vehicle's answer counts: {stderr}");
    let s = json(&summary);
    assert_eq!(s["autopilot"]["armed"], false);

    // 2. An ACCEPTED from the vehicle's own address that its heartbeat never bears out
    // (what a spoofed ACK the station could not tell apart looks like).
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle2.json"), tmp.path().join("report2.json"));
    let mut args = on_floor.to_vec();
    args.push("--false-arm-ack");
    let mut v = vehicle(tmp.path(), port, &mission("dubins.yaml"), &summary, &args);
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    let (code, _, stderr) = run(c, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(500));
    stop(&mut v);
    assert_eq!(code, 1);
    assert!(
        stderr.contains("COMPONENT_ARM_DISARM was acknowledged but not carried out: its heartbeat still says DISARMED")
            && stderr.contains("not believed"),
        "{stderr}"
    );
    let r = json(&report);
    assert!(r["reason"].as_str().unwrap().contains("setpoints stopped, hold commanded"), "{}", r["reason"]);
    let s = json(&summary);
    assert_eq!(s["autopilot"]["armed"], false, "not left armed");
    // Left holding: the station's last word was HOLD, and no setpoint came after it.
    let changes = mode_changes(&s);
    assert_eq!(changes.last().map(|c| (c.0.as_str(), c.1.as_str())), Some(("HOLD", "command")), "{changes:?}");
    assert_eq!(s["autopilot"]["mode"], "HOLD");
    let hold_t = s["autopilot"]["mode_changes"].as_array().unwrap().last().unwrap()["t_s"].as_f64().unwrap();
    assert!(s["autopilot"]["setpoints"]["last_s"].as_f64().unwrap() <= hold_t);
}

#[test]
fn another_autopilot_heard_first_is_refused_without_system_id_and_ignored_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    for with_id in [false, true] {
        let port = free_port();
        let (summary, report) = (tmp.path().join("v.json"), tmp.path().join(format!("r{with_id}.json")));
        let mut v = hovering(tmp.path(), port, &summary, &[]);
        wait_for_vehicle(port);
        // System 7 at 50 Hz, before the ground station listens: heard before the vehicle.
        let attacker = Attacker::start(port, false, vec![frame(7, 1, &px4_heartbeat())]);
        attacker.go();
        std::thread::sleep(Duration::from_millis(100));
        let mut args = vec!["--report", report.to_str().unwrap()];
        if with_id {
            // No --yes and no terminal: it plans from the vehicle's state, then declines.
            args.extend(["--system-id", "1"]);
        } else {
            args.push("--yes");
        }
        let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &args);
        let (code, _, stderr) = run(c, Duration::from_secs(60));
        stop(&mut v);
        drop(attacker);
        let r = json(&report);
        if with_id {
            assert_eq!(code, 3, "{}", r["reason"]);
            assert_eq!(r["vehicle"]["system_id"], 1);
            let others: Vec<_> = r["others_heard"].as_array().unwrap().iter().map(|o| o["system_id"].clone()).collect();
            assert!(others.contains(&7.into()), "{}", r["others_heard"]);
        } else {
            assert_eq!(code, 1);
            let reason = r["reason"].as_str().unwrap();
            assert!(
                reason.contains("2 autopilots answered")
                    && reason.contains("system 7 component 1")
                    && reason.contains("system 1 component 1")
                    && reason.contains("--system-id N")
                    && reason.contains("--yes does not choose"),
                "{reason}"
            );
            assert!(stderr.contains("error: 2 autopilots answered"), "{stderr}");
            let s = json(&summary);
            let sent: Vec<String> = commands(&s).into_iter().map(|c| c.0).collect();
            assert!(sent.is_empty(), "nothing was sent to either: {sent:?}");
        }
    }
}

#[test]
fn the_vehicle_switching_to_hold_in_flight_ends_the_stream_and_is_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = hovering(tmp.path(), port, &summary, &["--hold-after-offboard", "1.0"]);
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    let (code, stdout, _) = run(c, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(300));
    stop(&mut v);
    let r = json(&report);
    assert_eq!(code, 2, "{}", r["reason"]);
    assert_eq!(r["ending"], "aborted");
    let reason = r["reason"].as_str().unwrap();
    assert!(
        reason.contains("changed mode on its own") && reason.contains("ARMED HOLD instead of ARMED OFFBOARD"),
        "{reason}"
    );
    assert!(!reason.contains("plan flown"), "{reason}");
    assert_eq!(r["takeover"]["seen"], "ARMED HOLD");
    assert!(stdout.contains("reported ARMED HOLD instead of ARMED OFFBOARD: flight ended"), "{stdout}");
    // The vehicle's side: its own HOLD, not overridden, and the stream ended soon after it.
    let s = json(&summary);
    let changes = mode_changes(&s);
    assert_eq!(changes.last().map(|c| (c.0.as_str(), c.1.as_str())), Some(("HOLD", "fault")), "{changes:?}");
    let fault_t = s["autopilot"]["mode_changes"].as_array().unwrap().last().unwrap()["t_s"].as_f64().unwrap();
    let last_sp = s["autopilot"]["setpoints"]["last_s"].as_f64().unwrap();
    assert!(last_sp < fault_t + 1.0, "setpoints went on: last {last_sp:.2} s, own hold at {fault_t:.2} s");
    assert_eq!(s["goal"]["reached"], false);
}

#[test]
fn a_signed_link_flies_end_to_end_and_unsigned_frames_change_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("key.hex");
    std::fs::write(&key, "c3".repeat(32)).unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = hovering(tmp.path(), port, &summary, &["--signing-key", key.to_str().unwrap()]);
    // Unsigned frames posing as the vehicle (heartbeat, far position) from the start.
    let attacker = Attacker::start(port, true, vec![frame(1, 1, &px4_heartbeat()), frame(1, 1, &far_position())]);
    attacker.go();
    let c = gcs_to(
        tmp.path(),
        &mission("dubins.yaml"),
        port,
        &["--yes", "--signing-key", key.to_str().unwrap(), "--report", report.to_str().unwrap()],
    );
    let (code, _, stderr) = run(c, Duration::from_secs(60));
    stop(&mut v);
    let got = attacker.finish();
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!((r["reached"].as_bool(), r["replans"].as_u64()), (Some(true), Some(0)));
    assert!(r["link_security"].as_str().unwrap().starts_with("signed"), "{}", r["link_security"]);
    assert!(r["link_ignored"]["unsigned"].as_u64().unwrap() > 10, "{}", r["link_ignored"]);
    assert!(!stderr.contains("NOT AUTHENTICATED"), "{stderr}");
    assert!(got.is_empty(), "{got:?}");
    let s = json(&summary);
    assert_eq!(s["received"]["signed"], true);
    assert_eq!(s["received"]["unsigned_refused"], 0, "everything the station sent was signed");
    assert_eq!(s["goal"]["reached"], true);
}

#[test]
fn at_a_terminal_the_operator_is_asked_which_autopilot_is_the_vehicle() {
    use expectrl::{Eof, Expect};
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report) = (tmp.path().join("vehicle.json"), tmp.path().join("report.json"));
    let mut v = hovering(tmp.path(), port, &summary, &[]);
    wait_for_vehicle(port);
    let attacker = Attacker::start(port, false, vec![frame(7, 1, &px4_heartbeat())]);
    attacker.go();
    std::thread::sleep(Duration::from_millis(100));
    let m = mission("dubins.yaml");
    let mut c = Command::new(env!("CARGO_BIN_EXE_laplass-gcs"));
    c.args(["--mission", m.to_str().unwrap(), "--connect", &format!("udpin:127.0.0.1:{port}")])
        .args(["--report", report.to_str().unwrap(), "--tlog", "t.tlog"])
        .current_dir(tmp.path());
    let mut p = expectrl::Session::spawn(c).expect("start laplass-gcs on a pseudo-terminal");
    p.set_expect_timeout(Some(Duration::from_secs(30)));
    let asked = p.expect("Which one is the vehicle? [1-2, Enter: none]").expect("the question");
    let before = String::from_utf8_lossy(asked.before()).into_owned();
    println!("--- terminal ---\n{before}");
    // The list numbers the candidates; answer with the vehicle's (system 1).
    let pick = before
        .lines()
        .find(|l| l.contains(") system 1 "))
        .and_then(|l| l.trim().split(')').next())
        .and_then(|k| k.trim().parse::<usize>().ok())
        .unwrap_or_else(|| panic!("system 1 is listed: {before}"));
    assert!(before.contains(") system 7 component 1"), "{before}");
    p.send_line(pick.to_string()).unwrap();
    // The vehicle chosen, the flow goes on to the plan; no to flying.
    p.expect("Fly this plan (offboard, setpoint stream)? [y/N] ").expect("the fly question");
    p.send_line("n").unwrap();
    p.set_expect_timeout(Some(Duration::from_secs(60)));
    p.expect(Eof).expect("laplass-gcs ends");
    stop(&mut v);
    drop(attacker);
    let r = json(&report);
    assert_eq!(r["ending"], "declined", "{}", r["reason"]);
    assert_eq!(r["vehicle"]["system_id"], 1);
    let events: Vec<_> = r["link_events"].as_array().unwrap().iter().map(|e| e["event"].clone()).collect();
    assert!(events.contains(&"several".into()) && events.contains(&"discovered".into()), "{events:?}");
}

#[test]
fn a_vehicle_restarted_on_another_port_in_flight_is_a_new_discovery_reported_not_a_silent_switch() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let report = tmp.path().join("report.json");
    let first = hovering(tmp.path(), port, &tmp.path().join("v1.json"), &[]);
    // In flight the vehicle process dies and a new one (a new socket, a new port) starts.
    let slot = Arc::new(Mutex::new((Some(first), None::<std::process::Child>)));
    let (s, dir) = (slot.clone(), tmp.path().to_owned());
    let c = gcs_to(tmp.path(), &mission("dubins.yaml"), port, &["--yes", "--report", report.to_str().unwrap()]);
    let (code, _, stderr) = run_watching(c, Duration::from_secs(90), move |l| {
        if l.contains("vehicle in OFFBOARD") {
            let mut g = s.lock().unwrap();
            if let Some(mut old) = g.0.take() {
                let _ = old.kill();
                let _ = old.wait();
                g.1 = Some(hovering(&dir, port, &dir.join("v2.json"), &[]));
            }
        }
    });
    if let Some(mut second) = slot.lock().unwrap().1.take() {
        stop(&mut second);
    }
    let r = json(&report);
    assert_eq!(code, 2, "{}", r["reason"]);
    let events = r["link_events"].as_array().unwrap();
    let found = events.iter().find(|e| e["event"] == "discovered").unwrap();
    let moved = events.iter().find(|e| e["event"] == "moved").unwrap_or_else(|| panic!("{events:?}"));
    assert_eq!(moved["previous"], found["vehicle"]["address"]);
    assert_ne!(moved["vehicle"]["address"], found["vehicle"]["address"]);
    assert!(events.iter().any(|e| e["event"] == "lost"), "the old address went silent first: {events:?}");
    assert!(stderr.contains("at a NEW address"), "{stderr}");
    let reason = r["reason"].as_str().unwrap();
    assert!(reason.contains("link lost during the flight; back") && reason.contains("not re-armed"), "{reason}");
    // The new vehicle heard nothing that moves it: no arming, no offboard, no setpoints.
    let s2 = json(&tmp.path().join("v2.json"));
    let sent: Vec<String> = commands(&s2).into_iter().map(|c| c.0).collect();
    assert!(!sent.iter().any(|c| c == "MAV_CMD_COMPONENT_ARM_DISARM"), "{sent:?}");
    assert_eq!(s2["autopilot"]["setpoints"]["count"], 0);
}

#[test]
fn the_tlog_stops_at_its_size_cap_and_the_flight_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let (summary, report, tlog) =
        (tmp.path().join("vehicle.json"), tmp.path().join("report.json"), tmp.path().join("gcs.tlog"));
    let mut v = hovering(tmp.path(), port, &summary, &[]);
    // A flood of garbage beside the flight, and a cap of 10 kB, far below what the flight logs.
    let attacker = Arc::new(Attacker::start(port, true, vec![]));
    attacker.go();
    let args =
        ["--yes", "--tlog-max-mb", "0.01", "--report", report.to_str().unwrap(), "--tlog", tlog.to_str().unwrap()];
    let (code, _, _) = run(gcs_to(tmp.path(), &mission("dubins.yaml"), port, &args), Duration::from_secs(60));
    stop(&mut v);
    drop(Arc::into_inner(attacker).unwrap().finish());
    let r = json(&report);
    assert_eq!(code, 0, "{}", r["reason"]);
    assert_eq!(r["reached"], true);
    let size = std::fs::metadata(&tlog).unwrap().len();
    assert!(size <= 10_000 && size > 1_000, "tlog of {size} bytes");
    assert_eq!(r["traffic"]["tlog_bytes"].as_u64(), Some(size));
    assert!(r["traffic"]["tlog_error"].as_str().unwrap().contains("size cap of 10000 bytes"), "{}", r["traffic"]);
}

/// Every exit path ends the `--sim` vehicle, even one where no destructor runs.
#[cfg(target_os = "linux")]
#[test]
fn a_killed_ground_station_takes_its_sim_vehicle_with_it() {
    let tmp = tempfile::tempdir().unwrap();
    let tlog = tmp.path().join("gcs.tlog");
    let m = mission("dubins.yaml");
    let mut c =
        gcs(tmp.path(), &["--mission", m.to_str().unwrap(), "--sim", "--yes", "--tlog", tlog.to_str().unwrap()]);
    let mut child = c.stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    let mut pid = None;
    for line in BufReader::new(child.stderr.take().unwrap()).lines().map_while(Result::ok) {
        if let Some(rest) = line.split("sitl-replay, pid ").nth(1) {
            pid = rest.split(')').next().and_then(|p| p.parse::<u32>().ok());
        }
        if line.contains("vehicle in OFFBOARD") {
            break;
        }
    }
    let pid = pid.expect("the ground station said which vehicle it started");
    let running = |pid: u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .is_ok_and(|s| s.rsplit(')').next().is_some_and(|r| !r.trim_start().starts_with('Z')))
    };
    assert!(running(pid), "the vehicle flies");
    child.kill().unwrap();
    child.wait().unwrap();
    let end = Instant::now() + Duration::from_secs(10);
    while running(pid) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!running(pid), "sitl-replay {pid} outlived the killed ground station");
}
