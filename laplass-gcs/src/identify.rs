//! Identification flights: a seeded reference that flies the states a mission starts from or
//! passes through, inside a box the operator gives, so that a model can be learned from the
//! vehicle's own telemetry. Pure: a [`Spec`] and the start point in, a [`Program`]
//! (positions and headings every [`DT_S`]) out; [`Program::check_inside`] proves that every
//! setpoint the stream can make from it lies in the box. [`crate::session`] flies it.
//!
//! The program repeats a block until its duration is used up, then returns to the box's
//! centre and hovers: a transit to a new height (the heights cycle through the bottom,
//! middle and top of the box), a hover, a dash across the box at the speed limit that ends
//! braking to a hover, a yaw turn, nudges, steps along random axes, a climb and a descent, and
//! a smooth random sequence through the whole box (a cubic B-spline) at a speed that cycles
//! from slow flight to the limit. Every move starts and ends at rest, so hover, braking and
//! slow flight, the states a mission starts from, are covered in every block.
//!
//! A nudge is the one move that is not smooth: the position target jumps a few centimetres
//! at rest, with no velocity or acceleration streamed, and is held. Every other move streams
//! its own velocity, so the vehicle tracks it closely and is never at rest away from its
//! target; but a mission starts wherever the vehicle is, a few centimetres off the plan, and
//! how the vehicle pulls back to a target it is away from is what a model needs for the
//! first second of every plan (a model learned without nudges pulled a 5 cm start offset back
//! in about a third of the time the vehicle takes).

use crate::setpoint::Reference;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::Serialize;

/// Step of the program's knots [s]: fine enough that the stream's cubic interpolation
/// between them adds nothing of its own.
pub const DT_S: f64 = 0.05;
/// Largest acceleration the program asks for [m/s²] (a tilt of about 22°): every multirotor
/// that hovers has it to spare.
pub const ACCEL_MAX: f64 = 4.0;
/// How far a nudge moves the target [m]: from the few centimetres a mission's start is off
/// its plan to several times that.
pub const NUDGE_M: std::ops::Range<f64> = 0.02..0.2;
/// How long a nudge's target is held [s]: the vehicle settles onto it in about as long.
pub const NUDGE_HOLD_S: f64 = 1.5;
/// Largest yaw rate the program asks for [rad/s].
pub const YAW_RATE_MAX: f64 = 1.0;
/// The box must leave at least this much room [m] (north, east, down) inside its margin.
pub const ROOM_MIN: [f64; 3] = [1.0, 1.0, 0.5];

/// What the operator asks for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spec {
    /// The box's corners [m, local NED]: every setpoint lies in `min..=max`.
    pub min: [f64; 3],
    pub max: [f64; 3],
    /// Distance kept from the box's walls by the program's moves [m]: room for the vehicle's
    /// tracking error and its overshoot when braking.
    pub margin_m: f64,
    /// The vehicle's speed limit [m/s]: the fastest moves reach it.
    pub speed_max: f64,
    /// Largest climb or descent rate [m/s].
    pub climb_rate_max: f64,
    /// How long the program runs before it returns to the centre [s].
    pub duration_s: f64,
    pub seed: u64,
}

