//! Offboard setpoints, as PX4 takes them: SET_POSITION_TARGET_LOCAL_NED and
//! SET_ATTITUDE_TARGET become [`Setpoint`]s for the simulator's controller, and
//! SET_ACTUATOR_CONTROL_TARGET is a rotor-speed feed-forward on top of a position target:
//! controls 0-3 are the rotors' speeds as a share 0..1 of the top speed `rpm_max` (the
//! simulated Blackbird's 21000 rpm), the normalised throttle MAVLink gives single-direction
//! motors. The vehicle says it takes them with [`CAPABILITY_SET_ACTUATOR_TARGET`] in
//! AUTOPILOT_VERSION (sitl-replay `--no-actuator-target` clears it and ignores them).
//! [`SetpointStream`] keeps the arrival times, which decide whether offboard may be entered
//! (the stream must run above 2 Hz) and when it counts as lost, and give the summary's rate
//! and jitter statistics.

use blackbird::quadrotor::{AttitudeTarget, PositionTarget, Setpoint};
use mavlink::dialects::ardupilotmega::{
    AttitudeTargetTypemask, MavFrame, PositionTargetTypemask, SET_ATTITUDE_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[cfg(doc)]
use laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET;

/// The stream must run faster than this for offboard to be entered [Hz] (PX4).
pub const MIN_RATE_HZ: f64 = 2.0;
/// The window over which the entry rate is measured [µs].
pub const RATE_WINDOW_US: u64 = 1_000_000;

/// Why a setpoint message was not taken.
#[derive(Debug, Clone, PartialEq)]
pub enum Rejected {
    Frame(MavFrame),
    Mask(String),
}

impl std::fmt::Display for Rejected {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejected::Frame(fr) => write!(f, "frame {fr:?} not supported; use MAV_FRAME_LOCAL_NED"),
            Rejected::Mask(m) => write!(f, "{m}"),
        }
    }
}

/// A SET_POSITION_TARGET_LOCAL_NED as a position target. Position, velocity and
/// acceleration are each taken only when all three axes are given; a partial mask (such as
/// "xy velocity + z position") is rejected, so the ground station learns it, rather than
/// flown differently from what it meant.
pub fn position_target(m: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Result<PositionTarget, Rejected> {
    if !matches!(m.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED) {
        return Err(Rejected::Frame(m.coordinate_frame));
    }
    use PositionTargetTypemask as T;
    let mask = m.type_mask;
    let group = |bits: [T; 3], v: [f32; 3], what: &str| -> Result<Option<Vector3<f64>>, Rejected> {
        let ignored = bits.iter().filter(|b| mask.contains(**b)).count();
        match ignored {
            0 if v.iter().all(|c| c.is_finite()) => Ok(Some(Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64))),
            3 => Ok(None),
            0 => Err(Rejected::Mask(format!("{what} is not finite"))),
            _ => Err(Rejected::Mask(format!("{what} must be given for all of x, y, z or none"))),
        }
    };
    if mask.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET) {
        return Err(Rejected::Mask("force setpoints are not supported; send accelerations".into()));
    }
    let position = group(
        [
            T::POSITION_TARGET_TYPEMASK_X_IGNORE,
            T::POSITION_TARGET_TYPEMASK_Y_IGNORE,
            T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        ],
        [m.x, m.y, m.z],
        "position",
    )?;
    let velocity = group(
        [
            T::POSITION_TARGET_TYPEMASK_VX_IGNORE,
            T::POSITION_TARGET_TYPEMASK_VY_IGNORE,
            T::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        ],
        [m.vx, m.vy, m.vz],
        "velocity",
    )?;
    let acceleration = group(
        [
            T::POSITION_TARGET_TYPEMASK_AX_IGNORE,
            T::POSITION_TARGET_TYPEMASK_AY_IGNORE,
            T::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
        ],
        [m.afx, m.afy, m.afz],
        "acceleration",
    )?;
    if position.is_none() && velocity.is_none() && acceleration.is_none() {
        return Err(Rejected::Mask("the type mask ignores position, velocity and acceleration".into()));
    }
    let yaw = (!mask.contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE) && m.yaw.is_finite()).then_some(m.yaw as f64);
    let yaw_rate = (!mask.contains(T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE) && m.yaw_rate.is_finite())
        .then_some(m.yaw_rate as f64);
    Ok(PositionTarget { position, velocity, acceleration, yaw, yaw_rate, rotor_ff: None })
}

