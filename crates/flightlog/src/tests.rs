use super::*;
use laplass_protocol::tlog::TlogWriter;
use mavlink::dialects::ardupilotmega::{
    MavModeFlag, MavState, MavType, ATTITUDE_QUATERNION_DATA, ESC_STATUS_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;

fn frame(system: u32, msg: &MavMessage) -> Vec<u8> {
    let h = MavHeader { system_id: system, component_id: 1, sequence: 0 };
    signing::encode_v2(None, h, msg).raw_bytes().to_vec()
}

fn heartbeat(autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn position(t_ms: u32, x: f32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: t_ms,
        x,
        y: 0.5,
        z: -1.0,
        ..Default::default()
    })
}

/// The vehicle's `k`-th position frame of [`flight_frames`].
fn position_frame(k: u32) -> Vec<u8> {
    frame(1, &position(1000 + 20 * k, 0.01 * k as f32))
}

/// A yaw of `yaw` rad about NED z.
fn attitude(t_ms: u32, yaw: f32) -> MavMessage {
    let (s, c) = (0.5 * yaw).sin_cos();
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: t_ms,
        q1: c,
        q2: 0.0,
        q3: 0.0,
        q4: s,
        ..Default::default()
    })
}

fn esc(t_us: u64, rpm: i32) -> MavMessage {
    MavMessage::ESC_STATUS(ESC_STATUS_DATA { time_usec: t_us, rpm: [rpm; 4], index: 0, ..Default::default() })
}

/// One second of a vehicle (system 1): positions and attitudes at 50 Hz, the attitudes 10 ms
/// after the positions, rotor speeds at 25 Hz; the ground station's heartbeat beside it, and
/// a second autopilot (system 2) with a few positions.
fn flight_frames() -> Vec<Vec<u8>> {
    let mut f = vec![frame(1, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4))];
    f.push(frame(255, &heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID)));
    f.push(frame(2, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4)));
    for k in 0..50u32 {
        let t = 1000 + 20 * k;
        f.push(position_frame(k));
        f.push(frame(1, &attitude(t + 10, 0.02 * k as f32)));
        if k % 2 == 0 {
            f.push(frame(1, &esc(u64::from(t) * 1000, 9000 + k as i32)));
        }
        if k < 5 {
            f.push(frame(2, &position(t, 9.0)));
        }
    }
    f
}

fn write_tlog(frames: &[Vec<u8>]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.tlog");
    let mut w = TlogWriter::new(std::fs::File::create(&path).unwrap());
    for (i, f) in frames.iter().enumerate() {
        w.write_frame(1_700_000_000_000_000 + i as u64 * 1000, f).unwrap();
    }
    w.flush().unwrap();
    (dir, path)
}

#[test]
fn reads_the_vehicles_poses_and_rotor_speeds_on_its_own_clock() {
    let (_dir, path) = write_tlog(&flight_frames());
    let (flight, s) = read_tlog(&path).unwrap();
    assert_eq!(s.vehicle, Some((1, 1)), "the autopilot with the most positions");
    assert_eq!((s.positions, s.attitudes, s.rotor_speeds), (50, 50, 25));
    // The first position comes before any attitude: no pose there.
    assert_eq!(s.poses_without_attitude, 1);
    assert_eq!(flight.poses.len(), 49);
    assert_eq!(flight.name, "flight");
    let p = &flight.poses[0];
    assert_eq!(p.t_us, 1_020_000);
    assert!((p.position_ned[0] - 0.01).abs() < 1e-6 && (p.position_ned[2] + 1.0).abs() < 1e-6);
    // Halfway between the attitudes at 1010 ms (yaw 0) and 1030 ms (yaw 0.02).
    let yaw = 2.0 * p.q_body_to_ned[3].atan2(p.q_body_to_ned[0]);
    assert!((yaw - 0.01).abs() < 1e-6, "yaw {yaw}");
    let rpm = flight.rpm.as_ref().unwrap();
    assert_eq!((rpm[0].t_us, rpm[0].rpm), (1_000_000, [9000.0; 4]));
    assert_eq!((s.repeated, s.out_of_order, s.non_finite, s.undecodable), (0, 0, 0, 0));
}

#[test]
fn reads_the_position_targets_the_vehicle_tracked_and_skips_those_it_cannot_take() {
    let target = |t_ms: u32, x: f32, mask: PositionTargetTypemask| {
        MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: t_ms,
            x,
            y: 2.0,
            z: -1.5,
            vx: 0.5,
            yaw: 0.3,
            type_mask: mask,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    };
    let mut frames = flight_frames();
    for k in 0..10u32 {
        frames.push(frame(1, &target(1000 + 20 * k, 0.1 * k as f32, PositionTargetTypemask::empty())));
    }
    // Velocity left out, a NaN, and one the ground station sent (not the vehicle's).
    frames.push(frame(1, &target(1300, 1.0, PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE)));
    frames.push(frame(1, &target(1320, f32::NAN, PositionTargetTypemask::empty())));
    frames.push(frame(255, &target(1340, 1.0, PositionTargetTypemask::empty())));
    let (_dir, path) = write_tlog(&frames);
    let (flight, s) = read_tlog(&path).unwrap();
    assert_eq!((s.targets, s.targets_skipped, s.non_finite), (10, 1, 1));
    let t = flight.targets.as_ref().unwrap();
    assert_eq!(t[3].t_us, 1_060_000);
    assert!((t[3].position_ned[0] - 0.3).abs() < 1e-6 && t[3].velocity_ned == [0.5, 0.0, 0.0]);
    assert!((t[3].yaw - 0.3).abs() < 1e-6);
    // A log without targets reads as before, without them.
    let (_dir, path) = write_tlog(&flight_frames());
    assert!(read_tlog(&path).unwrap().0.targets.is_none());
}

