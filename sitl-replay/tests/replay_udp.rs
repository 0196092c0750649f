//! The built `sitl-replay` binary checked from the outside, as a ground station sees it: a
//! UDP socket on 127.0.0.1 receives and decodes its MAVLink, and the values are compared with
//! the log. Each run replays a short window at high speed so the suite stays within seconds.

mod common;

use blackbird::log::Flight;
use common::*;
use mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag, MavType, HEARTBEAT_DATA};
use mavlink::{MavHeader, MavlinkReader};
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A message as received, with its wall arrival time.
struct Rx {
    at: Instant,
    seq: u8,
    msg: MavMessage,
}

/// A ground-station socket on an ephemeral loopback port.
fn gcs_socket() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    s
}

fn spawn(log: &Path, port: u16, extra: &[&str]) -> Child {
    gcs::vehicle_command(log, port, extra).stderr(Stdio::piped()).spawn().expect("start sitl-replay")
}

/// Decodes every frame in a datagram.
fn decode(data: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut r = MavlinkReader::new(data);
    let mut out = Vec::new();
    while let Ok(m) = r.read_any_message::<MavMessage>() {
        out.push(m);
    }
    out
}

/// Receives until the child exits (then drains briefly), failing after `limit`.
/// `on_first` is called with the sender's address on the first datagram.
fn collect(
    sock: &UdpSocket,
    child: &mut Child,
    limit: Duration,
    mut on_first: impl FnMut(SocketAddr),
) -> (Vec<Rx>, ExitStatus) {
    let start = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 2048];
    let mut status = None;
    let mut first = true;
    loop {
        match sock.recv_from(&mut buf) {
            Ok((n, from)) => {
                if first {
                    first = false;
                    on_first(from);
                }
                let at = Instant::now();
                for (h, msg) in decode(&buf[..n]) {
                    got.push(Rx { at, seq: h.sequence, msg });
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                // A quiet socket after the child has exited: everything is in.
                if status.is_some() {
                    break;
                }
            }
            Err(e) => panic!("receive failed: {e}"),
        }
        if status.is_none() {
            status = child.try_wait().unwrap();
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("sitl-replay did not finish within {limit:?}");
        }
    }
    (got, status.unwrap())
}

fn by_type(rx: &[Rx]) -> BTreeMap<&'static str, Vec<&Rx>> {
    let mut m: BTreeMap<&'static str, Vec<&Rx>> = BTreeMap::new();
    for r in rx {
        m.entry(mavlink::Message::message_name(&r.msg)).or_default().push(r);
    }
    m
}

/// Boot clock the replay promises: log time since the first pose, divided by the speed.
fn boot_us(f: &Flight, t_us: i64, speed: f64) -> u64 {
    ((t_us - f.start_us()) as f64 / speed).floor() as u64
}

fn stderr_of(child: &mut Child) -> String {
    use std::io::Read;
    let mut s = String::new();
    if let Some(e) = child.stderr.as_mut() {
        let _ = e.read_to_string(&mut s);
    }
    s
}

/// Checks message counts over a window of `log_s` log seconds against the nominal rates (the
/// schedule is deterministic, so counts are tight) and the wall-clock rates (generous, since
/// test machines are busy).
fn check_rates(types: &BTreeMap<&'static str, Vec<&Rx>>, expect: &[(&str, f64)], log_s: f64, speed: f64) {
    for (name, hz) in expect {
        let v = types.get(name).unwrap_or_else(|| panic!("no {name} received"));
        let want = hz * log_s;
        let n = v.len() as f64;
        assert!((n - want).abs() <= 0.05 * want + 2.0, "{name}: {n} messages in {log_s} log s, expected about {want}");
        if v.len() >= 10 {
            let wall = v.last().unwrap().at.duration_since(v[0].at).as_secs_f64();
            let rate = (n - 1.0) / wall / speed;
            assert!(
                rate > 0.6 * hz && rate < 1.6 * hz,
                "{name}: {rate:.1} Hz in log time (wall rate / speed), expected {hz}"
            );
        }
    }
}

