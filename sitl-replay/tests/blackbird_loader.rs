//! The Blackbird loader against the real fixtures (row counts and quirks from
//! `shared/blackbird/README.md`), byte-exact writer round trips, and malformed-file errors.

mod common;

use blackbird::log::{Flight, LoadError};
use common::*;
use std::fs;
use std::path::Path;

fn assert_sign_continuous(f: &Flight) {
    for w in f.poses.windows(2) {
        let dot: f64 = (0..4).map(|k| w[0].q_body_to_ned[k] * w[1].q_body_to_ned[k]).sum();
        assert!(dot > 0.0, "{}: sign flip at t={}", f.name, w[1].t_us);
    }
}

#[test]
fn real_flights_load_with_the_documented_row_counts() {
    let Some(clover) = require_flight(CLOVER) else { return };
    let c = blackbird::load_flight(&clover).unwrap();
    assert_eq!(c.name, CLOVER);
    assert_eq!(c.poses.len(), 15_100);
    assert_eq!(c.poses[0].t_us, 1_525_745_865_001_655);
    assert_eq!(c.end_us(), 1_525_746_015_991_511);
    let rpm = c.rpm.as_ref().expect("clover has rotor rpm");
    assert_eq!(rpm.len(), 38_877);
    assert_eq!((rpm[0].t_us, rpm.last().unwrap().t_us), (1_525_745_830_438_274, 1_525_746_039_789_004));
    assert!(c.imu.is_none() && c.offset.is_none());
    // The README's example row.
    let row = rpm.iter().find(|r| r.t_us == 1_525_745_857_335_591).unwrap();
    // The values are exact float32s, written as Python reprs of their doubles.
    let want: [f64; 4] = [11580.7763671875, 10190.2177734375, 11716.4619140625, 12113.8701171875];
    assert_eq!(row.rpm.map(f64::from), want);
    assert_sign_continuous(&c);
    // The raw file has 55 flips; aligning removes exactly those.
    let mut raw = blackbird::read_poses(&clover.join(blackbird::POSES_FILE)).unwrap();
    assert_eq!(blackbird::align_quaternion_signs(&mut raw), 55);
    // Loading from the fixtures root needs a unique flight: there are three.
    match blackbird::load_flight(&fixtures_dir()) {
        Err(LoadError::Ambiguous { flights, .. }) => assert_eq!(flights.len(), 3),
        other => panic!("expected an ambiguity error, got {other:?}"),
    }
    // A directory above exactly one flight finds it.
    let via_parent = blackbird::load_flight(&fixtures_dir().join("clover")).unwrap();
    assert_eq!(via_parent.poses.len(), 15_100);

    let egg = blackbird::load_flight(&real_flight(EGG).unwrap()).unwrap();
    assert_eq!(egg.poses.len(), 11_800);
    let imu = egg.imu.as_ref().expect("egg has IMU");
    assert_eq!(imu.len(), 11_800);
    assert!(egg.poses.iter().zip(imu).all(|(p, i)| p.t_us == i.t_us), "IMU shares the pose stamps");
    assert_eq!(egg.offset, Some([0.0, 0.0, -1.0523]));
    assert!(egg.rpm.is_none());
    assert_eq!(imu[0].gyro_imu, [-0.300667780533, 0.106427371883, -0.140922065856]);
    // Frames: the specific force rotated IMU -> body -> NED has a mean vertical component of
    // about -9.34 m/s^2 (README). A wrong IMU rotation or quaternion convention breaks this.
    let mean_az = egg
        .poses
        .iter()
        .zip(imu)
        .map(|(p, i)| blackbird::frames::quat_rotate(p.q_body_to_ned, i.accel_body())[2])
        .sum::<f64>()
        / imu.len() as f64;
    assert!((mean_az + 9.34).abs() < 0.05, "{mean_az}");
    let mut raw = blackbird::read_poses(&real_flight(EGG).unwrap().join(blackbird::POSES_FILE)).unwrap();
    assert_eq!(blackbird::align_quaternion_signs(&mut raw), 16);
    assert_sign_continuous(&egg);

    let picasso = blackbird::load_flight(&real_flight(PICASSO).unwrap()).unwrap();
    assert_eq!(picasso.poses.len(), 24_481);
    assert!(picasso.rpm.is_none() && picasso.imu.is_none() && picasso.offset.is_none());
    assert!(picasso.poses.iter().all(|p| p.q_body_to_ned[0] > 0.0), "picasso has qw > 0 throughout");
    // Starts on the ground at z = +0.871 (README), then climbs (z decreases: NED).
    assert!((picasso.poses[0].position_ned[2] - 0.871).abs() < 0.01);
    let min_z = picasso.poses.iter().map(|p| p.position_ned[2]).fold(f64::INFINITY, f64::min);
    assert!(min_z < -0.1);
}

