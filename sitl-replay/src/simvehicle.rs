//! The `--sim` vehicle: a [`Simulation`] started from a logged state, flying what the
//! autopilot asks ([`crate::autopilot::Autopilot::guidance`]), and its telemetry built from the
//! simulated state with the same message set and default rates as the replay
//! ([`crate::replay::Stream`]).
//!
//! Time: the runner advances the simulation to `wall time × speed`; the boot clock the
//! messages carry is simulated time divided by the speed (like the replay's), so a ground
//! station sees a clock that advances with its own. Pure apart from the simulation's seeded
//! noise: no sockets, no clocks.

use crate::autopilot::VehicleView;
use crate::replay::{Stream, PX4_CUSTOM_MODE_OFFBOARD};
use crate::telemetry::{self, ImuSample, RpmSample, TargetSample, VehicleSnapshot};
use blackbird::log::Flight;
use blackbird::quadrotor::{ProcessNoise, QuadState, Setpoint, SimConfig, Simulation};
use mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag, MavState};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Where and how the simulation starts, for the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimStart {
    /// Log time of the state taken [s after the first pose].
    pub log_time_s: f64,
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    /// Quaternion body → NED (w, x, y, z).
    pub attitude: [f64; 4],
    /// Ground plane height (NED z) [m], if any.
    pub ground_z: Option<f64>,
    pub on_ground: bool,
    pub seed: u64,
    /// Process-noise scale (1 = [`ProcessNoise::moderate`]).
    pub noise: f64,
}

/// Per-stream schedule in simulated microseconds.
#[derive(Debug, Clone)]
struct Tick {
    stream: Stream,
    /// None: stopped by SET_MESSAGE_INTERVAL -1.
    period_us: Option<i64>,
    next_us: i64,
}

/// The simulated vehicle and its telemetry schedule.
pub struct SimVehicle {
    sim: Simulation,
    speed: f64,
    ticks: Vec<Tick>,
    start: SimStart,
}

/// Where `--place` puts the simulated vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement {
    /// At rest and level at this NED position [m], with the log's heading.
    AtRest([f64; 3]),
    /// In flight: NED position [m] and velocity [m/s], attitude `w, x, y, z` (body → NED)
    /// and body rates [rad/s], the layout of a learned mission's start state.
    InFlight { position: [f64; 3], velocity: [f64; 3], attitude: [f64; 4], body_rates: [f64; 3] },
}

impl Placement {
    /// From `--place`'s numbers: 3 (N,E,D) or 13 (a full state).
    pub fn parse(n: &[f64]) -> anyhow::Result<Placement> {
        match *n {
            [a, b, c] => Ok(Placement::AtRest([a, b, c])),
            [x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r] => {
                let norm = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
                anyhow::ensure!(
                    (norm - 1.0).abs() < 1e-3,
                    "--place: the attitude quaternion qw,qx,qy,qz has norm {norm:.4}; it must be a unit quaternion"
                );
                Ok(Placement::InFlight {
                    position: [x, y, z],
                    velocity: [vx, vy, vz],
                    attitude: [qw, qx, qy, qz],
                    body_rates: [p, q, r],
                })
            }
            _ => anyhow::bail!(
                "--place takes 3 numbers N,E,D (at rest) or 13 (x,y,z,vx,vy,vz,qw,qx,qy,qz,p,q,r: in flight), got {}",
                n.len()
            ),
        }
    }

    fn numbers(&self) -> Vec<f64> {
        match self {
            Placement::AtRest(p) => p.to_vec(),
            Placement::InFlight { position, velocity, attitude, body_rates } => {
                position.iter().chain(velocity).chain(attitude).chain(body_rates).copied().collect()
            }
        }
    }
}

impl SimVehicle {
    /// Starts from the logged state `start_at_s` into `flight`: position, attitude and
    /// velocity of that pose. `ground_z` None uses the flight's lowest point (its largest NED z)
    /// as the floor, since the flights start and end on it. `noise` scales
    /// [`ProcessNoise::moderate`] (0: deterministic).
    pub fn from_log(
        flight: &Flight,
        start_at_s: f64,
        ground_z: Option<f64>,
        noise: f64,
        seed: u64,
        speed: f64,
    ) -> anyhow::Result<Self> {
        Self::from_log_placed(flight, start_at_s, None, ground_z, noise, seed, speed)
    }

