//! `--signing-key`: the vehicle signs every frame it sends, and a command that is unsigned
//! or signed with another key is logged and counted but never executed; the same command
//! signed with the key is. And a run without `--tlog` leaves no file in the current
//! directory.

mod common;

use common::gcs::{spawn_vehicle, stop_vehicle, vehicle_command};
use common::*;
use laplass_protocol::signing::{self, Auth, Signer};
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use mavlink::{MavHeader, Message};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

const KEY: [u8; 32] = [0x5a; 32];
const GCS: MavHeader = MavHeader { system_id: 255, component_id: 190, sequence: 0 };

/// Frames received for `d`: (signature verdict, message).
fn listen(sock: &UdpSocket, checker: &Signer, d: Duration, from: &mut Option<SocketAddr>) -> Vec<(Auth, MavMessage)> {
    let end = Instant::now() + d;
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    while Instant::now() < end {
        let Ok((n, a)) = sock.recv_from(&mut buf) else { continue };
        from.get_or_insert(a);
        for raw in signing::split_frames(&buf[..n]).0 {
            let auth = checker.verify(&raw);
            if let Ok(m) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                out.push((auth, m));
            }
        }
    }
    out
}

fn request_version(confirmation: u8) -> MavMessage {
    laplass_protocol::messages::command_long(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        (1, 1),
        confirmation,
    )
}

fn acked(got: &[(Auth, MavMessage)]) -> bool {
    got.iter().any(|(_, m)| matches!(m, MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_REQUEST_MESSAGE))
}

#[test]
fn signs_what_it_sends_and_executes_only_signed_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("key.hex");
    std::fs::write(&key, format!("{}\n", "5a".repeat(32))).unwrap();
    let summary = tmp.path().join("summary.json");
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    let log = synthetic_flight(tmp.path());
    let port = sock.local_addr().unwrap().port();
    let mut child = spawn_vehicle(
        &log,
        port,
        &["--sim", "--signing-key", key.to_str().unwrap(), "--summary", summary.to_str().unwrap()],
    );
    let checker = Signer::new(KEY);
    let mut vehicle = None;
    let first = listen(&sock, &checker, Duration::from_secs(3), &mut vehicle);
    let to = vehicle.expect("the vehicle sends");
    assert!(first.len() > 10, "{} frames", first.len());
    assert!(first.iter().all(|(a, _)| *a == Auth::Signed), "every frame it sends is signed with the key");

    // Unsigned, and signed with another key: never executed, never answered.
    let plain = signing::encode_v2(None, GCS, &request_version(0));
    sock.send_to(plain.raw_bytes(), to).unwrap();
    let other = signing::encode_v2(Some(&Signer::new([1; 32])), GCS, &request_version(0));
    sock.send_to(other.raw_bytes(), to).unwrap();
    assert!(!acked(&listen(&sock, &checker, Duration::from_secs(1), &mut vehicle)), "an unsigned command was answered");

    // Signed with the key: answered (resent with confirmation + 1 if an answer is slow).
    let ours = Signer::new(KEY);
    let mut answered = false;
    for c in 0..5u8 {
        sock.send_to(signing::encode_v2(Some(&ours), GCS, &request_version(c)).raw_bytes(), to).unwrap();
        if acked(&listen(&sock, &checker, Duration::from_millis(500), &mut vehicle)) {
            answered = true;
            break;
        }
    }
    stop_vehicle(&mut child);
    assert!(answered, "the signed command was not answered");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let r = &s["received"];
    assert_eq!(r["signed"], true);
    assert_eq!((r["unsigned_refused"].as_u64(), r["bad_signature"].as_u64()), (Some(1), Some(1)), "{r}");
    let commands = s["autopilot"]["commands"].as_array().unwrap();
    assert!(!commands.is_empty() && commands.len() <= 5, "only the signed ones ran: {commands:?}");
    // The tlog (next to the summary) holds every frame received, refused ones included.
    assert!(s["tlog"]["records"].as_u64().unwrap() >= 3, "{}", s["tlog"]);
}

#[test]
fn a_signing_key_in_a_wrong_format_is_refused_with_the_file_named() {
    let tmp = tempfile::tempdir().unwrap();
    let key = tmp.path().join("key.txt");
    std::fs::write(&key, "not a key").unwrap();
    let out = vehicle_command(&synthetic_flight(tmp.path()), 9, &["--sim", "--signing-key", key.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("key.txt") && e.contains("64 hexadecimal digits"), "{e}");
}

#[test]
fn without_tlog_the_run_log_goes_to_the_temporary_directory_not_the_current_one() {
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path().join("checkout");
    std::fs::create_dir(&cwd).unwrap();
    let log = synthetic_flight(tmp.path());
    let out = vehicle_command(&log, 9, &["--sim", "--duration", "0.3"]).current_dir(&cwd).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let left: Vec<_> = std::fs::read_dir(&cwd).unwrap().collect();
    assert!(left.is_empty(), "files left in the current directory: {left:?}");
    let path = stderr
        .lines()
        .find_map(|l| l.split("recording received frames to ").nth(1))
        .unwrap_or_else(|| panic!("where the tlog went is said: {stderr}"))
        .trim()
        .to_owned();
    let path = std::path::PathBuf::from(path);
    assert!(path.starts_with(std::env::temp_dir().join("sitl-replay")) && path.is_file(), "{}", path.display());
    std::fs::remove_file(&path).unwrap();
}
