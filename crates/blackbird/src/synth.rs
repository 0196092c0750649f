//! Synthetic Blackbird-like flights from the quadrotor simulator, for machines without the
//! real fixtures.
//!
//! The simulator ([`crate::quadrotor`]) flies a smooth reference with process noise:
//! rotors off on the ground, a minimum-jerk take-off to 1 m, a turn to the loop heading, a
//! clover-like four-petal rose (`r = R cos 2θ`) flown yaw-forward at up to ~3 m/s with smooth
//! speed ramps, a hover, a minimum-jerk landing and the rotors off again — about 60 s. It
//! records what the Blackbird logs hold, in the same frames and rates:
//!
//! - poses at 100 Hz: Unix µs, NED position, quaternion body FRD → NED `(w, x, y, z)`;
//! - rotor speeds at ~190 Hz (5 and 6 ms intervals, mean 5.26 ms as the real ~187–190 Hz),
//!   rotors 1–4, zeros while the rotors are off as in the real file;
//! - IMU at 100 Hz: gyro and specific force in the **IMU frame** (`v_imu` from `v_body` by the
//!   inverse of `v_body = [[0,−1,0],[1,0,0],[0,0,1]] v_imu`), with white sensor noise of the
//!   Blackbird `settings.json` covariances (0.01 rad/s, 0.1 m/s²).
//!
//! Everything is a function of the seed. [`write_synthetic_flight`] writes the flight in the
//! official file layout through [`crate::log::write_flight`].

use crate::frames::{body_to_imu, wrap_pi};
use crate::log::{self as blackbird, Flight, Imu, Pose, RotorRpm};
use crate::quadrotor::{PositionTarget, ProcessNoise, QuadState, Setpoint, SimConfig, Simulation};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use std::f64::consts::{FRAC_PI_4, PI};
use std::path::{Path, PathBuf};

/// Settings of the synthetic flight.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// Seed of the process and sensor noise.
    pub seed: u64,
    /// Unix time of the first sample [µs].
    pub t0_us: i64,
    /// Ground height, NED z [m]. Default −0.88, the clover flight's take-off height.
    pub ground_z: f64,
    /// Take-off point (north, east) [m]; the loop is centred on it.
    pub home: [f64; 2],
    /// Flying height above the ground [m].
    pub height: f64,
    /// Petal length of the rose [m].
    pub radius: f64,
    /// Full rose passes (4 petals each).
    pub laps: u32,
    /// Duration of the loop phase [s], speed ramps included.
    pub loop_duration: f64,
    /// Process noise of the simulator.
    pub noise: ProcessNoise,
    /// Gyro white-noise standard deviation [rad/s].
    pub gyro_std: f64,
    /// Accelerometer white-noise standard deviation [m/s²].
    pub accel_std: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 0,
            t0_us: 1_600_000_000_000_000,
            ground_z: -0.88,
            home: [0.0, 0.0],
            height: 1.0,
            radius: 2.5,
            laps: 4,
            loop_duration: 43.0,
            noise: ProcessNoise::moderate(),
            gyro_std: 0.01,
            accel_std: 0.1,
        }
    }
}

/// A recorded synthetic flight.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticFlight {
    /// Flight name in the official layout, `<traj>/<yaw>/maxSpeed<X>p<Y>`.
    pub name: String,
    /// Poses at 100 Hz.
    pub poses: Vec<Pose>,
    /// Rotor speeds at ~190 Hz.
    pub rotor_rpm: Vec<RotorRpm>,
    /// IMU at 100 Hz (IMU frame).
    pub imu: Vec<Imu>,
    /// Ground height (NED z) [m]: the take-off height, as in `flightNormalizationOffset.csv`.
    pub ground_z: f64,
    /// Take-off point (north, east) [m].
    pub home: [f64; 2],
    /// Largest horizontal speed of the reference [m/s].
    pub max_reference_speed: f64,
}

/// Reference at one instant.
#[derive(Clone, Copy, Debug)]
struct Reference {
    p: Vector3<f64>,
    v: Vector3<f64>,
    a: Vector3<f64>,
    yaw: f64,
    yaw_rate: f64,
    phase: Phase,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// On the ground, rotors off.
    Idle,
    /// Following the position reference.
    Fly,
    /// Descending onto the ground (rotors go off once it rests).
    Land,
}

/// Minimum-jerk blend 0 → 1 over τ ∈ [0, 1] and its first two derivatives in τ.
fn min_jerk(tau: f64) -> (f64, f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let (t2, t3) = (t * t, t * t * t);
    (
        10.0 * t3 - 15.0 * t3 * t + 6.0 * t3 * t2,
        30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2,
        60.0 * t - 180.0 * t2 + 120.0 * t3,
    )
}

