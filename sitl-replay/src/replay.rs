//! The replay schedule: which telemetry message goes out when, built from which log sample.
//!
//! [`Schedule`] is a pure iterator over [`Event`]s — no sockets, no clocks — so the timing and
//! the values can be unit-tested directly; [`crate::runner`] only sleeps until each event's wall
//! time and sends it. All timing is in *log time*: a stream at 50 Hz emits one message every
//! 20 ms of the flight, which at `--speed 10` is every 2 ms of wall time.
//!
//! What each message carries (all from the flight, nothing invented beyond the fields a mocap
//! log cannot know):
//!
//! | message | log rate | source |
//! |---|---|---|
//! | HEARTBEAT | 1 Hz | quadrotor, PX4, OFFBOARD custom mode; armed while any rotor turns faster than [`ARMED_RPM`] (always armed for flights without rpm) |
//! | SYS_STATUS | 1 Hz | gyro, accelerometer and mocap present and healthy; battery unknown |
//! | SYSTEM_TIME | 1 Hz | `time_unix_usec` = the log's own Unix time of the current pose (so a receiver can line the replay up with the original log) |
//! | ATTITUDE, ATTITUDE_QUATERNION | 50 Hz | latest pose: quaternion as logged (sign-continuous), Euler angles from it, body rates by central differences of attitude |
//! | LOCAL_POSITION_NED | 40 Hz | latest pose: position as logged, velocity by central differences |
//! | ODOMETRY | 40 Hz | latest pose; frame LOCAL_NED, child frame BODY_FRD (velocity in body axes), estimator MOCAP |
//! | ESC_STATUS | 25 Hz | latest logged rpm sample, rounded to whole rpm (not interpolated); flights with rpm only |
//! | HIGHRES_IMU | 50 Hz | latest logged IMU sample, rotated from the IMU frame into body FRD; flights with IMU only |
//! | POSITION_TARGET_LOCAL_NED | 50 Hz | not replayed: a log holds no controller target (the simulator sends its own) |
//!
//! Every pose-based message uses the *latest sample at or before* the tick (sample and hold, as
//! an autopilot publishes its latest estimate), so the values are exactly logged values.
//! Timestamps: `time_boot_ms` / `time_usec` are a boot clock, `boot_us = (t_sample - t_first_pose
//! + loops × window) / speed` ([`boot_time_us`]): the log time of the sample relative to the
//! flight's first pose, divided by the speed, so it advances with wall time and keeps growing
//! across `--loop` passes. Positions are the logged NED positions; with
//! [`ReplayConfig::subtract_offset`] the flight's `flightNormalizationOffset.csv` is subtracted.

use crate::telemetry::{self, ImuSample, RpmSample, VehicleSnapshot};
use blackbird::log::Flight;
use mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag, MavState};

/// A rotor turning faster than this [rpm] counts as spinning, so the vehicle reports armed.
/// In flight the Blackbird rotors stay above ~1,300 rpm; at rest the log says exactly 0.
pub const ARMED_RPM: f32 = 500.0;
/// An rpm or IMU sample older than this [µs] at a tick is stale and the tick is skipped (the
/// logs have gaps of at most ~16 ms, so this only triggers at the ends of a stream).
pub const STALE_US: i64 = 100_000;
/// PX4 custom mode for OFFBOARD (main mode 6 in bits 16-23): the Blackbird flights were flown
/// from an offboard trajectory tracker.
pub const PX4_CUSTOM_MODE_OFFBOARD: u32 = 6 << 16;

/// The telemetry streams, in the order they are emitted when due at the same instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    Heartbeat,
    SysStatus,
    SystemTime,
    Attitude,
    AttitudeQuaternion,
    LocalPositionNed,
    Odometry,
    EscStatus,
    HighresImu,
    /// The simulator's controller target; a replayed log has none.
    PositionTargetLocalNed,
}

impl Stream {
    /// Every stream.
    pub const ALL: [Stream; 10] = [
        Stream::Heartbeat,
        Stream::SysStatus,
        Stream::SystemTime,
        Stream::Attitude,
        Stream::AttitudeQuaternion,
        Stream::LocalPositionNed,
        Stream::Odometry,
        Stream::EscStatus,
        Stream::HighresImu,
        Stream::PositionTargetLocalNed,
    ];