impl Spec {
    /// The first problem with the spec, naming the option (`--box`, ...) that gives it.
    pub fn check(&self) -> Result<(), String> {
        const AXES: [&str; 3] = ["north", "east", "down"];
        if let Some(v) = self.min.iter().chain(&self.max).find(|v| !v.is_finite()) {
            return Err(format!("--box: {v} is not a finite number of metres"));
        }
        for (i, axis) in AXES.iter().enumerate() {
            if self.min[i] > self.max[i] {
                return Err(format!(
                    "--box: the {} extent {} .. {} is inverted (give the smaller corner first: MIN_N,MIN_E,MIN_D,MAX_N,MAX_E,MAX_D)",
                    axis, self.min[i], self.max[i]
                ));
            }
            if self.min[i] == self.max[i] {
                return Err(format!("--box: the {} extent {} .. {} is empty", axis, self.min[i], self.max[i]));
            }
        }
        if !(self.margin_m.is_finite() && self.margin_m >= 0.0) {
            return Err(format!("--margin must be a distance >= 0 m, got {}", self.margin_m));
        }
        let size: [f64; 3] = std::array::from_fn(|i| self.max[i] - self.min[i]);
        if (0..3).any(|i| size[i] - 2.0 * self.margin_m < ROOM_MIN[i]) {
            return Err(format!(
                "--box is {:.2} x {:.2} x {:.2} m (north x east x down): too small to fly in; with the {} m --margin kept from every wall it must be at least {:.2} x {:.2} x {:.2} m",
                size[0],
                size[1],
                size[2],
                self.margin_m,
                ROOM_MIN[0] + 2.0 * self.margin_m,
                ROOM_MIN[1] + 2.0 * self.margin_m,
                ROOM_MIN[2] + 2.0 * self.margin_m
            ));
        }
        for (name, v, hi) in [("--speed-max", self.speed_max, 20.0), ("--climb-rate-max", self.climb_rate_max, 10.0)] {
            if !(v.is_finite() && v > 0.0 && v <= hi) {
                return Err(format!("{name} must be a speed above 0 and at most {hi} m/s, got {v}"));
            }
        }
        if !(self.duration_s.is_finite() && (10.0..=3600.0).contains(&self.duration_s)) {
            return Err(format!("--duration must be 10 to 3600 s, got {}", self.duration_s));
        }
        Ok(())
    }

    /// Whether `p` lies in the box (walls included).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| self.min[i] <= p[i] && p[i] <= self.max[i])
    }

    /// The box less the margin: where the program's moves go.
    fn inner(&self) -> ([f64; 3], [f64; 3]) {
        (self.min.map(|v| v + self.margin_m), self.max.map(|v| v - self.margin_m))
    }

    pub fn name(&self) -> String {
        format!(
            "identification (seed {}, box {:?}..{:?} m NED, {} m/s, {} s)",
            self.seed, self.min, self.max, self.speed_max, self.duration_s
        )
    }
}

/// What a stretch of the program does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Maneuver {
    Transit,
    Hover,
    YawTurn,
    Step,
    Climb,
    Descent,
    /// A smooth random sequence through the box.
    Sweep,
    /// Across the box at the speed limit, braking to a stop.
    Dash,
    /// The target jumped a little at rest and held (see the module documentation).
    Nudge,
}

/// One stretch of the program [s from its start].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Segment {
    pub maneuver: Maneuver,
    pub start_s: f64,
    pub end_s: f64,
}

/// The reference to fly: positions [m, NED] and headings [rad, unwrapped] every [`DT_S`].
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub knots: Vec<[f64; 3]>,
    pub yaw: Vec<f64>,
    pub segments: Vec<Segment>,
    /// The knots `k` the target jumps to from knot `k - 1` (the nudges): no velocity is
    /// streamed at either.
    pub jumps: Vec<usize>,
}

/// What the operator is shown and the report keeps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub spec: Spec,
    pub duration_s: f64,
    /// Of the reference: its fastest speed and the time it is at rest (below 0.05 m/s) [s].
    pub max_speed_mps: f64,
    pub max_climb_rate_mps: f64,
    pub at_rest_s: f64,
    pub segments: Vec<Segment>,
}

impl Summary {
    pub fn lines(&self) -> Vec<String> {
        let count = |m: Maneuver| self.segments.iter().filter(|s| s.maneuver == m).count();
        vec![
            format!("program     {} (seed {})", "identification", self.spec.seed),
            format!(
                "box         {:?} .. {:?} m (NED), {} m kept from the walls",
                self.spec.min, self.spec.max, self.spec.margin_m
            ),
            format!(
                "duration    {:.1} s; fastest {:.2} m/s, climb or descent up to {:.2} m/s, at rest {:.1} s",
                self.duration_s, self.max_speed_mps, self.max_climb_rate_mps, self.at_rest_s
            ),
            format!(
                "maneuvers   {} hovers, {} nudges, {} dashes with braking, {} sweeps, {} steps, {} climbs, {} descents, {} yaw turns",
                count(Maneuver::Hover),
                count(Maneuver::Nudge),
                count(Maneuver::Dash),
                count(Maneuver::Sweep),
                count(Maneuver::Step),
                count(Maneuver::Climb),
                count(Maneuver::Descent),
                count(Maneuver::YawTurn)
            ),
        ]
    }
}

