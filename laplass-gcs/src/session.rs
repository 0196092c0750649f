//! The mission flow over a live connection: the event loop that keeps the heartbeat, the
//! setpoint stream and the link watch going while the protocol state machines
//! ([`crate::command`], [`crate::mission`], [`crate::link`]) exchange messages, and the steps
//! of a flight built on it (discover, wait for state, plan, ask, offboard, arm, fly, hold).
//! In flight, what to do after each position sample is [`crate::flight`]'s decision; the
//! session carries it out. With a replan period it also replans while flying
//! ([`crate::receding`]): the planner runs on its own thread, and a plan that comes in time
//! is spliced into the stream. An identification flight ([`crate::identify`]) takes the same
//! steps with its program in place of a plan.
//!
//! Abort: Ctrl-C anywhere, and in flight a key at the terminal ([`crate::keys`]); either
//! stops the stream and commands a hold once the vehicle was moved, and leaves it alone
//! before that.
//!
//! What the vehicle says is checked ([`crate::confirm`]): an accepted offboard switch, arm
//! or hold counts once its heartbeat shows it; in flight a heartbeat with another mode or
//! disarmed ends the flight as the vehicle's doing. Every failure once something that moves
//! the vehicle went out ends with a hold commanded (when the link is up), so the vehicle is
//! never left armed with nobody streaming to it.

use crate::command::{self, CommandClient, CommandRecord, CommandSpec, Outcome, Step};
use crate::confirm::{Check, Confirmation, ModeGuard, Takeover, Want};
use crate::connection::{Connection, Incoming};
use crate::flight::{Action, End, FlightProcedure, REST_SPEED_MPS};
use crate::identify;
use crate::keys::{KeyWatch, ABORT_KEYS_TEXT};
use crate::last_resort;
use crate::link::{Link, LinkEvent, Policy, Signing, VehicleId, GCS_COMPONENT_ID, GCS_SYSTEM_ID};
use crate::mission::{self, MissionUpload, UploadResult};
use crate::monitor::{self, Progress};
use crate::planning::{FlightPlan, LiveState, PlanBudget, PlanError, Planner};
use crate::receding::{Receding, ReplanRecord, Request};
use crate::report::{Ending, PlanClock, PlanRecord, Report};
use crate::setpoint::{self, RotorSchedule, Source, Stream};
use crate::telemetry::{StatusTexts, VehicleState, IDENTIFICATION_INTERVALS, INTERVALS};
use anyhow::Context;
use laplass_problem::mission::Mission;
use laplass_protocol::Mode;
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Notify;
use tokio::time::Instant;
use tracing::{info, warn};

/// How uploads go to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UploadMode {
    /// Stream SET_POSITION_TARGET_LOCAL_NED in offboard.
    Setpoints,
    /// Upload MISSION_ITEM_INT waypoints through the mission protocol.
    Mission,
}

/// Who answers the questions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// `--yes`.
    Yes,
    /// A person at a terminal.
    Terminal,
    /// Neither: every question is answered no, so nothing is ever armed.
    Nobody,
}

impl Operator {
    pub fn detect(yes: bool) -> Self {
        if yes {
            Operator::Yes
        } else if std::io::stdin().is_terminal() {
            Operator::Terminal
        } else {
            Operator::Nobody
        }
    }
}

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct Settings {
    pub operator: Operator,
    pub auto_replan: bool,
    pub upload: UploadMode,
    pub rate_hz: f64,
    /// How long to listen for the vehicle before giving up.
    pub discover_timeout: Duration,
    /// How long to wait for the link to come back after a loss, to report the state.
    pub recovery_timeout: Duration,
    /// Height to climb to when the vehicle starts on the ground [m].
    pub takeoff_height_m: f64,
    pub max_replans: usize,
    /// Receding-horizon flight: replan every this many seconds while flying (None: only
    /// after leaving the tube). See [`crate::receding`].
    pub replan_period_s: Option<f64>,
    pub address: String,
    /// The vehicle's top rotor speed [rpm]: the 1.0 of SET_ACTUATOR_CONTROL_TARGET's controls
    /// (`--rotor-rpm-max`). Without it planned rotor speeds are not sent.
    pub rotor_rpm_max: Option<f64>,
    /// How frames are authenticated (`--signing-key`, `--accept-unsigned`).
    pub signing: Signing,
    /// The vehicle's MAVLink system (`--system-id`), when the operator said.
    pub system_id: Option<u8>,
}

/// Why a step stopped the flow.
#[derive(Debug)]
pub enum Stop {
    Interrupted,
    LinkLost,
    /// The vehicle changed mode or arming on its own in flight.
    Takeover(Takeover),
    Failed(anyhow::Error),
}

impl From<anyhow::Error> for Stop {
    fn from(e: anyhow::Error) -> Self {
        Stop::Failed(e)
    }
}

type Flow<T> = Result<T, Stop>;

/// What the report needs from [`Session::fly`], however far it got (it stops at the first
/// error).
#[derive(Default)]
struct FlightRecord {
    /// Every plan made, flown or not.
    plans: Vec<PlanRecord>,
    /// The flight, from the moment the plan is flown.
    flight: Option<FlightProcedure>,
    upload_note: Option<String>,
    /// The vehicle changed its state on its own in flight.
    takeover: Option<Takeover>,
    /// The identification program, when one is flown instead of a mission.
    program: Option<identify::Summary>,
    /// Replans made in flight (receding horizon), spliced or not.
    in_flight_replans: Vec<ReplanRecord>,
    /// The risk the flight's plans are charged, as flown so far and to the current plan's end
    /// ([`Receding::charged`]).
    charged_risk: Option<f64>,
    /// Why replanning in flight could not be done, when it was asked for and could not.
    in_flight_note: Option<String>,
    /// The stops on leaving the tube.
    stops: Vec<crate::stopping::Stop>,
}

/// What a leg needs to replan while it flies: the planner, the receding-horizon state and
/// the plan flown (replaced by each splice).
struct InFlight<'a> {
    planner: &'a Arc<dyn Planner + Sync>,
    receding: &'a mut Receding,
    plan: &'a mut FlightPlan,
    /// The replan running on its own thread, if any.
    job: Option<ReplanJob>,
}

/// A replan on its worker thread.
struct ReplanJob {
    request: Request,
    started_us: u64,
    result: std::sync::mpsc::Receiver<Result<FlightPlan, PlanError>>,
}

/// See the module documentation.
pub struct Session {
    conn: Connection,
    t0: Instant,
    settings: Settings,
    link: Link,
    state: VehicleState,
    texts: StatusTexts,
    command: Option<CommandClient>,
    command_outcome: Option<Outcome>,
    upload: Option<MissionUpload>,
    stream: Option<Stream>,
    all_setpoints: Vec<u64>,
    /// SET_ACTUATOR_CONTROL_TARGETs sent, over every stream.
    actuator_setpoints: usize,
    /// The vehicle's AUTOPILOT_VERSION capabilities (None: not heard).
    capabilities: Option<u64>,
    /// What became of planned rotor speeds, for the report (None: no plan had any).
    rotor_note: Option<String>,
    commands: Vec<CommandRecord>,
    /// Something a waiting step may care about happened (an ACK, a mission reply, a loss).
    woke: bool,
    interrupted: Arc<AtomicBool>,
    interrupt: Arc<Notify>,
    /// The interrupt came from the abort key, not Ctrl-C.
    by_key: Arc<AtomicBool>,
    /// The abort key's watch on the terminal, while flying.
    keys: Option<KeyWatch>,
    fail_on_loss: bool,
    /// Time spent waiting for the operator's answers so far [µs].
    operator_us: u64,
    /// Whether anything that moves the vehicle went out (a setpoint or a mode change), so an
    /// abort before that leaves the vehicle alone.
    took_control: bool,
    /// The hold a panic sends ([`last_resort`]): from taking control until the flight's end
    /// has been handled.
    hold_on_panic: Option<last_resort::Guard>,
    /// In flight: the state the vehicle must keep reporting.
    guard: ModeGuard,
    /// A takeover seen by the guard, for the pump to end the flow with.
    takeover: Option<Takeover>,
    record: FlightRecord,
}