#[test]
fn clover_velocity_and_hover_thrust_are_physical() {
    let Some(clover) = require_flight(CLOVER) else { return };
    let f = blackbird::load_flight(&clover).unwrap();
    let v = f.velocities_ned();
    let top = v.iter().map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()).fold(0.0, f64::max);
    // README: top speed 5.13 m/s in the LIMO velocity columns.
    assert!((top - 5.13).abs() < 0.2, "top speed {top}");
    // Median C_T * sum(rpm^2) / (m g) over the pose window ~ 1.115 with C_T = 2.03e-8 (README).
    let mut ratios: Vec<f64> = f
        .poses
        .iter()
        .filter_map(|p| f.rpm_at(p.t_us))
        .filter(|r| r.iter().all(|x| *x > 1000.0))
        .map(|r| 2.03e-8 * r.iter().map(|x| (*x as f64).powi(2)).sum::<f64>() / (0.915 * 9.81))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    assert!((median - 1.115).abs() < 0.03, "median thrust ratio {median}");
}

/// Rewrites each real file from what was read and compares bytes with the original.
#[test]
fn writer_reproduces_the_real_files_byte_for_byte() {
    let Some(clover) = require_flight(CLOVER) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path();
    let check = |orig: &Path, written: &Path| {
        let (a, b) = (fs::read(orig).unwrap(), fs::read(written).unwrap());
        if a != b {
            let at = a.iter().zip(&b).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
            let line = a[..at].iter().filter(|c| **c == b'\n').count() + 1;
            panic!("{} differs from the rewrite at byte {at} (line {line})", orig.display());
        }
    };
    for name in [CLOVER, EGG, PICASSO] {
        let dir = real_flight(name).unwrap();
        let src = dir.join(blackbird::POSES_FILE);
        let poses = blackbird::read_poses(&src).unwrap();
        let dst = out.join(format!("{}.poses.csv", name.replace('/', "_")));
        blackbird::write_poses(&dst, &poses).unwrap();
        check(&src, &dst);
    }
    let src = clover.join(blackbird::RPM_FILE);
    blackbird::write_rotor_rpm(&out.join("rpm.csv"), &blackbird::read_rotor_rpm(&src).unwrap()).unwrap();
    check(&src, &out.join("rpm.csv"));
    let egg = real_flight(EGG).unwrap();
    let src = egg.join(blackbird::IMU_FILE);
    blackbird::write_imu(&out.join("imu.csv"), &blackbird::read_imu(&src).unwrap()).unwrap();
    check(&src, &out.join("imu.csv"));
    let src = egg.join(blackbird::OFFSET_FILE);
    blackbird::write_offset(&out.join("offset.csv"), blackbird::read_offset(&src).unwrap()).unwrap();
    check(&src, &out.join("offset.csv"));
}