/// Rose `r = R cos 2θ` and its first and second θ-derivatives (planar).
fn rose(radius: f64, th: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
    let (s1, c1) = th.sin_cos();
    let (s2, c2) = (2.0 * th).sin_cos();
    let p = [radius * c2 * c1, radius * c2 * s1];
    let d1 = [radius * (-2.0 * s2 * c1 - c2 * s1), radius * (-2.0 * s2 * s1 + c2 * c1)];
    let d2 = [radius * (-5.0 * c2 * c1 + 4.0 * s2 * s1), radius * (-5.0 * c2 * s1 - 4.0 * s2 * c1)];
    (p, d1, d2)
}

/// The whole flight plan as a function of time.
struct Plan {
    cfg: SynthConfig,
    /// Phase boundaries [s].
    t_takeoff: f64,
    t_turn: f64,
    t_loop: f64,
    t_hover: f64,
    t_land: f64,
    t_end: f64,
    /// Loop angular-parameter speed and ramp time.
    omega: f64,
    ramp: f64,
    theta0: f64,
    yaw0: f64,
    yaw_loop: f64,
}

const IDLE_BEFORE: f64 = 2.0;
const TAKEOFF: f64 = 4.0;
const TURN: f64 = 2.0;
const HOVER: f64 = 2.0;
const LAND: f64 = 5.0;
const IDLE_AFTER: f64 = 2.0;
const LOOP_RAMP: f64 = 3.0;
/// The landing reference ends this far below the ground so that the vehicle settles on it.
const LAND_OVERSHOOT: f64 = 0.15;

impl Plan {
    fn new(cfg: SynthConfig) -> Self {
        let t_takeoff = IDLE_BEFORE;
        let t_turn = t_takeoff + TAKEOFF;
        let t_loop = t_turn + TURN;
        let t_hover = t_loop + cfg.loop_duration;
        let t_land = t_hover + HOVER;
        let t_end = t_land + LAND + IDLE_AFTER;
        let ramp = LOOP_RAMP.min(0.5 * cfg.loop_duration);
        // total angle Θ = ω (T − T_ramp) with smoothstep ramps (mean speed ½ during each ramp)
        let omega = 2.0 * PI * cfg.laps as f64 / (cfg.loop_duration - ramp);
        let theta0 = -FRAC_PI_4; // r = 0: the rose starts and ends at its centre
        let (_, d1, _) = rose(cfg.radius, theta0);
        Plan {
            yaw_loop: d1[1].atan2(d1[0]),
            yaw0: 0.0,
            cfg,
            t_takeoff,
            t_turn,
            t_loop,
            t_hover,
            t_land,
            t_end,
            omega,
            ramp,
            theta0,
        }
    }

    /// Loop parameter θ(t) and its derivatives for t in the loop phase (0 ≤ s ≤ T).
    fn theta(&self, s: f64) -> (f64, f64, f64) {
        let (w, tr, big_t) = (self.omega, self.ramp, self.cfg.loop_duration);
        // smoothstep 3τ² − 2τ³ on the speed; its integral is τ³ − τ⁴/2
        let ramp_up = |tau: f64| {
            (tau * tau * tau - 0.5 * tau.powi(4), 3.0 * tau * tau - 2.0 * tau.powi(3), 6.0 * tau - 6.0 * tau * tau)
        };
        if s < tr {
            let (i, v, a) = ramp_up(s / tr);
            (self.theta0 + w * tr * i, w * v, w * a / tr)
        } else if s > big_t - tr {
            let total = w * (big_t - tr);
            let (i, v, a) = ramp_up((big_t - s) / tr);
            (self.theta0 + total - w * tr * i, w * v, -w * a / tr)
        } else {
            (self.theta0 + w * (0.5 * tr + (s - tr)), w, 0.0)
        }
    }

