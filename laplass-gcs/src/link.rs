//! The link to the vehicle as a pure state machine: our 1 Hz heartbeat, discovery of the
//! vehicle from its heartbeat, link loss after [`LOSS_TIMEOUT_US`] without one, and recovery.
//!
//! Times are microseconds on the caller's monotonic clock; nothing here reads a clock or
//! touches a socket, so the timing rules are tested directly.

use laplass_protocol::messages::gcs_heartbeat;
use laplass_protocol::Mode;
use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};
use mavlink::MavHeader;
use serde::Serialize;

/// Ground stations use system id 255 by convention; 190 is MAV_COMP_ID_MISSIONPLANNER, the
/// component id QGroundControl and MAVProxy use for their own messages.
pub const GCS_SYSTEM_ID: u8 = 255;
pub const GCS_COMPONENT_ID: u8 = 190;
/// Our heartbeat period (MAVLink heartbeat protocol: 1 Hz).
pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;
/// Silence after which the vehicle counts as lost (what QGroundControl and MAVProxy use).
pub const LOSS_TIMEOUT_US: u64 = 3_000_000;

/// The vehicle we talk to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleId {
    pub system_id: u8,
    pub component_id: u8,
    pub autopilot: String,
    pub mavtype: String,
    /// MAVLink version of its heartbeat frames (1 or 2).
    pub mavlink_version: u8,
}

/// What the vehicle's last heartbeat said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleStatus {
    pub armed: bool,
    pub custom_mode: u32,
    pub system_status: MavState,
}

impl VehicleStatus {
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
    Discovered { t_s: f64, vehicle: VehicleId },
    Lost { t_s: f64, silent_s: f64 },
    Regained { t_s: f64, after_s: f64, state: String },
}

/// See the module documentation.
#[derive(Debug)]
pub struct Link {
    vehicle: Option<VehicleId>,
    status: Option<VehicleStatus>,
    last_heartbeat_us: u64,
    lost_since_us: Option<u64>,
    next_heartbeat_us: u64,
    heartbeats_seen: u64,
    events: Vec<LinkEvent>,
}

fn secs(us: u64) -> f64 {
    us as f64 * 1e-6
}

impl Default for Link {
    fn default() -> Self {
        Self::new()
    }
}

impl Link {
    pub fn new() -> Self {
        Link {
            vehicle: None,
            status: None,
            last_heartbeat_us: 0,
            lost_since_us: None,
            next_heartbeat_us: 0,
            heartbeats_seen: 0,
            events: Vec::new(),
        }
    }

    pub fn vehicle(&self) -> Option<&VehicleId> {
        self.vehicle.as_ref()
    }

    pub fn status(&self) -> Option<VehicleStatus> {
        self.status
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

    /// Whether a message comes from the vehicle (once one is known).
    pub fn is_from_vehicle(&self, header: &MavHeader) -> bool {
        self.vehicle.as_ref().is_some_and(|v| v.system_id == header.system_id as u8)
    }

    /// A heartbeat arrived. Heartbeats of other ground stations, onboard computers without an
    /// autopilot and, after discovery, of other systems are ignored: the first autopilot
    /// heard is the vehicle.
    pub fn on_heartbeat(
        &mut self,
        now_us: u64,
        header: &MavHeader,
        hb: &HEARTBEAT_DATA,
        mavlink_version: u8,
    ) -> Option<LinkEvent> {
        if hb.mavtype == MavType::MAV_TYPE_GCS || hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
            return None;
        }
        let sys = header.system_id as u8;
        let event = match &self.vehicle {
            None => {
                let v = VehicleId {
                    system_id: sys,
                    component_id: header.component_id,
                    autopilot: format!("{:?}", hb.autopilot),
                    mavtype: format!("{:?}", hb.mavtype),
                    mavlink_version,
                };
                self.vehicle = Some(v.clone());
                Some(LinkEvent::Discovered { t_s: secs(now_us), vehicle: v })
            }
            Some(v) if v.system_id != sys || v.component_id != header.component_id => return None,
            Some(_) => None,
        };
        self.status = Some(VehicleStatus {
            armed: hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode: hb.custom_mode,
            system_status: hb.system_status,
        });
        self.last_heartbeat_us = now_us;
        self.heartbeats_seen += 1;
        let event = match (event, self.lost_since_us.take()) {
            (Some(e), _) => Some(e),
            (None, Some(since)) => Some(LinkEvent::Regained {
                t_s: secs(now_us),
                after_s: secs(now_us - since),
                state: self.status.map(|s| s.describe()).unwrap_or_default(),
            }),
            (None, None) => None,
        };
        if let Some(e) = &event {
            self.events.push(e.clone());
        }
        event
    }