/// write -> read gives the same flight (within the format's 6 decimals for poses; rpm and IMU
/// values are printed exactly / to 12 digits).
#[test]
fn write_read_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, real) = flight_or_fallback(EGG, tmp.path());
    let f = blackbird::load_flight(&dir).unwrap();
    let out = tmp.path().join("out").join(&f.name);
    blackbird::write_flight(&out, &f).unwrap();
    let g = blackbird::load_flight(&out).unwrap();
    assert_eq!(g.name, f.name);
    assert_eq!(g.poses.len(), f.poses.len());
    for (a, b) in f.poses.iter().zip(&g.poses) {
        assert_eq!(a.t_us, b.t_us);
        for k in 0..3 {
            assert!((a.position_ned[k] - b.position_ned[k]).abs() <= 5e-7);
        }
        for k in 0..4 {
            assert!((a.q_body_to_ned[k] - b.q_body_to_ned[k]).abs() <= 5e-7);
        }
    }
    assert_eq!(f.rpm, g.rpm, "rpm values are written exactly");
    assert_eq!(f.offset.is_some(), g.offset.is_some());
    if real {
        let (fi, gi) = (f.imu.as_ref().unwrap(), g.imu.as_ref().unwrap());
        assert_eq!(fi, gi, "12 significant digits read back to the same doubles as the source text");
    }
    // The layout: the optional files exist exactly when the flight has the stream.
    assert_eq!(out.join(blackbird::RPM_FILE).is_file(), g.rpm.is_some());
    assert_eq!(out.join(blackbird::IMU_FILE).is_file(), g.imu.is_some());
    // Rows end as the official files do: LF for poses, CRLF for the csv/ files.
    let poses = fs::read_to_string(out.join(blackbird::POSES_FILE)).unwrap();
    assert!(poses.ends_with('\n') && !poses.contains('\r'));
    assert_eq!(poses.lines().next().unwrap().split(',').nth(1).unwrap().len(), 16);
    if let Some(rows) = &g.rpm {
        let rpm = fs::read_to_string(out.join(blackbird::RPM_FILE)).unwrap();
        assert_eq!(rpm.matches("\r\n").count(), rpm.matches('\n').count(), "every line ends CRLF");
        assert_eq!(rpm.matches("\r\n").count(), rows.len() + 1);
    }
}

#[test]
fn synthetic_flight_round_trips_through_the_writer() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_hover_flight(tmp.path());
    let f = blackbird::load_flight(tmp.path()).unwrap();
    assert_eq!(f.name, "synthetic/yawForward/maxSpeed0p25");
    assert_eq!(blackbird::find_flight_dir(tmp.path()).unwrap(), dir);
    let h = hover_flight();
    assert_eq!(f.rpm, h.rpm);
    assert_eq!(f.poses.len(), h.poses.len());
    assert!((f.velocities_ned()[1000][0] - 0.25).abs() < 1e-3);
}

/// Writes a valid small flight, then lets `corrupt` damage one file; returns the load error.
fn load_error(corrupt: impl FnOnce(&Path)) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let mut f = hover_flight();
    f.poses.truncate(50);
    f.rpm.as_mut().unwrap().truncate(50);
    f.imu = Some(
        (0..50)
            .map(|i| blackbird::Imu { t_us: f.poses[i].t_us, gyro_imu: [0.1, 0.2, 0.3], accel_imu: [0.0, 0.0, -9.8] })
            .collect(),
    );
    let dir = tmp.path().join("x/yawForward/maxSpeed1p0");
    blackbird::write_flight(&dir, &f).unwrap();
    blackbird::load_flight(&dir).expect("the undamaged flight loads");
    corrupt(&dir);
    let err = blackbird::load_flight(&dir).expect_err("the damaged flight must not load");
    err.to_string()
}

fn edit(path: &Path, f: impl FnOnce(String) -> String) {
    let s = fs::read_to_string(path).unwrap();
    fs::write(path, f(s)).unwrap();
}

