//! The telemetry messages, built in one place from a [`VehicleSnapshot`].
//!
//! Both vehicle sources — the replay of a logged flight ([`crate::replay`]) and the simulator
//! ([`crate::simvehicle`]) — only fill a snapshot from their own data; [`encode`] turns it into
//! the MAVLink message of a [`Stream`]. Pure: no sockets, no clocks.

use crate::replay::Stream;
use mavlink::dialects::ardupilotmega::PositionTargetTypemask;
use mavlink::dialects::ardupilotmega::{
    HighresImuUpdatedFlags, MavAutopilot, MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavState,
    MavSysStatusSensor, MavSysStatusSensorExtended, MavType, ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, ESC_STATUS_DATA,
    HEARTBEAT_DATA, HIGHRES_IMU_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA, POSITION_TARGET_LOCAL_NED_DATA,
    SYSTEM_TIME_DATA, SYS_STATUS_DATA,
};

/// Rotor speeds measured at their own instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpmSample {
    /// Boot clock of the sample [µs] (ESC_STATUS `time_usec`).
    pub time_boot_us: u64,
    /// Rotor speeds [rev/min], rotors 1-4.
    pub rpm: [f64; 4],
}

/// An IMU reading in body FRD axes, at its own instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Boot clock of the sample [µs] (HIGHRES_IMU `time_usec`).
    pub time_boot_us: u64,
    /// Angular velocity [rad/s], body FRD.
    pub gyro: [f64; 3],
    /// Specific force [m/s^2], body FRD (about -9.8 on z at hover).
    pub specific_force: [f64; 3],
}

/// The position target the vehicle's controller tracks (POSITION_TARGET_LOCAL_NED): what a
/// model of the vehicle under its own position controller takes as its control.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSample {
    /// Position [m], local NED.
    pub position: [f64; 3],
    /// Velocity feed-forward [m/s], local NED.
    pub velocity: [f64; 3],
    /// Acceleration feed-forward [m/s^2], local NED.
    pub acceleration: [f64; 3],
    /// The heading the controller holds [rad].
    pub yaw: f64,
}

/// What the vehicle's telemetry says at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSnapshot {
    /// Boot clock [µs]; `time_boot_ms` is this / 1000.
    pub time_boot_us: u64,
    /// SYSTEM_TIME `time_unix_usec` (what it means is the source's choice: the log's own time
    /// in a replay, the wall clock in the simulator).
    pub time_unix_us: u64,
    /// Position [m], local NED.
    pub position_ned: [f64; 3],
    /// Velocity [m/s], local NED.
    pub velocity_ned: [f64; 3],
    /// Attitude quaternion body -> NED (w, x, y, z).
    pub q_body_to_ned: [f64; 4],
    /// Body rates [rad/s], body FRD.
    pub body_rates: [f64; 3],
    /// Latest fresh rotor speeds; `None`: no ESC_STATUS.
    pub rotor_rpm: Option<RpmSample>,
    /// Latest fresh IMU sample; `None`: no HIGHRES_IMU.
    pub imu: Option<ImuSample>,
    /// The position target being tracked; `None`: none (not in offboard position control, or
    /// a replayed log).
    pub target: Option<TargetSample>,
    /// HEARTBEAT `base_mode`.
    pub base_mode: MavModeFlag,
    /// HEARTBEAT `custom_mode`.
    pub custom_mode: u32,
    /// HEARTBEAT `system_status`.
    pub system_status: MavState,
    /// Gyro and accelerometer present (SYS_STATUS sensors).
    pub has_imu: bool,
}