    fn reference(&self, t: f64) -> Reference {
        let c = &self.cfg;
        let ground = Vector3::new(c.home[0], c.home[1], c.ground_z);
        let fly_z = c.ground_z - c.height;
        let hold = |p: Vector3<f64>, yaw: f64, phase| Reference {
            p,
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            yaw,
            yaw_rate: 0.0,
            phase,
        };
        let vertical = |from: f64, to: f64, t0: f64, dur: f64, yaw: f64, phase| {
            let (m, dm, ddm) = min_jerk((t - t0) / dur);
            let dz = to - from;
            Reference {
                p: Vector3::new(c.home[0], c.home[1], from + dz * m),
                v: Vector3::new(0.0, 0.0, dz * dm / dur),
                a: Vector3::new(0.0, 0.0, dz * ddm / (dur * dur)),
                yaw,
                yaw_rate: 0.0,
                phase,
            }
        };
        if t < self.t_takeoff {
            hold(ground, self.yaw0, Phase::Idle)
        } else if t < self.t_turn {
            vertical(c.ground_z, fly_z, self.t_takeoff, TAKEOFF, self.yaw0, Phase::Fly)
        } else if t < self.t_loop {
            let dyaw = wrap_pi(self.yaw_loop - self.yaw0);
            let (m, dm, _) = min_jerk((t - self.t_turn) / TURN);
            Reference {
                yaw: self.yaw0 + dyaw * m,
                yaw_rate: dyaw * dm / TURN,
                ..hold(Vector3::new(c.home[0], c.home[1], fly_z), 0.0, Phase::Fly)
            }
        } else if t < self.t_hover {
            let (th, dth, ddth) = self.theta(t - self.t_loop);
            let (p, d1, d2) = rose(c.radius, th);
            let v = [d1[0] * dth, d1[1] * dth];
            let a = [d2[0] * dth * dth + d1[0] * ddth, d2[1] * dth * dth + d1[1] * ddth];
            // yaw forward: heading of the tangent, which is defined even at rest (|dp/dθ| ≥ R)
            let yaw = d1[1].atan2(d1[0]);
            let yaw_rate = (d1[0] * d2[1] - d1[1] * d2[0]) / (d1[0] * d1[0] + d1[1] * d1[1]) * dth;
            Reference {
                p: Vector3::new(c.home[0] + p[0], c.home[1] + p[1], fly_z),
                v: Vector3::new(v[0], v[1], 0.0),
                a: Vector3::new(a[0], a[1], 0.0),
                yaw,
                yaw_rate,
                phase: Phase::Fly,
            }
        } else if t < self.t_land {
            hold(Vector3::new(c.home[0], c.home[1], fly_z), self.yaw_loop, Phase::Fly)
        } else {
            vertical(fly_z, c.ground_z + LAND_OVERSHOOT, self.t_land, LAND, self.yaw_loop, Phase::Land)
        }
    }

    /// Largest horizontal reference speed, sampled every 10 ms.
    fn max_speed(&self) -> f64 {
        let n = (self.t_end * 100.0) as usize;
        (0..n).map(|k| self.reference(k as f64 * 0.01).v.xy().norm()).fold(0.0, f64::max)
    }
}

/// Flies the plan and records the streams.
pub fn generate(cfg: &SynthConfig) -> SyntheticFlight {
    let plan = Plan::new(cfg.clone());
    let sim_cfg =
        SimConfig { ground_z: Some(cfg.ground_z), noise: cfg.noise.clone(), seed: cfg.seed, ..SimConfig::default() };
    let start = QuadState::at_rest(Vector3::new(cfg.home[0], cfg.home[1], cfg.ground_z), plan.yaw0, 0.0);
    let mut sim = Simulation::new(sim_cfg, start);
    // Sensor noise uses its own stream so that it does not change the flown trajectory.
    let mut sensor_rng = Pcg64::seed_from_u64(cfg.seed ^ 0x5E75_0A11_D00D_F00D);
    let mut gauss = move || -> f64 { sensor_rng.sample(StandardNormal) };

    let dt_ms = 1.0e-3;
    assert!((sim.physics_dt() - dt_ms).abs() < 1e-15, "the recorder assumes a 1 ms physics step");
    let total_ms = (plan.t_end * 1000.0).round() as i64;
    let mut poses = Vec::with_capacity(total_ms as usize / 10 + 1);
    let mut imu = Vec::with_capacity(total_ms as usize / 10 + 1);
    let mut rotor_rpm = Vec::with_capacity(total_ms as usize / 5 + 1);
    // rpm sample k at floor(k · 5.263 ms): intervals of 5 and 6 ms, 190 Hz on average
    let rpm_period_ms = 1000.0 / 190.0;
    let mut next_rpm = 0usize;
    let mut landed_ms = 0i64;
    let mut motors_off = false;
    for ms in 0..=total_ms {
        let t = ms as f64 * 1e-3;
        // record the state at t (before stepping past it)
        let t_us = cfg.t0_us + ms * 1000;
        let s = sim.state();
        if ms % 10 == 0 {
            let q = s.attitude.quaternion();
            poses.push(Pose { t_us, position_ned: s.position.into(), q_body_to_ned: [q.w, q.i, q.j, q.k] });
            let gyro = s.body_rates.map(|w| w + cfg.gyro_std * gauss());
            let f = sim.specific_force_body().map(|a| a + cfg.accel_std * gauss());
            imu.push(Imu { t_us, gyro_imu: body_to_imu(gyro.into()), accel_imu: body_to_imu(f.into()) });
        }
        if ms == (next_rpm as f64 * rpm_period_ms).floor() as i64 {
            // Rounded to f32 as in the real files.
            rotor_rpm.push(RotorRpm { t_us, rpm: s.rotor_rpm.map(|r| r as f32).into() });
            next_rpm += 1;
        }
        if ms == total_ms {
            break;
        }
        // the offboard setpoint for this millisecond
        let r = plan.reference(t);
        let sp = match r.phase {
            Phase::Idle => Setpoint::motors_off(),
            _ if motors_off => Setpoint::motors_off(),
            Phase::Fly | Phase::Land => Setpoint::Position(PositionTarget {
                position: Some(r.p),
                velocity: Some(r.v),
                acceleration: Some(r.a),
                yaw: Some(r.yaw),
                yaw_rate: Some(r.yaw_rate),
                rotor_ff: None,
            }),
        };
        sim.set_setpoint(sp);
        sim.step(dt_ms);
        // disarm once it has rested on the ground for 0.5 s during the landing
        if r.phase == Phase::Land && sim.on_ground() {
            landed_ms += 1;
            motors_off |= landed_ms >= 500;
        } else {
            landed_ms = 0;
        }
    }
    let max_reference_speed = plan.max_speed();
    let tag = format!("{:.1}", max_reference_speed).replace('.', "p");
    SyntheticFlight {
        name: format!("synthClover/yawForward/maxSpeed{tag}"),
        poses,
        rotor_rpm,
        imu,
        ground_z: cfg.ground_z,
        home: cfg.home,
        max_reference_speed,
    }
}