    /// Rate in log time, Hz.
    pub fn rate_hz(self) -> f64 {
        match self {
            Stream::Heartbeat | Stream::SysStatus | Stream::SystemTime => 1.0,
            Stream::Attitude | Stream::AttitudeQuaternion | Stream::HighresImu | Stream::PositionTargetLocalNed => 50.0,
            Stream::LocalPositionNed | Stream::Odometry => 40.0,
            Stream::EscStatus => 25.0,
        }
    }

    /// Period in log microseconds.
    pub fn period_us(self) -> i64 {
        (1e6 / self.rate_hz()).round() as i64
    }

    /// The MAVLink message id the stream sends (SET_MESSAGE_INTERVAL and REQUEST_MESSAGE
    /// name streams by it).
    pub fn message_id(self) -> u32 {
        match self {
            Stream::Heartbeat => 0,
            Stream::SysStatus => 1,
            Stream::SystemTime => 2,
            Stream::Attitude => 30,
            Stream::AttitudeQuaternion => 31,
            Stream::LocalPositionNed => 32,
            Stream::Odometry => 331,
            Stream::EscStatus => 291,
            Stream::HighresImu => 105,
            Stream::PositionTargetLocalNed => 85,
        }
    }

    /// The stream that sends message `id`.
    pub fn from_message_id(id: u32) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.message_id() == id)
    }

    /// The MAVLink message name the stream sends.
    pub fn message_name(self) -> &'static str {
        match self {
            Stream::Heartbeat => "HEARTBEAT",
            Stream::SysStatus => "SYS_STATUS",
            Stream::SystemTime => "SYSTEM_TIME",
            Stream::Attitude => "ATTITUDE",
            Stream::AttitudeQuaternion => "ATTITUDE_QUATERNION",
            Stream::LocalPositionNed => "LOCAL_POSITION_NED",
            Stream::Odometry => "ODOMETRY",
            Stream::EscStatus => "ESC_STATUS",
            Stream::HighresImu => "HIGHRES_IMU",
            Stream::PositionTargetLocalNed => "POSITION_TARGET_LOCAL_NED",
        }
    }
}

/// What to replay and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Playback speed; 1 is real time, 10 is ten times faster.
    pub speed: f64,
    /// Log seconds to skip from the first pose.
    pub start_at_s: f64,
    /// Log seconds to replay from `start_at_s` (to the end of the log when `None`).
    pub duration_s: Option<f64>,
    /// Start again from `start_at_s` after the end instead of stopping.
    pub looping: bool,
    /// Subtract the flight's normalisation offset from positions (no-op without one).
    pub subtract_offset: bool,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self { speed: 1.0, start_at_s: 0.0, duration_s: None, looping: false, subtract_offset: false }
    }
}

/// Why a replay cannot start.
#[derive(Debug, thiserror::Error)]
pub enum ScheduleError {
    #[error("--speed must be a positive number, got {0}")]
    Speed(f64),
    #[error(
        "--start-at {start_s} s is outside the log, which lasts {duration_s:.3} s; pick a start between 0 and that"
    )]
    StartAt { start_s: f64, duration_s: f64 },
    #[error("--duration must be a positive number of seconds, got {0}")]
    Duration(f64),
}

/// One message due at a point of the replay.
#[derive(Debug, Clone)]
pub struct Event {
    /// Log microseconds since the replay started (across loops); wall time is this / speed.
    pub elapsed_us: u64,
    /// The stream it belongs to.
    pub stream: Stream,
    /// Unix µs of the log sample the message was built from.
    pub sample_t_us: i64,
    /// Which pass over the window (0 for the first).
    pub loop_index: u64,
    /// The message.
    pub msg: MavMessage,
}

/// The boot clock for a sample `log_elapsed_us` after the flight's first pose (loops
/// included), at `speed`: the value sent as `time_usec`; `time_boot_ms` is this / 1000.
pub fn boot_time_us(log_elapsed_us: i64, speed: f64) -> u64 {
    (log_elapsed_us.max(0) as f64 / speed).floor() as u64
}

