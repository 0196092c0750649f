//! A minimal ground station for the integration tests: a UDP socket on 127.0.0.1 speaking
//! MAVLink 2 as system 255 / component 190, with its own 1 Hz heartbeat and an optional
//! setpoint stream sent while it waits for messages (single-threaded, so timing is explicit).
#![allow(dead_code)]

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavModeFlag, MavResult};
use mavlink::{MavHeader, MavlinkReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct Gcs {
    pub sock: UdpSocket,
    pub vehicle: Option<SocketAddr>,
    seq: u8,
    pub heartbeats: bool,
    next_heartbeat: Instant,
    /// A message sent every `period` while waiting, with the times it went out.
    pub stream: Option<(MavMessage, Duration)>,
    next_stream: Instant,
    pub stream_sent: Vec<Instant>,
    /// Everything received, with its arrival time.
    pub rx: Vec<(Instant, MavMessage)>,
}

impl Gcs {
    pub fn new() -> Gcs {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(2))).unwrap();
        Gcs {
            sock,
            vehicle: None,
            seq: 0,
            heartbeats: true,
            next_heartbeat: Instant::now(),
            stream: None,
            next_stream: Instant::now(),
            stream_sent: Vec::new(),
            rx: Vec::new(),
        }
    }

    pub fn port(&self) -> u16 {
        self.sock.local_addr().unwrap().port()
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let Some(to) = self.vehicle else { return };
        let mut frame = Vec::new();
        mavlink::write_v2_msg(&mut frame, MavHeader { system_id: 255, component_id: 190, sequence: self.seq }, msg)
            .unwrap();
        self.seq = self.seq.wrapping_add(1);
        self.sock.send_to(&frame, to).unwrap();
    }

    pub fn send_raw(&mut self, bytes: &[u8]) {
        if let Some(to) = self.vehicle {
            self.sock.send_to(bytes, to).unwrap();
        }
    }

    /// Receives (and sends heartbeat and stream when due) until `pred` matches a new
    /// message or `timeout` passes.
    pub fn wait_for(&mut self, timeout: Duration, mut pred: impl FnMut(&MavMessage) -> bool) -> Option<MavMessage> {
        let end = Instant::now() + timeout;
        let mut buf = [0u8; 4096];
        loop {
            let now = Instant::now();
            if self.heartbeats && now >= self.next_heartbeat {
                self.send(&gcs_heartbeat());
                self.next_heartbeat = now + Duration::from_secs(1);
            }
            if let Some((m, period)) = self.stream.clone() {
                if now >= self.next_stream && self.vehicle.is_some() {
                    self.send(&m);
                    self.stream_sent.push(now);
                    self.next_stream += period;
                    if self.next_stream < now {
                        self.next_stream = now + period;
                    }
                }
            }
            if let Ok((n, from)) = self.sock.recv_from(&mut buf) {
                self.vehicle.get_or_insert(from);
                let mut r = MavlinkReader::new(&buf[..n]);
                while let Ok((_, m)) = r.read_any_message::<MavMessage>() {
                    let hit = pred(&m);
                    self.rx.push((Instant::now(), m.clone()));
                    if hit {
                        return Some(m);
                    }
                }
            }
            if Instant::now() >= end {
                return None;
            }
        }
    }

    /// Keeps the link going (heartbeat, stream) for `d`.
    pub fn pump(&mut self, d: Duration) {
        self.wait_for(d, |_| false);
    }

    /// Sends a COMMAND_LONG and waits for its ACK (resending with confirmation + 1 every
    /// 500 ms, at most 5 times).
    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        for confirmation in 0..5u8 {
            self.send(&laplass_protocol::messages::command_long(command, p, (1, 1), confirmation));
            if let Some(MavMessage::COMMAND_ACK(a)) = self.wait_for(
                Duration::from_millis(500),
                |m| matches!(m, MavMessage::COMMAND_ACK(a) if a.command == command),
            ) {
                return a.result;
            }
        }
        panic!("no COMMAND_ACK for {command:?}");
    }

    /// Sends DO_SET_MODE with a PX4 main/sub mode.
    pub fn set_mode(&mut self, main: u8, sub: u8) -> MavResult {
        self.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0])
    }

    /// STATUSTEXT texts received so far.
    pub fn texts(&self) -> Vec<String> {
        self.rx
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_owned()),
                _ => None,
            })
            .collect()
    }

    /// The last HEARTBEAT's (armed, custom_mode).
    pub fn last_heartbeat(&self) -> Option<(bool, u32)> {
        self.rx.iter().rev().find_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(h) => {
                Some((h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED), h.custom_mode))
            }
            _ => None,
        })
    }
}

pub use laplass_protocol::messages::gcs_heartbeat;
/// `sitl-replay` with `args`, sending to `port`, in a temporary working directory (runs
/// without --tlog write their default tlog into the current directory), stdout discarded.
pub fn vehicle_command(log: &Path, port: u16, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sitl-replay"));
    c.arg("--log")
        .arg(log)
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .args(args)
        .current_dir(std::env::temp_dir())
        .stdout(Stdio::null());
    c
}

/// Starts [`vehicle_command`], its stderr shown.
pub fn spawn_vehicle(log: &Path, port: u16, args: &[&str]) -> Child {
    vehicle_command(log, port, args).stderr(Stdio::inherit()).spawn().expect("start sitl-replay")
}

/// Ends the vehicle with SIGTERM (it then writes its summary) and waits for it.
pub fn stop_vehicle(child: &mut Child) {
    assert!(
        laplass_protocol::process::terminate(child, Duration::from_secs(10)),
        "sitl-replay did not exit on SIGTERM"
    );
}
