//! Training data pipeline and baselines on the real clover flight (`blackbird::fixtures`);
//! where that is absent, on a synthetic flight in the same layout.

use std::sync::OnceLock;

use laplass::learn::baselines::{evaluate, evaluate_baselines, Arx, ConstantVelocity, HORIZONS};
use laplass::learn::dataset::{load_dataset, Dataset, DatasetConfig, DatasetError, Split};
use laplass_problem::layout::StateLayout;

mod common;
use common::{clover_dir, temp_dir};

fn dataset() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| load_dataset(&[&clover_dir().0], &DatasetConfig::default()).expect("clover dataset"))
}

#[test]
fn grid_is_uniform_and_in_flight() {
    let data = dataset();
    let dt = data.config.dt_us;
    assert!(!data.segments.is_empty());
    for seg in &data.segments {
        for w in seg.samples.windows(2) {
            assert_eq!(w[1].t_us - w[0].t_us, dt, "non-uniform step in {}", seg.flight);
        }
        for s in &seg.samples {
            assert!(s.rpm.iter().all(|&r| r > data.config.min_rpm), "on-ground sample kept: {:?}", s.rpm);
            let qn: f64 = s.quaternion.iter().map(|c| c * c).sum();
            assert!((qn - 1.0).abs() < 1e-9);
        }
        // sign-continuous attitude: consecutive quaternions in the same hemisphere
        for w in seg.samples.windows(2) {
            let dot: f64 = (0..4).map(|i| w[0].quaternion[i] * w[1].quaternion[i]).sum();
            assert!(dot > 0.0, "quaternion sign flip at {}", w[1].t_us);
        }
        // unwrapped yaw is continuous and agrees with the wrapped one modulo 2π
        for w in seg.samples.windows(2) {
            assert!((w[1].yaw_unwrapped - w[0].yaw_unwrapped).abs() < 0.5);
        }
        for s in &seg.samples {
            let d = (s.yaw_unwrapped - s.euler[2]) / (2.0 * std::f64::consts::PI);
            assert!((d - d.round()).abs() < 1e-9);
        }
    }
    let f = &data.flights[0];
    println!("{}: {} grid steps, {} in flight, splits {:?}", f.name, f.grid_steps, f.in_flight_steps, f.split_steps);
    if clover_dir().1 {
        // clover's 151 s of poses are all inside the rotors' spin time
        assert!(f.grid_steps > 15_000 && f.in_flight_steps > 14_900, "{f:?}");
    } else {
        // the synthetic flight starts and ends on the ground: those steps must be cut
        assert!(f.in_flight_steps < f.grid_steps, "{f:?}");
    }
}

#[test]
fn splits_are_disjoint_ordered_and_separated_by_the_gap() {
    let data = dataset();
    let dt = data.config.dt_us;
    let gap = data.config.gap_steps as i64;
    let span = |split: Split| {
        let ts: Vec<i64> = data.segments(split).flat_map(|s| s.samples.iter().map(|x| x.t_us)).collect();
        (*ts.iter().min().unwrap(), *ts.iter().max().unwrap(), ts.len())
    };
    let (tr, va, te) = (span(Split::Train), span(Split::Validation), span(Split::Test));
    // later split starts more than `gap` steps after the earlier one ends
    assert!(va.0 - tr.1 > gap * dt, "train {tr:?} val {va:?}");
    assert!(te.0 - va.1 > gap * dt, "val {va:?} test {te:?}");
    let total = (tr.2 + va.2 + te.2) as f64;
    for (share, want) in [(tr.2, 0.70), (va.2, 0.15), (te.2, 0.15)] {
        assert!((share as f64 / total - want).abs() < 0.02, "split share {share}/{total}");
    }
    // windows of one split hold only that split's samples: longest window = whole segment
    let norm = data.normalization(StateLayout::Full);
    let w = data.windows(Split::Test, &norm, 51, 1);
    assert!(w.count > 0);
    assert_eq!(w.states.len(), w.count * 51 * 13);
    assert_eq!(w.controls.len(), w.count * 51 * data.config.control.dim());
}