impl Session {
    pub fn new(conn: Connection, settings: Settings) -> Self {
        let policy =
            Policy { signing: settings.signing, system_id: settings.system_id, fixed_address: conn.fixed_peer() };
        let interrupted = Arc::new(AtomicBool::new(false));
        let interrupt = Arc::new(Notify::new());
        let (flag, notify) = (interrupted.clone(), interrupt.clone());
        tokio::spawn(async move {
            while tokio::signal::ctrl_c().await.is_ok() {
                flag.store(true, Ordering::SeqCst);
                notify.notify_one();
            }
        });
        Session {
            conn,
            t0: Instant::now(),
            settings,
            link: Link::new(policy),
            state: VehicleState::default(),
            texts: StatusTexts::default(),
            command: None,
            command_outcome: None,
            upload: None,
            stream: None,
            all_setpoints: Vec::new(),
            actuator_setpoints: 0,
            capabilities: None,
            rotor_note: None,
            commands: Vec::new(),
            woke: false,
            interrupted,
            interrupt,
            by_key: Arc::new(AtomicBool::new(false)),
            keys: None,
            fail_on_loss: false,
            operator_us: 0,
            took_control: false,
            hold_on_panic: None,
            guard: ModeGuard::default(),
            takeover: None,
            record: FlightRecord::default(),
        }
    }

    fn now_us(&self) -> u64 {
        self.t0.elapsed().as_micros() as u64
    }

    fn at(&self, us: u64) -> Instant {
        self.t0 + Duration::from_micros(us)
    }

    fn target(&self) -> (u8, u8) {
        self.link.vehicle().map_or((1, 1), |v| (v.system_id, v.component_id))
    }

    /// Runs the loop until `deadline`, or earlier when something happened that a waiting
    /// step checks (then `woke` is set).
    async fn pump(&mut self, deadline: Instant) -> Flow<()> {
        loop {
            if self.interrupted.load(Ordering::SeqCst) {
                return Err(Stop::Interrupted);
            }
            let now = self.now_us();
            self.timed(now).await?;
            if self.fail_on_loss && self.link.is_lost() {
                return Err(Stop::LinkLost);
            }
            if std::mem::take(&mut self.woke) {
                return Ok(());
            }
            let mut wake = self.link.next_deadline();
            if let Some(s) = &self.stream {
                wake = wake.min(s.next_due_us());
            }
            if let Some(c) = &self.command {
                wake = wake.min(c.deadline_us());
            }
            if let Some(u) = &self.upload {
                wake = wake.min(u.deadline_us());
            }
            let wake = self.at(wake).min(deadline);
            if Instant::now() >= deadline {
                return Ok(());
            }
            let got = tokio::select! {
                r = self.conn.recv_until(wake) => r?,
                _ = self.interrupt.notified() => None,
            };
            if let Some(m) = got {
                self.handle(m).await?;
            }
            // Holds, replans and questions are manoeuvres too: their positions count for
            // the flight's clearance (in a leg the leg's loop takes them instead).
            if let (Some(f), Some((p, _, t))) = (self.record.flight.as_mut(), self.state.position) {
                f.watch(t, p);
            }
            if let Some(t) = self.takeover.take() {
                return Err(Stop::Takeover(t));
            }
        }
    }

    /// Heartbeat, stream, link watch, command and mission timers.
    async fn timed(&mut self, now: u64) -> Flow<()> {
        if let Some(hb) = self.link.gcs_heartbeat_due(now) {
            self.conn.send(&hb).await?;
        }
        if let Some(e) = self.link.tick(now) {
            self.on_link_event(&e);
        }
        let target = self.target();
        let due = self.stream.as_mut().map(|s| s.tick(now, target)).unwrap_or_default();
        for m in &due {
            match m {
                MavMessage::SET_ACTUATOR_CONTROL_TARGET(_) => self.actuator_setpoints += 1,
                _ => self.all_setpoints.push(now),
            }
            self.conn.send(m).await?;
        }
        if let Some(c) = &mut self.command {
            match c.tick(now) {
                Some(Step::Send(m)) => {
                    info!(
                        "no COMMAND_ACK for {} yet: resending ({} of {})",
                        c.spec().name(),
                        c.transmissions(),
                        command::MAX_RESENDS + 1
                    );
                    self.conn.send(&m).await?;
                }
                Some(Step::Done(o)) => self.finish_command(now, o),
                _ => {}
            }
        }
        if let Some(u) = &mut self.upload {
            if let Some(m) = u.tick(now) {
                self.conn.send(&m).await?;
            }
            if u.result().is_some() {
                self.woke = true;
            }
        }
        Ok(())
    }

    fn finish_command(&mut self, now: u64, o: Outcome) {
        if let Some(c) = self.command.take() {
            // The final outcome is recorded by `record`; it is `o`.
            let mut r = c.record(now).unwrap_or(CommandRecord {
                command: c.spec().name(),
                params: c.spec().params.to_vec(),
                transmissions: c.transmissions(),
                result: String::new(),
                t_s: 0.0,
                duration_ms: 0.0,
            });
            r.result = command::describe(&o);
            self.commands.push(r);
        }
        self.command_outcome = Some(o);
        self.woke = true;
    }

    async fn handle(&mut self, m: Incoming) -> Flow<()> {
        let now = self.now_us();
        // The link decides whose frame it is; nothing else is looked at.
        let verdict = self.link.on_frame(now, &m.origin, &m.header, &m.msg, m.version);
        if let Some(e) = &verdict.event {
            self.on_link_event(e);
        }
        if !verdict.from_vehicle {
            return Ok(());
        }
        if let MavMessage::HEARTBEAT(_) = &m.msg {
            if let Some(t) = self.link.status().and_then(|s| self.guard.on_status(now, &s)) {
                warn!("the vehicle now reports {} instead of {}: ending the flight", t.seen, t.expected);
                self.takeover = Some(t);
            }
            // A step waiting for the heartbeat to show a command's effect looks again.
            self.woke = true;
            return Ok(());
        }
        if self.state.update(now, &m.msg) {
            self.woke |= matches!(m.msg, MavMessage::LOCAL_POSITION_NED(_));
            return Ok(());
        }
        match &m.msg {
            MavMessage::AUTOPILOT_VERSION(v) => {
                self.capabilities = Some(v.capabilities.bits());
                self.woke = true;
            }
            MavMessage::STATUSTEXT(s) => {
                if let Some(t) = self.texts.on_chunk(now, s) {
                    if t.is_problem() {
                        warn!("vehicle says [{}] {}", t.severity, t.text);
                    } else {
                        info!("vehicle says [{}] {}", t.severity, t.text);
                    }
                }
            }
            MavMessage::COMMAND_ACK(a) => {
                if let Some(c) = &mut self.command {
                    match c.on_ack(now, &m.header, a, (GCS_SYSTEM_ID, GCS_COMPONENT_ID)) {
                        Some(Step::Progress(p)) => info!("{}: in progress ({p} %)", c.spec().name()),
                        Some(Step::Done(o)) => self.finish_command(now, o),
                        _ => {}
                    }
                }
            }
            _ => {
                if let Some(u) = &mut self.upload {
                    if let Some(reply) = u.on_message(now, &m.header, &m.msg) {
                        self.conn.send(&reply).await?;
                    }
                    if u.result().is_some() {
                        self.woke = true;
                    }
                }
            }
        }
        Ok(())
    }

