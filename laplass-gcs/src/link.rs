//! The link to the vehicle as a pure state machine: which frames are the vehicle's, our 1 Hz
//! heartbeat, discovery of the vehicle from its heartbeat, link loss after
//! [`LOSS_TIMEOUT_US`] without one, and recovery.
//!
//! Nothing from the network is taken on trust ([`Link::on_frame`] decides about every frame):
//! - with signing required, a frame without a valid signature changes nothing: not the
//!   discovery, not the reply address, not the telemetry; `--accept-unsigned` lets unsigned
//!   frames through, never badly signed ones;
//! - the vehicle is the autopilot heard during a discovery window of
//!   [`DISCOVERY_WINDOW_US`] after the first one (of `--system-id`'s system when given);
//!   several heard is not guessed at: the caller asks the operator ([`Link::choose`]) or
//!   refuses;
//! - after discovery only frames from the vehicle's system, component *and* address are
//!   the vehicle's, and replies go to that address ([`Link::reply_address`]). A heartbeat
//!   as the vehicle from another address is reported once and ignored while the vehicle
//!   is heard where it was found; once the link is lost it is a new discovery
//!   ([`LinkEvent::Moved`]: the vehicle restarted on another port), reported, never a
//!   silent switch.
//!
//! Times are microseconds on the caller's monotonic clock; nothing here reads a clock or
//! touches a socket, so the rules are tested directly.

use laplass_protocol::messages::gcs_heartbeat;
use laplass_protocol::signing::Auth;
use laplass_protocol::Mode;
use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
use mavlink::MavHeader;
use serde::Serialize;
use std::net::SocketAddr;

/// Ground stations use system id 255 by convention; 190 is MAV_COMP_ID_MISSIONPLANNER, the
/// component id QGroundControl and MAVProxy use for their own messages.
pub const GCS_SYSTEM_ID: u8 = 255;
pub const GCS_COMPONENT_ID: u8 = 190;
/// Our heartbeat period (MAVLink heartbeat protocol: 1 Hz).
pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;
/// Silence after which the vehicle counts as lost (what QGroundControl and MAVProxy use).
pub const LOSS_TIMEOUT_US: u64 = 3_000_000;
/// How long discovery listens after the first autopilot heartbeat for others: two
/// heartbeat periods at the protocol's 1 Hz, so a second autopilot is heard even when one
/// of its heartbeats is lost.
pub const DISCOVERY_WINDOW_US: u64 = 2_000_000;
/// Distinct impostors and other autopilots reported one by one; more are only counted, so
/// a flood of made-up ids cannot grow the report without bound.
const MAX_REPORTED: usize = 16;

/// How frames are authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Signing {
    /// No key: nothing can be authenticated.
    #[default]
    Off,
    /// `--signing-key`: only frames signed with it count.
    Required,
    /// `--signing-key --accept-unsigned`: unsigned frames count too, badly signed ones not.
    AcceptUnsigned,
}

impl Signing {
    /// For the report and the operator.
    pub fn describe(self) -> &'static str {
        match self {
            Signing::Off => "unauthenticated (no --signing-key)",
            Signing::Required => "signed (MAVLink 2 signing, --signing-key): unsigned and badly signed frames ignored",
            Signing::AcceptUnsigned => {
                "signed out, unsigned frames accepted (--accept-unsigned): the vehicle's frames are not authenticated"
            }
        }
    }
}

/// What the link trusts.
#[derive(Debug, Clone, Default)]
pub struct Policy {
    pub signing: Signing,
    /// `--system-id`: the vehicle's MAVLink system; others are never the vehicle.
    pub system_id: Option<u8>,
    /// Where the vehicle is when the operator said so (`udpout:HOST:PORT`): nothing from
    /// another address is the vehicle's, and the address never moves.
    pub fixed_address: Option<SocketAddr>,
}

/// Where a frame came from and what its signature said (the connection's findings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Origin {
    /// The sender's address; None over a transport with one peer (TCP, serial).
    pub address: Option<SocketAddr>,
    pub auth: Auth,
}

/// The vehicle we talk to (or a candidate).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleId {
    pub system_id: u8,
    pub component_id: u8,
    pub autopilot: String,
    pub mavtype: String,
    /// MAVLink version of its heartbeat frames (1 or 2).
    pub mavlink_version: u8,
    /// Where its frames come from (None over TCP or serial).
    pub address: Option<SocketAddr>,
}