impl SyntheticFlight {
    /// The flight as a [`Flight`]. The normalisation offset is `(home north, home east,
    /// take-off height)`, the official scheme.
    pub fn to_blackbird(&self) -> Flight {
        Flight {
            name: self.name.clone(),
            poses: self.poses.clone(),
            rpm: Some(self.rotor_rpm.clone()),
            imu: Some(self.imu.clone()),
            targets: None,
            offset: Some([self.home[0], self.home[1], self.ground_z]),
        }
    }

    /// Attitude of pose `i` as a unit quaternion.
    pub fn attitude(&self, i: usize) -> UnitQuaternion<f64> {
        let q = self.poses[i].q_body_to_ned;
        crate::frames::unit_quaternion(q)
    }
}

/// Generates the default synthetic flight with `seed` and writes it in the official layout
/// under `dir` (in `dir/<name>`, e.g. `dir/synthClover/yawForward/maxSpeed3p1`). Returns the
/// flight directory.
pub fn write_synthetic_flight(dir: &Path, seed: u64) -> Result<PathBuf, blackbird::WriteError> {
    let flight = generate(&SynthConfig { seed, ..SynthConfig::default() });
    let out = dir.join(&flight.name);
    blackbird::write_flight(&out, &flight.to_blackbird())?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rose_derivatives_match_finite_differences() {
        let h = 1e-5;
        for k in 0..20 {
            let th = -1.0 + 0.37 * k as f64;
            let (_, d1, d2) = rose(2.0, th);
            let (pp, dp, _) = rose(2.0, th + h);
            let (pm, dm, _) = rose(2.0, th - h);
            for i in 0..2 {
                assert!(((pp[i] - pm[i]) / (2.0 * h) - d1[i]).abs() < 1e-6);
                assert!(((dp[i] - dm[i]) / (2.0 * h) - d2[i]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn loop_parameter_is_smooth_and_closes() {
        let plan = Plan::new(SynthConfig::default());
        let big_t = plan.cfg.loop_duration;
        let (th0, w0, _) = plan.theta(0.0);
        let (th1, w1, _) = plan.theta(big_t);
        assert!((th0 - plan.theta0).abs() < 1e-12 && w0.abs() < 1e-12 && w1.abs() < 1e-12);
        assert!((th1 - th0 - 2.0 * PI * plan.cfg.laps as f64).abs() < 1e-9);
        // θ is C¹ across the ramp joins, and θ̇ is the derivative of θ
        for s in [plan.ramp, big_t - plan.ramp, 1.3, 20.0] {
            let h = 1e-6;
            let (a, _, _) = plan.theta(s - h);
            let (b, _, _) = plan.theta(s + h);
            let (_, w, _) = plan.theta(s);
            assert!(((b - a) / (2.0 * h) - w).abs() < 1e-5, "at {s}");
        }
        // the reference is continuous at every phase boundary
        for t in [plan.t_takeoff, plan.t_turn, plan.t_loop, plan.t_hover, plan.t_land] {
            let a = plan.reference(t - 1e-7);
            let b = plan.reference(t + 1e-7);
            assert!((a.p - b.p).norm() < 1e-5 && (a.v - b.v).norm() < 1e-4, "jump at {t}");
            assert!(wrap_pi(a.yaw - b.yaw).abs() < 1e-5, "yaw jump at {t}");
        }
    }
}