    /// Shows a link event; replies follow the link's pinned address.
    fn on_link_event(&mut self, e: &LinkEvent) {
        self.conn.set_reply_to(self.link.reply_address());
        self.woke = true;
        match e {
            LinkEvent::Discovered { vehicle, .. } => info!(
                "vehicle {}/{} found: {} {} (MAVLink {}){}",
                vehicle.system_id,
                vehicle.component_id,
                vehicle.autopilot,
                vehicle.mavtype,
                vehicle.mavlink_version,
                vehicle.address.map(|a| format!(" at {a}")).unwrap_or_default()
            ),
            LinkEvent::Several { candidates, .. } => {
                warn!("{} autopilots answered: {}", candidates.len(), describe_all(candidates))
            }
            LinkEvent::Lost { silent_s, .. } => warn!("LINK LOST: no heartbeat from the vehicle for {silent_s:.1} s"),
            LinkEvent::Regained { after_s, state, .. } => {
                warn!("link regained after {after_s:.1} s: vehicle is {state}")
            }
            LinkEvent::Moved { after_s, previous, vehicle, state, .. } => warn!(
                "the vehicle is back after {after_s:.1} s at a NEW address: {} (was {}); it reports {state}; replies go there now",
                vehicle.describe(),
                previous.map_or("-".into(), |a| a.to_string())
            ),
            LinkEvent::Impostor { system_id, component_id, address, .. } => warn!(
                "heartbeats as vehicle {system_id}/{component_id} also come from {}: ignored, replies stay with {} where the vehicle was found (a second link to it, or something posing as it{})",
                address.map_or("-".into(), |a| a.to_string()),
                self.link.reply_address().map_or("the vehicle".into(), |a| a.to_string()),
                if self.settings.signing == Signing::Off { "; --signing-key keeps such senders out" } else { "" }
            ),
            LinkEvent::OtherAutopilot { vehicle, .. } => {
                warn!("another autopilot on the link: {}; ignored", vehicle.describe())
            }
        }
    }

    /// Sends a command and waits for its end. Never resent once answered.
    pub async fn command(&mut self, spec: CommandSpec) -> Flow<Outcome> {
        let now = self.now_us();
        let (c, first) = CommandClient::start(now, spec);
        self.command = Some(c);
        self.command_outcome = None;
        self.conn.send(&first).await?;
        loop {
            self.pump(Instant::now() + Duration::from_secs(60)).await?;
            if let Some(o) = self.command_outcome.take() {
                return Ok(o);
            }
        }
    }

    /// A command that must be accepted; a refusal becomes an error with the vehicle's reason.
    async fn command_ok(&mut self, spec: CommandSpec, what: &str, next: &str) -> Flow<()> {
        let name = spec.name();
        let since = self.now_us() as f64 * 1e-6;
        match self.command(spec).await? {
            Outcome::Accepted => Ok(()),
            o => {
                // Refused offboard or arming: nothing for the stream to do any more.
                self.stop_stream();
                // Autopilots send the reason as STATUSTEXT right after the ACK.
                let end = Instant::now() + Duration::from_millis(600);
                while self.texts.latest_problem_since(since).is_none() && Instant::now() < end {
                    self.pump(end).await?;
                }
                let reason = self
                    .texts
                    .latest_problem_since(since)
                    .map(|t| format!(": vehicle says \"{}\"", t.text))
                    .unwrap_or_default();
                let code = match &o {
                    Outcome::Refused { result, result_param2 } => {
                        format!(" (result {:?} = {}, result_param2 {result_param2})", result, *result as u8)
                    }
                    _ => String::new(),
                };
                Err(Stop::Failed(anyhow::anyhow!("{what}: {name} {}{code}{reason}; {next}", command::describe(&o))))
            }
        }
    }

    /// A command that must be accepted *and* show in the vehicle's heartbeat: the ACK alone
    /// is not believed (it may be lost, stale or, on an unsigned link, made up).
    async fn command_confirmed(&mut self, spec: CommandSpec, want: Want, refused: &str, next: &str) -> Flow<()> {
        let name = spec.name();
        self.command_ok(spec, refused, next).await?;
        let c = Confirmation::new(self.now_us(), want);
        loop {
            match c.check(self.now_us(), self.link.status_at()) {
                Check::Met => return Ok(()),
                Check::NotShown(why) => {
                    return Err(Stop::Failed(anyhow::anyhow!(
                        "{name} was acknowledged but not carried out: {why}, so the acknowledgement is not believed{}; {next}",
                        if self.settings.signing == Signing::Off {
                            " (on an unsigned link anything can answer for the vehicle: --signing-key prevents that)"
                        } else {
                            ""
                        }
                    )))
                }
                Check::Waiting => self.pump(self.at(c.deadline_us())).await?,
            }
        }
    }

