//! PX4 flight modes as they travel in HEARTBEAT's `custom_mode` and in DO_SET_MODE.

use serde::{Deserialize, Serialize};

/// PX4 main modes (bits 16-23 of `custom_mode`) and AUTO sub-modes (bits 24-31).
pub mod px4 {
    pub const MAIN_POSCTL: u8 = 3;
    pub const MAIN_AUTO: u8 = 4;
    pub const MAIN_OFFBOARD: u8 = 6;
    pub const SUB_AUTO_LOITER: u8 = 3;
    pub const SUB_AUTO_LAND: u8 = 6;
}

/// The PX4 flight modes that the ground station commands and the fake vehicle flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// AUTO.LOITER: hold the position where the mode was entered.
    Hold,
    /// POSCTL: without sticks, the same as hold.
    Position,
    /// OFFBOARD: fly the received setpoints.
    Offboard,
    /// AUTO.LAND: descend at `MPC_LAND_SPEED`, disarm on touchdown.
    Land,
}

impl Mode {
    /// PX4 `custom_mode` for HEARTBEAT.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = match self {
            Mode::Hold => (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER),
            Mode::Position => (px4::MAIN_POSCTL, 0),
            Mode::Offboard => (px4::MAIN_OFFBOARD, 0),
            Mode::Land => (px4::MAIN_AUTO, px4::SUB_AUTO_LAND),
        };
        ((main as u32) << 16) | ((sub as u32) << 24)
    }

    /// The mode of a PX4 main/sub mode pair, if flown here.
    pub fn from_px4(main: u8, sub: u8) -> Option<Mode> {
        match (main, sub) {
            (px4::MAIN_POSCTL, _) => Some(Mode::Position),
            (px4::MAIN_OFFBOARD, _) => Some(Mode::Offboard),
            (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER) => Some(Mode::Hold),
            (px4::MAIN_AUTO, px4::SUB_AUTO_LAND) => Some(Mode::Land),
            _ => None,
        }
    }

    /// The name PX4 ground stations show.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Hold => "HOLD",
            Mode::Position => "POSITION",
            Mode::Offboard => "OFFBOARD",
            Mode::Land => "LAND",
        }
    }
}