#[test]
fn replays_clover_with_the_logged_values_and_rates() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, real) = flight_or_fallback(CLOVER, tmp.path());
    let flight = blackbird::load_flight(&dir).unwrap();
    let speed = 10.0;
    // The last ~21 s of the clover log (2.1 s of wall time); all of the fallback flight.
    let start_at = if real { 130.0 } else { 0.0 };
    let log_s = flight.duration_us() as f64 * 1e-6 - start_at;

    let sock = gcs_socket();
    let port = sock.local_addr().unwrap().port();
    let t0 = Instant::now();
    let mut child = spawn(&dir, port, &["--speed", "10", "--start-at", &start_at.to_string()]);
    let (rx, status) = collect(&sock, &mut child, Duration::from_secs(30), |_| {});
    let wall = t0.elapsed().as_secs_f64();
    let err = stderr_of(&mut child);
    assert!(status.success(), "sitl-replay failed: {status}\n{err}");
    // It ends by itself at the end of the log, not much later, and not faster than 10x.
    assert!(wall >= log_s / speed * 0.95, "finished in {wall:.2} s, faster than {speed}x");
    assert!(wall < log_s / speed + 10.0, "took {wall:.2} s for {log_s:.1} log s at {speed}x");

    let types = by_type(&rx);
    check_rates(
        &types,
        &[
            ("HEARTBEAT", 1.0),
            ("SYS_STATUS", 1.0),
            ("SYSTEM_TIME", 1.0),
            ("ATTITUDE", 50.0),
            ("ATTITUDE_QUATERNION", 50.0),
            ("LOCAL_POSITION_NED", 40.0),
            ("ODOMETRY", 40.0),
            ("ESC_STATUS", 25.0),
        ],
        log_s,
        speed,
    );
    // The real clover has no IMU file (the synthetic fallback has one).
    assert_eq!(types.contains_key("HIGHRES_IMU"), !real, "HIGHRES_IMU only for flights with IMU data");
    // One sender, consecutive sequence numbers: nothing lost or reordered on loopback.
    let lost = rx.windows(2).filter(|w| w[1].seq != w[0].seq.wrapping_add(1)).count();
    assert!(lost <= rx.len() / 100, "{lost} sequence gaps in {} frames", rx.len());

    // Index the log by the boot clock so each message can be matched with its sample.
    let pose_by_boot: BTreeMap<u64, usize> =
        flight.poses.iter().enumerate().map(|(i, p)| (boot_us(&flight, p.t_us, speed), i)).collect();
    let rpm = flight.rpm.as_ref().unwrap();
    let rpm_by_boot: BTreeMap<u64, usize> =
        rpm.iter().enumerate().map(|(i, r)| (boot_us(&flight, r.t_us, speed), i)).collect();

    let mut checked = (0, 0, 0);
    let mut armed_heartbeats = 0usize;
    for r in &rx {
        match &r.msg {
            MavMessage::ODOMETRY(m) => {
                let i = pose_by_boot[&m.time_usec];
                let p = &flight.poses[i];
                assert_eq!([m.x, m.y, m.z], p.position_ned.map(|c| c as f32), "ODOMETRY at pose {i}");
                assert_eq!(m.q, p.q_body_to_ned.map(|c| c as f32));
                checked.0 += 1;
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                // time_boot_ms has 1 ms resolution = 10 ms of log at 10x: match any pose in it.
                let lo = m.time_boot_ms as u64 * 1000;
                let hit = pose_by_boot
                    .range(lo..lo + 1000)
                    .any(|(_, &i)| [m.x, m.y, m.z] == flight.poses[i].position_ned.map(|c| c as f32));
                assert!(
                    hit,
                    "LOCAL_POSITION_NED {:?} at boot {} ms is not a logged position",
                    (m.x, m.y, m.z),
                    m.time_boot_ms
                );
                checked.1 += 1;
            }
            MavMessage::ESC_STATUS(m) => {
                let i = rpm_by_boot[&m.time_usec];
                assert_eq!(m.rpm, rpm[i].rpm.map(|x| x.round() as i32), "ESC_STATUS at rpm row {i}");
                checked.2 += 1;
            }
            MavMessage::HEARTBEAT(m) => {
                assert_eq!(m.mavtype, MavType::MAV_TYPE_QUADROTOR);
                // Rotors turn throughout the pose window of the clover flight; the synthetic
                // fallback starts and ends on the ground with the rotors off.
                let armed = m.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                assert!(armed || !real);
                armed_heartbeats += armed as usize;
            }
            _ => {}
        }
    }
    assert!(checked.0 > 100 && checked.1 > 100 && checked.2 > 50, "{checked:?}");
    assert!(armed_heartbeats > 5, "the rotors turn for most of the flight");
    // Positions move: the vehicle is flying a trajectory, not a constant.
    let xs: Vec<f32> = types["LOCAL_POSITION_NED"]
        .iter()
        .map(|r| match &r.msg {
            MavMessage::LOCAL_POSITION_NED(m) => m.x,
            _ => unreachable!(),
        })
        .collect();
    let span = xs.iter().cloned().fold(f32::MIN, f32::max) - xs.iter().cloned().fold(f32::MAX, f32::min);
    assert!(span > 0.5, "x spans only {span} m");
}