    fn set_mode_spec(&self, mode: Mode) -> CommandSpec {
        let c = mode.custom_mode();
        let (main, sub) = ((c >> 16) & 0xff, (c >> 24) & 0xff);
        // param1 1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: params 2 and 3 are PX4's main and sub mode.
        CommandSpec::new(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0], self.target())
    }

    /// Waits for the vehicle's heartbeat, and when several autopilots answer, for the
    /// operator's choice. Says once how far the link can be trusted.
    pub async fn discover(&mut self) -> Flow<()> {
        let end = Instant::now() + self.settings.discover_timeout;
        while self.link.vehicle().is_none() {
            if let Some(candidates) = self.link.choices() {
                self.choose_vehicle(candidates).await?;
                continue;
            }
            // Once an autopilot was heard, its discovery window ends the wait, not the timeout.
            if Instant::now() >= end && !self.link.heard_any() {
                let i = self.link.ignored();
                let refused = match (i.unsigned, i.bad_signature) {
                    (0, 0) => String::new(),
                    (u, b) => format!(
                        " ({u} unsigned and {b} badly signed frames were refused: the vehicle does not sign, or with another key)"
                    ),
                };
                let others = match self.link.others() {
                    [] => String::new(),
                    o => format!("; heard, but not the vehicle: {}", describe_all(o)),
                };
                return Err(Stop::Failed(anyhow::anyhow!(
                    "no vehicle heard on {} in {:.0} s{refused}{others}: check that the vehicle (or router) sends to this address and port, that nothing else listens there, that --system-id names it, and that --signing-key matches the vehicle's",
                    self.settings.address,
                    self.settings.discover_timeout.as_secs_f64()
                )));
            }
            self.pump(end.max(Instant::now() + Duration::from_millis(100))).await?;
        }
        let v = self.link.vehicle().cloned().expect("the loop ends with a vehicle");
        if !self.link.others().is_empty() {
            info!("not the vehicle, ignored: {}", describe_all(self.link.others()));
        }
        match self.settings.signing {
            Signing::Off => warn!(
                "the link is NOT AUTHENTICATED (no --signing-key): anything that can send to {} can pose as the vehicle; only {} is listened to. Sign the link with --signing-key FILE (the vehicle's MAVLink 2 key)",
                self.settings.address,
                v.describe()
            ),
            Signing::AcceptUnsigned => warn!(
                "unsigned frames are accepted (--accept-unsigned): the vehicle's frames are not authenticated; only {} is listened to",
                v.describe()
            ),
            Signing::Required => info!("link signed: only frames signed with --signing-key count"),
        }
        Ok(())
    }

    /// Several autopilots answered: a person at the terminal chooses; otherwise (`--yes`,
    /// no terminal) nothing is guessed.
    async fn choose_vehicle(&mut self, candidates: Vec<VehicleId>) -> Flow<()> {
        let list =
            candidates.iter().enumerate().map(|(k, c)| format!("  {}) {}", k + 1, c.describe())).collect::<Vec<_>>();
        let hint = match self.settings.system_id {
            None => "pass --system-id N to say which system is the vehicle",
            Some(_) => {
                "more than one sender claims to be --system-id's system: something on the network poses as the vehicle"
            }
        };
        let address = self.settings.address.clone();
        let refuse = |why: &str| {
            Stop::Failed(anyhow::anyhow!(
                "{} autopilots answered on {address}:\n{}\n{why}; {hint}, and sign the link with --signing-key so that only the vehicle can answer",
                candidates.len(),
                list.join("\n")
            ))
        };
        if self.settings.operator != Operator::Terminal {
            return Err(refuse(if self.settings.operator == Operator::Yes {
                "--yes does not choose a vehicle"
            } else {
                "no terminal to ask which is the vehicle"
            }));
        }
        eprintln!("{} autopilots answered on {}:\n{}", candidates.len(), self.settings.address, list.join("\n"));
        let question = format!("Which one is the vehicle? [1-{}, Enter: none]", candidates.len());
        let line = self.read_answer(&question).await?;
        let pick = line.trim().parse::<usize>().ok().filter(|k| (1..=candidates.len()).contains(k));
        let Some(k) = pick else {
            return Err(refuse("the operator chose none"));
        };
        let now = self.now_us();
        if let Some(e) = self.link.choose(now, k - 1) {
            self.on_link_event(&e);
        }
        Ok(())
    }

    /// Asks for the telemetry rates; a refusal is shown, not fatal (the defaults may do).
    pub async fn request_rates(&mut self, intervals: &[(u32, &str, f32)]) -> Flow<()> {
        let target = self.target();
        for &(id, name, interval) in intervals {
            let spec = CommandSpec::new(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, interval, 0.0, 0.0, 0.0, 0.0, 0.0],
                target,
            );
            match self.command(spec).await? {
                Outcome::Accepted => info!("{name} every {:.0} ms", interval / 1000.0),
                o => warn!(
                    "{name} at {:.0} ms refused ({}); using the vehicle's default rate",
                    interval / 1000.0,
                    command::describe(&o)
                ),
            }
        }
        Ok(())
    }

    /// Asks for AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE), whose capability bits say
    /// whether the vehicle takes SET_ACTUATOR_CONTROL_TARGET. Not hearing it is not fatal:
    /// the capabilities stay unknown and only positions are streamed.
    pub async fn request_capabilities(&mut self) -> Flow<()> {
        const AUTOPILOT_VERSION_ID: f32 = 148.0;
        let spec = CommandSpec::new(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [AUTOPILOT_VERSION_ID, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            self.target(),
        );
        // The message follows the ACK and may be lost on its own: ask twice.
        for _ in 0..2 {
            match self.command(spec.clone()).await? {
                Outcome::Accepted => {}
                o => {
                    info!(
                        "the vehicle does not send AUTOPILOT_VERSION ({}): its capabilities are unknown",
                        command::describe(&o)
                    );
                    return Ok(());
                }
            }
            let end = Instant::now() + Duration::from_secs(1);
            while self.capabilities.is_none() && Instant::now() < end {
                self.pump(end).await?;
            }
            if self.capabilities.is_some() {
                return Ok(());
            }
        }
        info!("no AUTOPILOT_VERSION after two requests: the vehicle's capabilities are unknown");
        Ok(())
    }

    /// The scale at which planned rotor speeds go out, or why they do not.
    fn actuator_scale(&self) -> Result<f64, String> {
        setpoint::actuator_scale(self.capabilities, self.settings.rotor_rpm_max)
    }

    /// Waits for position, attitude (and rotor speeds when `need_rpm`), then, when
    /// `from_rest`, for the vehicle to be still enough to plan from.
    pub async fn wait_for_state(&mut self, need_rpm: bool, from_rest: bool, timeout: Duration) -> Flow<LiveState> {
        let end = Instant::now() + timeout;
        loop {
            let missing = self.state.missing(self.now_us(), need_rpm);
            if missing.is_empty() {
                break;
            }
            if Instant::now() >= end {
                return Err(Stop::Failed(anyhow::anyhow!(
                    "the vehicle sends no {} (waited {:.0} s); enable those streams on the vehicle",
                    missing.join(", "),
                    timeout.as_secs_f64()
                )));
            }
            self.pump(end).await?;
        }
        if !self.state.has_rpm(self.now_us()) {
            info!("no rotor speeds (ESC_STATUS) heard; the 2-D planner does not need them");
        }
        // The 2-D model starts from rest: wait for the vehicle to stop moving.
        let end = Instant::now() + timeout;
        while from_rest && self.state.speed().unwrap_or(0.0) > 0.3 {
            if Instant::now() >= end {
                return Err(Stop::Failed(anyhow::anyhow!(
                    "the vehicle is still moving at {:.2} m/s after {:.0} s; hold it still before planning",
                    self.state.speed().unwrap_or(0.0),
                    timeout.as_secs_f64()
                )));
            }
            self.pump(end).await?;
        }
        // Plan from a sample that has just arrived (a lossy link can leave the last one tens
        // of milliseconds old), so the plan starts from the freshest state there is.
        let last = self.state.position.map(|p| p.2);
        while self.state.position.map(|p| p.2) == last && Instant::now() < end {
            self.pump(end).await?;
        }
        Ok(self.live_state())
    }

    fn live_state(&self) -> LiveState {
        let (p, v, _) = self.state.position.expect("checked by wait_for_state");
        LiveState {
            position_ned: p,
            velocity_ned: v,
            attitude: self.state.attitude.map_or([1.0, 0.0, 0.0, 0.0], |a| a.0),
            body_rates: self.state.body_rates.map_or([0.0; 3], |w| w.0),
            rotor_rpm: self.state.rotor_rpm.map(|r| r.0),
        }
    }

    /// Plans on a worker thread while the loop keeps the link (and any stream) going.
    pub async fn plan(
        &mut self,
        planner: Arc<dyn Planner + Sync>,
        state: LiveState,
        budget: PlanBudget,
    ) -> Flow<Result<FlightPlan, PlanError>> {
        info!(
            "planning from ({:.2}, {:.2}, {:.2}) with {}",
            state.position_ned[0],
            state.position_ned[1],
            state.position_ned[2],
            planner.name()
        );
        let mut job = tokio::task::spawn_blocking(move || planner.plan(&state, budget));
        loop {
            tokio::select! {
                r = &mut job => return Ok(r.context("the planner thread panicked")?),
                r = self.pump(Instant::now() + Duration::from_secs(3600)) => r?,
            }
        }
    }

    /// Asks the operator; the link and stream keep running while a person thinks.
    pub async fn ask(&mut self, question: &str) -> Flow<bool> {
        let since = self.now_us();
        // A question reads whole lines: the terminal goes back to normal while it is open.
        let watching = self.keys.take().is_some();
        let answer = self.answer(question).await;
        if watching {
            self.watch_keys();
        }
        self.operator_us += self.now_us() - since;
        answer
    }

    /// Starts the abort key's watch when stdin is a terminal (it says how to abort).
    fn watch_keys(&mut self) {
        if self.keys.is_some() {
            return;
        }
        let (flag, notify, by_key) = (self.interrupted.clone(), self.interrupt.clone(), self.by_key.clone());
        self.keys = KeyWatch::start(move || {
            by_key.store(true, Ordering::SeqCst);
            flag.store(true, Ordering::SeqCst);
            notify.notify_one();
        });
    }

    async fn answer(&mut self, question: &str) -> Flow<bool> {
        match self.settings.operator {
            Operator::Yes => {
                eprintln!("{question} [y/N] yes (--yes)");
                Ok(true)
            }
            Operator::Nobody => {
                eprintln!("{question} [y/N] no: no terminal to ask on and no --yes, so nothing is armed or flown");
                Ok(false)
            }
            Operator::Terminal => {
                let line = self.read_answer(&format!("{question} [y/N]")).await?;
                Ok(matches!(line.trim().to_lowercase().as_str(), "y" | "yes"))
            }
        }
    }

    /// Shows `prompt` and reads a line at the terminal while the loop keeps running.
    async fn read_answer(&mut self, prompt: &str) -> Flow<String> {
        eprint!("{prompt} ");
        let mut job = tokio::task::spawn_blocking(|| {
            let mut s = String::new();
            std::io::stdin().read_line(&mut s).map(|_| s)
        });
        loop {
            tokio::select! {
                r = &mut job => {
                    return Ok(r.context("the prompt thread panicked")?.context("cannot read the answer from the terminal")?);
                }
                r = self.pump(Instant::now() + Duration::from_secs(3600)) => r?,
            }
        }
    }

    fn start_stream(&mut self, source: Source) {
        let now = self.now_us();
        self.took_control = true;
        if self.hold_on_panic.is_none() {
            let hold = self.set_mode_spec(Mode::Hold).message(0);
            self.hold_on_panic = Some(last_resort::hold_on_panic(self.conn.last_resort(hold)));
        }
        match &mut self.stream {
            Some(s) => s.set_source(now, source),
            None => self.stream = Some(Stream::new(now, self.settings.rate_hz, source, self.actuator_scale().ok())),
        }
    }

    /// A plan's rotor speeds, when it has them (they go out when the stream's actuator
    /// targets are enabled; the report says what became of them).
    fn plan_rotors(&mut self, plan: &FlightPlan) -> Flow<Option<RotorSchedule>> {
        let rotors = match &plan.rotor_rpm {
            None => None,
            Some(rpm) => {
                let s = RotorSchedule::new(rpm.clone(), plan.dt, plan.knots.len())
                    .map_err(|e| Stop::Failed(anyhow::anyhow!("the planner's plan is malformed: {e}")))?;
                let note = match self.actuator_scale() {
                    Ok(max) => format!("sent as SET_ACTUATOR_CONTROL_TARGET, controls 0-3 = rpm / {max:.0}"),
                    Err(why) => format!("not sent: {why}"),
                };
                if self.rotor_note.as_deref() != Some(&note) {
                    info!("planned rotor speeds {note}");
                    self.rotor_note = Some(note);
                }
                Some(s)
            }
        };
        Ok(rotors)
    }

    fn stop_stream(&mut self) {
        self.stream = None;
    }

    /// Stops the stream and commands a hold (the abort and every end after taking control).
    /// Returns what became of it, for the report: the vehicle is believed to hold only once
    /// its heartbeat says HOLD.
    async fn hold(&mut self) -> Flow<Held> {
        self.stop_stream();
        self.guard.release();
        let spec = self.set_mode_spec(Mode::Hold);
        match self.command(spec).await? {
            Outcome::Accepted => {}
            o => {
                let why = command::describe(&o);
                warn!("HOLD refused ({why}): take over manually");
                return Ok(Held::Refused(why));
            }
        }
        let c = Confirmation::new(self.now_us(), Want::Mode(Mode::Hold));
        loop {
            match c.check(self.now_us(), self.link.status_at()) {
                Check::Met => {
                    info!("vehicle holding position");
                    return Ok(Held::Holding);
                }
                Check::NotShown(why) => {
                    warn!("{why}: take over manually");
                    return Ok(Held::NotShown(why));
                }
                Check::Waiting => self.pump(self.at(c.deadline_us())).await?,
            }
        }
    }

    /// After a flight's end, however it ended: keeps taking the vehicle's positions until it is
    /// at rest ([`FlightProcedure::watch_after_end`]), so that the report's clearance and
    /// collisions cover the stop as well (a hold commanded at speed once carried the vehicle
    /// through a pillar after the monitor had stopped looking). Ends early if the link fails
    /// or the operator interrupts.
    async fn watch_until_rest(&mut self) {
        if self.record.flight.is_none() || !self.link.is_up() {
            return;
        }
        loop {
            if self.pump(Instant::now() + Duration::from_millis(50)).await.is_err() {
                return;
            }
            let Some((p, v, t)) = self.state.position else { continue };
            let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !self.flight().watch_after_end(t, p, speed) {
                return;
            }
        }
    }

    /// [`hold`](Self::hold) where one is possible, for the end of a run that took control:
    /// the text says what the vehicle was left doing.
    async fn hold_at_the_end(&mut self) -> String {
        if !self.link.is_up() {
            return "the link is down, so no hold could be commanded: the vehicle's offboard-loss failsafe is in charge"
                .into();
        }
        match self.hold().await {
            Ok(h) => h.describe(),
            Err(_) => "a hold was commanded but did not complete: take over manually".into(),
        }
    }

    fn position(&self) -> [f64; 3] {
        self.state.position_ned().unwrap_or([0.0; 3])
    }

    /// Offboard with a hold stream, then arming (asked separately) and a climb when the vehicle
    /// is on the ground. Returns the altitude (NED z) to fly at, or, when the operator declines
    /// arming, what became of the vehicle (put back in its mode before offboard).
    async fn enter_offboard_and_arm(&mut self) -> Flow<Result<f64, String>> {
        let here = self.position();
        // Where a declined arming puts the vehicle back: its own mode, or HOLD where the
        // station does not know that mode (never left disarmed in OFFBOARD).
        let before = self.link.status().and_then(|s| s.mode()).filter(|&m| m != Mode::Offboard).unwrap_or(Mode::Hold);
        self.start_stream(Source::Hold(here));
        // PX4 enters offboard only after the stream has run above 2 Hz for a while.
        self.pump_for(Duration::from_millis(500)).await?;
        let spec = self.set_mode_spec(Mode::Offboard);
        if let Err(e) = self
            .command_confirmed(
                spec,
                Want::Mode(Mode::Offboard),
                "the vehicle refused offboard",
                "check the vehicle's STATUSTEXT and that nothing else controls it",
            )
            .await
        {
            self.stop_stream();
            return Err(e);
        }
        info!("vehicle in OFFBOARD");
        // From here the vehicle must stay as the station put it; its own change ends the flight.
        let armed = self.link.status().is_some_and(|s| s.armed);
        self.guard.expect(armed, Mode::Offboard);
        if armed {
            info!("vehicle already armed");
            return Ok(Ok(here[2]));
        }
        if !self.ask("Arm the vehicle?").await? {
            self.stop_stream();
            self.guard.release();
            let back = self.set_mode_spec(before);
            let restored = match self
                .command_confirmed(back, Want::Mode(before), "the vehicle refused", "switch it out of OFFBOARD by hand")
                .await
            {
                Ok(()) => format!("the vehicle is back in {}", before.name()),
                Err(Stop::Failed(e)) => {
                    warn!("{e:#}");
                    format!("switching back to {} failed ({e:#}); it is disarmed in OFFBOARD", before.name())
                }
                Err(e) => return Err(e),
            };
            info!("{restored}");
            return Ok(Err(format!(
                "the operator did not confirm arming; the setpoint stream was stopped and {restored}"
            )));
        }
        let spec =
            CommandSpec::new(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], self.target());
        self.guard.release();
        if let Err(e) = self
            .command_confirmed(
                spec,
                Want::Armed,
                "arming refused",
                "fix what the vehicle reports and run again (the ground station does not retry arming)",
            )
            .await
        {
            self.stop_stream();
            return Err(e);
        }
        info!("armed");
        self.guard.expect(true, Mode::Offboard);
        let z = here[2] - self.settings.takeoff_height_m;
        let up = [here[0], here[1], z];
        self.start_stream(Source::Hold(up));
        let end = Instant::now() + Duration::from_secs(15);
        while (self.position()[2] - z).abs() > 0.1 || self.state.speed().unwrap_or(1.0) > 0.2 {
            if Instant::now() >= end {
                return Err(Stop::Failed(anyhow::anyhow!("the vehicle did not climb to {:.2} m (NED z) in 15 s", z)));
            }
            self.pump(end).await?;
        }
        Ok(Ok(z))
    }

    async fn pump_for(&mut self, d: Duration) -> Flow<()> {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.pump(end).await?;
        }
        Ok(())
    }

    /// Uploads `plan` as waypoints.
    async fn upload_mission(&mut self, plan: &FlightPlan) -> Flow<String> {
        let items = mission::waypoints(&plan.knots, 0.1);
        let n = items.len();
        let (u, count) = MissionUpload::start(self.now_us(), items, self.target());
        self.upload = Some(u);
        self.conn.send(&count).await?;
        loop {
            self.pump(Instant::now() + Duration::from_secs(60)).await?;
            let Some(u) = &self.upload else { unreachable!("set above") };
            if let Some(r) = u.result().cloned() {
                let resends = u.total_resends;
                self.upload = None;
                return match r {
                    UploadResult::Accepted => {
                        Ok(format!("{n} waypoints uploaded, MAV_MISSION_ACCEPTED ({resends} resends)"))
                    }
                    UploadResult::Rejected(e) => Err(Stop::Failed(anyhow::anyhow!(
                        "the vehicle rejected the mission: {e:?}; check the waypoints against its limits"
                    ))),
                    UploadResult::TimedOut { waiting_for } => Err(Stop::Failed(anyhow::anyhow!(
                        "mission upload failed: no {waiting_for} after {} resends; check the link",
                        mission::MAX_RESENDS
                    ))),
                };
            }
        }
    }

    /// The whole flow. Returns the report; errors become a `Failed` report too.
    pub async fn run(mut self, mission: &Mission, planner: Arc<dyn Planner + Sync>) -> anyhow::Result<Report> {
        let r = self.fly(mission, planner).await;
        self.conclude(&mission.name, r).await
    }

    /// An identification flight ([`identify`]) in place of a mission; the same report.
    pub async fn identify(mut self, spec: &identify::Spec) -> anyhow::Result<Report> {
        let r = self.fly_identification(spec).await;
        self.conclude(&spec.name(), r).await
    }

    /// However the flight ended: the vehicle left holding (or to its failsafe), then the
    /// report.
    async fn conclude(mut self, name: &str, r: Flow<(Ending, String)>) -> anyhow::Result<Report> {
        // The terminal back to normal before anything else is shown or asked.
        self.keys = None;
        // Whatever happens next is commanded by the station, not the vehicle's doing.
        self.guard.release();
        let (ending, reason) = match r {
            Ok(x) => x,
            Err(Stop::Interrupted) => {
                self.interrupted.store(false, Ordering::SeqCst);
                self.fail_on_loss = false;
                let (what, how) = if self.by_key.load(Ordering::SeqCst) {
                    ("aborted", format!("aborted by the operator ({ABORT_KEYS_TEXT})"))
                } else {
                    ("interrupted", "interrupted by the operator".to_owned())
                };
                if !self.took_control {
                    warn!("{what} before anything was sent that moves the vehicle");
                    (Ending::Aborted, format!("{how} before the flight; nothing was sent that moves the vehicle"))
                } else {
                    warn!("{what}: stopping the stream and commanding a hold");
                    let held = self.hold_at_the_end().await;
                    (Ending::Aborted, format!("{how}; setpoints stopped, {held}"))
                }
            }
            Err(Stop::LinkLost) => {
                self.stop_stream();
                self.fail_on_loss = false;
                let reason = self.after_link_loss().await;
                (Ending::Aborted, reason)
            }
            Err(Stop::Takeover(t)) => {
                // The vehicle's own mode (a failsafe's hold or landing) is not overridden.
                self.stop_stream();
                self.fail_on_loss = false;
                warn!("{}", t.reason());
                self.record.takeover = Some(t.clone());
                (Ending::Aborted, t.reason())
            }
            Err(Stop::Failed(e)) => {
                self.stop_stream();
                self.fail_on_loss = false;
                let mut reason = format!("{e:#}");
                // Once the vehicle was moved (offboard, armed, flying), a failure leaves it
                // holding, never armed with nobody streaming to it.
                if self.took_control {
                    warn!("{reason}");
                    warn!("stopping the stream and commanding a hold");
                    reason = format!("{reason}; setpoints stopped, {}", self.hold_at_the_end().await);
                }
                (Ending::Failed, reason)
            }
        };
        // The end is handled: the vehicle holds, or is its own failsafe's.
        self.hold_on_panic = None;
        if self.took_control {
            self.watch_until_rest().await;
        }
        let FlightRecord {
            plans,
            flight,
            upload_note,
            takeover,
            program,
            in_flight_replans,
            charged_risk,
            in_flight_note,
            stops,
        } = std::mem::take(&mut self.record);
        let replans = flight.as_ref().map_or(0, FlightProcedure::replans);
        let monitor_stats = flight.as_ref().and_then(|f| f.stats().cloned());
        let final_position = self.state.position_ned();
        let setpoints = (!self.all_setpoints.is_empty())
            .then(|| setpoint::StreamStats::from_times(&self.all_setpoints, (1e6 / self.settings.rate_hz) as u64));
        // Nothing to clear without obstacles (an identification flight).
        let min_clearance_m = monitor_stats
            .as_ref()
            .filter(|f| !f.min_clearance_m.is_empty())
            .map(|f: &monitor::FlightStats| f.min_clearance_m.iter().map(|c| c.1).fold(f64::INFINITY, f64::min));
        let reached = monitor_stats.as_ref().is_some_and(|f| f.goal_reached) && ending == Ending::Reached;
        let link_events = self.link.events().to_vec();
        let vehicle = self.link.vehicle().cloned();
        let statustext = self.texts.all.clone();
        let commands = std::mem::take(&mut self.commands);
        let tlog = self.conn.tlog_path().display().to_string();
        let link_ignored = self.link.ignored().clone();
        let others_heard = self.link.others().to_vec();
        let traffic = self.conn.close();
        Ok(Report {
            mission: name.to_owned(),
            ending,
            reason,
            reached,
            vehicle,
            plans,
            replans,
            in_flight_replans,
            in_flight_note,
            charged_risk,
            stops,
            min_clearance_m,
            flight: monitor_stats,
            final_position,
            setpoints,
            actuator_setpoints: self.actuator_setpoints,
            rotor_speeds: self.rotor_note.take(),
            link_events,
            link_security: self.settings.signing.describe().to_owned(),
            link_ignored,
            others_heard,
            takeover,
            commands,
            mission_upload: upload_note,
            statustext,
            tlog,
            traffic,
            identification: program,
        })
    }

    /// After a loss mid-flight: wait for the link, report the state, make sure the vehicle
    /// holds. Never arms.
    async fn after_link_loss(&mut self) -> String {
        warn!(
            "link lost during the flight: setpoints stopped; waiting up to {:.0} s for the link",
            self.settings.recovery_timeout.as_secs_f64()
        );
        let end = Instant::now() + self.settings.recovery_timeout;
        while self.link.is_lost() && Instant::now() < end {
            if self.pump(end).await.is_err() {
                break;
            }
        }
        if self.link.is_lost() {
            return format!(
                "link lost during the flight and not back within {:.0} s; the vehicle's own failsafe is in charge",
                self.settings.recovery_timeout.as_secs_f64()
            );
        }
        let status = self.link.status().map(|s| s.describe()).unwrap_or_default();
        let held = match self.link.status() {
            Some(s) if s.armed && s.mode() != Some(Mode::Hold) => match self.hold().await {
                Ok(h) => format!(", {}", h.describe()),
                Err(_) => ", hold could not be commanded".into(),
            },
            _ => String::new(),
        };
        format!("link lost during the flight; back, vehicle {status}{held}; not re-armed, flight not resumed")
    }

    async fn fly(&mut self, mission: &Mission, planner: Arc<dyn Planner + Sync>) -> Flow<(Ending, String)> {
        self.discover().await?;
        self.request_rates(&INTERVALS).await?;
        let state = self
            .wait_for_state(planner.needs_rotor_speeds(), planner.starts_from_rest(), Duration::from_secs(10))
            .await?;
        let state_us = self.state.position.map_or(0, |p| p.2);
        let on_ground = self.link.status().is_some_and(|s| !s.armed);
        // A vehicle on the ground flies the plan at the take-off height.
        let mut plan_state = state.clone();
        if on_ground {
            plan_state.position_ned[2] -= self.settings.takeoff_height_m;
        }
        let mut clock = PlanClock::new(state_us);
        let plan_start = self.now_us();
        let plan = match self.plan(planner.clone(), plan_state, PlanBudget::of(mission)).await? {
            Ok(p) => p,
            Err(e) => return Err(Stop::Failed(anyhow::anyhow!("cannot plan: {e}"))),
        };
        clock.planned(plan_start, self.now_us());
        let mut receding = Receding::new(self.settings.replan_period_s, mission.risk_bound, self.now_us() - plan_start);
        eprintln!("{}", plan.summary.lines().join("\n"));
        self.record.plans.push(PlanRecord { summary: plan.summary.clone(), timing: None });
        let operator_before = self.operator_us;
        let question = match self.settings.upload {
            UploadMode::Setpoints => "Fly this plan (offboard, setpoint stream)?",
            UploadMode::Mission => "Upload this plan as a mission?",
        };
        if !self.ask(question).await? {
            return Ok((
                Ending::Declined,
                "the operator did not confirm; nothing was sent to the vehicle besides telemetry requests".into(),
            ));
        }
        if self.settings.upload == UploadMode::Mission {
            let note = self.upload_mission(&plan).await?;
            info!("{note}");
            self.record.upload_note = Some(note.clone());
            return Ok((
                Ending::Uploaded,
                format!("{note}; start it from the vehicle (this ground station flies plans only as setpoints)"),
            ));
        }
        let (setup_start, operator_in_setup) = (self.now_us(), self.operator_us);
        let z = match self.take_control().await? {
            Ok(z) => z,
            Err(declined) => return Ok((Ending::Declined, declined)),
        };
        clock.vehicle_setup((self.now_us() - setup_start).saturating_sub(self.operator_us - operator_in_setup));
        clock.operator(self.operator_us - operator_before);
        let mut plan = plan;
        // A planar plan flies at the altitude offboard began at (after a take-off); a 3-D
        // plan keeps its own.
        let planar = plan.knots.iter().all(|k| k[2] == plan.knots[0][2]);
        if planar && (plan.knots[0][2] - z).abs() > 1e-9 {
            for k in &mut plan.knots {
                k[2] = z;
            }
        }
        self.record.flight = Some(FlightProcedure::new(mission, &plan, self.settings.max_replans));
        let mut flying = plan;
        let bar = progress_bar();
        loop {
            let rotors = self.plan_rotors(&flying)?;
            self.record.charged_risk = Some(receding.charged(&flying));
            if let Some(why) = receding.out_of_reach(&flying) {
                warn!("{why}");
                self.record.in_flight_note = Some(why);
            }
            let in_flight = InFlight { planner: &planner, receding: &mut receding, plan: &mut flying, job: None };
            let here = match self.fly_leg(rotors, None, &bar, &mut clock, Some(in_flight)).await? {
                LegEnd::Replan { from, rest_in_s } if planner.starts_from_rest() => {
                    // A planner whose model starts at rest plans once the stop is done, from
                    // where the vehicle is then: a plan flown from a point the vehicle is still
                    // braking towards starts outside its own tube.
                    self.wait_for_rest(rest_in_s + 1.0).await?;
                    self.position_or(from)
                }
                LegEnd::Replan { from, .. } => from,
                LegEnd::Finished(ending) => return Ok(ending),
            };
            clock = PlanClock::new(self.state.position.map_or(0, |p| p.2));
            let live = LiveState { position_ned: here, ..self.live_state() };
            let budget = receding.after_stop(mission.horizon);
            if budget.risk_bound <= 0.0 {
                let e = PlanError::BudgetSpent { bound: mission.risk_bound };
                let end = self.flight().replan_failed(&e);
                return self.end_flight(&bar, end).await;
            }
            let plan_start = self.now_us();
            let next = self.plan(planner.clone(), live, budget).await?;
            clock.planned(plan_start, self.now_us());
            let next = match next {
                Ok(p) => p,
                Err(e) => {
                    let end = self.flight().replan_failed(&e);
                    return self.end_flight(&bar, end).await;
                }
            };
            eprintln!("{}", next.summary.lines().join("\n"));
            self.record.plans.push(PlanRecord { summary: next.summary.clone(), timing: None });
            let operator_before = self.operator_us;
            let fly_it = self.settings.auto_replan || self.ask("Fly the new plan?").await?;
            clock.operator(self.operator_us - operator_before);
            if !fly_it {
                let end = self.flight().replan_declined();
                return self.end_flight(&bar, end).await;
            }
            self.flight().fly_replan(&next);
            flying = next;
        }
    }

    /// From the operator's yes to the vehicle flying in offboard: from here a lost link ends
    /// the flight, and the abort key is watched. Returns the altitude (NED z) to fly at, or
    /// why the flight was declined (see [`Self::enter_offboard_and_arm`]).
    async fn take_control(&mut self) -> Flow<Result<f64, String>> {
        self.fail_on_loss = true;
        self.watch_keys();
        if self.keys.is_some() {
            eprintln!(
                "press {ABORT_KEYS_TEXT} to abort: stops the setpoints and commands a hold (Ctrl-C does the same)"
            );
        }
        self.request_capabilities().await?;
        self.enter_offboard_and_arm().await
    }

    /// Flies the flight procedure's current reference, with `rotors` and `heading` when
    /// given, until the procedure says to replan (from where the vehicle left the tube) or
    /// the flight is over (the hold commanded).
    async fn fly_leg(
        &mut self,
        rotors: Option<RotorSchedule>,
        heading: Option<setpoint::Heading>,
        bar: &indicatif::ProgressBar,
        clock: &mut PlanClock,
        mut in_flight: Option<InFlight<'_>>,
    ) -> Flow<LegEnd> {
        let end = self.fly_leg_replanning(rotors, heading, bar, clock, &mut in_flight).await;
        // A replan still running when the leg ends is dropped (its thread finishes alone).
        if let Some(job) = in_flight.and_then(|f| f.job.map(|j| (j, f.receding))) {
            let record = job.1.abandoned(&job.0.request);
            self.record.in_flight_replans.push(record);
        }
        end
    }

    async fn fly_leg_replanning(
        &mut self,
        rotors: Option<RotorSchedule>,
        heading: Option<setpoint::Heading>,
        bar: &indicatif::ProgressBar,
        clock: &mut PlanClock,
        in_flight: &mut Option<InFlight<'_>>,
    ) -> Flow<LegEnd> {
        let abort_hint = if self.keys.is_some() { format!("  [{ABORT_KEYS_TEXT}: abort]") } else { String::new() };
        let start = self.now_us();
        let reference = self.flight().reference().clone();
        let duration = reference.duration_s();
        self.start_stream(Source::Plan { reference, rotors, heading, start_us: start });
        clock.stream_started(start);
        self.flight().start_leg(start);
        loop {
            self.pump(Instant::now() + Duration::from_millis(100)).await?;
            if let Some(f) = in_flight.as_mut() {
                self.replan_in_flight(f)?;
            }
            if let (Some(s), Some(rec)) = (&self.stream, self.record.plans.last_mut()) {
                if let (Some(f), None) = (s.first_sent_us(), &rec.timing) {
                    rec.timing = Some(clock.finish(f));
                }
            }
            let (now, heard) = (self.now_us(), self.link.status_at().map_or(0, |(_, t)| t));
            if let Some(Action::Finish(end)) = self.flight().on_time(now, heard) {
                warn!("{}", end.reason(self.position()));
                return self.end_flight(bar, end).await.map(LegEnd::Finished);
            }
            let Some((p, _, t)) = self.state.position else { continue };
            let Some((g, action)) = self.flight().on_position(t, p) else { continue };
            // The fault the panic test injects (debug builds only): a bug mid-flight.
            #[cfg(debug_assertions)]
            if g.fraction > 0.3 && std::env::var_os("LAPLASS_GCS_TEST_PANIC").is_some() {
                panic!("LAPLASS_GCS_TEST_PANIC is set: a panic in flight");
            }
            bar.set_position((g.fraction * 100.0) as u64);
            bar.set_message(if self.record.program.is_some() {
                // No tube, goal or obstacles: the program's time and how well it is followed.
                format!("{:.1}/{:.1} s  err {:.3} m{abort_hint}", g.t_s, duration, g.tracking_error_m)
            } else {
                format!(
                    "{:.1}/{:.1} s  err {:.3} m  path {:.3} m  tube {:.1}σ  clearance {:.3} m{}{abort_hint}",
                    g.t_s,
                    duration,
                    g.tracking_error_m,
                    g.path_distance_m,
                    g.tube_sigma,
                    g.clearance_m,
                    if g.in_goal { "  IN GOAL" } else { "" }
                )
            });
            match action {
                Action::Continue => {}
                Action::Settle(centre) => self.start_stream(Source::Hold(centre)),
                Action::Replan { from } => {
                    // Off the tube: stop, along the plan or in place as the check says, and
                    // plan again from where it stops.
                    let (from, flown_s, rest_in_s) = self.stop_checked(t, from);
                    if let Some(f) = in_flight.as_mut() {
                        f.receding.left_at_stop(f.plan, flown_s);
                    }
                    warn_left_tube(&g);
                    return Ok(LegEnd::Replan { from, rest_in_s });
                }
                Action::Finish(end) => {
                    if let End::ReplanLimit { .. } = end {
                        warn_left_tube(&g);
                        // The hold comes once the checked stop has brought it to rest.
                        let (_, _, rest_in_s) = self.stop_checked(t, p);
                        self.wait_for_rest(rest_in_s + 1.0).await?;
                    }
                    if let End::LeftBox(_) = end {
                        warn!("{}", end.reason(p));
                    }
                    return self.end_flight(bar, end).await.map(LegEnd::Finished);
                }
            }
        }
    }

    /// Stops the vehicle that left the tube at `p` (sampled at `t_us`), along the plan or in
    /// place, whichever the obstacle check prefers ([`crate::stopping`]). Returns where it
    /// comes to rest, how far into the plan that is and in how long [s].
    fn stop_checked(&mut self, t_us: u64, p: [f64; 3]) -> ([f64; 3], f64, f64) {
        let v = self.state.position.map_or([0.0; 3], |s| s.1);
        let stop = self.flight().choose_stop(t_us, p, v);
        let (start_us, flown_s) = self.flight().leg_time(t_us);
        let (flown_s, rest_in_s) = match stop.along {
            Some(along) => {
                let reference = self.flight().reference().clone();
                self.start_stream(Source::Stop { reference, stop: along, start_us });
                (along.stop_time(), along.brake_s)
            }
            None => {
                self.start_stream(Source::Hold(p));
                let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                (flown_s, speed / crate::stopping::BRAKING_MPS2)
            }
        };
        info!(
            "stopping {:?}: predicted clearance along the plan {:.3} m, in place {:.3} m",
            stop.kind, stop.along_plan_clearance_m, stop.in_place_clearance_m
        );
        let at = stop.at;
        self.record.stops.push(stop);
        (at, flown_s, rest_in_s)
    }

    /// Keeps the loop going until the vehicle is slower than [`REST_SPEED_MPS`], at most
    /// `limit_s`.
    async fn wait_for_rest(&mut self, limit_s: f64) -> Flow<()> {
        let until = Instant::now() + Duration::from_secs_f64(limit_s);
        while Instant::now() < until && self.state.speed().unwrap_or(0.0) > REST_SPEED_MPS {
            self.pump(until).await?;
        }
        Ok(())
    }

    /// The vehicle's position, or `fallback` when it has reported none.
    fn position_or(&self, fallback: [f64; 3]) -> [f64; 3] {
        self.state.position_ned().unwrap_or(fallback)
    }

    /// The receding-horizon step of a leg: takes a finished replan (spliced into the flown
    /// plan and the stream when it is in time and safe; see [`crate::receding`]) and starts
    /// the next one when it is due.
    fn replan_in_flight(&mut self, f: &mut InFlight<'_>) -> Flow<()> {
        let now = self.now_us();
        if let Some(job) = &f.job {
            let result = match job.result.try_recv() {
                Ok(r) => r,
                Err(std::sync::mpsc::TryRecvError::Empty) => return Ok(()),
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    Err(PlanError::Failed("the planner thread panicked".into()))
                }
            };
            let job = f.job.take().expect("checked above");
            let (record, next) = f.receding.judge(&job.request, result, now, now - job.started_us);
            if let Some(next) = next {
                let spliced = f.plan.splice(job.request.handover_knot, &next);
                let rotors = self.plan_rotors(&spliced)?;
                self.flight().splice(&spliced);
                let (start_us, _) = self.flight().leg_time(now);
                let reference = self.flight().reference().clone();
                if let Some(s) = &mut self.stream {
                    s.continue_with(Source::Plan { reference, rotors, heading: None, start_us });
                }
                *f.plan = spliced;
                self.record.charged_risk = Some(f.receding.charged(f.plan));
                info!(
                    "replan spliced at knot {} ({:.0} ms planning, {:.0} ms to spare)",
                    record.handover_knot,
                    record.planning_ms.unwrap_or(0.0),
                    record.margin_ms.unwrap_or(0.0)
                );
            } else {
                warn!("replan not used ({:?}); flying on the current plan", record.outcome);
            }
            self.record.in_flight_replans.push(record);
        }
        let (leg_start, _) = self.flight().leg_time(now);
        if let Some(request) = f.receding.due(now, leg_start, f.plan) {
            let (tx, rx) = std::sync::mpsc::channel();
            let (planner, start, budget) = (f.planner.clone(), request.start.clone(), request.budget);
            std::thread::Builder::new()
                .name("replan".into())
                .spawn(move || {
                    // The receiver is gone when the leg ended first: nothing to tell.
                    let _ = tx.send(planner.plan(&start, budget));
                })
                .context("cannot start the replanning thread")?;
            f.job = Some(ReplanJob { request, started_us: now, result: rx });
        }
        Ok(())
    }

    /// An identification flight ([`identify`]): the same steps as a mission's, with the
    /// program in place of a plan. Everything the program will send is checked against the
    /// box before the operator is asked, and a vehicle outside the box is refused before
    /// anything that moves it is sent.
    async fn fly_identification(&mut self, spec: &identify::Spec) -> Flow<(Ending, String)> {
        self.discover().await?;
        self.request_rates(&IDENTIFICATION_INTERVALS).await?;
        self.wait_for_state(false, false, Duration::from_secs(10)).await?;
        let here = self.position();
        let on_ground = self.link.status().is_some_and(|s| !s.armed);
        let start = if on_ground { [here[0], here[1], here[2] - self.settings.takeoff_height_m] } else { here };
        for (what, p) in [("is", here), ("would climb to", start)] {
            if !spec.contains(p) {
                return Err(Stop::Failed(anyhow::anyhow!(
                    "the vehicle {what} ({:.2}, {:.2}, {:.2}) NED, outside the identification box {:?}..{:?}: fly it into the box (or give a --box around it); nothing was sent that moves it",
                    p[0],
                    p[1],
                    p[2],
                    spec.min,
                    spec.max
                )));
            }
        }
        let attitude = self.live_state().attitude;
        let yaw = blackbird::frames::yaw_of(&blackbird::frames::unit_quaternion(attitude));
        let program = identify::generate(spec, start, yaw);
        program.check_inside(spec).map_err(|e| Stop::Failed(anyhow::anyhow!(e)))?;
        let summary = program.summary(spec);
        eprintln!("{}", summary.lines().join("\n"));
        self.record.program = Some(summary);
        if !self.ask("Fly this identification program (offboard, setpoint stream)?").await? {
            return Ok((
                Ending::Declined,
                "the operator did not confirm; nothing was sent to the vehicle besides telemetry requests".into(),
            ));
        }
        if let Err(declined) = self.take_control().await? {
            return Ok((Ending::Declined, declined));
        }
        let heading = setpoint::Heading::new(program.yaw.clone(), identify::DT_S).map_err(|e| anyhow::anyhow!(e))?;
        self.record.flight = Some(FlightProcedure::program(program.reference(), spec.min, spec.max));
        let bar = progress_bar();
        match self.fly_leg(None, Some(heading), &bar, &mut PlanClock::default(), None).await? {
            LegEnd::Finished(ending) => Ok(ending),
            LegEnd::Replan { .. } => unreachable!("a program has no tube to leave"),
        }
    }

    /// The flight's procedure; set by `fly` before the first leg.
    fn flight(&mut self) -> &mut FlightProcedure {
        self.record.flight.as_mut().expect("set before the first leg")
    }

    /// Commands the hold the flight ends with, then says how it ended.
    async fn end_flight(&mut self, bar: &indicatif::ProgressBar, end: End) -> Flow<(Ending, String)> {
        bar.finish_and_clear();
        self.fail_on_loss = false;
        let held = self.hold().await?;
        let reason = end.reason(self.position());
        Ok(match held {
            Held::Holding => (end.ending(), reason),
            // The vehicle not taking the hold is the operator's to act on, whatever the plan did.
            h => (end.ending(), format!("{reason}; but {}", h.describe())),
        })
    }
}

