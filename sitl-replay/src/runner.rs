//! The replay's I/O: sends a [`Schedule`]'s telemetry over UDP on time, through the link-fault
//! model, and records what the ground station sends back (tlog + counts for the summary).
//!
//! All decisions live in the pure parts ([`crate::replay::Schedule`] or
//! [`crate::simvehicle::SimVehicle`] for what and when, [`crate::autopilot::Autopilot`] for
//! the answers to the ground station, [`crate::link::FaultyLink`] for the faults); this module
//! only owns the socket and the clock, and records the path and the mission monitor's events.
//! Frames are encoded and decoded here rather than through `mavlink`'s connection types, because
//! the fault model and the tlog need the raw bytes of each frame. With a signing key every
//! frame sent is signed, and a received frame without a valid signature is logged and
//! counted but never reaches the autopilot.

use crate::autopilot::{Action, Autopilot, AutopilotConfig, VehicleView};
use crate::link::{FaultConfig, FaultyLink, LinkCut};
use crate::monitor::{MissionGeometry, Monitor, MonitorEvent};
use crate::replay::{Event, Schedule, Stream};
use crate::simvehicle::SimVehicle;
use crate::summary::{PathPoint, SimInfo, Summary, TlogInfo};
use anyhow::{bail, Context};
use blackbird::quadrotor::QuadrotorParams;
use laplass_protocol::signing::{self, Auth, Signer};
use laplass_protocol::tlog::TlogWriter;
use laplass_protocol::Mode;
use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity};
use mavlink::{MavHeader, Message};
use nalgebra::Vector3;
use std::collections::{BTreeSet, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::net::UdpSocket;
use tokio::time::Instant;
use tracing::{debug, info, warn};

/// Where telemetry goes, in `mavlink`'s address syntax.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpout:HOST:PORT` (or plain `HOST:PORT`): send to that address from an ephemeral port;
    /// replies to that port are received.
    UdpOut(String),
    /// `udpin:HOST:PORT`: listen there and send to whoever sent last (nothing goes out until a
    /// ground station has sent a frame, as with `mavlink`'s `udpin`).
    UdpIn(String),
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
        }
    }
}

impl FromStr for Endpoint {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(rest) = s.strip_prefix("udpout:") {
            return Ok(Endpoint::UdpOut(rest.to_owned()));
        }
        if let Some(rest) = s.strip_prefix("udpin:") {
            return Ok(Endpoint::UdpIn(rest.to_owned()));
        }
        for other in ["udpbcast:", "tcpin:", "tcpout:", "serial:", "file:"] {
            if s.starts_with(other) {
                return Err(format!(
                    "`{s}`: only UDP is supported; use udpout:HOST:PORT (or HOST:PORT) to send to a ground station, or udpin:HOST:PORT to wait for one"
                ));
            }
        }
        if s.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok()) {
            return Ok(Endpoint::UdpOut(s.to_owned()));
        }
        Err(format!("`{s}` is not an address; use udpout:HOST:PORT, udpin:HOST:PORT or HOST:PORT"))
    }
}

/// Which direction the link faults apply to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum FaultDirection {
    /// Telemetry out and ground-station frames in.
    #[default]
    Both,
    /// Telemetry out only.
    Out,
    /// Ground-station frames in only.
    In,
}

/// Everything the runner needs besides the schedule.
#[derive(Debug, Clone)]
pub struct RunConfig {
    pub endpoint: Endpoint,
    pub faults: FaultConfig,
    pub fault_direction: FaultDirection,
    /// Seeds the outgoing link; the incoming link uses `seed + 1` so the directions are
    /// independent but both reproducible.
    pub seed: u64,
    /// Where to write the tlog of received frames.
    pub tlog: Option<PathBuf>,
    /// Our MAVLink system and component ids (1 / 1 = the vehicle's autopilot).
    pub system_id: u8,
    pub component_id: u8,
    /// The mission whose obstacles and goal are monitored.
    pub mission: Option<MissionGeometry>,
    /// Simulated seconds after which `--sim` ends (None: until interrupted).
    pub duration_s: Option<f64>,
    /// Refuse arming with this reason (`--deny-arming`).
    pub deny_arming: Option<String>,
    /// Take SET_ACTUATOR_CONTROL_TARGET and advertise it (false: `--no-actuator-target`).
    pub actuator_targets: bool,
    /// `--sim`: hold the vehicle's state still until it first enters offboard
    /// (`--pause-until-offboard`).
    pub pause_until_offboard: bool,
    /// Cut the link completely for a while once the vehicle first enters offboard.
    pub cut: Option<LinkCut>,
    /// MAVLink version of the frames sent (1 or 2).
    pub mavlink_version: u8,
    /// Sign what is sent and take only frames signed with this key (`--signing-key`).
    pub signing_key: Option<[u8; 32]>,
    /// Acknowledge arming without arming (`--false-arm-ack`).
    pub false_arm_ack: bool,
    /// Switch to HOLD on its own this long after first entering offboard [µs]
    /// (`--hold-after-offboard`).
    pub hold_after_offboard_us: Option<u64>,
}

fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// Counts and records what arrives.
struct Inbox {
    tlog: Option<(PathBuf, TlogWriter<BufWriter<File>>)>,
    by_type: HashMap<&'static str, u64>,
    unknown_names: HashMap<u32, u64>,
    frames: u64,
    malformed: u64,
    undecodable: u64,
    system_ids: BTreeSet<u32>,
    signer: Option<Signer>,
    unsigned_refused: u64,
    bad_signature: u64,
}

impl Inbox {
    /// An empty inbox, recording to `tlog` if given.
    fn new(tlog: Option<(PathBuf, TlogWriter<BufWriter<File>>)>, signer: Option<Signer>) -> Self {
        Inbox {
            tlog,
            by_type: HashMap::new(),
            unknown_names: HashMap::new(),
            frames: 0,
            malformed: 0,
            undecodable: 0,
            system_ids: BTreeSet::new(),
            signer,
            unsigned_refused: 0,
            bad_signature: 0,
        }
    }

    /// Splits a datagram into CRC-valid frames (MAVLink 1 or 2); logs and counts them; counts
    /// leftovers. Returns the decoded messages (with a key, only the validly signed ones).
    fn handle(&mut self, data: &[u8]) -> anyhow::Result<Vec<(MavHeader, MavMessage)>> {
        let mut decoded = Vec::new();
        let (frames, garbage) = signing::split_frames(data);
        for raw in frames {
            let bytes = signing::raw_bytes(&raw);
            self.frames += 1;
            self.system_ids.insert(raw.system_id());
            if let Some((path, w)) = &mut self.tlog {
                w.write_frame(unix_us(), bytes).with_context(|| format!("writing the tlog {}", path.display()))?;
            }
            if let Some(s) = &self.signer {
                match s.verify(&raw) {
                    Auth::Signed => {}
                    Auth::Unsigned => {
                        self.unsigned_refused += 1;
                        continue;
                    }
                    Auth::BadSignature => {
                        self.bad_signature += 1;
                        continue;
                    }
                }
            }
            match signing::decode(&raw) {
                Ok((header, msg)) => {
                    *self.by_type.entry(msg.message_name()).or_default() += 1;
                    decoded.push((header, msg));
                }
                Err(e) => {
                    debug!("frame with id {} did not decode: {e}", raw.message_id());
                    self.undecodable += 1;
                    *self.unknown_names.entry(raw.message_id()).or_default() += 1;
                }
            }
        }
        if garbage > 0 {
            self.malformed += 1;
            debug!("dropped {garbage} bytes of a {}-byte datagram that are not a valid frame", data.len());
        }
        Ok(decoded)
    }
}

/// What produces the telemetry and what the setpoints move.
// One per run; boxing the larger variant buys nothing.
#[allow(clippy::large_enum_variant)]
pub enum Source {
    /// A logged flight: telemetry from the log; setpoints are recorded but move nothing.
    Replay(Schedule),
    /// The closed-loop simulator flying the autopilot's guidance.
    Sim(SimVehicle),
}

/// Where the run is in vehicle time, for the summary's path and the mission monitor.
struct Tracker {
    path: Vec<PathPoint>,
    /// Decimation interval [µs of vehicle time]; doubles when the path gets long.
    every_us: u64,
    next_us: u64,
    monitor: Option<Monitor>,
}

/// The path kept at 10 Hz until this many points, then thinned by half (and so on).
const MAX_PATH_POINTS: usize = 20_000;

