//! The reference a vehicle tracks: planned positions every model step as a smooth path
//! (position, velocity and acceleration at any time): a plan's nominal positions, or a plan
//! of position targets' targets ([`Reference::of_targets`]). The ground station streams it as
//! setpoints, and the plant check ([`crate::physics::fly_closed_loop`]) flies the same one,
//! so that what is checked is what is flown.

use serde::Serialize;

/// A reference state [m, m/s, m/s², NED].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RefState {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub a: [f64; 3],
}

/// Planned positions every `dt`, as a C¹ reference: cubic Hermite segments with the knot
/// velocities of central differences (Catmull-Rom), the vehicle's velocity at the plan's
/// start at the first knot (zero from a hover; a plan from a state in flight must not ask
/// the vehicle to stop first) and zero at the last, because it should stop at the goal.
/// Past the end it holds the last point. A plan of position targets streams its own velocity
/// targets instead of the path's velocity ([`Reference::of_targets`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    knots: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    dt: f64,
    /// A plan of position targets' velocity targets at the knots, streamed in place of the
    /// path's own velocity (see [`Reference::of_targets`]); `None` for a path.
    velocity_targets: Option<Vec<[f64; 3]>>,
}

impl Reference {
    pub fn new(knots: Vec<[f64; 3]>, dt: f64, start_velocity: [f64; 3]) -> Self {
        assert!(!knots.is_empty() && dt > 0.0, "a reference needs a point and a positive step");
        let n = knots.len();
        let vel = (0..n)
            .map(|k| {
                if k + 1 == n {
                    [0.0; 3]
                } else if k == 0 {
                    start_velocity
                } else {
                    std::array::from_fn(|i| (knots[k + 1][i] - knots[k - 1][i]) / (2.0 * dt))
                }
            })
            .collect();
        Reference { knots, vel, dt, velocity_targets: None }
    }

    /// The reference of a plan of position targets: `targets[t]` and `velocity_targets[t]`
    /// are the target position and velocity a model of the vehicle under its controller
    /// took as the control over step `t`, their averages over `[t dt, (t + 1) dt)` (how the
    /// identification flights' targets were averaged). So the knots, at the steps'
    /// boundaries, are the midpoints of consecutive targets (the first and last half a step
    /// outwards, along the first velocity target and the last two targets' difference), and
    /// the path through them averages back to the targets; the velocity streamed is the
    /// velocity targets' own, linear between the midpoints of consecutive ones (from the
    /// first to rest at the end), with its slope as the acceleration.
    ///
    /// Not the path's velocity: where a plan's velocity targets leave its positions' rate,
    /// the vehicle given the path's velocity accelerates less than the model predicted from
    /// the plan's (a generated six-pillar mission flew into a pillar in 1000 of 1000 plant
    /// runs so). Not the velocity targets as the path's tangents either: where they disagree
    /// with the positions' differences the path's acceleration swings by `6 / dt` times the
    /// gap (tens of m/s² for a few tenths of a m/s), which the vehicle's controller then
    /// chases, and a path's velocity averages to its positions' rate whatever its tangents.
    pub fn of_targets(targets: &[[f64; 3]], velocity_targets: &[[f64; 3]], dt: f64) -> Self {
        assert!(!targets.is_empty() && dt > 0.0, "a reference needs a target and a positive step");
        assert_eq!(targets.len(), velocity_targets.len(), "a velocity target for each position target");
        let start_velocity = velocity_targets[0];
        let n = targets.len();
        let mid = |a: [f64; 3], b: [f64; 3]| -> [f64; 3] { std::array::from_fn(|i| 0.5 * (a[i] + b[i])) };
        let end_velocity: [f64; 3] = match n {
            1 => start_velocity,
            _ => std::array::from_fn(|i| (targets[n - 1][i] - targets[n - 2][i]) / dt),
        };
        let mut knots = vec![std::array::from_fn(|i| targets[0][i] - 0.5 * dt * start_velocity[i])];
        knots.extend(targets.windows(2).map(|w| mid(w[0], w[1])));
        knots.push(std::array::from_fn(|i| targets[n - 1][i] + 0.5 * dt * end_velocity[i]));
        let mut velocities = vec![start_velocity];
        velocities.extend(velocity_targets.windows(2).map(|w| mid(w[0], w[1])));
        velocities.push([0.0; 3]);
        Reference { velocity_targets: Some(velocities), ..Reference::new(knots, dt, start_velocity) }
    }

    /// The velocity targets at the knots, for a reference of [`Self::of_targets`].
    pub fn velocity_targets(&self) -> Option<&[[f64; 3]]> {
        self.velocity_targets.as_deref()
    }