impl Program {
    pub fn duration_s(&self) -> f64 {
        (self.knots.len() - 1) as f64 * DT_S
    }

    /// The path through the knots (from rest): the positions the stream sends.
    fn path(&self) -> Reference {
        Reference::new(self.knots.clone(), DT_S, [0.0; 3])
    }

    /// The reference the stream sends: the [`Self::path`]'s positions, and its velocity
    /// except at the [`Self::jumps`], where none is sent (a jump is a step of the target,
    /// not a move the vehicle is told to make).
    pub fn reference(&self) -> Reference {
        let path = self.path();
        let mut velocity: Vec<[f64; 3]> = (0..self.knots.len()).map(|k| path.at(k as f64 * DT_S).v).collect();
        for &k in &self.jumps {
            velocity[k - 1] = [0.0; 3];
            velocity[k] = [0.0; 3];
        }
        Reference::with_velocity_targets(self.knots.clone(), DT_S, [0.0; 3], Some(velocity))
    }

    /// Checks that every position the stream can send lies in the box: each segment of the
    /// path is a cubic, which lies in the convex hull of its four Bézier points, so those in
    /// the box put the whole segment there (not only the samples the stream happens to
    /// take). The headings must be finite.
    pub fn check_inside(&self, spec: &Spec) -> Result<(), String> {
        if let Some(k) = self.yaw.iter().position(|y| !y.is_finite()) {
            return Err(format!("the identification program's heading at {:.2} s is not finite", k as f64 * DT_S));
        }
        let r = self.path();
        let h = DT_S;
        for k in 0..self.knots.len().saturating_sub(1) {
            let (a, b) = (r.at(k as f64 * h), r.at((k + 1) as f64 * h));
            let (p0, p1) = (self.knots[k], self.knots[k + 1]);
            let hull = [
                p0,
                std::array::from_fn(|i| p0[i] + h * a.v[i] / 3.0),
                std::array::from_fn(|i| p1[i] - h * b.v[i] / 3.0),
                p1,
            ];
            if let Some(p) = hull.iter().find(|p| !spec.contains(**p)) {
                return Err(format!(
                    "the identification program leaves the box near {:.2} s (at {p:?}); nothing was sent",
                    k as f64 * h
                ));
            }
        }
        Ok(())
    }

    pub fn summary(&self, spec: &Spec) -> Summary {
        // A jump is no speed the vehicle is asked for.
        let speeds: Vec<(f64, f64)> = self
            .knots
            .windows(2)
            .enumerate()
            .filter(|(k, _)| !self.jumps.contains(&(k + 1)))
            .map(|(_, w)| {
                let d: [f64; 3] = std::array::from_fn(|i| (w[1][i] - w[0][i]) / DT_S);
                ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), d[2].abs())
            })
            .collect();
        Summary {
            spec: spec.clone(),
            duration_s: self.duration_s(),
            max_speed_mps: speeds.iter().map(|s| s.0).fold(0.0, f64::max),
            max_climb_rate_mps: speeds.iter().map(|s| s.1).fold(0.0, f64::max),
            at_rest_s: speeds.iter().filter(|s| s.0 < 0.05).count() as f64 * DT_S,
            segments: self.segments.clone(),
        }
    }
}

/// One maneuver of a block.
#[derive(Debug, Clone, Copy)]
enum Act {
    /// To a random point near the box's horizontal edge, at this fraction of its height.
    Transit(f64),
    Hover(f64),
    /// This many nudges, each held for [`NUDGE_HOLD_S`].
    Nudges(usize),
    Dash,
    YawTurn,
    Step,
    /// To a random height in the top (true) or bottom third of the box.
    Vertical(bool),
    /// At this share of the speed limit.
    Sweep(f64),
}

/// The block, repeated until the duration is used up (see the module documentation).
fn block(k: usize) -> [Act; 18] {
    // Heights: middle, top, bottom. Sweep speeds: slow flight, the middle and the limit.
    let height = [0.5, 1.0, 0.0][k % 3];
    let speed = [0.15, 0.5, 1.0, 0.3, 0.75][k % 5];
    use Act::*;
    [
        Transit(height),
        Hover(3.0),
        Nudges(3),
        Dash,
        Hover(2.0),
        YawTurn,
        Hover(1.0),
        Nudges(2),
        Step,
        Hover(1.5),
        Step,
        Hover(1.5),
        Vertical(true),
        Hover(1.0),
        Vertical(false),
        Hover(1.0),
        Sweep(speed),
        Hover(1.0),
    ]
}