/// A SET_ATTITUDE_TARGET as an attitude target. With the attitude ignored the body rates are
/// flown about `current` (the vehicle's attitude now), which integrates them at the rate
/// the stream arrives.
pub fn attitude_target(m: &SET_ATTITUDE_TARGET_DATA, current: UnitQuaternion<f64>) -> Result<AttitudeTarget, Rejected> {
    use AttitudeTargetTypemask as T;
    let mask = m.type_mask;
    if mask.contains(T::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET) {
        return Err(Rejected::Mask("3-D body thrust is not supported; send the collective thrust".into()));
    }
    if mask.contains(T::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE) {
        return Err(Rejected::Mask("an attitude target needs a thrust".into()));
    }
    let attitude = if mask.contains(T::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
        current
    } else {
        let q = Quaternion::new(m.q[0] as f64, m.q[1] as f64, m.q[2] as f64, m.q[3] as f64);
        if !(q.norm() > 0.5 && q.coords.iter().all(|c| c.is_finite())) {
            return Err(Rejected::Mask("the attitude quaternion is not a rotation".into()));
        }
        UnitQuaternion::from_quaternion(q)
    };
    let rate = |bit: T, v: f32| if mask.contains(bit) { 0.0 } else { v as f64 };
    let rates = Vector3::new(
        rate(T::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, m.body_roll_rate),
        rate(T::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE, m.body_pitch_rate),
        rate(T::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, m.body_yaw_rate),
    );
    if !(m.thrust.is_finite() && (0.0..=1.0).contains(&m.thrust)) {
        return Err(Rejected::Mask(format!("thrust {} is outside 0..1", m.thrust)));
    }
    Ok(AttitudeTarget { attitude, body_rates: Some(rates), thrust: m.thrust as f64 })
}

/// SET_ACTUATOR_CONTROL_TARGET controls 0-3 (rotors 1 FL, 2 FR, 3 RR, 4 RL, each 0..1 of
/// `rpm_max`) as a rotor-speed feed-forward [rpm].
pub fn rotor_feed_forward(controls: &[f32; 8], rpm_max: f64) -> Result<Vector4<f64>, Rejected> {
    if controls[..4].iter().any(|c| !(c.is_finite() && (0.0..=1.0).contains(c))) {
        return Err(Rejected::Mask("rotor controls must be in 0..1 of the top rotor speed".into()));
    }
    Ok(Vector4::from_fn(|i, _| controls[i] as f64 * rpm_max))
}

/// The last offboard setpoint and when it came.
#[derive(Debug, Clone)]
pub struct Latest {
    pub t_us: u64,
    pub setpoint: Setpoint,
}

/// Arrival times and counts of setpoint messages.
#[derive(Debug, Default)]
pub struct SetpointStream {
    /// Arrival times of accepted position/attitude setpoints [µs].
    arrivals: Vec<u64>,
    by_type: BTreeMap<String, u64>,
    rejected: u64,
    latest: Option<Latest>,
    rotor_ff: Option<(u64, Vector4<f64>)>,
}