/// How a leg ended.
enum LegEnd {
    /// Off the tube: stopping at `from` (at rest in about `rest_in_s`), to plan again there.
    Replan { from: [f64; 3], rest_in_s: f64 },
    /// The flight is over, the hold commanded.
    Finished((Ending, String)),
}

/// What became of a hold command.
#[derive(Debug, Clone, PartialEq)]
enum Held {
    /// Accepted, and the heartbeat says HOLD.
    Holding,
    Refused(String),
    /// Accepted, but the heartbeat never said HOLD (why).
    NotShown(String),
}

impl Held {
    fn describe(&self) -> String {
        match self {
            Held::Holding => "hold commanded".into(),
            Held::Refused(why) => format!("the vehicle refused the hold ({why}): take over manually"),
            Held::NotShown(why) => format!("hold commanded, but {why}: take over manually"),
        }
    }
}

/// "system 1 component 1 (...) at ...; system 7 ...".
fn describe_all(v: &[VehicleId]) -> String {
    v.iter().map(VehicleId::describe).collect::<Vec<_>>().join("; ")
}

/// Said on leaving the tube, with a replan left or not.
fn warn_left_tube(g: &Progress) {
    warn!(
        "left the flow tube ({:.1}σ > {:.2}σ at {:.1} s): holding and replanning",
        g.tube_sigma,
        monitor::TUBE_LIMIT_SIGMA,
        g.t_s
    );
}

fn progress_bar() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(100);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos:>3}% {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}
