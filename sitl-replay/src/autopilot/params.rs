//! The vehicle's parameter set and the parameter protocol's encoding.
//!
//! A handful of PX4 parameters, chosen because the rest of the autopilot reads them (so a
//! ground station that changes one changes the behaviour), plus `SYSID_THISMAV`, which every
//! ground station looks for. Values travel as PX4 sends them: "bytewise" encoding, i.e. an
//! INT32 parameter's bits are put into the float field unchanged (advertised with
//! `MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE` in AUTOPILOT_VERSION).

use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_VALUE_DATA};

/// Seconds without an offboard setpoint after which offboard mode is left for Hold.
pub const COM_OF_LOSS_T: &str = "COM_OF_LOSS_T";
/// Seconds without a ground-station heartbeat after which the data-link failsafe acts.
pub const COM_DL_LOSS_T: &str = "COM_DL_LOSS_T";
/// Data-link-loss action: 0 none, 1 hold, 2 return (flown as hold here: no return path is
/// simulated), 3 land.
pub const NAV_DLL_ACT: &str = "NAV_DLL_ACT";
/// Descent speed in Land mode [m/s].
pub const MPC_LAND_SPEED: &str = "MPC_LAND_SPEED";
/// Largest horizontal speed the vehicle flies towards a position setpoint [m/s].
pub const MPC_XY_VEL_MAX: &str = "MPC_XY_VEL_MAX";
/// Our MAVLink system id (reported; a change takes effect on the next start, as on PX4).
pub const SYSID_THISMAV: &str = "SYSID_THISMAV";

/// One parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: &'static str,
    pub value: f64,
    pub kind: MavParamType,
}

/// The parameter table, in a fixed order (the index of PARAM_VALUE).
#[derive(Debug, Clone)]
pub struct ParamSet {
    params: Vec<Param>,
}

/// Why a PARAM_SET was not applied.
#[derive(Debug, Clone, PartialEq)]
pub enum SetError {
    Unknown(String),
    OutOfRange { name: &'static str, value: f64, min: f64, max: f64 },
}

impl std::fmt::Display for SetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SetError::Unknown(n) => write!(f, "no parameter {n}"),
            SetError::OutOfRange { name, value, min, max } => {
                write!(f, "{name}={value} out of range [{min}, {max}]")
            }
        }
    }
}

impl ParamSet {
    /// The defaults. `COM_OF_LOSS_T` is 0.5 s (PX4's default is 1 s; the issue asks for
    /// 0.5 s) and `COM_DL_LOSS_T` 5 s (PX4: 10 s).
    pub fn new(system_id: u8) -> Self {
        use MavParamType::*;
        let p = |name, value, kind| Param { name, value, kind };
        ParamSet {
            params: vec![
                p(COM_DL_LOSS_T, 5.0, MAV_PARAM_TYPE_INT32),
                p(COM_OF_LOSS_T, 0.5, MAV_PARAM_TYPE_REAL32),
                p(MPC_LAND_SPEED, 0.7, MAV_PARAM_TYPE_REAL32),
                p(MPC_XY_VEL_MAX, 12.0, MAV_PARAM_TYPE_REAL32),
                p(NAV_DLL_ACT, 1.0, MAV_PARAM_TYPE_INT32),
                p(SYSID_THISMAV, system_id as f64, MAV_PARAM_TYPE_INT32),
            ],
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Value of `name` (panics on a name not in the table: callers use the constants above).
    pub fn get(&self, name: &str) -> f64 {
        self.params.iter().find(|p| p.name == name).map(|p| p.value).unwrap_or_else(|| panic!("no parameter {name}"))
    }

    /// Index of `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }

    /// Sets `name` from a received PARAM_SET float (decoded according to the parameter's
    /// own type, whatever type the sender claims, as PX4 does). Returns the index.
    pub fn set_from_wire(&mut self, name: &str, wire: f32) -> Result<usize, SetError> {
        let i = self.index_of(name).ok_or_else(|| SetError::Unknown(name.to_owned()))?;
        let p = &self.params[i];
        let value = decode(wire, p.kind);
        let (min, max) = range(p.name);
        if !(min..=max).contains(&value) || !value.is_finite() {
            return Err(SetError::OutOfRange { name: p.name, value, min, max });
        }
        self.params[i].value = value;
        Ok(i)
    }

    /// PARAM_VALUE for parameter `i`.
    pub fn value_msg(&self, i: usize) -> PARAM_VALUE_DATA {
        let p = &self.params[i];
        PARAM_VALUE_DATA {
            param_value: encode(p.value, p.kind),
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: p.name.into(),
            param_type: p.kind,
        }
    }

    /// All parameters.
    pub fn iter(&self) -> impl Iterator<Item = &Param> {
        self.params.iter()
    }
}

/// Valid range of each parameter (PX4's, where it has one).
fn range(name: &str) -> (f64, f64) {
    match name {
        COM_DL_LOSS_T => (5.0, 300.0),
        COM_OF_LOSS_T => (0.0, 60.0),
        MPC_LAND_SPEED => (0.1, 5.0),
        MPC_XY_VEL_MAX => (0.0, 20.0),
        NAV_DLL_ACT => (0.0, 3.0),
        SYSID_THISMAV => (1.0, 250.0),
        _ => (f64::NEG_INFINITY, f64::INFINITY),
    }
}

/// Bytewise encoding: integers' bits in the float field; floats as they are.
pub fn encode(value: f64, kind: MavParamType) -> f32 {
    use MavParamType::*;
    match kind {
        MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => value as f32,
        MAV_PARAM_TYPE_UINT8 | MAV_PARAM_TYPE_UINT16 | MAV_PARAM_TYPE_UINT32 => f32::from_bits(value as u32),
        _ => f32::from_bits((value as i32) as u32),
    }
}

/// Inverse of [`encode`].
pub fn decode(wire: f32, kind: MavParamType) -> f64 {
    use MavParamType::*;
    match kind {
        MAV_PARAM_TYPE_REAL32 | MAV_PARAM_TYPE_REAL64 => wire as f64,
        MAV_PARAM_TYPE_UINT8 | MAV_PARAM_TYPE_UINT16 | MAV_PARAM_TYPE_UINT32 => wire.to_bits() as f64,
        _ => (wire.to_bits() as i32) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytewise_round_trip_and_ranges() {
        let mut p = ParamSet::new(7);
        let i = p.index_of(SYSID_THISMAV).unwrap();
        let m = p.value_msg(i);
        assert_eq!(decode(m.param_value, m.param_type), 7.0);
        assert_eq!(m.param_value.to_bits(), 7, "INT32 travels bytewise");
        assert_eq!(m.param_id.to_str().unwrap(), "SYSID_THISMAV");
        assert_eq!(m.param_count as usize, p.len());
        p.set_from_wire(NAV_DLL_ACT, encode(3.0, MavParamType::MAV_PARAM_TYPE_INT32)).unwrap();
        assert_eq!(p.get(NAV_DLL_ACT), 3.0);
        p.set_from_wire(COM_OF_LOSS_T, 1.5).unwrap();
        assert_eq!(p.get(COM_OF_LOSS_T), 1.5);
        assert!(matches!(
            p.set_from_wire(NAV_DLL_ACT, encode(9.0, MavParamType::MAV_PARAM_TYPE_INT32)),
            Err(SetError::OutOfRange { .. })
        ));
        assert_eq!(p.set_from_wire("NOPE", 1.0), Err(SetError::Unknown("NOPE".into())));
        assert_eq!(p.get(NAV_DLL_ACT), 3.0, "a rejected set leaves the value");
    }
}