    /// [`from_log`](Self::from_log), but with `place` given the vehicle starts there (see
    /// [`Placement`]): a ground station's test can then put the vehicle where its mission
    /// starts.
    pub fn from_log_placed(
        flight: &Flight,
        start_at_s: f64,
        place: Option<Placement>,
        ground_z: Option<f64>,
        noise: f64,
        seed: u64,
        speed: f64,
    ) -> anyhow::Result<Self> {
        if let Some(p) = &place {
            let numbers = p.numbers();
            anyhow::ensure!(numbers.iter().all(|c| c.is_finite()), "--place needs finite numbers, got {numbers:?}");
        }
        anyhow::ensure!(speed > 0.0 && speed.is_finite(), "--speed must be a positive number, got {speed}");
        anyhow::ensure!(
            noise >= 0.0 && noise.is_finite(),
            "--noise is a scale of the default process noise and must be >= 0, got {noise}"
        );
        let t = flight.start_us() + (start_at_s * 1e6).round() as i64;
        anyhow::ensure!(
            start_at_s >= 0.0 && t <= flight.end_us(),
            "--start-at {start_at_s} s is outside the log, which lasts {:.3} s",
            flight.duration_us() as f64 * 1e-6
        );
        let i = flight.pose_index_at(t).unwrap_or(0);
        let pose = &flight.poses[i];
        let v = flight.velocities_ned()[i];
        let floor = ground_z.unwrap_or_else(|| flight.poses.iter().map(|p| p.position_ned[2]).fold(f64::MIN, f64::max));
        let m = ProcessNoise::moderate();
        let cfg = SimConfig {
            noise: ProcessNoise {
                force_std: m.force_std * noise,
                torque_std: m.torque_std * noise,
                rotor_rpm_std: m.rotor_rpm_std * noise,
                hold: m.hold,
            },
            ground_z: Some(floor),
            seed,
            ..SimConfig::default()
        };
        let q = pose.q_body_to_ned;
        let logged = blackbird::frames::unit_quaternion(q);
        let (p, attitude, v, rates) = match place {
            Some(Placement::AtRest(p)) => (
                Vector3::from(p),
                UnitQuaternion::from_euler_angles(0.0, 0.0, logged.euler_angles().2),
                [0.0; 3],
                [0.0; 3],
            ),
            Some(Placement::InFlight { position, velocity, attitude, body_rates }) => {
                let [w, x, y, z] = attitude;
                (
                    Vector3::from(position),
                    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
                    velocity,
                    body_rates,
                )
            }
            None => (Vector3::from(pose.position_ned), logged, v, [0.0; 3]),
        };
        let mut sim = Simulation::from_log_state(cfg, p, attitude, Vector3::from(v));
        sim.set_body_rates(Vector3::from(rates));
        let a = sim.state().attitude;
        let start = SimStart {
            log_time_s: (pose.t_us - flight.start_us()) as f64 * 1e-6,
            position: p.into(),
            velocity: v,
            attitude: [a.w, a.i, a.j, a.k],
            ground_z: Some(floor),
            on_ground: sim.on_ground(),
            seed,
            noise,
        };
        let ticks =
            Stream::ALL.iter().map(|&s| Tick { stream: s, period_us: Some(s.period_us()), next_us: 0 }).collect();
        Ok(SimVehicle { sim, speed, ticks, start })
    }

    /// A vehicle around an existing simulation (tests).
    pub fn new(sim: Simulation, speed: f64) -> Self {
        let s = sim.state().clone();
        let start = SimStart {
            position: s.position.into(),
            velocity: s.velocity.into(),
            attitude: [s.attitude.w, s.attitude.i, s.attitude.j, s.attitude.k],
            on_ground: sim.on_ground(),
            ..Default::default()
        };
        let ticks =
            Stream::ALL.iter().map(|&s| Tick { stream: s, period_us: Some(s.period_us()), next_us: 0 }).collect();
        SimVehicle { sim, speed, ticks, start }
    }

    pub fn start(&self) -> &SimStart {
        &self.start
    }

    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    pub fn sim_mut(&mut self) -> &mut Simulation {
        &mut self.sim
    }

    /// Simulated time [µs].
    pub fn time_us(&self) -> u64 {
        (self.sim.time() * 1e6).round() as u64
    }

    /// The playback speed.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// What the autopilot sees.
    pub fn view(&self) -> VehicleView {
        let s = self.sim.state();
        VehicleView { position: s.position, attitude: s.attitude, on_ground: self.sim.on_ground() }
    }

