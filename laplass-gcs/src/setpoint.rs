//! Setpoints: the planned states as a smooth reference ([`Reference`]: position, velocity
//! and acceleration at any time), the planned rotor speeds ([`RotorSchedule`]), the stream
//! schedule ([`Schedule`]: a fixed grid on the monotonic clock) and the stream itself
//! ([`Stream`]: what goes out at each tick), encoded as SET_POSITION_TARGET_LOCAL_NED and,
//! where the vehicle takes them, SET_ACTUATOR_CONTROL_TARGET. Pure: times in, messages out.

use blackbird::RotorSpeeds;
pub use laplass::reference::{RefState, Reference, StopAlong};
use mavlink::dialects::ardupilotmega::{
    MavFrame, MavMessage, PositionTargetTypemask, SET_ACTUATOR_CONTROL_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use serde::Serialize;

/// SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration, and the heading
/// and its rate where `heading` gives them (else yaw is left to the vehicle: a 2-D plan says
/// nothing about heading).
pub fn position_target(time_boot_ms: u32, r: &RefState, heading: Option<(f64, f64)>, target: (u8, u8)) -> MavMessage {
    let f = |x: f64| x as f32;
    let (yaw, yaw_rate, type_mask) = match heading {
        // MAVLink's yaw is in -pi..pi.
        Some((y, rate)) => (blackbird::frames::wrap_pi(y), rate, PositionTargetTypemask::empty()),
        None => (
            0.0,
            0.0,
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        ),
    };
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: f(r.p[0]),
        y: f(r.p[1]),
        z: f(r.p[2]),
        vx: f(r.v[0]),
        vy: f(r.v[1]),
        vz: f(r.v[2]),
        afx: f(r.a[0]),
        afy: f(r.a[1]),
        afz: f(r.a[2]),
        yaw: yaw as f32,
        yaw_rate: yaw_rate as f32,
        type_mask,
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// Planned rotor speeds every `dt` [rpm], one row per plan knot, in the vehicle's rotor order
/// (the order of its ESC_STATUS; sitl-replay's is 1 front-left, 2 front-right, 3 rear-right,
/// 4 rear-left). Linear between knots, the last row past the end.
#[derive(Debug, Clone, PartialEq)]
pub struct RotorSchedule {
    rpm: Vec<RotorSpeeds>,
    dt: f64,
}

impl RotorSchedule {
    /// The rotor speeds of a plan with `knots` positions every `dt`; they must match the
    /// knots one for one and be finite and non-negative.
    pub fn new(rpm: Vec<RotorSpeeds>, dt: f64, knots: usize) -> Result<Self, String> {
        if rpm.len() != knots {
            return Err(format!(
                "the plan has {} rotor-speed rows for {knots} positions; a planner must give one per step",
                rpm.len()
            ));
        }
        if let Some(k) = rpm.iter().position(|r| r.iter().any(|x| !(x.is_finite() && *x >= 0.0))) {
            return Err(format!(
                "the plan's rotor speeds at step {k} are {:?}: not finite and non-negative rpm",
                rpm[k]
            ));
        }
        assert!(dt > 0.0, "a schedule needs a positive step");
        Ok(RotorSchedule { rpm, dt })
    }

    /// The rotor speeds `t` seconds after the start [rpm].
    pub fn at(&self, t: f64) -> RotorSpeeds {
        let (k, s) = between(self.rpm.len(), self.dt, t);
        let next = self.rpm[(k + 1).min(self.rpm.len() - 1)];
        RotorSpeeds(std::array::from_fn(|i| (1.0 - s) * self.rpm[k][i] + s * next[i]))
    }
}

/// Where `t` [s] falls among `n` rows `dt` apart: row `k` and the share `s` of the way to
/// the next, clamped to the rows (the last past the end).
fn between(n: usize, dt: f64, t: f64) -> (usize, f64) {
    let x = (t.max(0.0) / dt).min(n.saturating_sub(1) as f64);
    let k = (x.floor() as usize).min(n.saturating_sub(2));
    (k, if n == 1 { 0.0 } else { x - k as f64 })
}

/// Headings [rad] every `dt` (an identification program's yaw turns), linear between knots,
/// the yaw rate their slope, the last heading past the end with no rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Heading {
    yaw: Vec<f64>,
    dt: f64,
}

impl Heading {
    pub fn new(yaw: Vec<f64>, dt: f64) -> Result<Self, String> {
        if yaw.is_empty() || yaw.iter().any(|y| !y.is_finite()) {
            return Err("a heading schedule needs finite headings".into());
        }
        assert!(dt > 0.0, "a schedule needs a positive step");
        Ok(Heading { yaw, dt })
    }

    /// Heading and yaw rate `t` seconds after the start [rad, rad/s].
    pub fn at(&self, t: f64) -> (f64, f64) {
        let n = self.yaw.len();
        let (k, s) = between(n, self.dt, t);
        if n == 1 || t >= (n - 1) as f64 * self.dt {
            return (self.yaw[n - 1], 0.0);
        }
        let (a, b) = (self.yaw[k], self.yaw[k + 1]);
        (a + s * (b - a), (b - a) / self.dt)
    }
}

/// SET_ACTUATOR_CONTROL_TARGET (group 0) with the rotor speeds as controls 0-3, each
/// `rpm / rpm_max` clamped to 0..1: the normalised throttle of a single-direction motor in
/// MAVLink, and what sitl-replay reads as a rotor-speed feed-forward
/// (`sitl_replay::autopilot::offboard::rotor_feed_forward`). Controls 4-7 are 0.
pub fn actuator_target(time_usec: u64, rpm: &RotorSpeeds, rpm_max: f64, target: (u8, u8)) -> MavMessage {
    let mut controls = [0.0f32; 8];
    for (c, r) in controls.iter_mut().zip(rpm.iter()) {
        *c = (r / rpm_max).clamp(0.0, 1.0) as f32;
    }
    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        time_usec,
        group_mlx: 0,
        target_system: target.0,
        target_component: target.1,
        controls,
    })
}