/// Iterator over the replay's events in time order. See the module docs for what is sent.
#[derive(Debug)]
pub struct Schedule {
    flight: Flight,
    speed: f64,
    velocities: Vec<[f64; 3]>,
    rates: Vec<[f64; 3]>,
    /// Window in absolute log µs.
    window_start: i64,
    window_len: i64,
    looping: bool,
    loop_index: u64,
    /// Next tick of each active stream, µs after the window start.
    next_tick: Vec<(Stream, i64)>,
    /// Period of each stream in `next_tick` [log µs]; `None`: stopped (SET_MESSAGE_INTERVAL -1).
    periods: Vec<Option<i64>>,
    /// Tick of the last event returned [µs after the window start].
    cursor: i64,
}

impl Schedule {
    /// A schedule over `flight`. Streams whose data the flight lacks (ESC without rpm,
    /// HIGHRES_IMU without IMU) are left out.
    pub fn new(flight: Flight, config: &ReplayConfig) -> Result<Schedule, ScheduleError> {
        if !(config.speed > 0.0 && config.speed.is_finite()) {
            return Err(ScheduleError::Speed(config.speed));
        }
        let flight = if config.subtract_offset { flight.normalized() } else { flight };
        let duration_us = flight.duration_us();
        let start_us = (config.start_at_s * 1e6).round() as i64;
        // `is_nan` too: a NaN start would otherwise slip past both comparisons.
        if config.start_at_s.is_nan() || config.start_at_s < 0.0 || start_us >= duration_us.max(1) {
            return Err(ScheduleError::StartAt { start_s: config.start_at_s, duration_s: duration_us as f64 * 1e-6 });
        }
        let mut window_len = duration_us - start_us;
        if let Some(d) = config.duration_s {
            if !(d > 0.0 && d.is_finite()) {
                return Err(ScheduleError::Duration(d));
            }
            window_len = window_len.min((d * 1e6).round() as i64);
        }
        let streams = Stream::ALL
            .into_iter()
            .filter(|s| match s {
                Stream::EscStatus => flight.rpm.is_some(),
                Stream::HighresImu => flight.imu.is_some(),
                // A log holds no controller target.
                Stream::PositionTargetLocalNed => false,
                _ => true,
            })
            .map(|s| (s, 0))
            .collect::<Vec<_>>();
        Ok(Schedule {
            periods: streams.iter().map(|(s, _)| Some(s.period_us())).collect(),
            cursor: 0,
            velocities: flight.velocities_ned(),
            rates: flight.body_rates(),
            window_start: flight.start_us() + start_us,
            window_len,
            looping: config.looping,
            loop_index: 0,
            next_tick: streams,
            speed: config.speed,
            flight,
        })
    }

    /// The flight being replayed (offset already subtracted when configured).
    pub fn flight(&self) -> &Flight {
        &self.flight
    }

    /// Streams this schedule emits.
    pub fn streams(&self) -> Vec<Stream> {
        self.next_tick.iter().map(|(s, _)| *s).collect()
    }

    /// Length of one pass in log µs.
    pub fn window_len_us(&self) -> i64 {
        self.window_len
    }

    /// Completed passes so far.
    pub fn loops_completed(&self) -> u64 {
        self.loop_index
    }

    /// The playback speed.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Changes a stream's rate (SET_MESSAGE_INTERVAL): `interval_us` is wall time (the ground
    /// station's clock), so the log-time period is `interval × speed`; 0 restores the default
    /// rate and -1 stops the stream. Returns false for a stream this flight does not send.
    pub fn set_interval(&mut self, stream: Stream, interval_us: i64) -> bool {
        let Some(k) = self.next_tick.iter().position(|(s, _)| *s == stream) else { return false };
        self.periods[k] = match interval_us {
            -1 => None,
            0 => Some(stream.period_us()),
            n => Some(((n as f64) * self.speed).round().max(1.0) as i64),
        };
        // Continue from where the replay is, at the new rate.
        self.next_tick[k].1 = if self.periods[k].is_some() { self.cursor } else { i64::MAX };
        true
    }