impl VehicleId {
    /// "system 1 component 1 (MAV_AUTOPILOT_PX4 MAV_TYPE_QUADROTOR) at 127.0.0.1:5000".
    pub fn describe(&self) -> String {
        let at = self.address.map(|a| format!(" at {a}")).unwrap_or_default();
        format!("system {} component {} ({} {}){at}", self.system_id, self.component_id, self.autopilot, self.mavtype)
    }

    fn same(&self, system_id: u8, component_id: u8, address: Option<SocketAddr>) -> bool {
        (self.system_id, self.component_id, self.address) == (system_id, component_id, address)
    }
}

/// What the vehicle's last heartbeat said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleStatus {
    pub armed: bool,
    pub custom_mode: u32,
    pub system_status: MavState,
}

impl VehicleStatus {
    pub fn of(hb: &HEARTBEAT_DATA) -> Self {
        VehicleStatus {
            armed: hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode: hb.custom_mode,
            system_status: hb.system_status,
        }
    }

    /// The PX4 mode, if it is one this ground station knows.
    pub fn mode(&self) -> Option<Mode> {
        Mode::from_px4(((self.custom_mode >> 16) & 0xff) as u8, ((self.custom_mode >> 24) & 0xff) as u8)
    }

    /// "ARMED OFFBOARD", "DISARMED HOLD", "ARMED mode 0x00040000" ...
    pub fn describe(&self) -> String {
        let armed = if self.armed { "ARMED" } else { "DISARMED" };
        match self.mode() {
            Some(m) => format!("{armed} {}", m.name()),
            None => format!("{armed} mode 0x{:08x}", self.custom_mode),
        }
    }
}

/// A change of the link's state.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum LinkEvent {
    Discovered {
        t_s: f64,
        vehicle: VehicleId,
    },
    /// More than one autopilot answered during discovery: the operator must say which
    /// ([`Link::choose`]).
    Several {
        t_s: f64,
        candidates: Vec<VehicleId>,
    },
    Lost {
        t_s: f64,
        silent_s: f64,
    },
    Regained {
        t_s: f64,
        after_s: f64,
        state: String,
    },
    /// After a loss, the vehicle's heartbeat from a new address: a new discovery (replies go
    /// there from now on).
    Moved {
        t_s: f64,
        after_s: f64,
        previous: Option<SocketAddr>,
        vehicle: VehicleId,
        state: String,
    },
    /// Heartbeats as the vehicle from another address while the vehicle is heard where it
    /// was found: ignored (another link to it, or something posing as it).
    Impostor {
        t_s: f64,
        system_id: u8,
        component_id: u8,
        address: Option<SocketAddr>,
    },
    /// Another autopilot on the link after discovery: ignored.
    OtherAutopilot {
        t_s: f64,
        vehicle: VehicleId,
    },
}

/// Frames that changed nothing, by why.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Ignored {
    /// Unsigned while signing is required.
    pub unsigned: u64,
    /// Signed with another key, or replayed.
    pub bad_signature: u64,
    /// From the vehicle's ids but not its address.
    pub other_address: u64,
    pub other_system: u64,
    pub other_component: u64,
    /// Anything but heartbeats before the vehicle was known.
    pub before_discovery: u64,
}

impl Ignored {
    pub fn total(&self) -> u64 {
        self.unsigned
            + self.bad_signature
            + self.other_address
            + self.other_system
            + self.other_component
            + self.before_discovery
    }
}

/// What [`Link::on_frame`] says about a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// The frame is the vehicle's: telemetry, acknowledgements and mission replies in it count.
    pub from_vehicle: bool,
    pub event: Option<LinkEvent>,
}

impl Verdict {
    fn ignore() -> Self {
        Verdict { from_vehicle: false, event: None }
    }
}

/// An autopilot heard while discovering.
#[derive(Debug, Clone)]
struct Heard {
    id: VehicleId,
    status: VehicleStatus,
    last_us: u64,
}

/// See the module documentation.
#[derive(Debug)]
pub struct Link {
    policy: Policy,
    vehicle: Option<VehicleId>,
    status: Option<VehicleStatus>,
    last_heartbeat_us: u64,
    lost_since_us: Option<u64>,
    next_heartbeat_us: u64,
    heartbeats_seen: u64,
    events: Vec<LinkEvent>,
    /// Autopilots heard in the discovery window (the vehicle is one of them).
    candidates: Vec<Heard>,
    window_end_us: Option<u64>,
    /// The window closed with several candidates: waiting for [`Link::choose`].
    choosing: bool,
    /// Autopilots heard that cannot be the vehicle (not `--system-id`'s, not at the fixed
    /// address, or heard after discovery), for the operator.
    others: Vec<VehicleId>,
    /// (address, system, component) already reported as an impostor or another autopilot.
    reported: Vec<(Option<SocketAddr>, u8, u8)>,
    ignored: Ignored,
}