#[test]
fn normalisation_uses_the_train_split_only() {
    let data = dataset();
    for layout in StateLayout::ALL {
        let norm = data.normalization(layout);
        assert_eq!(norm.state_mean.len(), layout.dim());
        // normalised train channels: mean 0, std 1
        let mut rows: Vec<Vec<f64>> = Vec::new();
        for seg in data.segments(Split::Train) {
            for s in &seg.samples {
                let mut r = norm.normalize_state(&s.state(layout));
                r.extend(norm.normalize_control(&s.control(data.config.control)));
                rows.push(r);
            }
        }
        let n = rows.len() as f64;
        for c in 0..rows[0].len() {
            let mean = rows.iter().map(|r| r[c]).sum::<f64>() / n;
            let std = (rows.iter().map(|r| (r[c] - mean).powi(2)).sum::<f64>() / n).sqrt();
            assert!(mean.abs() < 1e-9, "{layout:?} channel {c}: mean {mean}");
            assert!((std - 1.0).abs() < 1e-9, "{layout:?} channel {c}: std {std}");
        }
        // changing the validation and test data leaves the statistics untouched...
        let mut altered = data.clone();
        for seg in altered.segments.iter_mut().filter(|s| s.split != Split::Train) {
            for s in &mut seg.samples {
                s.position_ned = s.position_ned.map(|p| 100.0 * p + 50.0);
                s.rpm = blackbird::RotorSpeeds(s.rpm.map(|r| 3.0 * r));
            }
        }
        assert_eq!(altered.normalization(layout), norm);
        // ...while the train data do move them (so the check above could fail)
        let mut altered = data.clone();
        for seg in altered.segments.iter_mut().filter(|s| s.split == Split::Train) {
            seg.samples[0].position_ned[0] += 1000.0;
        }
        assert_ne!(altered.normalization(layout), norm);
        // serialisable for the model metadata
        let json = serde_json::to_string(&norm).unwrap();
        let back: laplass::learn::dataset::Normalization = serde_json::from_str(&json).unwrap();
        assert_eq!(back, norm);
    }
}

#[test]
fn velocities_and_rates_agree_with_pose_differences() {
    let data = dataset();
    let dt = data.dt_s();
    let (mut err2, mut step2, mut rate_err2, mut rate2, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for seg in &data.segments {
        for w in seg.samples.windows(2) {
            // trapezoid: p1 - p0 ≈ dt (v0 + v1) / 2
            for i in 0..3 {
                let dp = w[1].position_ned[i] - w[0].position_ned[i];
                let pred = 0.5 * dt * (w[0].velocity_ned[i] + w[1].velocity_ned[i]);
                err2 += (dp - pred).powi(2);
                step2 += dp * dp;
            }
            // attitude step ≈ the mean body rate times dt: compare the rotation angle
            let q0 = w[0].quaternion;
            let q1 = w[1].quaternion;
            let angle = blackbird::frames::attitude_error_rad(q0, q1);
            let wm: Vec<f64> = (0..3).map(|i| 0.5 * (w[0].body_rates[i] + w[1].body_rates[i])).collect();
            let pred = (wm.iter().map(|x| x * x).sum::<f64>()).sqrt() * dt;
            rate_err2 += (angle - pred).powi(2);
            rate2 += angle * angle;
            n += 1.0;
        }
    }
    let rel = (err2 / step2).sqrt();
    let rel_rate = (rate_err2 / rate2).sqrt();
    println!(
        "velocity vs position steps: relative rms {rel:.4}; rates vs attitude steps: {rel_rate:.4} over {n} steps"
    );
    assert!(rel < 0.02, "velocities disagree with positions: relative rms {rel}");
    assert!(rel_rate < 0.10, "body rates disagree with attitudes: relative rms {rel_rate}");
}

#[test]
fn a_flight_without_rpm_is_refused() {
    let dir = if let Some(real_egg) = blackbird::fixtures::require_flight(blackbird::fixtures::EGG) {
        real_egg
    } else {
        // same situation built from the synthetic flight: remove its rpm file
        let dir = temp_dir("norpm");
        let flight = blackbird::synth::write_synthetic_flight(&dir, 3).unwrap();
        std::fs::remove_file(flight.join(blackbird::log::RPM_FILE)).unwrap();
        println!("no egg flight: refusing a synthetic flight without rpm instead");
        flight
    };
    let err = load_dataset(&[&dir], &DatasetConfig::default()).unwrap_err();
    assert!(matches!(err, DatasetError::NoRpm { .. }), "{err:?}");
    let msg = err.to_string();
    println!("{msg}");
    assert!(msg.contains("has no rotor rpm"), "{msg}");
    assert!(msg.contains("only the clover flight"), "{msg}");
    let name = blackbird::log::load_flight(&dir).unwrap().name;
    assert!(msg.contains(&name), "{msg} does not name {name}");
}

#[test]
fn a_truncated_file_is_reported_with_file_and_line() {
    let (src, _) = clover_dir();
    let dir = temp_dir("broken").join("clover/yawForward/maxSpeed5p0");
    std::fs::create_dir_all(dir.join("csv")).unwrap();
    let poses = std::fs::read_to_string(src.join("groundTruthPoses.csv")).unwrap();
    // keep 200 full rows, then cut the 201st in the middle (a truncated copy)
    let mut text: String = poses.lines().take(200).map(|l| format!("{l}\n")).collect();
    let row = poses.lines().nth(200).unwrap();
    text.push_str(&row[..row.len() / 2]);
    std::fs::write(dir.join("groundTruthPoses.csv"), text).unwrap();
    std::fs::copy(src.join(blackbird::log::RPM_FILE), dir.join(blackbird::log::RPM_FILE)).unwrap();
    let err = load_dataset(&[&dir], &DatasetConfig::default()).unwrap_err();
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, DatasetError::Load { .. }), "{err:?}");
    assert!(msg.contains("groundTruthPoses.csv:201"), "{msg}");
}