    /// The message of `stream` at `elapsed_us` log µs into the replay (REQUEST_MESSAGE).
    pub fn build_at(&self, stream: Stream, elapsed_us: u64) -> Option<MavMessage> {
        let tick = (elapsed_us as i64) % self.window_len.max(1);
        self.build(stream, self.window_start + tick).map(|(m, _)| m)
    }

    /// The logged pose and velocity at `elapsed_us` log µs into the replay, and whether the
    /// rotors were stopped then (known only for flights with rpm).
    pub fn state_at(&self, elapsed_us: u64) -> (blackbird::log::Pose, [f64; 3], bool) {
        let tick = (elapsed_us as i64) % self.window_len.max(1);
        let t = self.window_start + tick;
        let i = self.flight.pose_index_at(t).unwrap_or(0);
        let stopped = self.rpm_at(t).is_some_and(|s| s.rpm.iter().all(|r| *r <= ARMED_RPM));
        (self.flight.poses[i], self.velocities[i], stopped)
    }

    /// Boot clock for a log sample in the current pass.
    fn boot_us(&self, sample_t_us: i64) -> u64 {
        let elapsed = sample_t_us - self.flight.start_us() + self.loop_index as i64 * self.window_len;
        boot_time_us(elapsed, self.speed)
    }

    /// The latest rpm sample at or before absolute log time `t`.
    fn rpm_at(&self, t: i64) -> Option<&blackbird::log::RotorRpm> {
        Some(&self.flight.rpm.as_deref()?[self.flight.rpm_index_at(t)?])
    }

    /// Whether `sample_t_us` is fresh at `t` and inside the window.
    fn fresh(&self, sample_t_us: i64, t: i64) -> bool {
        sample_t_us >= self.window_start && t - sample_t_us <= STALE_US
    }

    /// Builds the message for `stream` at absolute log time `t`, or `None` when the stream has
    /// no fresh sample there. Returns the message and the time of the sample it used.
    fn build(&self, stream: Stream, t: i64) -> Option<(MavMessage, i64)> {
        let f = &self.flight;
        let i = f.pose_index_at(t)?;
        let pose = &f.poses[i];
        let rpm = self.rpm_at(t);
        // Without rotor data we cannot tell when the motors ran; the log is of a flight, so
        // report armed throughout.
        let armed = f.rpm.is_none() || rpm.is_some_and(|s| s.rpm.iter().any(|r| *r > ARMED_RPM));
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let rpm = rpm.filter(|s| self.fresh(s.t_us, t));
        let imu = f.imu.as_deref().and_then(|imu| Some(&imu[f.imu_index_at(t)?])).filter(|s| self.fresh(s.t_us, t));
        let sample_t_us = match stream {
            Stream::EscStatus => rpm?.t_us,
            Stream::HighresImu => imu?.t_us,
            _ => pose.t_us,
        };
        let snapshot = VehicleSnapshot {
            time_boot_us: self.boot_us(pose.t_us),
            // The log's own Unix time of the pose.
            time_unix_us: pose.t_us as u64,
            position_ned: pose.position_ned,
            velocity_ned: self.velocities[i],
            q_body_to_ned: pose.q_body_to_ned,
            body_rates: self.rates[i],
            rotor_rpm: rpm.map(|s| RpmSample { time_boot_us: self.boot_us(s.t_us), rpm: s.rpm.map(f64::from) }),
            imu: imu.map(|s| ImuSample {
                time_boot_us: self.boot_us(s.t_us),
                gyro: s.gyro_body(),
                specific_force: s.accel_body(),
            }),
            base_mode,
            custom_mode: PX4_CUSTOM_MODE_OFFBOARD,
            system_status: if armed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY },
            has_imu: f.imu.is_some(),
            target: None,
        };
        Some((telemetry::encode(stream, &snapshot)?, sample_t_us))
    }
}

impl Iterator for Schedule {
    type Item = Event;