/// Whether the planned rotor speeds can go out, and at what scale: the vehicle must say it
/// takes SET_ACTUATOR_CONTROL_TARGET (the capability bit
/// [`laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET`] of its
/// AUTOPILOT_VERSION), and the top rotor speed that control 1.0 means must be given
/// (`--rotor-rpm-max`), since MAVLink has no standard parameter for it. Err says why not
/// and what to do.
pub fn actuator_scale(capabilities: Option<u64>, rpm_max: Option<f64>) -> Result<f64, String> {
    let bit = laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET.bits();
    match (capabilities, rpm_max) {
        (None, _) => Err("the vehicle sent no AUTOPILOT_VERSION, so it is not known to take SET_ACTUATOR_CONTROL_TARGET; only positions are streamed".into()),
        (Some(c), _) if c & bit == 0 => Err("the vehicle's AUTOPILOT_VERSION does not have the SET_ACTUATOR_TARGET capability; only positions are streamed".into()),
        (Some(_), None) => Err("the vehicle takes SET_ACTUATOR_CONTROL_TARGET but its top rotor speed is not known; pass --rotor-rpm-max RPM (the speed that control 1.0 means) to send them".into()),
        (Some(_), Some(m)) if !(m > 0.0 && m.is_finite()) => Err(format!("--rotor-rpm-max {m} is not a positive speed")),
        (Some(_), Some(m)) => Ok(m),
    }
}