impl Tracker {
    fn update(&mut self, t_us: u64, p: [f64; 3], ap: &mut Vec<(MavSeverity, String)>) {
        if t_us >= self.next_us {
            self.path.push(PathPoint { t_s: t_us as f64 * 1e-6, x: p[0], y: p[1], z: p[2] });
            self.next_us = t_us + self.every_us;
            if self.path.len() >= MAX_PATH_POINTS {
                self.path = self.path.iter().step_by(2).cloned().collect();
                self.every_us *= 2;
            }
        }
        if let Some(m) = &mut self.monitor {
            for e in m.update(t_us as f64 * 1e-6, p) {
                let text = match e {
                    MonitorEvent::Entered { name, .. } => {
                        (MavSeverity::MAV_SEVERITY_CRITICAL, format!("Collision: inside obstacle {name}"))
                    }
                    MonitorEvent::Exited { name, max_penetration_m, .. } => (
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!("Left obstacle {name} (max depth {max_penetration_m:.2} m)"),
                    ),
                    MonitorEvent::GoalReached => (MavSeverity::MAV_SEVERITY_INFO, "Goal reached".to_owned()),
                };
                ap.push(text);
            }
        }
    }
}

/// Runs the vehicle against `cfg.endpoint`, returning `summary` completed with what happened.
/// A replay ends at the end of its window (never, with looping); a simulation after
/// `duration_s` of simulated time, if given. Both end on SIGINT/SIGTERM.
pub async fn run(mut source: Source, cfg: &RunConfig, mut summary: Summary) -> anyhow::Result<Summary> {
    let (socket, mut peer) = match &cfg.endpoint {
        Endpoint::UdpOut(addr) => {
            let target = tokio::net::lookup_host(addr.as_str())
                .await
                .with_context(|| format!("cannot resolve `{addr}`; pass HOST:PORT, e.g. 127.0.0.1:14550"))?
                .next()
                .with_context(|| format!("`{addr}` resolves to no address"))?;
            let local: SocketAddr = if target.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse()?;
            let s = UdpSocket::bind(local).await.context("cannot open a UDP socket")?;
            (s, Some(target))
        }
        Endpoint::UdpIn(addr) => {
            let s = UdpSocket::bind(addr.as_str())
                .await
                .with_context(|| format!("cannot listen on `{addr}`; is another program using that port?"))?;
            (s, None)
        }
    };
    let (speed, streams) = match &source {
        Source::Replay(s) => {
            info!(
                "replaying {} ({} streams) from {} to {} at {}x",
                s.flight().name,
                s.streams().len(),
                socket.local_addr()?,
                cfg.endpoint,
                s.speed()
            );
            (s.speed(), s.streams())
        }
        Source::Sim(v) => {
            info!("simulating from {} to {} at {}x", socket.local_addr()?, cfg.endpoint, v.speed());
            (v.speed(), Stream::ALL.to_vec())
        }
    };

    let clean = FaultConfig::default();
    let (out_faults, in_faults) = match cfg.fault_direction {
        FaultDirection::Both => (cfg.faults, cfg.faults),
        FaultDirection::Out => (cfg.faults, clean),
        FaultDirection::In => (clean, cfg.faults),
    };
    let mut out_link = FaultyLink::new(out_faults, cfg.seed);
    let mut in_link = FaultyLink::new(in_faults, cfg.seed.wrapping_add(1));

    let tlog = match &cfg.tlog {
        Some(path) => {
            let f = File::create(path).with_context(|| {
                format!("cannot create the tlog {}; pass --tlog FILE in a writable directory", path.display())
            })?;
            info!("recording received frames to {}", path.display());
            Some((path.clone(), TlogWriter::new(BufWriter::new(f))))
        }
        None => None,
    };
    anyhow::ensure!(
        cfg.signing_key.is_none() || cfg.mavlink_version == 2,
        "--signing-key needs MAVLink 2 (--mavlink 2): MAVLink 1 frames cannot be signed"
    );
    let signer = cfg.signing_key.map(Signer::new);
    let mut inbox = Inbox::new(tlog, cfg.signing_key.map(Signer::new));
    let mut peers: BTreeSet<SocketAddr> = BTreeSet::new();
    let mut sent: HashMap<&'static str, u64> = HashMap::new();
    let mut unsent = 0u64;
    let mut v2_only = 0u64;
    let mut sequence: u8 = 0;
    let mut buf = vec![0u8; 65_536];

    let stop = shutdown_signal()?;
    tokio::pin!(stop);

    let t0 = Instant::now();
    let now_us = || t0.elapsed().as_micros() as u64;

    // The vehicle's state as the autopilot sees it, and its initial arming and mode.
    let view_of = |source: &Source, elapsed_us: u64| -> VehicleView {
        match source {
            Source::Replay(s) => {
                let (pose, _, stopped) = s.state_at(elapsed_us);
                let q = pose.q_body_to_ned;
                VehicleView {
                    position: Vector3::from(pose.position_ned),
                    attitude: blackbird::frames::unit_quaternion(q),
                    on_ground: stopped,
                }
            }
            Source::Sim(v) => v.view(),
        }
    };
    let v0 = view_of(&source, 0);
    let (armed0, mode0) = match &source {
        // The Blackbird flights were flown by an offboard tracker; armed while rotors turn.
        Source::Replay(_) => (!v0.on_ground, Mode::Offboard),
        // In the air the vehicle holds where the log left it; on the ground it waits disarmed.
        Source::Sim(_) => (!v0.on_ground, Mode::Hold),
    };
    let mut ap = Autopilot::new(AutopilotConfig {
        system_id: cfg.system_id,
        component_id: cfg.component_id,
        streams: streams.iter().map(|s| s.message_id()).collect(),
        rpm_max: QuadrotorParams::blackbird().rpm_max,
        home: v0.position,
        armed: armed0,
        mode: mode0,
        t0_us: 0,
        deny_arming: cfg.deny_arming.clone(),
        false_arm_ack: cfg.false_arm_ack,
        actuator_targets: cfg.actuator_targets,
    });
    let mut cut = cfg.cut;
    // When the vehicle's own switch to HOLD is due, and whether it happened.
    let mut own_hold: (Option<u64>, bool) = (None, false);
    let mut tracker =
        Tracker { path: Vec::new(), every_us: 100_000, next_us: 0, monitor: cfg.mission.clone().map(Monitor::new) };
    let mut notes: Vec<(MavSeverity, String)> = Vec::new();

    let wall_us = |e: &Event| (e.elapsed_us as f64 / speed) as u64;
    let mut pending = match &mut source {
        Source::Replay(s) => s.next(),
        Source::Sim(_) => None,
    };
    let mut last_elapsed_us = 0u64;
    let mut interrupted = false;
    let mut paused = cfg.pause_until_offboard;
    let sim_end_us = cfg.duration_s.map(|d| (d * 1e6) as u64);

    // Frames to send, built from autopilot actions and telemetry.
    let mut outbox: Vec<MavMessage> = Vec::new();

    loop {
        let now = now_us();
        // 1. Move the vehicle to now and collect its telemetry.
        let mut done = false;
        match &mut source {
            Source::Replay(schedule) => {
                while let Some(ev) = pending.take_if(|e| wall_us(e) <= now) {
                    last_elapsed_us = ev.elapsed_us;
                    outbox.push(ev.msg);
                    pending = schedule.next();
                }
                if pending.is_none() {
                    done = true;
                }
            }
            Source::Sim(v) => {
                let target = (now as f64 * speed) as u64;
                let target = sim_end_us.map_or(target, |e| target.min(e));
                // Fly the guidance in slices of at most 2 ms, so a setpoint change or the
                // autopilot's reaction to the state is never more than one slice late.
                while v.time_us() < target {
                    let view = v.view();
                    let sp = ap.guidance(now, &view);
                    v.sim_mut().set_setpoint(sp);
                    let dt = (target - v.time_us()).min(2_000);
                    paused &= ap.mode() != Mode::Offboard;
                    if paused {
                        v.sim_mut().pause(dt as f64 * 1e-6);
                    } else {
                        v.sim_mut().step(dt as f64 * 1e-6);
                    }
                    let p = v.sim().state().position;
                    tracker.update(v.time_us(), [p.x, p.y, p.z], &mut notes);
                }
                last_elapsed_us = v.time_us();
                outbox.extend(v.due().into_iter().map(|(_, m)| m));
                if sim_end_us.is_some_and(|e| v.time_us() >= e) {
                    done = true;
                }
            }
        }
        let view = view_of(&source, last_elapsed_us);
        if let Source::Replay(_) = &source {
            let p = view.position;
            tracker.update(last_elapsed_us, [p.x, p.y, p.z], &mut notes);
        }

        // 2. What arrived, through the autopilot.
        if let Some(c) = &mut cut {
            if ap.mode() == Mode::Offboard && c.start_us.is_none() {
                c.trigger(now);
                info!(
                    "link cut scheduled: {:.1} s from now, for {:.1} s",
                    c.after_us as f64 * 1e-6,
                    c.for_us as f64 * 1e-6
                );
            }
        }
        let mut actions = Vec::new();
        if let Some(after) = cfg.hold_after_offboard_us {
            if ap.mode() == Mode::Offboard && own_hold.0.is_none() {
                own_hold.0 = Some(now + after);
            }
            if !own_hold.1 && own_hold.0.is_some_and(|t| now >= t) {
                own_hold.1 = true;
                actions.extend(ap.own_mode_change(now, Mode::Hold, &view, "fault"));
            }
        }
        for data in in_link.poll(now) {
            for (header, msg) in inbox.handle(&data)? {
                actions.extend(ap.handle(now, &header, &msg, &view));
            }
        }
        actions.extend(ap.tick(now, &view));
        for (sev, text) in notes.drain(..) {
            actions.push(Action::Send(MavMessage::STATUSTEXT(mavlink::dialects::ardupilotmega::STATUSTEXT_DATA {
                severity: sev,
                text: text.as_str().into(),
                id: 0,
                chunk_seq: 0,
            })));
            info!("STATUSTEXT: {text}");
        }
        for a in actions {
            match a {
                Action::Send(m) => outbox.push(m),
                Action::SetInterval { message_id, interval_us } => {
                    if let Some(stream) = Stream::from_message_id(message_id) {
                        let ok = match &mut source {
                            Source::Replay(s) => s.set_interval(stream, interval_us),
                            Source::Sim(v) => v.set_interval(stream, interval_us),
                        };
                        info!(
                            "{} interval {} µs ({})",
                            stream.message_name(),
                            interval_us,
                            if ok { "applied" } else { "not sent by this flight" }
                        );
                    }
                }
                Action::SendNow { message_id } => {
                    if let Some(stream) = Stream::from_message_id(message_id) {
                        let m = match &source {
                            Source::Replay(s) => s.build_at(stream, last_elapsed_us),
                            Source::Sim(v) => v.build(stream),
                        };
                        outbox.extend(m);
                    }
                }
            }
        }

        // 3. Encode and hand to the link.
        for mut msg in outbox.drain(..) {
            match &mut msg {
                MavMessage::SYS_STATUS(s) => {
                    // Report link health the way an autopilot does: frames that failed to parse.
                    s.errors_comm = inbox.malformed.min(u16::MAX as u64) as u16;
                }
                // A replay reports the log's state until a ground station (or a failsafe)
                // changes it; the simulator always reports the autopilot's.
                MavMessage::HEARTBEAT(h) if matches!(source, Source::Sim(_)) || ap.commanded() => {
                    let (base, custom, state) = ap.heartbeat_fields();
                    h.base_mode = base;
                    h.custom_mode = custom;
                    h.system_status = state;
                }
                _ => {}
            }
            if cfg.mavlink_version == 1 && msg.message_id() > 255 {
                // No MAVLink 1 frame can carry it, so a MAVLink 1 autopilot does not send it.
                v2_only += 1;
                continue;
            }
            let header = MavHeader { system_id: cfg.system_id as u32, component_id: cfg.component_id, sequence };
            sequence = sequence.wrapping_add(1);
            let mut frame = Vec::with_capacity(300);
            if cfg.mavlink_version == 1 {
                mavlink::write_v1_msg(&mut frame, header, &msg).context("encoding a MAVLink 1 frame")?;
            } else {
                frame.extend_from_slice(signing::encode_v2(signer.as_ref(), header, &msg).raw_bytes());
            }
            *sent.entry(msg.message_name()).or_default() += 1;
            match &mut cut {
                Some(c) if c.is_cut(now) => c.dropped_out += 1,
                _ => out_link.submit(now, frame),
            }
        }
        for frame in out_link.poll(now) {
            unsent += send(&socket, peer, &frame).await;
        }
        if done && out_link.is_idle() && in_link.is_idle() {
            break;
        }

        // 4. Sleep until something is due: telemetry, a link delivery, an autopilot timer, or
        // at most 5 ms (the autopilot's failsafes and the simulator's slices).
        let mut next = now + 5_000;
        if let Some(e) = &pending {
            next = next.min(wall_us(e));
        }
        if let Source::Sim(v) = &source {
            if let Some(t) = v.next_due_us() {
                next = next.min((t as f64 / speed) as u64);
            }
        }
        for t in [out_link.next_due(), in_link.next_due(), ap.next_deadline()].into_iter().flatten() {
            next = next.min(t);
        }
        let sleep = tokio::time::sleep_until(t0 + Duration::from_micros(next.max(now)));
        tokio::select! {
            _ = sleep => {}
            r = socket.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    if matches!(cfg.endpoint, Endpoint::UdpIn(_)) {
                        // Like mavlink's udpin: answer whoever spoke last.
                        peer = Some(from);
                    }
                    if peers.insert(from) {
                        info!("ground station at {from}");
                    }
                    let t = now_us();
                    match &mut cut {
                        Some(c) if c.is_cut(t) => c.dropped_in += 1,
                        _ => in_link.submit(t, buf[..n].to_vec()),
                    }
                }
                // ICMP errors from an earlier send can surface here; they say nothing about
                // what arrives, so keep going.
                Err(e) => debug!("UDP receive error: {e}"),
            },
            _ = &mut stop => {
                interrupted = true;
                break;
            }
        }
    }
    // Deliver what the link still holds so delayed frames are not silently lost at exit.
    for frame in out_link.flush() {
        unsent += send(&socket, peer, &frame).await;
    }
    for data in in_link.flush() {
        inbox.handle(&data)?;
    }
    let wall_seconds = t0.elapsed().as_secs_f64();

    if let Some((path, w)) = &mut inbox.tlog {
        w.flush().with_context(|| format!("writing the tlog {}", path.display()))?;
        summary.tlog = Some(TlogInfo { path: path.display().to_string(), records: w.records() });
    }
    if let Source::Replay(schedule) = &source {
        summary.replay.loops_completed = schedule.loops_completed();
    }
    summary.replay.log_seconds = last_elapsed_us as f64 * 1e-6;
    summary.replay.wall_seconds = wall_seconds;
    summary.replay.unsent = unsent;
    summary.replay.mavlink_version = cfg.mavlink_version;
    summary.replay.v2_only_not_sent = v2_only;
    summary.replay.ended_by = if interrupted {
        "interrupted".into()
    } else if summary.replay.ended_by.is_empty() {
        "end_of_log".into()
    } else {
        summary.replay.ended_by.clone()
    };
    summary.sent = sent.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
    summary.received.by_type = inbox.by_type.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
    for (id, n) in inbox.unknown_names {
        summary.received.by_type.insert(format!("UNDECODABLE_{id}"), n);
    }
    summary.received.frames = inbox.frames;
    summary.received.malformed_datagrams = inbox.malformed;
    summary.received.undecodable_frames = inbox.undecodable;
    summary.received.peers = peers.iter().map(|p| p.to_string()).collect();
    summary.received.system_ids = inbox.system_ids.into_iter().collect();
    summary.received.unsigned_refused = inbox.unsigned_refused;
    summary.received.bad_signature = inbox.bad_signature;
    summary.received.signed = signer.is_some();
    summary.link.seed = cfg.seed;
    summary.link.outgoing_faults = (!out_faults.is_clean()).then_some(out_faults);
    summary.link.incoming_faults = (!in_faults.is_clean()).then_some(in_faults);
    summary.link.outgoing = out_link.stats();
    summary.link.incoming = in_link.stats();
    summary.link.cut = cut;
    summary.autopilot = Some(ap.report());
    summary.path = tracker.path;
    if let Some(m) = &tracker.monitor {
        summary.collisions = m.collisions.clone();
        summary.goal = m.goal();
    }
    if let Source::Sim(v) = &source {
        let s = v.sim().state();
        summary.sim = Some(SimInfo {
            start: v.start().clone(),
            sim_seconds: v.time_us() as f64 * 1e-6,
            final_position: s.position.into(),
            final_velocity: s.velocity.into(),
            on_ground: v.sim().on_ground(),
        });
    }
    Ok(summary)
}