    fn next(&mut self) -> Option<Event> {
        if self.periods.iter().all(Option::is_none) {
            // Every stream stopped by SET_MESSAGE_INTERVAL: nothing will ever be due.
            return None;
        }
        loop {
            // The stream due first; ties go to the stream listed first in `Stream`.
            let (k, &(stream, tick)) = self.next_tick.iter().enumerate().min_by_key(|(_, (s, t))| (*t, *s))?;
            // The last pass includes a tick exactly at the window end; a looping replay stops
            // the pass just before it, because the next pass starts with the same instant.
            let past_end = if self.looping { tick >= self.window_len } else { tick > self.window_len };
            if past_end {
                if !self.looping {
                    return None;
                }
                self.loop_index += 1;
                for ((_, t), p) in self.next_tick.iter_mut().zip(&self.periods) {
                    *t = if p.is_some() { 0 } else { i64::MAX };
                }
                self.cursor = 0;
                continue;
            }
            let Some(period) = self.periods[k] else {
                // Only stopped streams are left in this pass.
                self.next_tick[k].1 = i64::MAX;
                continue;
            };
            self.next_tick[k].1 = tick + period;
            self.cursor = tick;
            if let Some((msg, sample_t_us)) = self.build(stream, self.window_start + tick) {
                return Some(Event {
                    elapsed_us: (self.loop_index as i64 * self.window_len + tick) as u64,
                    stream,
                    sample_t_us,
                    loop_index: self.loop_index,
                    msg,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use blackbird::log::{Imu, Pose, RotorRpm};
    use mavlink::dialects::ardupilotmega::MavType;
    use std::collections::BTreeMap;

    /// 10 s at 100 Hz moving north at 1 m/s; rotors off for the first 2 s; IMU at 100 Hz.
    fn flight(with_rpm: bool, with_imu: bool) -> Flight {
        let t0 = 1_500_000_000_000_000i64;
        let poses = (0..=1000)
            .map(|i| Pose {
                t_us: t0 + i * 10_000,
                position_ned: [i as f64 * 0.01, 2.0, -1.0],
                q_body_to_ned: [1.0, 0.0, 0.0, 0.0],
            })
            .collect();
        let rpm = with_rpm.then(|| {
            (0..2000)
                .map(|i| RotorRpm {
                    t_us: t0 - 100_000 + i * 5_300,
                    rpm: if i * 5_300 < 2_100_000 { [0.0; 4] } else { [10_000.4, 10_100.0, 9_900.6, 10_000.0] },
                })
                .collect()
        });
        let imu = with_imu.then(|| {
            (0..1000)
                .map(|i| Imu { t_us: t0 + i * 10_000 + 3, gyro_imu: [0.1, 0.2, 0.3], accel_imu: [1.0, 2.0, -9.8] })
                .collect()
        });
        Flight { name: "test".into(), poses, rpm, imu, targets: None, offset: Some([1.0, 0.0, 0.0]) }
    }

    fn counts(events: &[Event]) -> BTreeMap<Stream, usize> {
        let mut m = BTreeMap::new();
        for e in events {
            *m.entry(e.stream).or_default() += 1;
        }
        m
    }

    #[test]
    fn rates_follow_log_time() {
        let events: Vec<Event> = Schedule::new(flight(true, true), &ReplayConfig::default()).unwrap().collect();
        let c = counts(&events);
        // 10 s window, ticks at 0..=10 s inclusive.
        assert_eq!(c[&Stream::Heartbeat], 11);
        assert_eq!(c[&Stream::Attitude], 501);
        assert_eq!(c[&Stream::LocalPositionNed], 401);
        // ESC: the rpm sample latest at the first tick predates the window, so that tick is
        // skipped (only samples inside the window are sent). IMU ends 10 ms before the last pose.
        assert_eq!(c[&Stream::EscStatus], 250);
        assert!((499..=501).contains(&c[&Stream::HighresImu]));
        assert!(events.windows(2).all(|w| w[0].elapsed_us <= w[1].elapsed_us));
        assert_eq!(events[0].stream, Stream::Heartbeat);
    }

    #[test]
    fn values_equal_the_log() {
        let f = flight(true, true);
        let speed = 4.0;
        let sched = Schedule::new(f.clone(), &ReplayConfig { speed, ..Default::default() }).unwrap();
        for e in sched {
            let log_elapsed = e.sample_t_us - f.start_us();
            let boot = boot_time_us(log_elapsed, speed);
            match &e.msg {
                MavMessage::LOCAL_POSITION_NED(m) => {
                    let p = f.poses[f.pose_index_at(e.sample_t_us).unwrap()].position_ned;
                    assert_eq!((m.x, m.y, m.z), (p[0] as f32, p[1] as f32, p[2] as f32));
                    assert!((m.vx - 1.0).abs() < 1e-4, "{}", m.vx);
                    assert_eq!(m.time_boot_ms as u64, boot / 1000);
                    // Sample and hold: the sample is the latest pose at the tick.
                    assert!(e.sample_t_us <= f.start_us() + e.elapsed_us as i64);
                }
                MavMessage::ESC_STATUS(m) => {
                    let s = f.rpm.as_ref().unwrap().iter().find(|r| r.t_us == e.sample_t_us).unwrap();
                    assert_eq!(m.rpm, s.rpm.map(|r| r.round() as i32));
                    assert_eq!(m.time_usec, boot);
                }
                MavMessage::HIGHRES_IMU(m) => {
                    // IMU x is body y: body = (-imu_y, imu_x, imu_z).
                    assert_eq!((m.xgyro, m.ygyro, m.zgyro), (-0.2, 0.1, 0.3));
                    assert_eq!((m.xacc, m.yacc, m.zacc), (-2.0, 1.0, -9.8));
                }
                MavMessage::HEARTBEAT(m) => {
                    let armed = m.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    // Rotors start 2.1 s after the first rpm sample, i.e. just after 2.0 s into the
                    // poses; at exactly 2.0 s the latest rpm sample is still zero.
                    assert_eq!(armed, e.sample_t_us - f.start_us() > 2_000_000, "at {}", e.sample_t_us);
                    assert_eq!(m.mavtype, MavType::MAV_TYPE_QUADROTOR);
                }
                MavMessage::SYSTEM_TIME(m) => assert_eq!(m.time_unix_usec, e.sample_t_us as u64),
                _ => {}
            }
        }
    }

    #[test]
    fn optional_streams_follow_the_data() {
        let s = Schedule::new(flight(false, false), &ReplayConfig::default()).unwrap();
        assert!(!s.streams().contains(&Stream::EscStatus));
        assert!(!s.streams().contains(&Stream::HighresImu));
        let hb: Vec<_> = s.filter(|e| e.stream == Stream::Heartbeat).collect();
        // No rpm: armed throughout.
        assert!(hb.iter().all(|e| matches!(&e.msg, MavMessage::HEARTBEAT(m)
            if m.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))));
    }

    #[test]
    fn start_at_duration_and_offset() {
        let f = flight(true, false);
        let cfg = ReplayConfig { start_at_s: 5.0, duration_s: Some(2.0), subtract_offset: true, ..Default::default() };
        let events: Vec<Event> = Schedule::new(f.clone(), &cfg).unwrap().collect();
        assert_eq!(counts(&events)[&Stream::Heartbeat], 3);
        let first = events.iter().find_map(|e| match &e.msg {
            MavMessage::LOCAL_POSITION_NED(m) => Some((m.x, m.time_boot_ms)),
            _ => None,
        });
        // x = 5 m at 5 s, minus the 1 m offset; boot clock counts from the flight's first pose.
        assert_eq!(first, Some((4.0, 5000)));
        assert!(Schedule::new(f.clone(), &ReplayConfig { start_at_s: 10.5, ..Default::default() }).is_err());
        assert!(Schedule::new(f, &ReplayConfig { speed: 0.0, ..Default::default() }).is_err());
    }

    #[test]
    fn looping_keeps_the_boot_clock_growing() {
        let cfg = ReplayConfig { start_at_s: 8.0, looping: true, ..Default::default() };
        let events: Vec<Event> = Schedule::new(flight(true, false), &cfg).unwrap().take(2000).collect();
        assert!(events.last().unwrap().loop_index >= 3);
        let boots: Vec<u32> = events
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::ATTITUDE(m) => Some(m.time_boot_ms),
                _ => None,
            })
            .collect();
        assert!(boots.windows(2).all(|w| w[0] < w[1]), "boot clock must increase across loops");
        // Each pass is 2 s of log: 100 attitude messages (the end tick belongs to the next pass).
        let first_pass = events.iter().filter(|e| e.loop_index == 0 && e.stream == Stream::Attitude).count();
        assert_eq!(first_pass, 100);
    }
}