#[test]
fn flights_without_rpm_send_imu_or_nothing_extra() {
    let Some(egg) = require_flight(EGG) else { return };
    let flight = blackbird::load_flight(&egg).unwrap();
    let sock = gcs_socket();
    let port = sock.local_addr().unwrap().port();
    let mut child = spawn(&egg, port, &["--speed", "20", "--start-at", "100", "--duration", "6"]);
    let (rx, status) = collect(&sock, &mut child, Duration::from_secs(20), |_| {});
    assert!(status.success(), "{}", stderr_of(&mut child));
    let types = by_type(&rx);
    assert!(!types.contains_key("ESC_STATUS"), "egg has no rpm");
    check_rates(&types, &[("HIGHRES_IMU", 50.0), ("ATTITUDE", 50.0)], 6.0, 20.0);
    let imu = flight.imu.as_ref().unwrap();
    for r in &types["HIGHRES_IMU"] {
        let MavMessage::HIGHRES_IMU(m) = &r.msg else { unreachable!() };
        let s = imu.iter().find(|s| boot_us(&flight, s.t_us, 20.0) == m.time_usec).expect("an IMU sample at that time");
        // Sent in body FRD: body = [[0,-1,0],[1,0,0],[0,0,1]] imu.
        assert_eq!([m.xgyro, m.ygyro, m.zgyro], [-s.gyro_imu[1], s.gyro_imu[0], s.gyro_imu[2]].map(|c| c as f32));
        assert_eq!([m.xacc, m.yacc, m.zacc], [-s.accel_imu[1], s.accel_imu[0], s.accel_imu[2]].map(|c| c as f32));
    }

    let picasso = real_flight(PICASSO).unwrap();
    let mut child = spawn(&picasso, port, &["--speed", "20", "--duration", "4"]);
    let (rx, status) = collect(&sock, &mut child, Duration::from_secs(20), |_| {});
    assert!(status.success(), "{}", stderr_of(&mut child));
    let types = by_type(&rx);
    assert!(!types.contains_key("ESC_STATUS") && !types.contains_key("HIGHRES_IMU"));
    check_rates(&types, &[("ODOMETRY", 40.0), ("HEARTBEAT", 1.0)], 4.0, 20.0);
}

#[test]
fn loops_until_stopped_and_records_what_it_receives() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, real) = flight_or_fallback(CLOVER, tmp.path());
    let flight = blackbird::load_flight(&dir).unwrap();
    let start_at = flight.duration_us() as f64 * 1e-6 - 2.0;
    let tlog = tmp.path().join("rx.tlog");
    let summary = tmp.path().join("summary.json");
    let sock = gcs_socket();
    let port = sock.local_addr().unwrap().port();
    let mut child = spawn(
        &dir,
        port,
        &[
            "--speed",
            "10",
            "--loop",
            "--start-at",
            &start_at.to_string(),
            "--tlog",
            tlog.to_str().unwrap(),
            "--summary",
            summary.to_str().unwrap(),
        ],
    );
    let pid = child.id();
    // Answer like a ground station: a heartbeat, then a garbage datagram and a wrong-CRC frame.
    let mut hb = Vec::new();
    let header = MavHeader { system_id: 255, component_id: 190, sequence: 7 };
    mavlink::write_v2_msg(&mut hb, header, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())).unwrap();
    let mut bad_crc = hb.clone();
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 0x5a;
    let started = Instant::now();
    let mut replied = false;
    let mut rx = Vec::new();
    let mut buf = [0u8; 2048];
    // 0.2 s of wall time per 2 s pass: run about five passes, then stop it with SIGTERM.
    while started.elapsed() < Duration::from_millis(1000) {
        if let Ok((n, from)) = sock.recv_from(&mut buf) {
            if !replied {
                replied = true;
                sock.send_to(&hb, from).unwrap();
                sock.send_to(b"\xfd\x09not mavlink", from).unwrap();
                sock.send_to(&bad_crc, from).unwrap();
            }
            rx.extend(decode(&buf[..n]).into_iter().map(|(_, m)| m));
        }
    }
    assert!(child.try_wait().unwrap().is_none(), "with --loop it must keep running past the end of the log");
    let kill = Command::new("kill").args(["-TERM", &pid.to_string()]).status().unwrap();
    assert!(kill.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "sitl-replay ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "SIGTERM should end the replay cleanly: {status}\n{}", stderr_of(&mut child));

    // The boot clock keeps growing across passes.
    let boots: Vec<u32> = rx
        .iter()
        .filter_map(|m| match m {
            MavMessage::ATTITUDE(a) => Some(a.time_boot_ms),
            _ => None,
        })
        .collect();
    assert!(boots.windows(2).all(|w| w[0] < w[1]), "time_boot_ms must increase across loops");
    assert!(boots.last().unwrap() - boots[0] > 5_00, "several passes expected");

    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["replay"]["ended_by"], "interrupted");
    assert!(s["replay"]["loops_completed"].as_u64().unwrap() >= 2, "{s}");
    assert_eq!(s["received"]["by_type"]["HEARTBEAT"], 1, "{s}");
    assert_eq!(s["received"]["frames"], 1);
    assert_eq!(s["received"]["malformed_datagrams"], 2);
    assert_eq!(s["received"]["system_ids"], serde_json::json!([255]));
    assert_eq!(s["flight"]["name"], flight.name);
    // What we decoded is what it says it sent (loopback, no faults); it may have sent a few
    // more after our last read.
    let sent_att = s["sent"]["ATTITUDE"].as_u64().unwrap();
    assert!(sent_att >= boots.len() as u64 && sent_att <= boots.len() as u64 + 50, "{sent_att} vs {}", boots.len());

    let recs: Vec<_> = laplass_protocol::tlog::TlogReader::new(std::fs::File::open(&tlog).unwrap())
        .collect::<std::io::Result<_>>()
        .unwrap();
    assert_eq!(recs.len(), 1, "only the valid frame is logged");
    assert_eq!(recs[0].frame, hb);
    let now_us = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_micros() as u64;
    assert!(now_us - recs[0].unix_us < 60_000_000, "tlog stamp is Unix µs of the receipt");
    let _ = real;
}