#[test]
fn malformed_files_name_the_file_line_and_field() {
    // Truncated in the middle of row 21.
    let e = load_error(|d| {
        let p = d.join(blackbird::POSES_FILE);
        let s = fs::read_to_string(&p).unwrap();
        let cut: usize = s.lines().take(20).map(|l| l.len() + 1).sum::<usize>() + 40;
        fs::write(&p, &s[..cut]).unwrap();
    });
    assert!(e.contains("groundTruthPoses.csv:21:") && e.contains("expected 8 fields"), "{e}");

    // A non-number in pz of line 3.
    let e = load_error(|d| {
        edit(&d.join(blackbird::POSES_FILE), |s| {
            let mut lines: Vec<String> = s.lines().map(String::from).collect();
            let mut f: Vec<String> = lines[2].split(',').map(String::from).collect();
            f[3] = "   -1.0x".into();
            lines[2] = f.join(",");
            lines.join("\n") + "\n"
        })
    });
    assert!(e.contains("groundTruthPoses.csv:3: field 3 (pz)") && e.contains("-1.0x"), "{e}");

    // Time going backwards.
    let e = load_error(|d| {
        edit(&d.join(blackbird::POSES_FILE), |s| {
            let mut lines: Vec<String> = s.lines().map(String::from).collect();
            lines.swap(5, 6);
            lines.join("\n") + "\n"
        })
    });
    assert!(e.contains(":7: field 0 (t_us)") && e.contains("does not increase"), "{e}");

    // An rpm list with three values on data row 4 (line 5).
    let e = load_error(|d| {
        edit(&d.join(blackbird::RPM_FILE), |s| {
            let mut lines: Vec<String> = s.split("\r\n").map(String::from).collect();
            let l = &lines[4];
            let cut = l.rfind(", ").unwrap();
            lines[4] = format!("{}]\"", &l[..cut]);
            lines.join("\r\n")
        })
    });
    assert!(e.contains("blackbird_slash_rotor_rpm.csv:5: field 16 (rpm): expected 4 values, found 3"), "{e}");

    // An rpm file cut inside its last row's quoted list.
    let e = load_error(|d| {
        edit(&d.join(blackbird::RPM_FILE), |s| s[..s.len() - 30].to_string());
    });
    assert!(e.contains("blackbird_slash_rotor_rpm.csv:51: field 16 (rpm)"), "{e}");

    // A header that is not the official one.
    let e = load_error(|d| edit(&d.join(blackbird::RPM_FILE), |s| s.replacen("rosbagTimestamp", "time", 1)));
    assert!(e.contains("blackbird_slash_rotor_rpm.csv:1:") && e.contains("header"), "{e}");

    // An IMU gyro value that is not a number.
    let e = load_error(|d| {
        edit(&d.join(blackbird::IMU_FILE), |s| {
            let mut lines: Vec<String> = s.split("\r\n").map(String::from).collect();
            let mut f: Vec<String> = lines[2].split(',').map(String::from).collect();
            // Field indices shift by the commas inside the quoted covariance lists; find gyro y
            // as the 0.2 value.
            let k = f.iter().position(|x| x == "0.2").unwrap();
            f[k] = "nan?".into();
            lines[2] = f.join(",");
            lines.join("\r\n")
        })
    });
    assert!(e.contains("blackbird_slash_imu.csv:3: field 15 (gyro y)"), "{e}");

    // An IMU row missing its last field.
    let e = load_error(|d| {
        edit(&d.join(blackbird::IMU_FILE), |s| {
            let mut lines: Vec<String> = s.split("\r\n").map(String::from).collect();
            let l = lines[10].clone();
            lines[10] = l[..l.rfind(",\"").unwrap()].to_string();
            lines.join("\r\n")
        })
    });
    assert!(
        e.contains("blackbird_slash_imu.csv:11:") && e.contains("expected 23 fields (ROS-bag imu row), found 22"),
        "{e}"
    );

    // An empty pose file.
    let e = load_error(|d| fs::write(d.join(blackbird::POSES_FILE), "").unwrap());
    assert!(e.contains("groundTruthPoses.csv") && e.contains("no data rows"), "{e}");

    // An offset file with two values.
    let e = load_error(|d| fs::write(d.join(blackbird::OFFSET_FILE), "0.0,1.0\n").unwrap());
    assert!(e.contains("flightNormalizationOffset.csv:1:") && e.contains("expected 3 fields"), "{e}");
}

#[test]
fn directories_without_a_flight_say_what_is_expected() {
    let tmp = tempfile::tempdir().unwrap();
    let e = blackbird::load_flight(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("no Blackbird flight") && e.contains("groundTruthPoses.csv"), "{e}");
    let e = blackbird::load_flight(&tmp.path().join("missing")).unwrap_err().to_string();
    assert!(e.contains("cannot read") && e.contains("missing"), "{e}");
}