/// Rate and jitter of the setpoint stream, for the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SetpointStats {
    /// Accepted setpoints by message name (SET_ACTUATOR_CONTROL_TARGET included).
    pub by_type: BTreeMap<String, u64>,
    /// Position/attitude setpoints accepted.
    pub count: u64,
    /// Setpoint messages refused (frame, mask, values).
    pub rejected: u64,
    /// Mean rate over the span from the first to the last setpoint [Hz].
    pub rate_hz: f64,
    /// Inter-arrival times [ms].
    pub interval_mean_ms: f64,
    pub interval_std_ms: f64,
    pub interval_p50_ms: f64,
    pub interval_p95_ms: f64,
    pub interval_max_ms: f64,
    /// First and last arrival [s since start].
    pub first_s: f64,
    pub last_s: f64,
}

impl SetpointStream {
    /// Records an accepted position or attitude setpoint.
    pub fn push(&mut self, now_us: u64, name: &str, setpoint: Setpoint) {
        self.arrivals.push(now_us);
        *self.by_type.entry(name.to_owned()).or_default() += 1;
        self.latest = Some(Latest { t_us: now_us, setpoint });
    }

    /// Records a rotor-speed feed-forward.
    pub fn push_rotor_ff(&mut self, now_us: u64, rpm: Vector4<f64>) {
        *self.by_type.entry("SET_ACTUATOR_CONTROL_TARGET".into()).or_default() += 1;
        self.rotor_ff = Some((now_us, rpm));
    }

    /// Counts a refused setpoint message.
    pub fn reject(&mut self) {
        self.rejected += 1;
    }

    /// Setpoints received in the [`RATE_WINDOW_US`] up to `now_us`, as a rate [Hz].
    pub fn recent_rate_hz(&self, now_us: u64) -> f64 {
        let from = now_us.saturating_sub(RATE_WINDOW_US);
        let n = self.arrivals.iter().rev().take_while(|&&t| t > from).count();
        n as f64 / (RATE_WINDOW_US as f64 * 1e-6)
    }

    /// Microseconds since the last setpoint (None: there never was one).
    pub fn age_us(&self, now_us: u64) -> Option<u64> {
        self.latest.as_ref().map(|l| now_us.saturating_sub(l.t_us))
    }

    /// The last setpoint, with the rotor feed-forward attached when the setpoint is a position
    /// target, the feed-forward is at most `max_age_us` old and it came with that target (a
    /// ground station sends it right after its position target, so it arrived no earlier):
    /// a stream that goes on with positions only (a hold after the plan) drops it.
    pub fn current(&self, now_us: u64, max_age_us: u64) -> Option<Setpoint> {
        let latest = self.latest.as_ref()?;
        let mut sp = latest.setpoint.clone();
        if let (Setpoint::Position(p), Some((t, ff))) = (&mut sp, self.rotor_ff) {
            if now_us.saturating_sub(t) <= max_age_us && t >= latest.t_us {
                p.rotor_ff = Some(ff);
            }
        }
        Some(sp)
    }