    /// Changes a stream's period (`interval_us` in wall time: > 0 set, 0 default, -1 stop).
    /// Returns false if the stream is not one of ours.
    pub fn set_interval(&mut self, stream: Stream, interval_us: i64) -> bool {
        let speed = self.speed;
        let now = self.time_us() as i64;
        let Some(t) = self.ticks.iter_mut().find(|t| t.stream == stream) else { return false };
        t.period_us = match interval_us {
            -1 => None,
            0 => Some(stream.period_us()),
            // Wall interval → simulated interval.
            n => Some(((n as f64) * speed).round().max(1.0) as i64),
        };
        t.next_us = now;
        true
    }

    /// The messages due at the current simulated time (each stream at most once per call).
    pub fn due(&mut self) -> Vec<(Stream, MavMessage)> {
        let now = self.time_us() as i64;
        let mut out = Vec::new();
        for k in 0..self.ticks.len() {
            let t = &mut self.ticks[k];
            let Some(p) = t.period_us else { continue };
            if t.next_us > now {
                continue;
            }
            // Skip ticks missed by a late call rather than bursting them out.
            t.next_us += p * (1 + (now - t.next_us) / p);
            let s = t.stream;
            // No target to report outside offboard position control.
            if let Some(m) = self.build(s) {
                out.push((s, m));
            }
        }
        out
    }

    /// Simulated time of the next due message [µs].
    pub fn next_due_us(&self) -> Option<u64> {
        self.ticks.iter().filter(|t| t.period_us.is_some()).map(|t| t.next_us.max(0) as u64).min()
    }

    fn boot_us(&self) -> u64 {
        (self.sim.time() * 1e6 / self.speed) as u64
    }