    /// The time-driven part: declares the loss when the vehicle has been silent too long.
    pub fn tick(&mut self, now_us: u64) -> Option<LinkEvent> {
        if self.vehicle.is_none() || self.lost_since_us.is_some() {
            return None;
        }
        let silent = now_us.saturating_sub(self.last_heartbeat_us);
        if silent <= LOSS_TIMEOUT_US {
            return None;
        }
        self.lost_since_us = Some(now_us);
        let e = LinkEvent::Lost { t_s: secs(now_us), silent_s: secs(silent) };
        self.events.push(e.clone());
        Some(e)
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
        let loss = match (&self.vehicle, self.lost_since_us) {
            (Some(_), None) => self.last_heartbeat_us + LOSS_TIMEOUT_US + 1,
            _ => u64::MAX,
        };
        loss.min(self.next_heartbeat_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const VEHICLE: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

    fn hb(armed: bool, custom_mode: u32) -> HEARTBEAT_DATA {
        HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: if armed { MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED } else { MavModeFlag::empty() },
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }
    }

    #[test]
    fn discovery_loss_after_three_seconds_and_recovery() {
        let mut l = Link::new();
        assert!(!l.is_up());
        // Another ground station is not a vehicle.
        let other_gcs = HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..hb(false, 0)
        };
        assert_eq!(l.on_heartbeat(0, &MavHeader { system_id: 254, ..VEHICLE }, &other_gcs, 2), None);
        let e = l.on_heartbeat(100, &VEHICLE, &hb(true, Mode::Hold.custom_mode()), 1);
        assert!(matches!(
            e,
            Some(LinkEvent::Discovered { vehicle: VehicleId { system_id: 1, mavlink_version: 1, .. }, .. })
        ));
        assert_eq!(l.status().unwrap().describe(), "ARMED HOLD");
        // A second autopilot does not replace the first.
        assert_eq!(l.on_heartbeat(200, &MavHeader { system_id: 2, ..VEHICLE }, &hb(false, 0), 2), None);
        assert_eq!(l.vehicle().unwrap().system_id, 1);
        // Exactly 3 s of silence is not yet a loss; a microsecond more is.
        assert_eq!(l.tick(100 + LOSS_TIMEOUT_US), None);
        assert_eq!(l.next_deadline(), 0, "our first heartbeat is due at once");
        let lost = l.tick(101 + LOSS_TIMEOUT_US);
        assert!(matches!(lost, Some(LinkEvent::Lost { silent_s, .. }) if (silent_s - 3.000001).abs() < 1e-9));
        assert!(l.is_lost() && l.tick(10_000_000).is_none(), "declared once");
        let back = l.on_heartbeat(8_000_000, &VEHICLE, &hb(true, Mode::Offboard.custom_mode()), 2);
        assert!(matches!(back, Some(LinkEvent::Regained { ref state, .. }) if state == "ARMED OFFBOARD"), "{back:?}");
        assert!(l.is_up());
        assert_eq!(l.events().len(), 3);
    }

    #[test]
    fn heartbeat_on_a_fixed_grid() {
        let mut l = Link::new();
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