/// What the stream sends.
#[derive(Debug, Clone)]
pub enum Source {
    /// Hold this position (no rotor speeds: the vehicle's own controller knows how to hover).
    Hold([f64; 3]),
    /// Fly a plan that started at `start_us`, with its rotor speeds and headings when it has
    /// them.
    Plan { reference: Reference, rotors: Option<RotorSchedule>, heading: Option<Heading>, start_us: u64 },
    /// Stop along a plan that started at `start_us` ([`crate::stopping`]): positions only, the
    /// plan's rotor speeds do not fit its slowed timing.
    Stop { reference: Reference, stop: StopAlong, start_us: u64 },
}

/// The setpoint stream: on each tick of its [`Schedule`], the position target of its
/// [`Source`] and, when the source has rotor speeds and actuator targets are enabled (the
/// vehicle accepts them, and the scale is known), a SET_ACTUATOR_CONTROL_TARGET at the same
/// instant, so the vehicle pairs each feed-forward with the setpoint it belongs to.
#[derive(Debug, Clone)]
pub struct Stream {
    schedule: Schedule,
    source: Source,
    /// `rpm_max` of SET_ACTUATOR_CONTROL_TARGET (None: actuator targets are not sent).
    actuator_rpm_max: Option<f64>,
    /// Send time of the first setpoint after the last source change, for latency figures.
    first_sent_us: Option<u64>,
    position_sent: Vec<u64>,
    actuator_sent: usize,
}

impl Stream {
    /// A stream at `rate_hz` from `now_us`; `actuator_rpm_max` enables actuator targets.
    pub fn new(now_us: u64, rate_hz: f64, source: Source, actuator_rpm_max: Option<f64>) -> Self {
        if let Some(m) = actuator_rpm_max {
            assert!(m > 0.0 && m.is_finite(), "the top rotor speed must be positive");
        }
        Stream {
            schedule: Schedule::new(now_us, rate_hz),
            source,
            actuator_rpm_max,
            first_sent_us: None,
            position_sent: Vec::new(),
            actuator_sent: 0,
        }
    }

    /// Switches to `source`. A hold keeps the grid (the vehicle sees one steady stream); a new
    /// plan goes out at once (the state it started from is already a planning time old).
    pub fn set_source(&mut self, now_us: u64, source: Source) {
        if matches!(source, Source::Plan { .. }) {
            self.schedule.restart(now_us);
        }
        self.source = source;
        self.first_sent_us = None;
    }

    /// Switches to a plan that continues the one flown (a receding-horizon splice): the grid
    /// goes on, so the vehicle sees one steady stream.
    pub fn continue_with(&mut self, source: Source) {
        debug_assert!(matches!(source, Source::Plan { .. }), "a splice continues a plan");
        self.source = source;
    }

    pub fn next_due_us(&self) -> u64 {
        self.schedule.next_due_us()
    }

    pub fn first_sent_us(&self) -> Option<u64> {
        self.first_sent_us
    }

    /// Whether SET_ACTUATOR_CONTROL_TARGET goes out with plans that have rotor speeds.
    pub fn actuator_enabled(&self) -> bool {
        self.actuator_rpm_max.is_some()
    }

    /// The messages due at `now_us`: none, a position target, or a position target and an
    /// actuator target.
    pub fn tick(&mut self, now_us: u64, target: (u8, u8)) -> Vec<MavMessage> {
        if !self.schedule.due(now_us) {
            return Vec::new();
        }
        let (r, rpm, heading) = match &self.source {
            Source::Hold(p) => (RefState { p: *p, v: [0.0; 3], a: [0.0; 3] }, None, None),
            Source::Plan { reference, rotors, heading, start_us } => {
                let t = now_us.saturating_sub(*start_us) as f64 * 1e-6;
                (reference.at(t), rotors.as_ref().map(|s| s.at(t)), heading.as_ref().map(|h| h.at(t)))
            }
            Source::Stop { reference, stop, start_us } => {
                (stop.at(reference, now_us.saturating_sub(*start_us) as f64 * 1e-6), None, None)
            }
        };
        self.first_sent_us.get_or_insert(now_us);
        self.position_sent.push(now_us);
        let mut out = vec![position_target((now_us / 1000) as u32, &r, heading, target)];
        if let (Some(rpm), Some(max)) = (rpm, self.actuator_rpm_max) {
            self.actuator_sent += 1;
            out.push(actuator_target(now_us, &rpm, max, target));
        }
        out
    }

