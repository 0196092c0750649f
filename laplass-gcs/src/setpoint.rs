//! Setpoints: the planned states as a smooth reference ([`Reference`]: position, velocity
//! and acceleration at any time) and the stream schedule ([`Schedule`]: a fixed grid on the
//! monotonic clock), encoded as SET_POSITION_TARGET_LOCAL_NED.

use mavlink::dialects::ardupilotmega::{MavFrame, MavMessage, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA};
use serde::Serialize;

/// A reference state [m, m/s, m/s², NED].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RefState {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub a: [f64; 3],
}

/// Planned positions every `dt`, as a C¹ reference: cubic Hermite segments with the knot
/// velocities of central differences (Catmull-Rom), zero at both ends because the vehicle
/// starts from a hover and should stop at the goal. Past the end it holds the last point.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    knots: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    dt: f64,
}

impl Reference {
    pub fn new(knots: Vec<[f64; 3]>, dt: f64) -> Self {
        assert!(!knots.is_empty() && dt > 0.0, "a reference needs a point and a positive step");
        let n = knots.len();
        let vel = (0..n)
            .map(|k| {
                if k == 0 || k + 1 == n {
                    [0.0; 3]
                } else {
                    std::array::from_fn(|i| (knots[k + 1][i] - knots[k - 1][i]) / (2.0 * dt))
                }
            })
            .collect();
        Reference { knots, vel, dt }
    }

    pub fn duration_s(&self) -> f64 {
        (self.knots.len() - 1) as f64 * self.dt
    }

    pub fn knots(&self) -> &[[f64; 3]] {
        &self.knots
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The reference `t` seconds after the start (clamped to the ends).
    pub fn at(&self, t: f64) -> RefState {
        let n = self.knots.len();
        if n == 1 || t >= self.duration_s() {
            return RefState { p: self.knots[n - 1], v: [0.0; 3], a: [0.0; 3] };
        }
        let t = t.max(0.0);
        let k = ((t / self.dt).floor() as usize).min(n - 2);
        let s = t / self.dt - k as f64;
        let (p0, p1, m0, m1) = (self.knots[k], self.knots[k + 1], self.vel[k], self.vel[k + 1]);
        let h = self.dt;
        // Hermite basis on s ∈ [0, 1]; tangents scaled by h.
        let (h00, h10, h01, h11) = (2.0 * s.powi(3) - 3.0 * s * s + 1.0, s.powi(3) - 2.0 * s * s + s, -2.0 * s.powi(3) + 3.0 * s * s, s.powi(3) - s * s);
        let (d00, d10, d01, d11) = (6.0 * s * s - 6.0 * s, 3.0 * s * s - 4.0 * s + 1.0, -6.0 * s * s + 6.0 * s, 3.0 * s * s - 2.0 * s);
        let (e00, e10, e01, e11) = (12.0 * s - 6.0, 6.0 * s - 4.0, -12.0 * s + 6.0, 6.0 * s - 2.0);
        let f = |c: [f64; 4], i: usize| c[0] * p0[i] + c[1] * h * m0[i] + c[2] * p1[i] + c[3] * h * m1[i];
        RefState {
            p: std::array::from_fn(|i| f([h00, h10, h01, h11], i)),
            v: std::array::from_fn(|i| f([d00, d10, d01, d11], i) / h),
            a: std::array::from_fn(|i| f([e00, e10, e01, e11], i) / (h * h)),
        }
    }

    /// Distance from `p` to the nominal path (the polyline through the knots) in x-y [m].
    pub fn distance_xy(&self, p: [f64; 3]) -> f64 {
        if self.knots.len() == 1 {
            return ((p[0] - self.knots[0][0]).powi(2) + (p[1] - self.knots[0][1]).powi(2)).sqrt();
        }
        self.knots
            .windows(2)
            .map(|w| {
                let (a, b) = ([w[0][0], w[0][1]], [w[1][0], w[1][1]]);
                let d = [b[0] - a[0], b[1] - a[1]];
                let l2 = d[0] * d[0] + d[1] * d[1];
                let s = if l2 > 0.0 { (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0) } else { 0.0 };
                ((p[0] - a[0] - s * d[0]).powi(2) + (p[1] - a[1] - s * d[1]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration (yaw left to the
/// vehicle: a 2-D plan says nothing about heading).
pub fn position_target(time_boot_ms: u32, r: &RefState, target: (u8, u8)) -> MavMessage {
    let f = |x: f64| x as f32;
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
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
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
    fn reference_passes_the_knots_smoothly_and_stops_at_the_ends() {
        let knots: Vec<[f64; 3]> = (0..=10).map(|k| [0.1 * k as f64, 0.05 * (k as f64).powi(2) * 0.1, -1.5]).collect();
        let r = Reference::new(knots.clone(), 0.1);
        assert!((r.duration_s() - 1.0).abs() < 1e-12);
        for (k, q) in knots.iter().enumerate() {
            let s = r.at(k as f64 * 0.1);
            assert!((0..3).all(|i| (s.p[i] - q[i]).abs() < 1e-12), "knot {k}: {:?} vs {q:?}", s.p);
        }
        assert_eq!(r.at(0.0).v, [0.0; 3]);
        assert_eq!(r.at(5.0), RefState { p: knots[10], v: [0.0; 3], a: [0.0; 3] });
        // Velocity is the derivative of position, acceleration of velocity (finite differences).
        let h = 1e-6;
        for t in [0.05, 0.33, 0.71] {
            let (a, b, m) = (r.at(t - h), r.at(t + h), r.at(t));
            for i in 0..2 {
                assert!(((b.p[i] - a.p[i]) / (2.0 * h) - m.v[i]).abs() < 1e-5);
                assert!(((b.v[i] - a.v[i]) / (2.0 * h) - m.a[i]).abs() < 1e-3);
            }
        }
        // Continuous velocity across a knot.
        let (l, rr) = (r.at(0.3 - 1e-9), r.at(0.3 + 1e-9));
        assert!((l.v[0] - rr.v[0]).abs() < 1e-6);
        assert!((r.at(0.5).v[0] - 1.0).abs() < 1e-9, "interior speed is the planned one");
        let line = Reference::new(vec![[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]], 0.1);
        assert!((line.distance_xy([0.5, 0.3, 0.0]) - 0.3).abs() < 1e-12);
        assert!((line.distance_xy([2.0, 0.0, -1.0]) - 1.0).abs() < 1e-12);
    }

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

    #[test]
    fn position_target_sends_all_three_groups() {
        let r = RefState { p: [1.0, 2.0, -1.5], v: [0.5, 0.0, 0.0], a: [0.0, 0.1, 0.0] };
        match position_target(7, &r, (1, 1)) {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                use PositionTargetTypemask as T;
                assert!(!m.type_mask.intersects(T::POSITION_TARGET_TYPEMASK_X_IGNORE | T::POSITION_TARGET_TYPEMASK_VX_IGNORE | T::POSITION_TARGET_TYPEMASK_AX_IGNORE));
                assert_eq!((m.x, m.vx, m.afy, m.coordinate_frame), (1.0, 0.5, 0.1, MavFrame::MAV_FRAME_LOCAL_NED));
            }
            m => panic!("{m:?}"),
        }
    }
}