fn assert_grows(eval: &laplass::learn::baselines::ModelEvaluation) {
    let h = &eval.horizons;
    for e in h {
        for v in [e.position_rms_m, e.position_median_m, e.attitude_rms_deg, e.attitude_median_deg] {
            assert!(v.is_finite() && v >= 0.0, "{} {:?}: {e:?}", eval.model, eval.layout);
        }
    }
    for w in h.windows(2) {
        assert!(w[1].position_rms_m > w[0].position_rms_m, "{} {:?} position: {h:?}", eval.model, eval.layout);
    }
    // attitude is held by constant velocity: its error grows with the horizon too (the vehicle
    // keeps turning); strictly for the RMS
    for w in h.windows(2) {
        assert!(w[1].attitude_rms_deg > w[0].attitude_rms_deg, "{} {:?} attitude: {h:?}", eval.model, eval.layout);
    }
}

#[test]
fn baselines_on_the_test_split() {
    let data = dataset();
    let real = clover_dir().1;
    for layout in StateLayout::ALL {
        let report = evaluate_baselines(data, layout).expect("baselines");
        println!("{}", serde_json::to_string_pretty(&report).unwrap());
        assert_eq!(report.arx.starts, report.constant_velocity.starts);
        assert_grows(&report.arx);
        assert_grows(&report.constant_velocity);
        let arx1 = report.arx.at(1).unwrap();
        let cv1 = report.constant_velocity.at(1).unwrap();
        if layout == StateLayout::Full && real {
            // Measured on clover: with velocity and rates in the state, the fitted linear
            // model uses the controls and rates and beats holding them. (Not asserted on the
            // synthetic flight: its smooth, slow trajectory with a hover and a landing in the
            // test block makes constant velocity's 1-step position error slightly lower.)
            assert!(arx1.position_rms_m < cv1.position_rms_m, "{arx1:?} vs {cv1:?}");
            assert!(arx1.attitude_rms_deg < cv1.attitude_rms_deg, "{arx1:?} vs {cv1:?}");
        }
        if layout == StateLayout::Pose6 && real {
            // Measured on clover, and the paper's point about the pose state: a pose alone
            // does not say where the vehicle goes next. ARX on the pose has no velocity and
            // misses by centimetres in 10 ms; constant velocity, which differences two poses,
            // is far better at 1 step.
            assert!(cv1.position_rms_m < arx1.position_rms_m, "{arx1:?} vs {cv1:?}");
        }
    }
}