    /// Send times of the position targets so far [µs].
    pub fn position_sent(&self) -> &[u64] {
        &self.position_sent
    }

    /// Actuator targets sent so far.
    pub fn actuator_sent(&self) -> usize {
        self.actuator_sent
    }
}

/// The stream's send times: tick `k` is due at `start + k · period`. A late wake-up sends
/// once and skips the ticks it missed, so the stream never bursts.
#[derive(Debug, Clone)]
pub struct Schedule {
    start_us: u64,
    period_us: u64,
    next_k: u64,
    sent: Vec<u64>,
}

impl Schedule {
    pub fn new(start_us: u64, rate_hz: f64) -> Self {
        assert!(rate_hz > 0.0);
        Schedule { start_us, period_us: (1e6 / rate_hz).round() as u64, next_k: 0, sent: Vec::new() }
    }

    pub fn next_due_us(&self) -> u64 {
        self.start_us + self.next_k * self.period_us
    }

    /// True when a setpoint is due at `now_us` (and records it as sent).
    pub fn due(&mut self, now_us: u64) -> bool {
        if now_us < self.next_due_us() {
            return false;
        }
        self.next_k = (now_us - self.start_us) / self.period_us + 1;
        self.sent.push(now_us);
        true
    }

    /// Moves the grid so a tick is due at `now_us` and every period after it. For a new plan:
    /// its first setpoint goes out at once instead of up to a period later, at the cost of
    /// one short interval at the vehicle.
    pub fn restart(&mut self, now_us: u64) {
        self.start_us = now_us;
        self.next_k = 0;
    }

    /// Rate and jitter of the send times so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats::from_times(&self.sent, self.period_us)
    }
}

/// Rate and timing of a stream, from its send (or arrival) times.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StreamStats {
    pub count: usize,
    pub rate_hz: f64,
    pub period_ms: f64,
    /// Standard deviation of the intervals [ms].
    pub jitter_std_ms: f64,
    /// Largest |interval − period| [ms].
    pub jitter_max_ms: f64,
}

impl StreamStats {
    pub fn from_times(t_us: &[u64], period_us: u64) -> Self {
        let d: Vec<f64> = t_us.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-3).collect();
        let mut s = StreamStats { count: t_us.len(), period_ms: period_us as f64 * 1e-3, ..Default::default() };
        if d.is_empty() {
            return s;
        }
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        s.rate_hz = 1e3 / mean;
        s.jitter_std_ms = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        s.jitter_max_ms = d.iter().map(|x| (x - s.period_ms).abs()).fold(0.0, f64::max);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_keeps_its_grid_and_skips_missed_ticks() {
        let mut s = Schedule::new(1_000, 50.0);
        assert!(s.due(1_000));
        assert!(!s.due(20_999));
        assert!(s.due(21_500));
        assert_eq!(s.next_due_us(), 41_000, "late by 0.5 ms, next still on the grid");
        // A 70 ms stall: one send, then back on the grid.
        assert!(s.due(111_000));
        assert!(!s.due(111_001));
        assert_eq!(s.next_due_us(), 121_000);
        let st = StreamStats::from_times(&[0, 20_000, 40_000, 61_000], 20_000);
        assert_eq!(st.count, 4);
        assert!((st.jitter_max_ms - 1.0).abs() < 1e-9 && (st.rate_hz - 3e3 / 61.0).abs() < 1e-9);
    }

    #[test]
    fn restart_makes_a_tick_due_now_and_keeps_the_period() {
        let mut s = Schedule::new(0, 50.0);
        assert!(s.due(0));
        s.restart(300);
        assert!(!s.due(299) && s.due(300));
        assert!(!s.due(20_299) && s.due(20_300));
        assert_eq!(s.next_due_us(), 40_300);
    }