/// The message of `stream` for `s`, or `None` when the snapshot lacks the data the stream
/// needs (ESC_STATUS without rpm, HIGHRES_IMU without IMU, POSITION_TARGET_LOCAL_NED without
/// a target).
pub fn encode(stream: Stream, s: &VehicleSnapshot) -> Option<MavMessage> {
    let boot_us = s.time_boot_us;
    let boot_ms = (boot_us / 1000) as u32;
    let q = s.q_body_to_ned;
    let w = s.body_rates;
    let p = s.position_ned;
    let msg = match stream {
        Stream::Heartbeat => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: s.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: s.base_mode,
            system_status: s.system_status,
            mavlink_version: 3,
        }),
        Stream::SysStatus => {
            let mut sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_EXTERNAL_GROUND_TRUTH
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL;
            if s.has_imu {
                sensors |= MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
            }
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: sensors,
                onboard_control_sensors_enabled: sensors,
                onboard_control_sensors_health: sensors,
                load: 0,
                // No battery data: UINT16_MAX / -1 mean "unknown" in MAVLink.
                voltage_battery: u16::MAX,
                current_battery: -1,
                battery_remaining: -1,
                // Filled in by the runner from what it actually received.
                drop_rate_comm: 0,
                errors_comm: 0,
                errors_count1: 0,
                errors_count2: 0,
                errors_count3: 0,
                errors_count4: 0,
                onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
                onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
                onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
            })
        }
        Stream::SystemTime => {
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA { time_unix_usec: s.time_unix_us, time_boot_ms: boot_ms })
        }
        Stream::Attitude => {
            let [roll, pitch, yaw] = blackbird::frames::quat_to_euler(q);
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: w[0] as f32,
                pitchspeed: w[1] as f32,
                yawspeed: w[2] as f32,
            })
        }
        Stream::AttitudeQuaternion => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: boot_ms,
            q1: q[0] as f32,
            q2: q[1] as f32,
            q3: q[2] as f32,
            q4: q[3] as f32,
            rollspeed: w[0] as f32,
            pitchspeed: w[1] as f32,
            yawspeed: w[2] as f32,
            repr_offset_q: [1.0, 0.0, 0.0, 0.0],
        }),
        Stream::LocalPositionNed => {
            let v = s.velocity_ned;
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: boot_ms,
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
                vx: v[0] as f32,
                vy: v[1] as f32,
                vz: v[2] as f32,
            })
        }
        Stream::Odometry => {
            let v = blackbird::frames::ned_to_body(q, s.velocity_ned);
            // NaN in the first covariance element means "unknown" in MAVLink.
            let mut unknown = [0f32; 21];
            unknown[0] = f32::NAN;
            MavMessage::ODOMETRY(ODOMETRY_DATA {
                time_usec: boot_us,
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
                q: q.map(|c| c as f32),
                vx: v[0] as f32,
                vy: v[1] as f32,
                vz: v[2] as f32,
                rollspeed: w[0] as f32,
                pitchspeed: w[1] as f32,
                yawspeed: w[2] as f32,
                pose_covariance: unknown,
                velocity_covariance: unknown,
                frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                reset_counter: 0,
                estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
                quality: 100,
            })
        }
        Stream::EscStatus => {
            let r = s.rotor_rpm?;
            MavMessage::ESC_STATUS(ESC_STATUS_DATA {
                time_usec: r.time_boot_us,
                rpm: r.rpm.map(|x| x.round() as i32),
                // Not measured; NaN marks them unknown.
                voltage: [f32::NAN; 4],
                current: [f32::NAN; 4],
                index: 0,
            })
        }
        Stream::PositionTargetLocalNed => {
            let t = s.target?;
            let f = |v: [f64; 3]| v.map(|x| x as f32);
            let ([x, y, z], [vx, vy, vz], [afx, afy, afz]) = (f(t.position), f(t.velocity), f(t.acceleration));
            MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: boot_ms,
                x,
                y,
                z,
                vx,
                vy,
                vz,
                afx,
                afy,
                afz,
                yaw: blackbird::frames::wrap_pi(t.yaw) as f32,
                yaw_rate: 0.0,
                type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            })
        }
        Stream::HighresImu => {
            let ImuSample { time_boot_us, gyro: g, specific_force: a } = s.imu?;
            MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                time_usec: time_boot_us,
                xacc: a[0] as f32,
                yacc: a[1] as f32,
                zacc: a[2] as f32,
                xgyro: g[0] as f32,
                ygyro: g[1] as f32,
                zgyro: g[2] as f32,
                xmag: 0.0,
                ymag: 0.0,
                zmag: 0.0,
                abs_pressure: 0.0,
                diff_pressure: 0.0,
                pressure_alt: 0.0,
                temperature: 0.0,
                // Only accel and gyro are real; the flags tell receivers to ignore the rest.
                fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0x3f),
                id: 0,
            })
        }
    };
    Some(msg)
}
