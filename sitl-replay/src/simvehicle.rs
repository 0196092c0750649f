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
use crate::blackbird::Flight;
use crate::replay::{Stream, PX4_CUSTOM_MODE_OFFBOARD};
use crate::quadrotor::{ProcessNoise, QuadState, SimConfig, Simulation};
use crate::telemetry::{self, ImuSample, RpmSample, VehicleSnapshot};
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

impl SimVehicle {
    /// Starts from the logged state `start_at_s` into `flight`: position, attitude and
    /// velocity of that pose. `ground_z` None uses the flight's lowest point (its largest NED z)
    /// as the floor, since the flights start and end on it. `noise` scales
    /// [`ProcessNoise::moderate`] (0: deterministic).
    pub fn from_log(flight: &Flight, start_at_s: f64, ground_z: Option<f64>, noise: f64, seed: u64, speed: f64) -> anyhow::Result<Self> {
        Self::from_log_placed(flight, start_at_s, None, ground_z, noise, seed, speed)
    }

    /// [`from_log`](Self::from_log), but with `place` (NED [m]) given the vehicle starts
    /// there at rest and level, keeping only the log's heading: a ground station's test can
    /// then put the vehicle where its mission starts.
    pub fn from_log_placed(
        flight: &Flight,
        start_at_s: f64,
        place: Option<[f64; 3]>,
        ground_z: Option<f64>,
        noise: f64,
        seed: u64,
        speed: f64,
    ) -> anyhow::Result<Self> {
        if let Some(p) = place {
            anyhow::ensure!(p.iter().all(|c| c.is_finite()), "--place needs three finite numbers N,E,D, got {p:?}");
        }
        anyhow::ensure!(speed > 0.0 && speed.is_finite(), "--speed must be a positive number, got {speed}");
        anyhow::ensure!(noise >= 0.0 && noise.is_finite(), "--noise is a scale of the default process noise and must be >= 0, got {noise}");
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
            noise: ProcessNoise { force_std: m.force_std * noise, torque_std: m.torque_std * noise, rotor_rpm_std: m.rotor_rpm_std * noise, hold: m.hold },
            ground_z: Some(floor),
            seed,
            ..SimConfig::default()
        };
        let q = pose.q_body_to_ned;
        let logged = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        let (p, attitude, v) = match place {
            Some(p) => (Vector3::from(p), UnitQuaternion::from_euler_angles(0.0, 0.0, logged.euler_angles().2), [0.0; 3]),
            None => (Vector3::from(pose.position_ned), logged, v),
        };
        let sim = Simulation::from_log_state(cfg, p, attitude, Vector3::from(v));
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
        let ticks = Stream::ALL.iter().map(|&s| Tick { stream: s, period_us: Some(s.period_us()), next_us: 0 }).collect();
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
        let ticks = Stream::ALL.iter().map(|&s| Tick { stream: s, period_us: Some(s.period_us()), next_us: 0 }).collect();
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
            out.push((s, self.build(s)));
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
            time_unix_us: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64),
            position_ned: st.position.into(),
            velocity_ned: st.velocity.into(),
            q_body_to_ned: [q.w, q.i, q.j, q.k],
            body_rates: w,
            rotor_rpm: Some(RpmSample { time_boot_us: boot_us, rpm: [r[0], r[1], r[2], r[3]] }),
            imu: Some(ImuSample { time_boot_us: boot_us, gyro: w, specific_force: self.sim.specific_force_body().into() }),
            // The runner replaces mode and armed state with the autopilot's.
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode: PX4_CUSTOM_MODE_OFFBOARD,
            system_status: MavState::MAV_STATE_STANDBY,
            has_imu: true,
        }
    }

    /// The current value of `stream` (also for REQUEST_MESSAGE).
    pub fn build(&self, stream: Stream) -> MavMessage {
        telemetry::encode(stream, &self.snapshot()).expect("the simulator fills every stream's data")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quadrotor::Setpoint;

    fn hover_vehicle() -> SimVehicle {
        let cfg = SimConfig::default();
        let sim = Simulation::from_log_state(cfg, Vector3::new(0.0, 0.0, -1.0), UnitQuaternion::identity(), Vector3::zeros());
        SimVehicle::new(sim, 1.0)
    }

    #[test]
    fn placed_vehicle_starts_at_rest_and_level_with_the_log_heading() {
        let yaw = 0.7f64;
        // Tilted and moving in the log; the placement keeps only the heading.
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, yaw);
        let poses = (0..100)
            .map(|i| crate::blackbird::Pose {
                t_us: i * 10_000,
                position_ned: [i as f64 * 0.02, 0.0, -1.0],
                q_body_to_ned: [q.w, q.i, q.j, q.k],
            })
            .collect();
        let f = Flight { name: "t/yawForward/maxSpeed1p0".into(), poses, rpm: None, imu: None, offset: None };
        let v = SimVehicle::from_log_placed(&f, 0.0, Some([3.0, -2.0, -2.5]), None, 0.0, 0, 1.0).unwrap();
        let s = v.sim().state();
        assert_eq!(s.position, Vector3::new(3.0, -2.0, -2.5));
        assert_eq!(s.velocity, Vector3::zeros());
        assert!((s.attitude.euler_angles().2 - yaw).abs() < 1e-9);
        assert!(!v.start().on_ground && v.start().position == [3.0, -2.0, -2.5]);
        assert!(SimVehicle::from_log_placed(&f, 0.0, Some([f64::NAN, 0.0, 0.0]), None, 0.0, 0, 1.0).is_err());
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