    fn line_plan(rotors: Option<RotorSchedule>) -> Source {
        let knots: Vec<[f64; 3]> = (0..=10).map(|k| [0.1 * k as f64, 0.0, -1.5]).collect();
        Source::Plan { reference: Reference::new(knots, 0.1, [0.0; 3]), rotors, heading: None, start_us: 0 }
    }

    fn names(m: &[MavMessage]) -> Vec<&'static str> {
        m.iter()
            .map(|m| match m {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => "position",
                MavMessage::SET_ACTUATOR_CONTROL_TARGET(_) => "actuator",
                _ => "other",
            })
            .collect()
    }

    #[test]
    fn rotor_schedule_interpolates_and_checks_its_rows() {
        let s = RotorSchedule::new(
            vec![RotorSpeeds([1000.0; 4]), RotorSpeeds([2000.0, 2000.0, 3000.0, 0.0]), RotorSpeeds([2000.0; 4])],
            0.1,
            3,
        )
        .unwrap();
        assert_eq!(s.at(0.0), RotorSpeeds([1000.0; 4]));
        assert_eq!(s.at(0.05), RotorSpeeds([1500.0, 1500.0, 2000.0, 500.0]));
        assert_eq!(s.at(0.2), RotorSpeeds([2000.0; 4]));
        assert_eq!(s.at(7.0), RotorSpeeds([2000.0; 4]), "holds the last row past the end");
        assert!(RotorSchedule::new(vec![RotorSpeeds([1000.0; 4]); 2], 0.1, 3).unwrap_err().contains("one per step"));
        assert!(RotorSchedule::new(vec![RotorSpeeds([f64::NAN; 4])], 0.1, 1).unwrap_err().contains("step 0"));
    }

    #[test]
    fn stream_sends_rotor_speeds_with_the_positions_when_enabled() {
        let rotors =
            RotorSchedule::new((0..=10).map(|k| RotorSpeeds([10_000.0 + 100.0 * k as f64; 4])).collect(), 0.1, 11)
                .unwrap();
        let mut s = Stream::new(0, 50.0, line_plan(Some(rotors.clone())), Some(20_000.0));
        let mut instants = 0;
        for now in (0..1_000_000).step_by(1_000) {
            let out = s.tick(now, (1, 1));
            if out.is_empty() {
                continue;
            }
            instants += 1;
            // Both at the same instant, position first, the actuator target scaled by rpm_max.
            assert_eq!(names(&out), ["position", "actuator"], "at {now} µs");
            match &out[1] {
                MavMessage::SET_ACTUATOR_CONTROL_TARGET(a) => {
                    let want = (rotors.at(now as f64 * 1e-6)[0] / 20_000.0) as f32;
                    assert!(
                        (a.controls[0] - want).abs() < 1e-6
                            && a.controls[3] == a.controls[0]
                            && a.controls[4..] == [0.0; 4],
                        "{a:?}"
                    );
                    assert_eq!((a.time_usec, a.group_mlx, a.target_system), (now, 0, 1));
                }
                m => panic!("{m:?}"),
            }
        }
        assert_eq!(instants, 50);
        assert_eq!((s.position_sent().len(), s.actuator_sent()), (50, 50));
        // A hold has no rotor speeds: positions only, on the same grid.
        s.set_source(1_000_000, Source::Hold([1.0, 0.0, -1.5]));
        assert_eq!(names(&s.tick(1_000_000, (1, 1))), ["position"]);
        assert_eq!(s.actuator_sent(), 50);
    }

    #[test]
    fn stream_sends_positions_only_when_not_enabled_or_without_rotor_speeds() {
        let rotors = RotorSchedule::new(vec![RotorSpeeds([10_000.0; 4]); 11], 0.1, 11).unwrap();
        // The vehicle does not take actuator targets (or their scale is unknown).
        let mut off = Stream::new(0, 50.0, line_plan(Some(rotors)), None);
        // A plan without rotor speeds (the 2-D planner's) on a stream that could send them.
        let mut none = Stream::new(0, 50.0, line_plan(None), Some(20_000.0));
        for now in (0..1_000_000).step_by(1_000) {
            for s in [&mut off, &mut none] {
                let out = s.tick(now, (1, 1));
                assert!(out.is_empty() || names(&out) == ["position"], "at {now} µs: {:?}", names(&out));
            }
        }
        assert_eq!((off.position_sent().len(), off.actuator_sent()), (50, 0));
        assert_eq!((none.position_sent().len(), none.actuator_sent()), (50, 0));
        assert!(!off.actuator_enabled() && none.actuator_enabled());
    }

    #[test]
    fn actuator_targets_need_the_capability_and_the_scale() {
        let bit = laplass_protocol::CAPABILITY_SET_ACTUATOR_TARGET.bits();
        assert_eq!(actuator_scale(Some(bit | 4), Some(21_000.0)), Ok(21_000.0));
        assert!(actuator_scale(None, Some(21_000.0)).unwrap_err().contains("no AUTOPILOT_VERSION"));
        assert!(actuator_scale(Some(4), Some(21_000.0))
            .unwrap_err()
            .contains("does not have the SET_ACTUATOR_TARGET capability"));
        assert!(actuator_scale(Some(bit), None).unwrap_err().contains("pass --rotor-rpm-max"));
        assert!(actuator_scale(Some(bit), Some(-1.0)).is_err());
    }

    #[test]
    fn heading_interpolates_with_its_rate_and_holds_past_the_end() {
        let h = Heading::new(vec![0.0, 0.1, 0.3], 0.1).unwrap();
        let (y, r) = h.at(0.15);
        assert!((y - 0.2).abs() < 1e-12 && (r - 2.0).abs() < 1e-12);
        assert_eq!(h.at(0.0), (0.0, 1.0));
        assert_eq!(h.at(9.0), (0.3, 0.0));
        assert!(Heading::new(vec![f64::NAN], 0.1).is_err() && Heading::new(Vec::new(), 0.1).is_err());
    }

    #[test]
    fn actuator_target_clamps_to_the_unit_range() {
        match actuator_target(5, &RotorSpeeds([0.0, 10_500.0, 30_000.0, 21_000.0]), 21_000.0, (1, 1)) {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(a) => {
                assert_eq!(a.controls, [0.0, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
            }
            m => panic!("{m:?}"),
        }
    }

    #[test]
    fn position_target_sends_all_three_groups() {
        let r = RefState { p: [1.0, 2.0, -1.5], v: [0.5, 0.0, 0.0], a: [0.0, 0.1, 0.0] };
        use PositionTargetTypemask as T;
        match position_target(7, &r, None, (1, 1)) {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                assert!(!m.type_mask.intersects(
                    T::POSITION_TARGET_TYPEMASK_X_IGNORE
                        | T::POSITION_TARGET_TYPEMASK_VX_IGNORE
                        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
                ));
                assert!(m.type_mask.contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE));
                assert_eq!((m.x, m.vx, m.afy, m.coordinate_frame), (1.0, 0.5, 0.1, MavFrame::MAV_FRAME_LOCAL_NED));
            }
            m => panic!("{m:?}"),
        }
        // With a heading: yaw (wrapped into -pi..pi) and its rate go out too.
        match position_target(7, &r, Some((4.0, 0.5)), (1, 1)) {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                assert!(m.type_mask.is_empty(), "{:?}", m.type_mask);
                assert!((m.yaw as f64 - (4.0 - std::f64::consts::TAU)).abs() < 1e-6 && m.yaw_rate == 0.5);
            }
            m => panic!("{m:?}"),
        }
    }
}