    /// A reference through `knots` (as [`Self::new`]) that streams `velocity_targets` at them
    /// (as [`Self::of_targets`]): how a plan of targets is kept when it is spliced.
    pub fn with_velocity_targets(
        knots: Vec<[f64; 3]>,
        dt: f64,
        start_velocity: [f64; 3],
        velocity_targets: Option<Vec<[f64; 3]>>,
    ) -> Self {
        if let Some(v) = &velocity_targets {
            assert_eq!(v.len(), knots.len(), "a velocity target at each knot");
        }
        Reference { velocity_targets, ..Reference::new(knots, dt, start_velocity) }
    }

    /// The velocity at the first knot.
    pub fn start_velocity(&self) -> [f64; 3] {
        self.vel[0]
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
        let (h00, h10, h01, h11) = (
            2.0 * s.powi(3) - 3.0 * s * s + 1.0,
            s.powi(3) - 2.0 * s * s + s,
            -2.0 * s.powi(3) + 3.0 * s * s,
            s.powi(3) - s * s,
        );
        let (d00, d10, d01, d11) =
            (6.0 * s * s - 6.0 * s, 3.0 * s * s - 4.0 * s + 1.0, -6.0 * s * s + 6.0 * s, 3.0 * s * s - 2.0 * s);
        let (e00, e10, e01, e11) = (12.0 * s - 6.0, 6.0 * s - 4.0, -12.0 * s + 6.0, 6.0 * s - 2.0);
        let f = |c: [f64; 4], i: usize| c[0] * p0[i] + c[1] * h * m0[i] + c[2] * p1[i] + c[3] * h * m1[i];
        let p = std::array::from_fn(|i| f([h00, h10, h01, h11], i));
        match &self.velocity_targets {
            Some(vt) => RefState {
                p,
                v: std::array::from_fn(|i| vt[k][i] + s * (vt[k + 1][i] - vt[k][i])),
                a: std::array::from_fn(|i| (vt[k + 1][i] - vt[k][i]) / h),
            },
            None => RefState {
                p,
                v: std::array::from_fn(|i| f([d00, d10, d01, d11], i) / h),
                a: std::array::from_fn(|i| f([e00, e10, e01, e11], i) / (h * h)),
            },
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
                let s =
                    if l2 > 0.0 { (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0) } else { 0.0 };
                ((p[0] - a[0] - s * d[0]).powi(2) + (p[1] - a[1] - s * d[1]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// A stop on the planned path: from `t0` seconds into the reference it is followed at a
/// speed that falls linearly from full to zero over `brake_s`, so the vehicle comes to rest at
/// the reference's point at [`StopAlong::stop_time`], on the path the plan was validated on,
/// instead of braking straight ahead wherever its speed carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopAlong {
    pub t0: f64,
    pub brake_s: f64,
}

impl StopAlong {
    /// The reference time reached at `t`, with its first and second derivatives.
    fn warp(&self, t: f64) -> (f64, f64, f64) {
        let (b, u) = (self.brake_s, t - self.t0);
        if u <= 0.0 {
            (t, 1.0, 0.0)
        } else if u >= b {
            (self.stop_time(), 0.0, 0.0)
        } else {
            (self.t0 + u - u * u / (2.0 * b), 1.0 - u / b, -1.0 / b)
        }
    }

    /// Where in the reference the stop ends [s into it].
    pub fn stop_time(&self) -> f64 {
        self.t0 + 0.5 * self.brake_s
    }

    /// The stopping reference `t` seconds after `r`'s start.
    pub fn at(&self, r: &Reference, t: f64) -> RefState {
        let (tau, d, dd) = self.warp(t);
        let s = r.at(tau);
        RefState { p: s.p, v: s.v.map(|v| v * d), a: std::array::from_fn(|i| s.a[i] * d * d + s.v[i] * dd) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reference_of_targets_averages_back_to_them_over_each_step() {
        // Targets of a path p(t) = (t^2, sin t, -2), averaged over steps of 0.1 s.
        let dt = 0.1;
        let avg = |f: &dyn Fn(f64) -> f64, k: usize| {
            (0..1000).map(|j| f((k as f64 + (j as f64 + 0.5) / 1000.0) * dt)).sum::<f64>() / 1000.0
        };
        let targets: Vec<[f64; 3]> = (0..20).map(|k| [avg(&|t| t * t, k), avg(&f64::sin, k), -2.0]).collect();
        let velocities: Vec<[f64; 3]> = (0..20).map(|k| [avg(&|t| 2.0 * t, k), avg(&f64::cos, k), 0.0]).collect();
        let r = Reference::of_targets(&targets, &velocities, dt);
        assert_eq!(r.knots().len(), 21);
        // The path's own velocity, against the positions' central differences: no swing.
        for (k, p) in targets.iter().enumerate().take(targets.len() - 1).skip(1) {
            let flown: [f64; 3] = std::array::from_fn(|i| avg(&|t| r.at(t).p[i], k));
            // Up to the path's curvature: a knot (a midpoint of two steps' averages) lies
            // dt^2/3 of half the acceleration off the path, 3.3 mm here.
            assert!((0..3).all(|i| (flown[i] - p[i]).abs() < 5e-3), "step {k}: {flown:?} vs {p:?}");
            // The path stops at its last knot (velocity 0 there), so its last steps brake.
            if k + 2 < targets.len() {
                let a = r.at((k as f64 + 0.5) * dt).a;
                assert!((a[0] - 2.0).abs() < 0.5 && a[1].abs() < 1.5, "step {k}: acceleration {a:?}");
            }
        }
    }

    #[test]
    fn a_plan_of_targets_streams_its_velocity_targets_where_they_leave_the_positions_rate() {
        // Targets at rest, velocity targets of 0.5 m/s north: what the model was asked is
        // what is streamed, not the positions' rate (zero).
        let dt = 0.1;
        let targets = vec![[1.0, 2.0, -1.5]; 10];
        let velocities = vec![[0.5, 0.0, 0.0]; 10];
        let r = Reference::of_targets(&targets, &velocities, dt);
        assert_eq!(r.velocity_targets().map(<[_]>::len), Some(11));
        for (k, target) in targets.iter().enumerate().take(9).skip(2) {
            let s = r.at((k as f64 + 0.5) * dt);
            assert!((0..3).all(|i| (s.p[i] - target[i]).abs() < 1e-12), "step {k}: {s:?}");
            assert_eq!((s.v, s.a), ([0.5, 0.0, 0.0], [0.0; 3]), "step {k}");
        }
        // To rest at the end, and held there.
        assert_eq!(r.at(10.5 * dt).v, [0.0; 3]);
        assert!(r.at(9.5 * dt).a[0] < 0.0);
        // A spliced copy streams the same.
        let again = Reference::with_velocity_targets(
            r.knots().to_vec(),
            dt,
            r.start_velocity(),
            r.velocity_targets().map(<[_]>::to_vec),
        );
        assert_eq!(again, r);
    }

    #[test]
    fn reference_passes_the_knots_smoothly_and_stops_at_the_ends() {
        let knots: Vec<[f64; 3]> = (0..=10).map(|k| [0.1 * k as f64, 0.05 * (k as f64).powi(2) * 0.1, -1.5]).collect();
        let r = Reference::new(knots.clone(), 0.1, [0.0; 3]);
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
        let line = Reference::new(vec![[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]], 0.1, [0.0; 3]);
        assert!((line.distance_xy([0.5, 0.3, 0.0]) - 0.3).abs() < 1e-12);
        assert!((line.distance_xy([2.0, 0.0, -1.0]) - 1.0).abs() < 1e-12);
        // From a state in flight the reference starts at the vehicle's velocity.
        let moving = Reference::new(knots.clone(), 0.1, [1.0, 0.5, 0.0]);
        assert_eq!(moving.at(0.0).v, [1.0, 0.5, 0.0]);
        assert_eq!(moving.at(0.0).p, knots[0]);
        assert_eq!(moving.at(0.3), r.at(0.3), "only the first segment changes");
    }

    #[test]
    fn a_stop_along_the_reference_slows_to_rest_on_the_path() {
        let knots: Vec<[f64; 3]> = (0..=20).map(|k| [0.1 * k as f64, 0.0, -1.5]).collect();
        let r = Reference::new(knots, 0.1, [1.0, 0.0, 0.0]);
        let stop = StopAlong { t0: 0.5, brake_s: 0.4 };
        // Before the stop it is the reference; at its start the speed is the reference's.
        assert_eq!(stop.at(&r, 0.3), r.at(0.3));
        assert!((stop.at(&r, 0.5).v[0] - r.at(0.5).v[0]).abs() < 1e-12);
        // Halfway through the brake, half the speed and a deceleration of speed / brake_s.
        let mid = stop.at(&r, 0.7);
        assert!((mid.v[0] - 0.5 * r.at(stop.warp(0.7).0).v[0]).abs() < 1e-12, "{mid:?}");
        assert!((mid.a[0] + r.at(stop.warp(0.7).0).v[0] / 0.4).abs() < 1e-9, "{mid:?}");
        // At rest where the reference is at 0.7 s, and stays there.
        for t in [0.9, 1.5, 5.0] {
            let s = stop.at(&r, t);
            assert!((s.p[0] - 0.7).abs() < 1e-9 && s.v == [0.0; 3], "{t}: {s:?}");
        }
        assert!((stop.stop_time() - 0.7).abs() < 1e-12);
    }
}