#[test]
fn arx_rollout_equals_repeated_steps_and_fit_is_deterministic() {
    let data = dataset();
    let arx = Arx::fit(data, StateLayout::Full, Arx::DEFAULT_RIDGE).unwrap();
    let again = Arx::fit(data, StateLayout::Full, Arx::DEFAULT_RIDGE).unwrap();
    assert_eq!(arx.a, again.a);
    let seg = data.segments(Split::Test).next().unwrap();
    let x0 = seg.samples[1].state(StateLayout::Full);
    let us: Vec<Vec<f64>> = seg.samples[1..11].iter().map(|s| s.control(data.config.control)).collect();
    use laplass::learn::baselines::Predictor;
    let roll = arx.rollout(&seg.samples[0].state(StateLayout::Full), &x0, &us);
    let mut x = x0.clone();
    for (k, u) in us.iter().enumerate() {
        x = arx.step(&x, u);
        for i in 0..x.len() {
            assert!((x[i] - roll[k][i]).abs() < 1e-9 * (1.0 + x[i].abs()));
        }
    }
    // constant velocity moves the position by v·k·dt exactly
    let cv = ConstantVelocity::new(StateLayout::Full, data.dt_s());
    let e = evaluate(&cv, data, Split::Validation, &HORIZONS).unwrap();
    assert!(e.starts > 0);
    let pred = cv.rollout(&x0, &x0, &us);
    assert!((pred[9][0] - (x0[0] + x0[3] * 10.0 * data.dt_s())).abs() < 1e-12);
}

/// A flight whose vehicle was given targets at fixed offsets from where it was: 0.2 m north,
/// 0.1 m west and 0.05 m down of it, 0.3 m/s faster northwards, 0.1 rad to the right.
fn flight_with_targets() -> blackbird::log::Flight {
    let mut flight = blackbird::synth::generate(&blackbird::synth::SynthConfig::default()).to_blackbird();
    let v = flight.velocities_ned();
    let targets = flight
        .poses
        .iter()
        .zip(&v)
        .step_by(2)
        .map(|(p, v)| {
            let yaw = blackbird::frames::quat_to_euler(p.q_body_to_ned)[2];
            let (o, d) = ([0.2, -0.1, 0.05], [0.3, 0.0, 0.0]);
            blackbird::log::Target {
                t_us: p.t_us,
                position_ned: std::array::from_fn(|i| p.position_ned[i] + o[i]),
                velocity_ned: std::array::from_fn(|i| v[i] + d[i]),
                yaw: yaw + 0.1,
            }
        })
        .collect();
    flight.targets = Some(targets);
    flight
}

#[test]
fn a_position_target_control_is_the_target_relative_to_the_state() {
    use laplass_problem::layout::ControlLayout;
    let config = DatasetConfig { control: ControlLayout::PositionTarget, ..DatasetConfig::default() };
    let flight = flight_with_targets();
    let data = Dataset::from_flights(&[("synthetic".into(), flight.clone())], &config).unwrap();
    let want = [0.2, -0.1, 0.05, 0.3, 0.0, 0.0, 0.1];
    let (mut n, mut worst) = (0, [0.0f64; 7]);
    for s in data.segments.iter().flat_map(|seg| &seg.samples) {
        let u = s.control(ControlLayout::PositionTarget);
        for k in 0..7 {
            worst[k] = worst[k].max((u[k] - want[k]).abs());
        }
        n += 1;
    }
    println!("{n} steps, largest offsets from the truth {worst:?}");
    // The target is averaged over the step, the state taken at its start: half a step of
    // motion apart.
    assert!(n > 1000 && worst[..3].iter().all(|&e| e < 0.03) && worst[6] < 0.02, "{worst:?}");
    assert!(worst[3..6].iter().all(|&e| e < 0.15), "{worst:?}");
    let norm = data.normalization(StateLayout::Full);
    assert_eq!(norm.control_channels.len(), 7);

    // Without targets the same flight is refused by name for this control, and trains on
    // its rotor speeds as before.
    let bare = blackbird::log::Flight { targets: None, ..flight };
    let err = Dataset::from_flights(&[("synthetic".into(), bare.clone())], &config).unwrap_err();
    assert!(matches!(err, DatasetError::NoTargets { .. }), "{err:?}");
    assert!(err.to_string().contains("POSITION_TARGET_LOCAL_NED"), "{err}");
    assert!(Dataset::from_flights(&[("synthetic".into(), bare)], &DatasetConfig::default()).is_ok());
}