    /// Statistics over everything received; times relative to `t0_us`.
    pub fn stats(&self, t0_us: u64) -> SetpointStats {
        let mut s = SetpointStats {
            by_type: self.by_type.clone(),
            count: self.arrivals.len() as u64,
            rejected: self.rejected,
            ..Default::default()
        };
        let (Some(&first), Some(&last)) = (self.arrivals.first(), self.arrivals.last()) else { return s };
        s.first_s = first.saturating_sub(t0_us) as f64 * 1e-6;
        s.last_s = last.saturating_sub(t0_us) as f64 * 1e-6;
        let mut d: Vec<f64> = self.arrivals.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-3).collect();
        if d.is_empty() {
            return s;
        }
        s.rate_hz = d.len() as f64 / ((last - first) as f64 * 1e-6).max(1e-9);
        let n = d.len() as f64;
        s.interval_mean_ms = d.iter().sum::<f64>() / n;
        s.interval_std_ms = (d.iter().map(|x| (x - s.interval_mean_ms).powi(2)).sum::<f64>() / n).sqrt();
        d.sort_by(f64::total_cmp);
        let q = |p: f64| d[((p * (n - 1.0)).round() as usize).min(d.len() - 1)];
        s.interval_p50_ms = q(0.5);
        s.interval_p95_ms = q(0.95);
        s.interval_max_ms = *d.last().expect("non-empty");
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_map_to_targets() {
        use PositionTargetTypemask as T;
        let vel_accel = T::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        let m = SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 1.0,
            y: 2.0,
            z: -3.0,
            yaw: 0.5,
            type_mask: vel_accel,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        };
        let t = position_target(&m).unwrap();
        assert_eq!(t.position, Some(Vector3::new(1.0, 2.0, -3.0)));
        assert_eq!((t.velocity, t.yaw, t.yaw_rate), (None, Some(0.5), None));
        let partial = SET_POSITION_TARGET_LOCAL_NED_DATA {
            type_mask: vel_accel | T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
            ..m.clone()
        };
        assert!(position_target(&partial).is_err());
        let body = SET_POSITION_TARGET_LOCAL_NED_DATA { coordinate_frame: MavFrame::MAV_FRAME_BODY_FRD, ..m };
        assert!(matches!(position_target(&body), Err(Rejected::Frame(_))));

        let a = SET_ATTITUDE_TARGET_DATA {
            q: [1.0, 0.0, 0.0, 0.0],
            thrust: 0.3,
            type_mask: AttitudeTargetTypemask::empty(),
            ..Default::default()
        };
        let t = attitude_target(&a, UnitQuaternion::identity()).unwrap();
        assert_eq!(t.thrust as f32, 0.3);
        assert!(attitude_target(&SET_ATTITUDE_TARGET_DATA { thrust: 1.5, ..a }, UnitQuaternion::identity()).is_err());
        assert!(rotor_feed_forward(&[0.5, 0.5, 0.5, 2.0, 0.0, 0.0, 0.0, 0.0], 20_000.0).is_err());
        assert_eq!(rotor_feed_forward(&[0.5; 8], 20_000.0).unwrap(), Vector4::repeat(10_000.0));
    }

    #[test]
    fn rotor_feed_forward_goes_with_its_position_target() {
        let sp = Setpoint::Position(PositionTarget::hold(Vector3::zeros(), 0.0));
        let ff = |s: &SetpointStream, now| match s.current(now, 500_000) {
            Some(Setpoint::Position(p)) => p.rotor_ff,
            o => panic!("{o:?}"),
        };
        let mut s = SetpointStream::default();
        s.push(0, "SET_POSITION_TARGET_LOCAL_NED", sp.clone());
        s.push_rotor_ff(100, Vector4::repeat(10_000.0));
        assert_eq!(ff(&s, 1_000), Some(Vector4::repeat(10_000.0)));
        assert_eq!(ff(&s, 600_200), None, "too old");
        // The next position target without one: positions only from here.
        s.push(20_000, "SET_POSITION_TARGET_LOCAL_NED", sp);
        assert_eq!(ff(&s, 20_100), None);
    }

    #[test]
    fn rate_window_and_stats() {
        let mut s = SetpointStream::default();
        let sp = Setpoint::motors_off();
        for i in 0..30u64 {
            s.push(1_000_000 + i * 50_000, "SET_POSITION_TARGET_LOCAL_NED", sp.clone());
        }
        let last = 1_000_000 + 29 * 50_000;
        assert!((s.recent_rate_hz(last) - 20.0).abs() < 1e-9);
        assert_eq!(s.recent_rate_hz(last + 2_000_000), 0.0);
        assert_eq!(s.age_us(last + 10), Some(10));
        let st = s.stats(0);
        assert!(
            (st.rate_hz - 20.0).abs() < 1e-6 && (st.interval_mean_ms - 50.0).abs() < 1e-9 && st.interval_std_ms < 1e-9
        );
        assert_eq!(st.count, 30);
    }
}