/// The program for `spec` from `start` (a point in the box) and heading `yaw` [rad]: the same
/// spec, start and heading give the same program.
pub fn generate(spec: &Spec, start: [f64; 3], yaw: f64) -> Program {
    let mut b = Builder {
        knots: vec![start],
        yaw: vec![yaw],
        segments: Vec::new(),
        jumps: Vec::new(),
        rng: Pcg64::seed_from_u64(spec.seed),
        inner: spec.inner(),
        spec: spec.clone(),
    };
    let (lo, hi) = b.inner;
    'blocks: for k in 0.. {
        for act in block(k) {
            if b.t() >= spec.duration_s {
                break 'blocks;
            }
            match act {
                Act::Transit(height) => {
                    // Near an edge, so that the dash across has room to reach the limit.
                    let edge = |b: &mut Builder, i: usize| {
                        let u = b.rng.random_range(0.0..0.25);
                        if b.rng.random_bool(0.5) {
                            lo[i] + u * (hi[i] - lo[i])
                        } else {
                            hi[i] - u * (hi[i] - lo[i])
                        }
                    };
                    let to = [edge(&mut b, 0), edge(&mut b, 1), hi[2] - height * (hi[2] - lo[2])];
                    b.move_to(Maneuver::Transit, to, 0.5 * spec.speed_max);
                }
                Act::Hover(s) => b.hover(s),
                Act::Nudges(n) => (0..n).for_each(|_| b.nudge()),
                Act::Dash => b.dash(),
                Act::YawTurn => {
                    let sign = if b.rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    let by = sign * b.rng.random_range(0.5..1.0) * std::f64::consts::PI;
                    b.yaw_turn(by);
                }
                Act::Step => b.step(),
                Act::Vertical(up) => {
                    let here = b.here();
                    let third = (hi[2] - lo[2]) / 3.0;
                    let z = if up {
                        lo[2] + b.rng.random_range(0.0..third)
                    } else {
                        hi[2] - b.rng.random_range(0.0..third)
                    };
                    let kind = if z < here[2] { Maneuver::Climb } else { Maneuver::Descent };
                    b.move_to(kind, [here[0], here[1], z], spec.speed_max);
                }
                Act::Sweep(share) => {
                    let v = (share * spec.speed_max * b.rng.random_range(0.8..1.2)).clamp(0.1, spec.speed_max);
                    b.sweep(5, v);
                }
            }
        }
    }
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * (lo[i] + hi[i]));
    b.move_to(Maneuver::Transit, centre, 0.5 * spec.speed_max);
    b.hover(2.0);
    Program { knots: b.knots, yaw: b.yaw, segments: b.segments, jumps: b.jumps }
}

struct Builder {
    knots: Vec<[f64; 3]>,
    yaw: Vec<f64>,
    segments: Vec<Segment>,
    jumps: Vec<usize>,
    rng: Pcg64,
    inner: ([f64; 3], [f64; 3]),
    spec: Spec,
}