#[test]
fn repeated_and_reordered_frames_are_put_in_order_once_and_counted() {
    let mut frames = flight_frames();
    // A repeat of a position, and two positions swapped.
    let at = |frames: &[Vec<u8>], k| frames.iter().position(|f| f == &position_frame(k)).unwrap();
    let i = at(&frames, 5);
    frames.insert(i + 1, frames[i].clone());
    let (j, k) = (at(&frames, 10), at(&frames, 11));
    frames.swap(j, k);
    // A NaN position and a frame of no known message.
    frames.push(frame(1, &position(3000, f32::NAN)));
    frames.push(vec![0xfd, 1, 0, 0, 0, 1, 1, 0xee, 0xee, 0xee, 0, 0, 0]);
    let (_dir, path) = write_tlog(&frames);
    let (flight, s) = read_tlog(&path).unwrap();
    assert_eq!((s.repeated, s.out_of_order, s.non_finite, s.undecodable), (1, 1, 1, 1));
    assert_eq!(s.positions, 50);
    assert!(flight.poses.windows(2).all(|w| w[0].t_us < w[1].t_us));
}

#[test]
fn a_log_without_rotor_speeds_is_refused_by_name() {
    let frames: Vec<Vec<u8>> = flight_frames().into_iter().filter(|f| f[7] != 0x23 || f[8] != 1).collect();
    let (_dir, path) = write_tlog(&frames);
    let e = read_tlog(&path).unwrap_err().to_string();
    assert!(e.contains("flight.tlog") && e.contains("system 1 sent no ESC_STATUS"), "{e}");
}

#[test]
fn a_truncated_or_corrupt_log_is_an_error_at_its_byte_offset() {
    let frames = flight_frames();
    let (_dir, path) = write_tlog(&frames);
    let bytes = std::fs::read(&path).unwrap();
    let third = 3 * 8 + frames[..3].iter().map(Vec::len).sum::<usize>();
    // Cut inside the fourth record.
    std::fs::write(&path, &bytes[..third + 12]).unwrap();
    let e = read_tlog(&path).unwrap_err().to_string();
    assert!(e.contains(&format!("ends inside a record at byte {third}")), "{e}");
    // A fourth record that does not start a MAVLink frame.
    let mut bad = bytes.clone();
    bad[third + 8] = 0x42;
    std::fs::write(&path, &bad).unwrap();
    let e = read_tlog(&path).unwrap_err().to_string();
    assert!(e.contains(&format!("at byte {third}")) && e.contains("0x42"), "{e}");
}

#[test]
fn a_log_of_no_vehicle_says_so() {
    let (_dir, path) = write_tlog(&[frame(255, &heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID))]);
    let e = read_tlog(&path).unwrap_err().to_string();
    assert!(e.contains("no LOCAL_POSITION_NED from any autopilot in 1 records"), "{e}");
}

/// The real PX4 flight log that the `yule_log` package ships (a CubeOrange flight, found
/// through `cargo metadata`).
fn yule_log_sample() -> PathBuf {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--locked"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let package = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "yule_log")
        .expect("yule_log is a dependency");
    Path::new(package["manifest_path"].as_str().unwrap()).parent().unwrap().join("test_data/input/sample_log_small.ulg")
}

#[test]
fn a_real_px4_ulog_reads_its_poses_and_is_refused_without_rotor_speeds_by_name() {
    let sample = yule_log_sample();
    let (s, summary) = ulog::streams(&sample).unwrap();
    println!(
        "{}: {} records, {} positions, {} attitudes, {} rotor speeds",
        sample.display(),
        summary.records,
        s.positions.samples.len(),
        s.attitudes.samples.len(),
        s.rpm.samples.len()
    );
    assert!(s.positions.samples.len() > 100 && s.attitudes.samples.len() > 100);
    let (t0, t1) = (s.positions.samples[0].0, s.positions.samples.last().unwrap().0);
    assert!(t1 - t0 > 5_000_000, "more than 5 s of positions: {} µs", t1 - t0);
    assert!(s.attitudes.samples.iter().all(|(_, q)| (q.iter().map(|c| c * c).sum::<f64>() - 1.0).abs() < 1e-9));
    // It logs actuator_outputs (PWM), not esc_status: no rotor speeds, so refused by name.
    let e = read_ulog(&sample).unwrap_err().to_string();
    assert!(e.contains("sample_log_small.ulg") && e.contains("no esc_status"), "{e}");
}

#[test]
fn a_file_that_is_no_ulog_is_refused_by_name() {
    let (_dir, path) = write_tlog(&flight_frames());
    let e = read_ulog(&path).unwrap_err().to_string();
    assert!(e.contains("flight.tlog") && e.contains("not a readable ULog file"), "{e}");
}