fn secs(us: u64) -> f64 {
    us as f64 * 1e-6
}

impl Default for Link {
    fn default() -> Self {
        Self::new(Policy::default())
    }
}

impl Link {
    pub fn new(policy: Policy) -> Self {
        Link {
            policy,
            vehicle: None,
            status: None,
            last_heartbeat_us: 0,
            lost_since_us: None,
            next_heartbeat_us: 0,
            heartbeats_seen: 0,
            events: Vec::new(),
            candidates: Vec::new(),
            window_end_us: None,
            choosing: false,
            others: Vec::new(),
            reported: Vec::new(),
            ignored: Ignored::default(),
        }
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    pub fn vehicle(&self) -> Option<&VehicleId> {
        self.vehicle.as_ref()
    }

    pub fn status(&self) -> Option<VehicleStatus> {
        self.status
    }

    /// The vehicle's last heartbeat and when it arrived [µs].
    pub fn status_at(&self) -> Option<(VehicleStatus, u64)> {
        self.status.map(|s| (s, self.last_heartbeat_us))
    }

    /// True while the vehicle is known and not declared lost.
    pub fn is_up(&self) -> bool {
        self.vehicle.is_some() && self.lost_since_us.is_none()
    }

    pub fn is_lost(&self) -> bool {
        self.lost_since_us.is_some()
    }

    pub fn events(&self) -> &[LinkEvent] {
        &self.events
    }

    pub fn heartbeats_seen(&self) -> u64 {
        self.heartbeats_seen
    }

    pub fn ignored(&self) -> &Ignored {
        &self.ignored
    }

    /// Whether any autopilot has been heard (discovery is under way or done).
    pub fn heard_any(&self) -> bool {
        self.vehicle.is_some() || !self.candidates.is_empty()
    }

    /// The candidates to choose from, once the window closed with several.
    pub fn choices(&self) -> Option<Vec<VehicleId>> {
        (self.choosing && self.vehicle.is_none()).then(|| self.candidates.iter().map(|c| c.id.clone()).collect())
    }

    /// Autopilots heard that are not the vehicle.
    pub fn others(&self) -> &[VehicleId] {
        &self.others
    }

    /// Where replies go: the vehicle's address once known (the operator's fixed address
    /// before that); None before discovery of a listening link, or over TCP and serial.
    pub fn reply_address(&self) -> Option<SocketAddr> {
        self.vehicle.as_ref().and_then(|v| v.address).or(self.policy.fixed_address)
    }

    fn push(&mut self, e: LinkEvent) -> Option<LinkEvent> {
        self.events.push(e.clone());
        Some(e)
    }

    /// Whether the signature rule lets the frame count at all.
    fn authentic(&mut self, auth: Auth) -> bool {
        match (self.policy.signing, auth) {
            (Signing::Off, _) | (_, Auth::Signed) | (Signing::AcceptUnsigned, Auth::Unsigned) => true,
            (_, Auth::Unsigned) => {
                self.ignored.unsigned += 1;
                false
            }
            (_, Auth::BadSignature) => {
                self.ignored.bad_signature += 1;
                false
            }
        }
    }

    /// Decides about one received frame: whether it is the vehicle's and what it changes.
    /// Heartbeats are taken here (discovery, status, loss and recovery); what else the
    /// vehicle sends is the caller's when `from_vehicle`.
    pub fn on_frame(
        &mut self,
        now_us: u64,
        origin: &Origin,
        header: &MavHeader,
        msg: &MavMessage,
        mavlink_version: u8,
    ) -> Verdict {
        if !self.authentic(origin.auth) {
            return Verdict::ignore();
        }
        if let MavMessage::HEARTBEAT(hb) = msg {
            return self.on_heartbeat(now_us, origin.address, header, hb, mavlink_version);
        }
        let (sys, comp) = (header.system_id as u8, header.component_id);
        let Some(v) = &self.vehicle else {
            self.ignored.before_discovery += 1;
            return Verdict::ignore();
        };
        if v.system_id != sys {
            self.ignored.other_system += 1;
        } else if v.component_id != comp {
            self.ignored.other_component += 1;
        } else if v.address != origin.address {
            self.ignored.other_address += 1;
        } else {
            return Verdict { from_vehicle: true, event: None };
        }
        Verdict::ignore()
    }

    fn on_heartbeat(
        &mut self,
        now_us: u64,
        address: Option<SocketAddr>,
        header: &MavHeader,
        hb: &HEARTBEAT_DATA,
        mavlink_version: u8,
    ) -> Verdict {
        // Other ground stations and onboard computers without an autopilot are not vehicles.
        if hb.mavtype == MavType::MAV_TYPE_GCS || hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
            return Verdict::ignore();
        }
        let (sys, comp) = (header.system_id as u8, header.component_id);
        let id = VehicleId {
            system_id: sys,
            component_id: comp,
            autopilot: format!("{:?}", hb.autopilot),
            mavtype: format!("{:?}", hb.mavtype),
            mavlink_version,
            address,
        };
        let status = VehicleStatus::of(hb);
        let Some(v) = self.vehicle.clone() else {
            self.listen(now_us, id, status);
            return Verdict::ignore();
        };
        if v.same(sys, comp, address) {
            let event = self.take_status(now_us, status);
            return Verdict { from_vehicle: true, event };
        }
        if (v.system_id, v.component_id) != (sys, comp) {
            if v.system_id != sys {
                self.ignored.other_system += 1;
            } else {
                self.ignored.other_component += 1;
            }
            let event = self.report_once(&id).and_then(|()| {
                self.remember_other(&id);
                self.push(LinkEvent::OtherAutopilot { t_s: secs(now_us), vehicle: id })
            });
            return Verdict { from_vehicle: false, event };
        }
        // The vehicle's ids from another address. While it is heard where it was found this
        // changes nothing; once it is lost, it is where the vehicle is now.
        if let (Some(since), None) = (self.lost_since_us, self.policy.fixed_address) {
            let previous = v.address;
            self.vehicle = Some(id.clone());
            self.status = Some(status);
            self.last_heartbeat_us = now_us;
            self.heartbeats_seen += 1;
            self.lost_since_us = None;
            let e = LinkEvent::Moved {
                t_s: secs(now_us),
                after_s: secs(now_us - since),
                previous,
                vehicle: id,
                state: status.describe(),
            };
            return Verdict { from_vehicle: true, event: self.push(e) };
        }
        self.ignored.other_address += 1;
        let event = self.report_once(&id).and_then(|()| {
            self.push(LinkEvent::Impostor { t_s: secs(now_us), system_id: sys, component_id: comp, address })
        });
        Verdict { from_vehicle: false, event }
    }