#[test]
fn link_faults_drop_duplicate_and_corrupt_as_configured() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, _) = flight_or_fallback(PICASSO, tmp.path());
    let summary = tmp.path().join("summary.json");
    let sock = gcs_socket();
    let port = sock.local_addr().unwrap().port();
    let mut child = spawn(
        &dir,
        port,
        &[
            "--speed",
            "20",
            "--duration",
            "10",
            "--loss",
            "0.3",
            "--dup",
            "0.1",
            "--corrupt",
            "0.1",
            "--reorder",
            "0.1",
            "--delay-ms",
            "5",
            "--seed",
            "42",
            "--fault-direction",
            "out",
            "--summary",
            summary.to_str().unwrap(),
        ],
    );
    let (rx, status) = collect(&sock, &mut child, Duration::from_secs(20), |_| {});
    assert!(status.success(), "{}", stderr_of(&mut child));
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let out = &s["link"]["outgoing"];
    let get = |k: &str| out[k].as_u64().unwrap();
    let sent: u64 = s["sent"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(get("submitted"), sent);
    let loss = get("dropped") as f64 / sent as f64;
    assert!((loss - 0.3).abs() < 0.05, "loss {loss} of {sent}");
    let dup = get("duplicated") as f64 / (sent - get("dropped")) as f64;
    assert!((dup - 0.1).abs() < 0.04, "dup {dup}");
    assert!(get("reordered") > 0);
    // Every frame handed over arrives (loopback); exactly the corrupted ones fail the CRC.
    assert_eq!(get("delivered"), sent - get("dropped") + get("duplicated"));
    assert_eq!(rx.len() as u64, get("delivered") - get("corrupted"), "decoded frames");
    let inversions = rx.windows(2).filter(|w| w[1].seq.wrapping_sub(w[0].seq) > 128).count();
    assert!(inversions > 0, "reordering should show in the sequence numbers");
    assert!(s["link"]["incoming_faults"].is_null());
}

#[test]
fn bad_arguments_fail_with_advice() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_sitl-replay")).args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = run(&["--log", tmp.path().to_str().unwrap(), "--connect", "127.0.0.1:9"]);
    assert!(e.contains("no Blackbird flight"), "{e}");
    let dir = write_hover_flight(tmp.path());
    let e = run(&["--log", dir.to_str().unwrap(), "--connect", "tcpout:127.0.0.1:5760"]);
    assert!(e.contains("only UDP"), "{e}");
    let e = run(&["--log", dir.to_str().unwrap(), "--connect", "127.0.0.1:9", "--start-at", "500"]);
    assert!(e.contains("outside the log") && e.contains("19.990"), "{e}");
    let e = run(&["--log", dir.to_str().unwrap(), "--connect", "127.0.0.1:9", "--loss", "2"]);
    assert!(e.contains("between 0 and 1"), "{e}");
    let e = run(&["--connect", "127.0.0.1:9"]);
    assert!(e.contains("--log"), "{e}");
    // `info` parses the flight and reports its streams.
    let out = Command::new(env!("CARGO_BIN_EXE_sitl-replay")).args(["info", dir.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("synthetic/yawForward/maxSpeed0p25")
            && text.contains("2000 rows")
            && text.contains("imu     none"),
        "{text}"
    );
}