/// The minimum-jerk profile on 0..=1: at rest, with no acceleration, at both ends; its peak
/// rate is 1.875 and its peak second derivative 5.774 (times the distance over the time).
fn min_jerk(s: f64) -> f64 {
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

impl Builder {
    fn t(&self) -> f64 {
        (self.knots.len() - 1) as f64 * DT_S
    }

    fn here(&self) -> [f64; 3] {
        *self.knots.last().expect("starts with the start point")
    }

    fn heading(&self) -> f64 {
        *self.yaw.last().expect("starts with the start heading")
    }

    /// Appends `n` knots, the `k`-th (1-based) given by `f(k / n)`.
    fn append(&mut self, maneuver: Maneuver, n: usize, f: impl Fn(f64) -> ([f64; 3], f64)) {
        let start_s = self.t();
        for k in 1..=n {
            let (p, y) = f(k as f64 / n as f64);
            self.knots.push(p);
            self.yaw.push(y);
        }
        self.segments.push(Segment { maneuver, start_s, end_s: self.t() });
    }

    fn steps(duration_s: f64) -> usize {
        (duration_s / DT_S).ceil().max(1.0) as usize
    }

    fn hover(&mut self, duration_s: f64) {
        let (p, y) = (self.here(), self.heading());
        self.append(Maneuver::Hover, Self::steps(duration_s), |_| (p, y));
    }

    fn yaw_turn(&mut self, by: f64) {
        let (p, y0) = (self.here(), self.heading());
        let duration = 1.875 * by.abs() / YAW_RATE_MAX;
        self.append(Maneuver::YawTurn, Self::steps(duration), |s| (p, y0 + by * min_jerk(s)));
    }

    /// A minimum-jerk move to `to` peaking at `speed` where the climb-rate and acceleration
    /// limits allow.
    fn move_to(&mut self, maneuver: Maneuver, to: [f64; 3], speed: f64) {
        let (from, y) = (self.here(), self.heading());
        let d: [f64; 3] = std::array::from_fn(|i| to[i] - from[i]);
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if dist < 1e-6 {
            return;
        }
        let duration = (1.875 * dist / speed)
            .max(1.875 * d[2].abs() / self.spec.climb_rate_max)
            .max((5.774 * dist / ACCEL_MAX).sqrt());
        self.append(maneuver, Self::steps(duration), |s| {
            let m = min_jerk(s);
            (std::array::from_fn(|i| from[i] + m * d[i]), y)
        });
    }

    /// Uniform on the unit sphere.
    fn random_direction(&mut self) -> [f64; 3] {
        let z: f64 = self.rng.random_range(-1.0..=1.0);
        let a = self.rng.random_range(0.0..std::f64::consts::TAU);
        let r = (1.0 - z * z).sqrt();
        [r * a.cos(), r * a.sin(), z]
    }

    /// The target jumped by [`NUDGE_M`] in a random direction (inside the box) and held for
    /// [`NUDGE_HOLD_S`].
    fn nudge(&mut self) {
        let (lo, hi) = self.inner;
        let (here, y) = (self.here(), self.heading());
        let d = self.random_direction();
        let by = self.rng.random_range(NUDGE_M);
        let to: [f64; 3] = std::array::from_fn(|i| (here[i] + by * d[i]).clamp(lo[i], hi[i]));
        self.jumps.push(self.knots.len());
        self.append(Maneuver::Nudge, Self::steps(NUDGE_HOLD_S), |_| (to, y));
    }

    /// Across the box to the other side of its horizontal centre (at least half its width
    /// on each axis from a transit's point), at the speed limit, braking to a stop there.
    fn dash(&mut self) {
        let (lo, hi) = self.inner;
        let here = self.here();
        let mut to = here;
        for i in 0..2 {
            let u = self.rng.random_range(0.0..0.25) * (hi[i] - lo[i]);
            to[i] = if here[i] > 0.5 * (lo[i] + hi[i]) { lo[i] + u } else { hi[i] - u };
        }
        self.move_to(Maneuver::Dash, to, self.spec.speed_max);
    }

    /// Along one random axis by 0.5-1.5 m (or as far as the box allows), quickly.
    fn step(&mut self) {
        let (lo, hi) = self.inner;
        let here = self.here();
        let axis = self.rng.random_range(0..3usize);
        let by = self.rng.random_range(0.5..1.5) * if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let mut to = here;
        // Away from the nearer wall when the step would cross one.
        to[axis] = if (lo[axis]..=hi[axis]).contains(&(here[axis] + by)) { here[axis] + by } else { here[axis] - by };
        to[axis] = to[axis].clamp(lo[axis], hi[axis]);
        self.move_to(Maneuver::Step, to, (0.5 * self.spec.speed_max).max(0.5));
    }

    /// A uniform cubic B-spline through `n` random control points (position and heading),
    /// clamped at rest at both ends. It lies in the convex hull of its control points, so in
    /// the box less the margin; its speed is at most the largest control-point step over the
    /// knot interval and its acceleration the largest second difference over its square, so
    /// the interval is chosen to keep `speed`, the climb rate, [`ACCEL_MAX`] and
    /// [`YAW_RATE_MAX`].
    fn sweep(&mut self, n: usize, speed: f64) {
        let (here, y0) = (self.here(), self.heading());
        let start = [here[0], here[1], here[2], y0];
        let mut ctrl = vec![start; 3];
        // Each point a random direction away from the last, about two seconds' flight at
        // `speed`, so that a slow sweep stays short.
        let (lo, hi) = self.inner;
        let reach = (2.0 * speed).max(0.3);
        for _ in 0..n {
            let last = *ctrl.last().expect("non-empty");
            let d = self.random_direction();
            let p: [f64; 3] = std::array::from_fn(|i| (last[i] + reach * d[i]).clamp(lo[i], hi[i]));
            let y = last[3] + self.rng.random_range(-1.0..1.0);
            ctrl.push([p[0], p[1], p[2], y]);
        }
        let end = *ctrl.last().expect("non-empty");
        ctrl.extend([end; 2]);
        let diff = |a: &[f64; 4], b: &[f64; 4]| -> [f64; 4] { std::array::from_fn(|i| b[i] - a[i]) };
        let d1: Vec<[f64; 4]> = ctrl.windows(2).map(|w| diff(&w[0], &w[1])).collect();
        let d2: Vec<[f64; 4]> = d1.windows(2).map(|w| diff(&w[0], &w[1])).collect();
        let norm3 = |d: &[f64; 4]| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let largest = |v: &[[f64; 4]], f: &dyn Fn(&[f64; 4]) -> f64| v.iter().map(f).fold(0.0, f64::max);
        let h = (largest(&d1, &norm3) / speed)
            .max(largest(&d1, &|d| d[2].abs()) / self.spec.climb_rate_max)
            .max(largest(&d1, &|d| d[3].abs()) / YAW_RATE_MAX)
            .max((largest(&d2, &norm3) / ACCEL_MAX).sqrt())
            .max(DT_S);
        let spans = ctrl.len() - 3;
        let per = Self::steps(h);
        self.append(Maneuver::Sweep, spans * per, |s| {
            let x = (s * spans as f64).min(spans as f64 - 1e-12);
            let j = x.floor() as usize;
            let u = x - j as f64;
            let w = [
                (1.0 - u).powi(3) / 6.0,
                (3.0 * u.powi(3) - 6.0 * u * u + 4.0) / 6.0,
                (-3.0 * u.powi(3) + 3.0 * u * u + 3.0 * u + 1.0) / 6.0,
                u.powi(3) / 6.0,
            ];
            let c: [f64; 4] = std::array::from_fn(|i| (0..4).map(|m| w[m] * ctrl[j + m][i]).sum());
            ([c[0], c[1], c[2]], c[3])
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(seed: u64) -> Spec {
        Spec {
            min: [-3.0, -3.0, -3.5],
            max: [3.0, 3.0, -0.5],
            margin_m: 0.5,
            speed_max: 3.0,
            climb_rate_max: 1.0,
            duration_s: 60.0,
            seed,
        }
    }

    /// The speeds between knots, a nudge's jump counted as none.
    fn speeds(p: &Program) -> Vec<f64> {
        p.knots
            .windows(2)
            .enumerate()
            .map(|(k, w)| match p.jumps.contains(&(k + 1)) {
                true => 0.0,
                false => (0..3).map(|i| ((w[1][i] - w[0][i]) / DT_S).powi(2)).sum::<f64>().sqrt(),
            })
            .collect()
    }

    #[test]
    fn programs_are_reproducible_inside_the_box_and_cover_hover_to_the_limit() {
        for seed in 0..5 {
            let s = spec(seed);
            let p = generate(&s, [0.0, 0.0, -2.0], 0.3);
            assert_eq!(p, generate(&s, [0.0, 0.0, -2.0], 0.3), "same seed, same program");
            p.check_inside(&s).unwrap();
            let (lo, hi) = s.inner();
            assert!(p.knots.iter().all(|k| (0..3).all(|i| k[i] >= lo[i] - 1e-9 && k[i] <= hi[i] + 1e-9)));
            let v = speeds(&p);
            let fastest = v.iter().copied().fold(0.0, f64::max);
            assert!(fastest > 0.85 * s.speed_max && fastest <= s.speed_max * 1.01, "seed {seed}: fastest {fastest}");
            // Hover (at rest for seconds), slow flight and braking all present.
            let summary = p.summary(&s);
            assert!(summary.at_rest_s > 10.0, "{summary:?}");
            assert!(v.iter().any(|&x| x > 0.05 && x < 0.5), "slow flight");
            let accel = v.windows(2).map(|w| (w[1] - w[0]) / DT_S).fold(0.0, f64::min);
            assert!(accel < -1.0 && accel > -1.1 * ACCEL_MAX, "braking at {accel} m/s²");
            // Moves in every direction: north, south, east, west, up and down.
            for i in 0..3 {
                for sign in [-1.0, 1.0] {
                    assert!(p.knots.windows(2).any(|w| sign * (w[1][i] - w[0][i]) / DT_S > 0.5 * s.climb_rate_max));
                }
            }
            let turned =
                p.yaw.iter().copied().fold(f64::MIN, f64::max) - p.yaw.iter().copied().fold(f64::MAX, f64::min);
            assert!(turned > 1.5, "yaw turns");
            assert!(p.duration_s() >= s.duration_s && p.duration_s() < s.duration_s + 60.0);
            // Nudges: the target jumps at rest, by up to NUDGE_M, with no velocity streamed.
            assert!(p.jumps.len() >= 5, "seed {seed}: {} nudges", p.jumps.len());
            let r = p.reference();
            for &k in &p.jumps {
                let by = (0..3).map(|i| (p.knots[k][i] - p.knots[k - 1][i]).powi(2)).sum::<f64>().sqrt();
                assert!(by > 0.0 && by < NUDGE_M.end, "seed {seed}: a nudge of {by} m");
                assert_eq!(p.knots[k - 2], p.knots[k - 1], "at rest before the jump");
                for t in [(k - 1) as f64 * DT_S, (k as f64 - 0.5) * DT_S, k as f64 * DT_S] {
                    assert_eq!(r.at(t).v, [0.0; 3], "seed {seed}: velocity streamed in the jump at {t} s");
                }
            }
            let ends = *p.knots.last().unwrap();
            assert!((ends[2] - (-2.0)).abs() < 1e-9 && ends[0].abs() < 1e-9, "ends at the centre {ends:?}");
        }
        assert_ne!(generate(&spec(0), [0.0; 3], 0.0).knots, generate(&spec(1), [0.0; 3], 0.0).knots);
    }

    #[test]
    fn a_program_outside_the_box_is_caught_between_knots() {
        let s = spec(0);
        let mut p = generate(&s, [0.0, 0.0, -2.0], 0.0);
        p.check_inside(&s).unwrap();
        // A knot on the wall whose neighbours move fast outwards: the cubic overshoots the
        // wall between knots although every knot is inside.
        let n = p.knots.len();
        p.knots[n - 3] = [2.0, 0.0, -2.0];
        p.knots[n - 2] = [3.0, 0.0, -2.0];
        let e = p.check_inside(&s).unwrap_err();
        assert!(e.contains("leaves the box"), "{e}");
        p.yaw[3] = f64::NAN;
        assert!(p.check_inside(&s).unwrap_err().contains("heading"));
    }

    #[test]
    fn bad_specs_name_the_option() {
        /// What breaks the spec, and what the error must say.
        type Case = (fn(&mut Spec), &'static str);
        let cases: [Case; 7] = [
            (|s| s.min[0] = f64::NAN, "--box: NaN"),
            (|s| s.min[1] = 4.0, "east extent 4 .. 3 is inverted"),
            (|s| s.max[2] = s.min[2], "down extent -3.5 .. -3.5 is empty"),
            (|s| s.max[0] = -1.5, "too small to fly in"),
            (|s| s.speed_max = 0.0, "--speed-max"),
            (|s| s.climb_rate_max = -1.0, "--climb-rate-max"),
            (|s| s.duration_s = 1.0, "--duration"),
        ];
        for (break_it, want) in cases {
            let mut s = spec(0);
            break_it(&mut s);
            let e = s.check().unwrap_err();
            assert!(e.contains(want), "{e}");
        }
        spec(0).check().unwrap();
    }
}