    /// Some(()) the first time this sender is seen, while fewer than [`MAX_REPORTED`] were.
    fn report_once(&mut self, id: &VehicleId) -> Option<()> {
        let key = (id.address, id.system_id, id.component_id);
        if self.reported.contains(&key) || self.reported.len() >= MAX_REPORTED {
            return None;
        }
        self.reported.push(key);
        Some(())
    }

    fn remember_other(&mut self, id: &VehicleId) {
        if self.others.len() < MAX_REPORTED
            && !self.others.iter().any(|o| o.same(id.system_id, id.component_id, id.address))
        {
            self.others.push(id.clone());
        }
    }

    /// A heartbeat before the vehicle is known: a candidate, unless the policy rules it out.
    fn listen(&mut self, now_us: u64, id: VehicleId, status: VehicleStatus) {
        if self.policy.system_id.is_some_and(|n| n != id.system_id) {
            self.ignored.other_system += 1;
            self.remember_other(&id);
            return;
        }
        if self.policy.fixed_address.is_some_and(|a| id.address != Some(a)) {
            self.ignored.other_address += 1;
            self.remember_other(&id);
            return;
        }
        let full = self.choosing || self.candidates.len() >= MAX_REPORTED;
        match self.candidates.iter_mut().find(|c| c.id.same(id.system_id, id.component_id, id.address)) {
            Some(c) => {
                c.status = status;
                c.last_us = now_us;
            }
            // Once the window closed the list is what the operator chooses from.
            None if full => self.remember_other(&id),
            None => self.candidates.push(Heard { id, status, last_us: now_us }),
        }
        self.window_end_us.get_or_insert(now_us + DISCOVERY_WINDOW_US);
    }

    fn take_status(&mut self, now_us: u64, status: VehicleStatus) -> Option<LinkEvent> {
        self.status = Some(status);
        self.last_heartbeat_us = now_us;
        self.heartbeats_seen += 1;
        let since = self.lost_since_us.take()?;
        self.push(LinkEvent::Regained { t_s: secs(now_us), after_s: secs(now_us - since), state: status.describe() })
    }