    /// The simulated state as telemetry sees it.
    pub fn snapshot(&self) -> VehicleSnapshot {
        let st: &QuadState = self.sim.state();
        let boot_us = self.boot_us();
        let q = st.attitude;
        let w: [f64; 3] = st.body_rates.into();
        let r = st.rotor_rpm;
        VehicleSnapshot {
            time_boot_us: boot_us,
            // The simulator has no log time: the wall clock.
            time_unix_us: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_micros() as u64),
            position_ned: st.position.into(),
            velocity_ned: st.velocity.into(),
            q_body_to_ned: [q.w, q.i, q.j, q.k],
            body_rates: w,
            rotor_rpm: Some(RpmSample { time_boot_us: boot_us, rpm: [r[0], r[1], r[2], r[3]] }),
            imu: Some(ImuSample {
                time_boot_us: boot_us,
                gyro: w,
                specific_force: self.sim.specific_force_body().into(),
            }),
            target: self.target(),
            // The runner replaces mode and armed state with the autopilot's.
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode: PX4_CUSTOM_MODE_OFFBOARD,
            system_status: MavState::MAV_STATE_STANDBY,
            has_imu: true,
        }
    }

    /// The current value of `stream` (also for REQUEST_MESSAGE); `None` only for
    /// POSITION_TARGET_LOCAL_NED while no position target is flown.
    pub fn build(&self, stream: Stream) -> Option<MavMessage> {
        telemetry::encode(stream, &self.snapshot())
    }

    /// The position target the controller tracks, with the heading it holds.
    fn target(&self) -> Option<TargetSample> {
        let Setpoint::Position(t) = self.sim.setpoint() else { return None };
        let v3 = |v: Option<Vector3<f64>>| v.map_or([0.0; 3], Into::into);
        Some(TargetSample {
            position: t.position?.into(),
            velocity: v3(t.velocity),
            acceleration: v3(t.acceleration),
            yaw: self.sim.controller().yaw_hold(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use blackbird::quadrotor::Setpoint;

    fn hover_vehicle() -> SimVehicle {
        let cfg = SimConfig::default();
        let sim =
            Simulation::from_log_state(cfg, Vector3::new(0.0, 0.0, -1.0), UnitQuaternion::identity(), Vector3::zeros());
        SimVehicle::new(sim, 1.0)
    }

    /// A logged flight of poses alone.
    fn poses_only(poses: Vec<blackbird::log::Pose>) -> Flight {
        Flight { name: "t/yawForward/maxSpeed1p0".into(), poses, rpm: None, imu: None, targets: None, offset: None }
    }

    #[test]
    fn placed_vehicle_starts_at_rest_and_level_with_the_log_heading() {
        let yaw = 0.7f64;
        // Tilted and moving in the log; the placement keeps only the heading.
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, yaw);
        let poses = (0..100)
            .map(|i| blackbird::log::Pose {
                t_us: i * 10_000,
                position_ned: [i as f64 * 0.02, 0.0, -1.0],
                q_body_to_ned: [q.w, q.i, q.j, q.k],
            })
            .collect();
        let f = poses_only(poses);
        let v = SimVehicle::from_log_placed(&f, 0.0, Some(Placement::AtRest([3.0, -2.0, -2.5])), None, 0.0, 0, 1.0)
            .unwrap();
        let s = v.sim().state();
        assert_eq!(s.position, Vector3::new(3.0, -2.0, -2.5));
        assert_eq!(s.velocity, Vector3::zeros());
        assert!((s.attitude.euler_angles().2 - yaw).abs() < 1e-9);
        assert!(!v.start().on_ground && v.start().position == [3.0, -2.0, -2.5]);
        assert!(SimVehicle::from_log_placed(&f, 0.0, Some(Placement::AtRest([f64::NAN, 0.0, 0.0])), None, 0.0, 0, 1.0)
            .is_err());
    }

    #[test]
    fn placed_in_flight_it_starts_in_the_given_state_and_a_pause_keeps_it_there() {
        let poses = (0..100)
            .map(|i| blackbird::log::Pose {
                t_us: i * 10_000,
                position_ned: [0.0, 0.0, -1.0],
                q_body_to_ned: [1.0, 0.0, 0.0, 0.0],
            })
            .collect();
        let f = poses_only(poses);
        let q = UnitQuaternion::from_euler_angles(0.1, 0.05, 1.2);
        let n = [1.0, 2.0, -1.5, 1.3, -0.4, 0.1, q.w, q.i, q.j, q.k, 0.2, -0.1, -2.0];
        let place = Placement::parse(&n).unwrap();
        let mut v = SimVehicle::from_log_placed(&f, 0.0, Some(place), Some(10.0), 0.0, 0, 1.0).unwrap();
        let s0 = v.sim().state().clone();
        assert_eq!(s0.position, Vector3::new(1.0, 2.0, -1.5));
        assert_eq!(s0.velocity, Vector3::new(1.3, -0.4, 0.1));
        assert!(s0.attitude.angle_to(&q) < 1e-9);
        assert_eq!(s0.body_rates, Vector3::new(0.2, -0.1, -2.0));
        v.sim_mut().pause(0.5);
        assert_eq!(v.sim().state().position, s0.position);
        assert!((v.sim().time() - 0.5).abs() < 1e-9, "the clock runs on");
        v.sim_mut().step(0.1);
        assert!((v.sim().state().position - s0.position).norm() > 0.05, "and it flies on from there");
        // Neither 4 numbers nor a quaternion that is not one.
        assert!(Placement::parse(&[1.0, 2.0, 3.0, 4.0]).is_err());
        let mut bad = n;
        bad[6] = 2.0;
        assert!(Placement::parse(&bad).unwrap_err().to_string().contains("unit quaternion"));
    }

    #[test]
    fn telemetry_comes_from_the_state_at_the_stream_rates() {
        let mut v = hover_vehicle();
        let mut counts = std::collections::BTreeMap::new();
        for _ in 0..1000 {
            v.sim_mut().step(0.001);
            for (s, m) in v.due() {
                *counts.entry(s).or_insert(0) += 1;
                if let MavMessage::ESC_STATUS(e) = &m {
                    let hover = v.sim().hover_rpm();
                    assert!(e.rpm.iter().all(|r| ((*r as f64) - hover).abs() < 0.05 * hover), "{:?} vs {hover}", e.rpm);
                }
                if let MavMessage::HIGHRES_IMU(i) = &m {
                    assert!((i.zacc + 9.81).abs() < 0.2, "hover specific force is -g: {}", i.zacc);
                }
            }
        }
        // 1 s: ticks at 0 and every period up to and including 1 s.
        assert_eq!(counts[&Stream::Attitude], 51);
        assert_eq!(counts[&Stream::LocalPositionNed], 41);
        assert_eq!(counts[&Stream::EscStatus], 26);
        assert_eq!(counts[&Stream::Heartbeat], 2);
        // SET_MESSAGE_INTERVAL at 10 Hz.
        assert!(v.set_interval(Stream::LocalPositionNed, 100_000));
        let mut n = 0;
        for _ in 0..1000 {
            v.sim_mut().step(0.001);
            n += v.due().iter().filter(|(s, _)| *s == Stream::LocalPositionNed).count();
        }
        // From 1.0 s (restarted there) to 2.0 s inclusive.
        assert_eq!(n, 11);
        v.set_interval(Stream::LocalPositionNed, -1);
        v.sim_mut().step(0.5);
        assert!(v.due().iter().all(|(s, _)| *s != Stream::LocalPositionNed));
        v.sim_mut().set_setpoint(Setpoint::motors_off());
    }
}