/// Sends one frame; returns 1 if it could not be sent (no peer yet, or a socket error).
async fn send(socket: &UdpSocket, peer: Option<SocketAddr>, frame: &[u8]) -> u64 {
    let Some(peer) = peer else { return 1 };
    match socket.send_to(frame, peer).await {
        Ok(_) => 0,
        Err(e) => {
            // A ground station that is not up yet makes the kernel refuse some sends; that is
            // normal for UDP telemetry, so count it rather than stop.
            debug!("send to {peer} failed: {e}");
            1
        }
    }
}

/// Resolves on SIGINT or (on Unix) SIGTERM.
fn shutdown_signal() -> anyhow::Result<impl std::future::Future<Output = ()>> {
    #[cfg(unix)]
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("cannot install the SIGTERM handler")?;
    Ok(async move {
        #[cfg(unix)]
        tokio::select! {
            r = tokio::signal::ctrl_c() => if let Err(e) = r { warn!("SIGINT handler failed: {e}") },
            _ = term.recv() => {}
        }
        #[cfg(not(unix))]
        if let Err(e) = tokio::signal::ctrl_c().await {
            warn!("Ctrl-C handler failed: {e}");
        }
    })
}

/// Checks an endpoint string early so a typo fails before the log is loaded.
pub fn parse_endpoint(s: &str) -> anyhow::Result<Endpoint> {
    match s.parse() {
        Ok(e) => Ok(e),
        Err(msg) => bail!(msg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints() {
        assert_eq!("udpout:127.0.0.1:14550".parse(), Ok(Endpoint::UdpOut("127.0.0.1:14550".into())));
        assert_eq!("127.0.0.1:14550".parse(), Ok(Endpoint::UdpOut("127.0.0.1:14550".into())));
        assert_eq!("localhost:14550".parse(), Ok(Endpoint::UdpOut("localhost:14550".into())));
        assert_eq!("udpin:0.0.0.0:14540".parse(), Ok(Endpoint::UdpIn("0.0.0.0:14540".into())));
        assert!("tcpout:127.0.0.1:5760".parse::<Endpoint>().unwrap_err().contains("only UDP"));
        assert!("14550".parse::<Endpoint>().is_err());
    }

    #[test]
    fn inbox_counts_frames_and_garbage() {
        let mut inbox = Inbox::new(None, None);
        let mut frame = Vec::new();
        let hb = MavMessage::HEARTBEAT(mavlink::dialects::ardupilotmega::HEARTBEAT_DATA::default());
        mavlink::write_v2_msg(&mut frame, MavHeader { system_id: 255, component_id: 190, sequence: 0 }, &hb).unwrap();
        // Two frames in one datagram.
        let two = [frame.clone(), frame.clone()].concat();
        inbox.handle(&two).unwrap();
        assert_eq!((inbox.frames, inbox.malformed), (2, 0));
        // A wrong CRC.
        let mut bad = frame.clone();
        let n = bad.len();
        bad[n - 1] ^= 0xff;
        inbox.handle(&bad).unwrap();
        // Truncated.
        inbox.handle(&frame[..frame.len() - 3]).unwrap();
        assert_eq!((inbox.frames, inbox.malformed), (2, 2));
        assert_eq!(inbox.by_type["HEARTBEAT"], 2);
        assert_eq!(inbox.system_ids.iter().copied().collect::<Vec<_>>(), vec![255]);
    }

    #[test]
    fn with_a_key_only_signed_frames_reach_the_autopilot() {
        let mut inbox = Inbox::new(None, Some(Signer::new([3; 32])));
        let h = MavHeader { system_id: 255, component_id: 190, sequence: 0 };
        let hb = MavMessage::HEARTBEAT(mavlink::dialects::ardupilotmega::HEARTBEAT_DATA::default());
        let signed = signing::encode_v2(Some(&Signer::new([3; 32])), h, &hb).raw_bytes().to_vec();
        let other_key = signing::encode_v2(Some(&Signer::new([4; 32])), h, &hb).raw_bytes().to_vec();
        let plain = signing::encode_v2(None, h, &hb).raw_bytes().to_vec();
        assert_eq!(inbox.handle(&signed).unwrap().len(), 1);
        assert!(inbox.handle(&plain).unwrap().is_empty());
        assert!(inbox.handle(&other_key).unwrap().is_empty());
        // The same signed frame again is a replay.
        assert!(inbox.handle(&signed).unwrap().is_empty());
        assert_eq!((inbox.frames, inbox.unsigned_refused, inbox.bad_signature), (4, 1, 2));
    }
}