    fn discover(&mut self, now_us: u64, index: usize) -> Option<LinkEvent> {
        let chosen = self.candidates.get(index)?.clone();
        for (i, c) in self.candidates.clone().iter().enumerate() {
            if i != index {
                self.remember_other(&c.id);
            }
        }
        self.vehicle = Some(chosen.id.clone());
        self.status = Some(chosen.status);
        self.last_heartbeat_us = chosen.last_us;
        self.heartbeats_seen += 1;
        self.choosing = false;
        self.push(LinkEvent::Discovered { t_s: secs(now_us), vehicle: chosen.id })
    }

    /// The operator's choice among [`choices`](Self::choices) (by index).
    pub fn choose(&mut self, now_us: u64, index: usize) -> Option<LinkEvent> {
        if !self.choosing || self.vehicle.is_some() {
            return None;
        }
        self.discover(now_us, index)
    }

    /// The time-driven part: ends the discovery window, and declares the loss when the
    /// vehicle has been silent too long.
    pub fn tick(&mut self, now_us: u64) -> Option<LinkEvent> {
        if self.vehicle.is_none() {
            if self.choosing || self.window_end_us.is_none_or(|e| now_us < e) {
                return None;
            }
            if self.candidates.len() == 1 {
                return self.discover(now_us, 0);
            }
            self.choosing = true;
            let candidates = self.candidates.iter().map(|c| c.id.clone()).collect();
            return self.push(LinkEvent::Several { t_s: secs(now_us), candidates });
        }
        if self.lost_since_us.is_some() {
            return None;
        }
        let silent = now_us.saturating_sub(self.last_heartbeat_us);
        if silent <= LOSS_TIMEOUT_US {
            return None;
        }
        self.lost_since_us = Some(now_us);
        self.push(LinkEvent::Lost { t_s: secs(now_us), silent_s: secs(silent) })
    }

    /// Our heartbeat when one is due. The schedule is a fixed 1 Hz grid, so a late call does
    /// not shift every later heartbeat.
    pub fn gcs_heartbeat_due(&mut self, now_us: u64) -> Option<MavMessage> {
        if now_us < self.next_heartbeat_us {
            return None;
        }
        let missed = (now_us - self.next_heartbeat_us) / HEARTBEAT_PERIOD_US;
        self.next_heartbeat_us += (missed + 1) * HEARTBEAT_PERIOD_US;
        Some(gcs_heartbeat())
    }

    /// When [`tick`](Self::tick) or [`gcs_heartbeat_due`](Self::gcs_heartbeat_due) next
    /// has something to do.
    pub fn next_deadline(&self) -> u64 {
        let timer = match (&self.vehicle, self.lost_since_us) {
            (Some(_), None) => self.last_heartbeat_us + LOSS_TIMEOUT_US + 1,
            (None, _) if !self.choosing => self.window_end_us.unwrap_or(u64::MAX),
            _ => u64::MAX,
        };
        timer.min(self.next_heartbeat_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::LOCAL_POSITION_NED_DATA;

    const VEHICLE: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

    fn addr(port: u16) -> Option<SocketAddr> {
        Some(SocketAddr::from(([127, 0, 0, 1], port)))
    }

    /// The vehicle's address in these tests.
    const PORT: u16 = 5000;

    fn from(port: u16, auth: Auth) -> Origin {
        Origin { address: addr(port), auth }
    }

    fn plain(port: u16) -> Origin {
        from(port, Auth::Unsigned)
    }

    fn hb(armed: bool, custom_mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: if armed { MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED } else { MavModeFlag::empty() },
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn position() -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x: 9.0, ..Default::default() })
    }

    fn header(system_id: u32, component_id: u8) -> MavHeader {
        MavHeader { system_id, component_id, sequence: 0 }
    }

    /// A link that discovered vehicle 1/1 at [`PORT`] at 0 s (its window closed at 2 s).
    fn discovered(policy: Policy) -> Link {
        let mut l = Link::new(policy);
        let auth = if l.policy.signing == Signing::Off { Auth::Unsigned } else { Auth::Signed };
        l.on_frame(0, &from(PORT, auth), &VEHICLE, &hb(true, Mode::Hold.custom_mode()), 2);
        assert!(matches!(l.tick(DISCOVERY_WINDOW_US), Some(LinkEvent::Discovered { .. })));
        l
    }

    #[test]
    fn discovery_window_then_loss_after_three_seconds_and_recovery() {
        let mut l = Link::default();
        assert!(!l.is_up());
        // Another ground station is not a vehicle.
        let other_gcs = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        });
        assert_eq!(l.on_frame(0, &plain(6000), &header(254, 190), &other_gcs, 2), Verdict::ignore());
        assert!(!l.heard_any());
        // The first autopilot opens the window; it is the vehicle only when the window closes.
        let v = l.on_frame(100, &plain(PORT), &VEHICLE, &hb(true, Mode::Hold.custom_mode()), 1);
        assert_eq!(v, Verdict::ignore());
        assert!(l.heard_any() && l.vehicle().is_none());
        assert_eq!(l.next_deadline(), 0, "our first heartbeat is due at once");
        assert!(l.gcs_heartbeat_due(0).is_some());
        assert_eq!(l.next_deadline(), HEARTBEAT_PERIOD_US);
        assert!(l.gcs_heartbeat_due(HEARTBEAT_PERIOD_US).is_some());
        assert!(l.gcs_heartbeat_due(2 * HEARTBEAT_PERIOD_US).is_some());
        assert_eq!(l.next_deadline(), 100 + DISCOVERY_WINDOW_US, "the window's end is a deadline");
        assert_eq!(l.reply_address(), None, "nobody to answer before discovery");
        assert_eq!(l.tick(99 + DISCOVERY_WINDOW_US), None);
        let e = l.tick(100 + DISCOVERY_WINDOW_US);
        assert!(matches!(
            e,
            Some(LinkEvent::Discovered { vehicle: VehicleId { system_id: 1, mavlink_version: 1, address, .. }, .. })
                if address == addr(PORT)
        ));
        assert_eq!(l.reply_address(), addr(PORT));
        assert_eq!(l.status().unwrap().describe(), "ARMED HOLD");
        // Silence counts from the last heartbeat: exactly 3 s is not yet a loss.
        assert_eq!(l.tick(100 + LOSS_TIMEOUT_US), None);
        let lost = l.tick(101 + LOSS_TIMEOUT_US);
        assert!(matches!(lost, Some(LinkEvent::Lost { silent_s, .. }) if (silent_s - 3.000001).abs() < 1e-9));
        assert!(l.is_lost() && l.tick(10_000_000).is_none(), "declared once");
        let back = l.on_frame(8_000_000, &plain(PORT), &VEHICLE, &hb(true, Mode::Offboard.custom_mode()), 2);
        assert!(back.from_vehicle);
        assert!(
            matches!(back.event, Some(LinkEvent::Regained { ref state, .. }) if state == "ARMED OFFBOARD"),
            "{back:?}"
        );
        assert!(l.is_up());
        assert_eq!(l.events().len(), 3);
    }

    #[test]
    fn only_the_vehicles_system_component_and_address_are_listened_to() {
        let mut l = discovered(Policy::default());
        let t = 2_100_000;
        assert!(l.on_frame(t, &plain(PORT), &VEHICLE, &position(), 2).from_vehicle);
        // Another component of the vehicle's system, another system, another address.
        assert!(!l.on_frame(t, &plain(PORT), &header(1, 42), &position(), 2).from_vehicle);
        assert!(!l.on_frame(t, &plain(PORT), &header(2, 1), &position(), 2).from_vehicle);
        assert!(!l.on_frame(t, &plain(6000), &VEHICLE, &position(), 2).from_vehicle);
        let i = l.ignored();
        assert_eq!((i.other_component, i.other_system, i.other_address), (1, 1, 1), "{i:?}");
        // Nothing before discovery counts either.
        let mut fresh = Link::default();
        assert!(!fresh.on_frame(0, &plain(PORT), &VEHICLE, &position(), 2).from_vehicle);
        assert_eq!(fresh.ignored().before_discovery, 1);
    }

    #[test]
    fn with_signing_nothing_unsigned_or_badly_signed_changes_anything() {
        let policy = Policy { signing: Signing::Required, ..Default::default() };
        let mut l = Link::new(policy.clone());
        for auth in [Auth::Unsigned, Auth::BadSignature] {
            let v = l.on_frame(0, &from(PORT, auth), &VEHICLE, &hb(true, 0), 2);
            assert_eq!(v, Verdict::ignore());
        }
        assert!(!l.heard_any(), "no discovery from unauthenticated heartbeats");
        assert_eq!(l.tick(10 * DISCOVERY_WINDOW_US), None);
        assert_eq!((l.ignored().unsigned, l.ignored().bad_signature), (1, 1));

        let mut l = discovered(policy);
        let t = 2_100_000;
        assert!(l.on_frame(t, &from(PORT, Auth::Signed), &VEHICLE, &position(), 2).from_vehicle);
        // Same address and ids, no valid signature: not the vehicle's, and the status stays.
        for auth in [Auth::Unsigned, Auth::BadSignature] {
            assert!(!l.on_frame(t, &from(PORT, auth), &VEHICLE, &position(), 2).from_vehicle);
            assert!(!l.on_frame(t, &from(PORT, auth), &VEHICLE, &hb(false, 0), 2).from_vehicle);
        }
        assert_eq!(l.status().unwrap().describe(), "ARMED HOLD");
        // Nor does a lost link come back, or move, on unauthenticated heartbeats.
        l.tick(10_000_000).unwrap();
        assert!(!l.on_frame(10_100_000, &from(7000, Auth::Unsigned), &VEHICLE, &hb(true, 0), 2).from_vehicle);
        assert!(!l.on_frame(10_100_000, &from(PORT, Auth::BadSignature), &VEHICLE, &hb(true, 0), 2).from_vehicle);
        assert!(l.is_lost() && l.reply_address() == addr(PORT));

        // --accept-unsigned: unsigned frames count, badly signed ones still not.
        let mut l = discovered(Policy { signing: Signing::AcceptUnsigned, ..Default::default() });
        assert!(l.on_frame(t, &from(PORT, Auth::Unsigned), &VEHICLE, &position(), 2).from_vehicle);
        assert!(!l.on_frame(t, &from(PORT, Auth::BadSignature), &VEHICLE, &position(), 2).from_vehicle);
    }

    #[test]
    fn an_impostor_address_changes_nothing_while_the_vehicle_is_heard_and_a_move_is_a_new_discovery() {
        let mut l = discovered(Policy::default());
        let v = l.on_frame(2_100_000, &plain(6000), &VEHICLE, &hb(false, 0), 2);
        assert!(!v.from_vehicle);
        assert!(
            matches!(v.event, Some(LinkEvent::Impostor { address, system_id: 1, .. }) if address == addr(6000)),
            "{v:?}"
        );
        // Reported once; the reply address and the status stay the vehicle's.
        assert_eq!(l.on_frame(2_200_000, &plain(6000), &VEHICLE, &hb(false, 0), 2), Verdict::ignore());
        assert_eq!(l.reply_address(), addr(PORT));
        assert_eq!(l.status().unwrap().describe(), "ARMED HOLD");
        // The vehicle goes silent (restarted on another port): lost, then found there.
        assert!(matches!(l.tick(3_100_000), Some(LinkEvent::Lost { .. })));
        let v = l.on_frame(4_000_000, &plain(7000), &VEHICLE, &hb(false, Mode::Hold.custom_mode()), 2);
        assert!(v.from_vehicle);
        assert!(
            matches!(&v.event, Some(LinkEvent::Moved { previous, vehicle, state, .. })
                if *previous == addr(PORT) && vehicle.address == addr(7000) && state == "DISARMED HOLD"),
            "{v:?}"
        );
        assert!(l.is_up() && l.reply_address() == addr(7000));
        // The old address is now the other one.
        assert!(!l.on_frame(4_100_000, &plain(PORT), &VEHICLE, &position(), 2).from_vehicle);

        // Where the operator fixed the address (udpout), it never moves.
        let fixed = Policy { fixed_address: addr(PORT), ..Default::default() };
        let mut l = Link::new(fixed.clone());
        assert_eq!(l.reply_address(), addr(PORT), "udpout sends before hearing anything");
        l.on_frame(0, &plain(6000), &VEHICLE, &hb(true, 0), 2);
        assert!(!l.heard_any(), "not the operator's address: no candidate");
        let mut l = discovered(fixed);
        l.tick(3_100_000).unwrap();
        let v = l.on_frame(4_000_000, &plain(7000), &VEHICLE, &hb(true, 0), 2);
        assert!(!v.from_vehicle && matches!(v.event, Some(LinkEvent::Impostor { .. })));
        assert!(l.is_lost() && l.reply_address() == addr(PORT));
    }

    #[test]
    fn several_autopilots_are_a_choice_and_system_id_picks_one() {
        let mut l = Link::default();
        l.on_frame(0, &plain(6000), &header(7, 1), &hb(false, 0), 2);
        l.on_frame(500_000, &plain(PORT), &VEHICLE, &hb(false, 0), 2);
        // The same system from another address is a third candidate, not the same one.
        l.on_frame(600_000, &plain(6001), &VEHICLE, &hb(false, 0), 2);
        assert_eq!(l.choices(), None, "the window is still open");
        let e = l.tick(DISCOVERY_WINDOW_US).unwrap();
        let LinkEvent::Several { candidates, .. } = e else { panic!("{e:?}") };
        assert_eq!(
            candidates.iter().map(|c| (c.system_id, c.address)).collect::<Vec<_>>(),
            [(7, addr(6000)), (1, addr(PORT)), (1, addr(6001))]
        );
        assert_eq!(l.choices().map(|c| c.len()), Some(3));
        assert!(l.vehicle().is_none() && l.tick(10 * DISCOVERY_WINDOW_US).is_none(), "no guess");
        // While the operator chooses, the closed window is no deadline (no busy loop).
        assert!(l.gcs_heartbeat_due(4_000_000).is_some());
        assert_eq!(l.next_deadline(), 5_000_000);
        let e = l.choose(3_000_000, 1).unwrap();
        assert!(matches!(e, LinkEvent::Discovered { vehicle: VehicleId { system_id: 1, .. }, .. }));
        assert_eq!(l.reply_address(), addr(PORT));
        assert_eq!(l.others().len(), 2, "the others are remembered for the report");
        assert_eq!(l.choose(3_000_000, 0), None, "chosen once");
        // The one not chosen is reported once when heard again, and ignored.
        let v = l.on_frame(3_100_000, &plain(6000), &header(7, 1), &hb(false, 0), 2);
        assert!(!v.from_vehicle && matches!(v.event, Some(LinkEvent::OtherAutopilot { .. })));

        // --system-id 1: system 7 is never a candidate.
        let mut l = Link::new(Policy { system_id: Some(1), ..Default::default() });
        l.on_frame(0, &plain(6000), &header(7, 1), &hb(false, 0), 2);
        assert!(!l.heard_any());
        l.on_frame(500_000, &plain(PORT), &VEHICLE, &hb(false, 0), 2);
        let e = l.tick(500_000 + DISCOVERY_WINDOW_US).unwrap();
        assert!(matches!(e, LinkEvent::Discovered { vehicle: VehicleId { system_id: 1, .. }, .. }), "{e:?}");
        assert_eq!(l.others().iter().map(|o| o.system_id).collect::<Vec<_>>(), [7]);
        // --system-id does not settle two senders of the same system.
        let mut l = Link::new(Policy { system_id: Some(1), ..Default::default() });
        l.on_frame(0, &plain(PORT), &VEHICLE, &hb(false, 0), 2);
        l.on_frame(10, &plain(6001), &VEHICLE, &hb(false, 0), 2);
        assert!(matches!(l.tick(DISCOVERY_WINDOW_US), Some(LinkEvent::Several { .. })));
    }

    #[test]
    fn a_flood_of_made_up_autopilots_is_counted_not_listed() {
        let mut l = discovered(Policy::default());
        let events = (2..200u32)
            .filter_map(|s| l.on_frame(2_100_000, &plain(6000), &header(s, 1), &hb(false, 0), 2).event)
            .count();
        assert_eq!(events, MAX_REPORTED);
        assert_eq!(l.ignored().other_system, 198);
        assert!(l.others().len() <= MAX_REPORTED);
    }

    #[test]
    fn heartbeat_on_a_fixed_grid() {
        let mut l = Link::default();
        assert!(l.gcs_heartbeat_due(0).is_some());
        assert!(l.gcs_heartbeat_due(999_999).is_none());
        assert!(l.gcs_heartbeat_due(1_000_400).is_some());
        // Next is due at 2 s, not 2.0004 s.
        assert_eq!(l.next_deadline(), 2_000_000);
        // A long stall sends one heartbeat, not a burst.
        assert!(l.gcs_heartbeat_due(5_500_000).is_some());
        assert!(l.gcs_heartbeat_due(5_600_000).is_none());
        assert_eq!(l.next_deadline(), 6_000_000);
        match gcs_heartbeat() {
            MavMessage::HEARTBEAT(h) => {
                assert_eq!((h.mavtype, h.autopilot), (MavType::MAV_TYPE_GCS, MavAutopilot::MAV_AUTOPILOT_INVALID))
            }
            _ => unreachable!(),
        }
    }
}
