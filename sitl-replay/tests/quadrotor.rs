//! Closed-loop and physics tests of the quadrotor simulator (`blackbird::quadrotor`).
//!
//! Each test prints the numbers it measured (`cargo test -- --nocapture` shows them), so the
//! margins to the thresholds are visible, not just pass/fail.

use blackbird::frames::{wrap_pi, yaw_of};
use blackbird::quadrotor::*;
use nalgebra::{UnitQuaternion, Vector3, Vector4};
use std::path::PathBuf;

fn free_space(noise: ProcessNoise, seed: u64) -> SimConfig {
    SimConfig { noise, seed, ..SimConfig::default() }
}

/// A vehicle hovering at 1 m (NED z = −1) with heading `yaw`, rotors at hover speed.
fn hovering(cfg: SimConfig, yaw: f64) -> Simulation {
    let h = cfg.params.hover_rpm();
    Simulation::new(cfg, QuadState::at_rest(Vector3::new(0.0, 0.0, -1.0), yaw, h))
}

/// Flies `sim` for `duration` seconds at 100 Hz sampling, returning (t, state) samples.
fn fly(sim: &mut Simulation, duration: f64) -> Vec<(f64, QuadState)> {
    let n = (duration * 100.0).round() as usize;
    (0..n)
        .map(|_| {
            sim.step(0.01);
            (sim.time(), sim.state().clone())
        })
        .collect()
}

/// Step-response figures of a scalar signal going from `start` to `target`.
struct StepResponse {
    /// Time after which the error stays within the band [s].
    settling_time: f64,
    /// Largest excursion beyond the target, as a fraction of the step.
    overshoot: f64,
    /// Error at the end [same unit as the signal].
    final_error: f64,
}

fn step_response(samples: &[(f64, f64)], start: f64, target: f64, band: f64) -> StepResponse {
    let step = target - start;
    let mut settling_time = 0.0;
    let mut overshoot: f64 = 0.0;
    for &(t, y) in samples {
        if (y - target).abs() > band {
            settling_time = t;
        }
        overshoot = overshoot.max((y - target) / step);
    }
    let final_error = samples.last().map_or(f64::NAN, |s| s.1 - target);
    StepResponse { settling_time, overshoot, final_error }
}

#[test]
fn hover_holds_without_noise() {
    let mut sim = hovering(free_space(ProcessNoise::none(), 0), 0.4);
    let p0 = sim.state().position;
    let samples = fly(&mut sim, 10.0);
    let drift = samples.iter().map(|(_, s)| (s.position - p0).norm()).fold(0.0, f64::max);
    let tilt = samples
        .iter()
        .map(|(_, s)| s.attitude.angle_to(&UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4)))
        .fold(0.0, f64::max);
    let rpm = sim.state().rotor_rpm;
    println!("noise-free hover: max drift {drift:.2e} m over 10 s, max attitude error {tilt:.2e} rad, rpm {rpm:?}");
    assert!(drift < 0.02, "drift {drift} m");
    for r in rpm.iter() {
        assert!((r - sim.hover_rpm()).abs() < 1.0, "rotor speed {r} vs hover {}", sim.hover_rpm());
    }
}

#[test]
fn hover_with_noise_stays_bounded() {
    let mut sim = hovering(free_space(ProcessNoise::moderate(), 7), 0.0);
    let p0 = sim.state().position;
    let samples = fly(&mut sim, 10.0);
    let errs: Vec<f64> = samples.iter().map(|(_, s)| (s.position - p0).norm()).collect();
    let max = errs.iter().cloned().fold(0.0, f64::max);
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let tilt = samples.iter().map(|(_, s)| (s.attitude * Vector3::z()).angle(&Vector3::z())).fold(0.0, f64::max);
    println!(
        "noisy hover (moderate noise): max deviation {max:.3} m, rms {rms:.3} m, max tilt {:.2} deg",
        tilt.to_degrees()
    );
    assert!(max < 0.15, "max deviation {max} m");
    assert!(rms < 0.06, "rms deviation {rms} m");
    // and the noise does something: a noise-free run stays put to ~1e-6 m
    assert!(max > 1e-3, "the noise had no effect");

    // strong noise: 0.5 N force (5.5 % of the weight), 0.01 N m torque, 300 rpm per rotor
    let strong = ProcessNoise {
        force_std: Vector3::repeat(0.5),
        torque_std: Vector3::repeat(0.01),
        rotor_rpm_std: 300.0,
        hold: 0.01,
    };
    let mut sim = hovering(free_space(strong, 8), 0.0);
    let samples = fly(&mut sim, 10.0);
    let errs: Vec<f64> = samples.iter().map(|(_, s)| (s.position - p0).norm()).collect();
    let max = errs.iter().cloned().fold(0.0, f64::max);
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    println!("noisy hover (strong noise): max deviation {max:.3} m, rms {rms:.3} m");
    assert!(max < 0.3 && rms < 0.15, "strong noise: max {max}, rms {rms}");
}

#[test]
fn one_metre_position_steps_settle() {
    for (axis, name) in [(0usize, "north"), (1, "east"), (2, "down")] {
        let mut sim = hovering(free_space(ProcessNoise::none(), 0), 0.0);
        let p0 = sim.state().position;
        let mut target = p0;
        target[axis] += 1.0;
        sim.set_setpoint(Setpoint::Position(PositionTarget::hold(target, 0.0)));
        let samples = fly(&mut sim, 8.0);
        let y: Vec<(f64, f64)> = samples.iter().map(|(t, s)| (*t, s.position[axis])).collect();
        let r = step_response(&y, p0[axis], target[axis], 0.05);
        let cross: f64 = samples
            .iter()
            .map(|(_, s)| (0..3).filter(|&k| k != axis).map(|k| (s.position[k] - target[k]).abs()).fold(0.0, f64::max))
            .fold(0.0, f64::max);
        println!(
            "1 m step {name}: settles within 5 cm at {:.2} s, overshoot {:.1} %, final error {:.1e} m, cross-axis max {:.1e} m",
            r.settling_time,
            100.0 * r.overshoot,
            r.final_error,
            cross
        );
        assert!(r.settling_time < 4.0, "{name}: settling time {}", r.settling_time);
        assert!(r.overshoot < 0.2, "{name}: overshoot {}", r.overshoot);
        assert!(r.final_error.abs() < 0.01, "{name}: final error {}", r.final_error);
        assert!(cross < 0.05, "{name}: cross-axis error {cross}");
    }
}

#[test]
fn position_step_with_noise_settles() {
    let mut sim = hovering(free_space(ProcessNoise::moderate(), 3), 0.0);
    let target = Vector3::new(1.0, 0.0, -1.0);
    sim.set_setpoint(Setpoint::Position(PositionTarget::hold(target, 0.0)));
    let samples = fly(&mut sim, 8.0);
    let y: Vec<(f64, f64)> = samples.iter().map(|(t, s)| (*t, s.position.x)).collect();
    let r = step_response(&y, 0.0, 1.0, 0.1);
    println!(
        "1 m step north with noise: within 10 cm after {:.2} s, overshoot {:.1} %",
        r.settling_time,
        100.0 * r.overshoot
    );
    assert!(r.settling_time < 4.0 && r.overshoot < 0.25);
}

#[test]
fn yaw_step_settles() {
    let mut sim = hovering(free_space(ProcessNoise::none(), 0), 0.0);
    let p0 = sim.state().position;
    let target = 90f64.to_radians();
    sim.set_setpoint(Setpoint::Position(PositionTarget::hold(p0, target)));
    let samples = fly(&mut sim, 6.0);
    let y: Vec<(f64, f64)> = samples.iter().map(|(t, s)| (*t, yaw_of(&s.attitude))).collect();
    let r = step_response(&y, 0.0, target, 2f64.to_radians());
    let drift = samples.iter().map(|(_, s)| (s.position - p0).norm()).fold(0.0, f64::max);
    println!(
        "90 deg yaw step: within 2 deg after {:.2} s, overshoot {:.1} %, final error {:.2e} deg, position drift {drift:.1e} m",
        r.settling_time,
        100.0 * r.overshoot,
        r.final_error.to_degrees()
    );
    assert!(r.settling_time < 3.0, "yaw settling {}", r.settling_time);
    assert!(r.overshoot < 0.2, "yaw overshoot {}", r.overshoot);
    assert!(drift < 0.05, "position drift during yaw {drift}");
}

#[test]
fn yaw_step_across_pi_takes_the_short_way() {
    // from +170° to −170°: a 20° turn through ±180°, not 340° the long way round
    let mut sim = hovering(free_space(ProcessNoise::none(), 0), 170f64.to_radians());
    let p0 = sim.state().position;
    sim.set_setpoint(Setpoint::Position(PositionTarget::hold(p0, (-170f64).to_radians())));
    let samples = fly(&mut sim, 3.0);
    let max_dev =
        samples.iter().map(|(_, s)| wrap_pi(yaw_of(&s.attitude) - std::f64::consts::PI).abs()).fold(0.0, f64::max);
    let end = wrap_pi(yaw_of(&sim.state().attitude) + 170f64.to_radians()).abs();
    println!(
        "yaw 170 -> -170 deg: largest distance from 180 deg {:.1} deg, final error {:.2} deg",
        max_dev.to_degrees(),
        end.to_degrees()
    );
    assert!(max_dev < 12f64.to_radians() && end < 1f64.to_radians());
}

#[test]
fn attitude_target_is_tracked() {
    let mut sim = hovering(free_space(ProcessNoise::none(), 0), 0.0);
    let p = sim.params().clone();
    let q_sp = UnitQuaternion::from_euler_angles(10f64.to_radians(), -5f64.to_radians(), 0.3);
    let tilt = (q_sp * Vector3::z()).angle(&Vector3::z());
    // thrust that keeps the height while tilted
    sim.set_setpoint(Setpoint::Attitude(AttitudeTarget::with_thrust_newtons(q_sp, p.weight() / tilt.cos(), &p)));
    let samples = fly(&mut sim, 2.0);
    let err = samples.last().unwrap().1.attitude.angle_to(&q_sp);
    let vz = sim.state().velocity.z;
    println!("attitude target 10/-5/17 deg: error after 2 s {:.3} deg, vertical speed {vz:.3} m/s", err.to_degrees());
    assert!(err < 0.5f64.to_radians(), "attitude error {err}");
    assert!(vz.abs() < 0.1, "vertical speed {vz}");
}

#[test]
fn takes_off_from_the_ground_and_lands() {
    let ground = -0.88; // the clover flight's take-off height (NED z)
    let cfg = SimConfig { ground_z: Some(ground), noise: ProcessNoise::moderate(), seed: 11, ..SimConfig::default() };
    let mut sim = Simulation::from_log_state(
        cfg,
        Vector3::new(-3.53, 0.066, ground),
        UnitQuaternion::from_euler_angles(0.01, -0.005, 1.0),
        Vector3::zeros(),
    );
    assert!(sim.on_ground(), "starts on the ground");
    assert_eq!(sim.setpoint(), &Setpoint::motors_off());
    // motors off: sits still for 2 s despite the noise
    let p0 = sim.state().position;
    fly(&mut sim, 2.0);
    assert!((sim.state().position - p0).norm() < 1e-12 && sim.on_ground());
    // take off to 1 m above the ground
    let hover_pt = p0 + Vector3::new(0.0, 0.0, -1.0);
    sim.set_setpoint(Setpoint::Position(PositionTarget::hold(hover_pt, 1.0)));
    fly(&mut sim, 6.0);
    let err = (sim.state().position - hover_pt).norm();
    println!("take-off to 1 m: position error after 6 s {err:.3} m");
    assert!(!sim.on_ground() && err < 0.1, "take-off error {err}");
    // land: descend towards a point below the ground, then rest
    sim.set_setpoint(Setpoint::Position(PositionTarget {
        position: Some(p0 + Vector3::new(0.0, 0.0, 0.3)),
        velocity: Some(Vector3::new(0.0, 0.0, 0.5)),
        yaw: Some(1.0),
        ..Default::default()
    }));
    fly(&mut sim, 6.0);
    assert!(sim.on_ground(), "landed");
    sim.set_setpoint(Setpoint::motors_off());
    fly(&mut sim, 1.0);
    let s = sim.state();
    println!("landed at {:?}, {:.3} m from the take-off point", s.position, (s.position - p0).norm());
    assert!((s.position.z - ground).abs() < 1e-12 && (s.position - p0).norm() < 0.15);
    assert!(s.rotor_rpm.max() < 1.0, "rotors stopped");
}

#[test]
fn mixer_round_trip_is_identity() {
    let p = QuadrotorParams::blackbird();
    let m = Mixer::new(&p);
    let a = *m.allocation();
    let ainv = a.try_inverse().unwrap();
    assert!((a * ainv - nalgebra::Matrix4::identity()).norm() < 1e-9);
    // rotor speeds -> wrench -> rotor speeds, over a grid of feasible speeds
    let mut worst: f64 = 0.0;
    for i in 0..50 {
        let f = |k: u32| 2000.0 + ((i * 7919 + k as usize * 104729) % 17000) as f64;
        let rpm = Vector4::new(f(1), f(2), f(3), f(4));
        let w = m.wrench(&rpm);
        let back = m.mix(&w);
        assert!(!back.saturated);
        worst = worst.max((back.rpm - rpm).abs().max());
        // and unmix(wrench) is exactly rpm²
        let s = m.unmix_unlimited(&w);
        assert!((s - rpm.map(|r| r * r)).abs().max() < 1e-3);
    }
    println!("mixer round trip: worst rpm error {worst:.2e}");
    assert!(worst < 1e-6);
}

#[test]
fn rotor_deltas_give_the_readme_torque_signs() {
    // From the geometry: roll +(1,4) −(2,3), pitch +(1,2) −(3,4), yaw −(1,3) +(2,4).
    let p = QuadrotorParams::blackbird();
    let dynm = QuadrotorDynamics::new(p.clone(), None);
    let h = p.hover_rpm();
    let d = 300.0;
    let cases = [
        (Vector4::new(h + d, h - d, h - d, h + d), 0usize),
        (Vector4::new(h + d, h + d, h - d, h - d), 1),
        (Vector4::new(h - d, h + d, h - d, h + d), 2),
    ];
    for (rpm, axis) in cases {
        let mut x = QuadState::at_rest(Vector3::zeros(), 0.0, 0.0);
        x.rotor_rpm = rpm;
        let dw = dynm.angular_acceleration(&x, &DynamicsInput::rotors(rpm));
        assert!(dw[axis] > 0.0, "axis {axis}: {dw:?}");
        for k in (0..3).filter(|&k| k != axis) {
            assert!(dw[k].abs() < 1e-9 * dw[axis].abs().max(1.0), "axis {axis} couples into {k}: {dw:?}");
        }
        // analytic roll/pitch value: 2 rotors up, 2 down by d, arm 0.09
        if axis < 2 {
            let j = p.inertia[(axis, axis)];
            let dt = p.thrust_coeff * ((h + d).powi(2) - (h - d).powi(2));
            let expect = 2.0 * dt * 0.09 / j;
            assert!((dw[axis] - expect).abs() < 1e-9 * expect, "{} vs {expect}", dw[axis]);
        }
    }
    // and a positive roll torque tips the right side down (body y rotates towards world +z)
    let mut sim = hovering(free_space(ProcessNoise::none(), 0), 0.0);
    sim.set_setpoint(Setpoint::RotorSpeeds(Vector4::new(h + d, h - d, h - d, h + d)));
    sim.step(0.2);
    let y_world = sim.state().attitude * Vector3::y();
    assert!(y_world.z > 0.01, "right wing down: {y_world:?}");
}

#[test]
fn free_fall_accelerates_at_g() {
    let cfg = free_space(ProcessNoise::none(), 0);
    let g = cfg.params.gravity;
    let mut sim = Simulation::new(cfg, QuadState::at_rest(Vector3::zeros(), 0.5, 0.0));
    sim.set_setpoint(Setpoint::motors_off());
    sim.step(1.0);
    let s = sim.state();
    println!(
        "free fall 1 s: v = {:?}, z = {:.6}, specific force {:?}",
        s.velocity,
        s.position.z,
        sim.specific_force_body()
    );
    assert!((s.velocity.z - g).abs() < 1e-9, "v_z {}", s.velocity.z);
    assert!((s.position.z - 0.5 * g).abs() < 1e-9, "z {}", s.position.z);
    assert!(s.velocity.x.abs() < 1e-12 && s.velocity.y.abs() < 1e-12);
    assert!((sim.acceleration() - Vector3::new(0.0, 0.0, g)).norm() < 1e-9);
    // an accelerometer in free fall reads zero
    assert!(sim.specific_force_body().norm() < 1e-9);
}

#[test]
fn torque_about_body_x_gives_roll_acceleration_tau_over_j() {
    let p = QuadrotorParams::blackbird();
    let dynm = QuadrotorDynamics::new(p.clone(), None);
    let tau = 0.01;
    let mut x = QuadState::at_rest(Vector3::zeros(), 0.0, 0.0);
    let u = DynamicsInput {
        rotor_cmd: Vector4::zeros(),
        force_ext: Vector3::zeros(),
        torque_ext: Vector3::new(tau, 0.0, 0.0),
    };
    let dw = dynm.angular_acceleration(&x, &u);
    assert!((dw.x - tau / p.inertia[(0, 0)]).abs() < 1e-12 && dw.y.abs() < 1e-15 && dw.z.abs() < 1e-15);
    // integrated: ω(t) = τ t / J, angle = τ t² / (2 J)
    let t = 0.5;
    for _ in 0..500 {
        dynm.step(&mut x, &u, 1e-3);
    }
    let jx = p.inertia[(0, 0)];
    assert!((x.body_rates.x - tau * t / jx).abs() < 1e-9);
    let (roll, pitch, yaw) = x.attitude.euler_angles();
    println!(
        "0.01 N m about x for 0.5 s: ω_x {:.4} rad/s (τt/J = {:.4}), roll {:.4} rad",
        x.body_rates.x,
        tau * t / jx,
        roll
    );
    assert!((roll - tau * t * t / (2.0 * jx)).abs() < 1e-9 && pitch.abs() < 1e-12 && yaw.abs() < 1e-12);
}

#[test]
fn same_seed_same_flight_other_seed_other_flight() {
    let run = |seed: u64| {
        let mut sim = hovering(free_space(ProcessNoise::moderate(), seed), 0.0);
        sim.set_setpoint(Setpoint::Position(PositionTarget::hold(Vector3::new(1.0, -0.5, -1.5), 0.5)));
        fly(&mut sim, 3.0).into_iter().map(|(_, s)| s).collect::<Vec<_>>()
    };
    let a = run(42);
    let b = run(42);
    let c = run(43);
    assert_eq!(a, b, "same seed must reproduce the run exactly");
    let diff = a.iter().zip(&c).map(|(x, y)| (x.position - y.position).norm()).fold(0.0, f64::max);
    println!("seed 42 vs 43: largest position difference {diff:.3e} m");
    assert!(diff > 1e-4);
    // slicing time differently gives the same trajectory (integer step clock)
    let mut s1 = hovering(free_space(ProcessNoise::moderate(), 5), 0.0);
    let mut s2 = hovering(free_space(ProcessNoise::moderate(), 5), 0.0);
    s1.step(1.0);
    for _ in 0..7 {
        s2.step(1.0 / 7.0);
    }
    assert_eq!(s1.time(), s2.time());
    assert_eq!(s1.state(), s2.state());
    // many small steps never drop or add a physics step through rounding
    let mut s3 = hovering(free_space(ProcessNoise::none(), 0), 0.0);
    for k in 1..=20_000u32 {
        s3.step(1e-3);
        assert_eq!(s3.time(), k as f64 * 1e-3, "clock slipped at step {k}");
    }
}

#[test]
fn velocity_and_acceleration_feed_forward_track_a_circle() {
    // 2 m radius circle at 2 m/s with full feed-forward: tracking error stays small
    let r = 2.0;
    let w = 1.0; // rad/s -> 2 m/s
    let reference = |t: f64| {
        let (s, c) = (w * t).sin_cos();
        (
            Vector3::new(r * c, r * s, -1.0),
            Vector3::new(-r * w * s, r * w * c, 0.0),
            Vector3::new(-r * w * w * c, -r * w * w * s, 0.0),
        )
    };
    let cfg = free_space(ProcessNoise::none(), 0);
    let (p0, v0, _) = reference(0.0);
    let mut sim = Simulation::from_log_state(cfg, p0, UnitQuaternion::identity(), v0);
    let mut worst: f64 = 0.0;
    for k in 0..1000 {
        let t = sim.time();
        let (p, v, a) = reference(t);
        sim.set_setpoint(Setpoint::Position(PositionTarget {
            position: Some(p),
            velocity: Some(v),
            acceleration: Some(a),
            yaw: Some(0.0),
            ..Default::default()
        }));
        sim.step(0.01);
        if k > 300 {
            worst = worst.max((sim.state().position - reference(sim.time()).0).norm());
        }
    }
    println!("circle r=2 m at 2 m/s with feed-forward: worst tracking error after 3 s {worst:.3} m");
    assert!(worst < 0.1, "tracking error {worst}");
}

// ---------------------------------------------------------------------------------------------
// Against the real Blackbird flight
// ---------------------------------------------------------------------------------------------

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The simulated hover rotor speed compared with the real clover 5 m/s flight.
///
/// What is compared, and why it is fair:
/// - The simulated value is *measured*: the closed loop hovers for 5 s and the mean rotor
///   speed of the last second is taken (it equals √(m g / 4 C_T) only if the whole chain —
///   rotor map, controller, integrator — is right).
/// - Each real sample is reduced to its thrust-equivalent speed `√(Σ rpm²/4)` (all four rotors
///   above 1000 rpm, i.e. in flight), because thrust is quadratic in rpm and one rotor spinning
///   faster than another does not average linearly.
/// - (a) Raw: the median of that over the whole flight must be within 10 % of hover. It is
///   expected *above* hover by a few percent: at 5 m/s the thrust also carries the tilt and the
///   accelerations (the README: median C_T Σrpm² / (m g) = 1.098, i.e. √1.098 → +4.8 %).
/// - (b) Load-normalised: where the mocap poses overlap, each sample is scaled by
///   √(g / |a − g e_z|), with `a` from second differences of the logged positions; this is the
///   speed the same rotors would turn at if the required specific force were exactly g, so it
///   is the like-for-like comparison with hover. Must be within 5 %.
#[test]
fn hover_rpm_matches_the_real_clover_flight() {
    let Some(dir) = blackbird::fixtures::require_flight(blackbird::fixtures::CLOVER) else { return };
    // simulated hover rpm, measured
    let mut sim = hovering(free_space(ProcessNoise::moderate(), 1), 0.0);
    fly(&mut sim, 4.0);
    let mut acc = 0.0;
    for _ in 0..100 {
        sim.step(0.01);
        let r = sim.state().rotor_rpm;
        acc += (r.map(|x| x * x).sum() / 4.0).sqrt();
    }
    let sim_hover = acc / 100.0;

    let flight = blackbird::load_flight(&dir).expect("clover flight loads");
    let rows = flight.rpm.as_deref().expect("clover has rpm");
    let in_flight: Vec<&blackbird::RotorRpm> = rows.iter().filter(|r| r.rpm.iter().all(|&x| x > 1000.0)).collect();
    let equiv = |r: &blackbird::RotorRpm| (r.rpm.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / 4.0).sqrt();
    let raw = median(in_flight.iter().map(|r| equiv(r)).collect());

    // (b) load-normalised over the pose overlap
    let g = sim.params().gravity;
    let poses = &flight.poses;
    let n = 3; // second difference over ±30 ms: smooths the 6-decimal rounding noise
    let mut normalised = Vec::new();
    for r in &in_flight {
        let Some(i) = flight.pose_index_at(r.t_us) else {
            continue;
        };
        if i < n || i + n >= poses.len() {
            continue;
        }
        let dt = (poses[i + n].t_us - poses[i - n].t_us) as f64 * 0.5e-6;
        let acc = Vector3::from_fn(|k, _| {
            (poses[i + n].position_ned[k] - 2.0 * poses[i].position_ned[k] + poses[i - n].position_ned[k]) / (dt * dt)
        });
        let load = (acc - Vector3::new(0.0, 0.0, g)).norm();
        normalised.push(equiv(r) * (g / load).sqrt());
    }
    let norm_med = median(normalised.clone());
    let formula = sim.params().hover_rpm();
    let e_raw = sim_hover / raw - 1.0;
    let e_norm = sim_hover / norm_med - 1.0;
    println!(
        "hover rpm: simulated {sim_hover:.0} (formula {formula:.0}); real clover in flight ({} rows): median {raw:.0} ({:+.1} %); \
         load-normalised over {} rows with mocap: median {norm_med:.0} ({:+.1} %)",
        in_flight.len(),
        100.0 * e_raw,
        normalised.len(),
        100.0 * e_norm
    );
    assert!(normalised.len() > 10_000, "pose/rpm overlap too small: {}", normalised.len());
    assert!((sim_hover - formula).abs() / formula < 0.01, "simulated hover off the analytic value");
    assert!(e_raw.abs() < 0.10, "raw in-flight median off by {e_raw}");
    assert!(e_norm.abs() < 0.05, "load-normalised median off by {e_norm}");
}

/// Starting from a logged in-flight state (5 m/s, tilted) the simulator takes over and brings
/// the vehicle to a stop near where it was: the hand-over from a log works.
#[test]
fn starts_from_a_logged_in_flight_state() {
    let Some(dir) = blackbird::fixtures::require_flight(blackbird::fixtures::CLOVER) else { return };
    let flight = blackbird::load_flight(&dir).expect("clover flight loads");
    let vel = flight.velocities_ned();
    let (i, v) = vel
        .iter()
        .enumerate()
        .max_by(|a, b| {
            let na = Vector3::from(*a.1).norm();
            let nb = Vector3::from(*b.1).norm();
            na.partial_cmp(&nb).unwrap()
        })
        .unwrap();
    let pose = flight.poses[i];
    let p = Vector3::from(pose.position_ned);
    let q = pose.q_body_to_ned;
    let q = blackbird::frames::unit_quaternion(q);
    let v = Vector3::from(*v);
    let cfg = SimConfig { ground_z: Some(-0.88), ..SimConfig::default() };
    let mut sim = Simulation::from_log_state(cfg, p, q, v);
    assert!(!sim.on_ground());
    fly(&mut sim, 8.0);
    let s = sim.state();
    let stop = (s.position - p).norm();
    println!(
        "from logged state at {:.2} m/s, tilt {:.1} deg: stopped {stop:.2} m from the hand-over point, speed {:.3} m/s",
        v.norm(),
        (q * Vector3::z()).angle(&Vector3::z()).to_degrees(),
        s.velocity.norm()
    );
    assert!(s.velocity.norm() < 0.05 && stop < 0.05);
}

// ---------------------------------------------------------------------------------------------
// Synthetic flight
// ---------------------------------------------------------------------------------------------

use blackbird::synth::{self, SynthConfig};

#[test]
fn synthetic_flight_is_blackbird_like() {
    let cfg = SynthConfig { seed: 1, ..SynthConfig::default() };
    let f = synth::generate(&cfg);
    let dur = (f.poses.last().unwrap().t_us - f.poses[0].t_us) as f64 * 1e-6;
    let rpm_span = (f.rotor_rpm.last().unwrap().t_us - f.rotor_rpm[0].t_us) as f64 * 1e-6;
    let rpm_rate = (f.rotor_rpm.len() - 1) as f64 / rpm_span;
    let imu_rate = (f.imu.len() - 1) as f64 / dur;
    // flown speeds from the poses (central differences)
    let bb = f.to_blackbird();
    let vel = bb.velocities_ned();
    let vmax = vel.iter().map(|v| Vector3::from(*v).xy().norm()).fold(0.0, f64::max);
    let extent = f
        .poses
        .iter()
        .map(|p| (p.position_ned[0] - f.home[0]).hypot(p.position_ned[1] - f.home[1]))
        .fold(0.0, f64::max);
    let z_min = f.poses.iter().map(|p| p.position_ned[2]).fold(f64::INFINITY, f64::min);
    println!(
        "synthetic flight {}: {dur:.1} s, {} poses, {} rpm rows ({rpm_rate:.1} Hz), {} IMU rows ({imu_rate:.1} Hz), \
         max speed flown {vmax:.2} m/s (reference {:.2}), extent {extent:.2} m, top {:.2} m above ground",
        f.name,
        f.poses.len(),
        f.rotor_rpm.len(),
        f.imu.len(),
        f.max_reference_speed,
        f.ground_z - z_min
    );
    assert!((55.0..=65.0).contains(&dur));
    assert!((rpm_rate - 190.0).abs() < 1.0 && (imu_rate - 100.0).abs() < 0.1);
    assert!((2.0..=5.5).contains(&vmax), "max speed {vmax}");
    assert!((extent - cfg.radius).abs() < 0.3, "extent {extent}");
    assert!(((f.ground_z - z_min) - cfg.height).abs() < 0.1);
    // on the ground with rotors off at both ends, as the real rpm file
    let first = f.poses[0].position_ned;
    let last = f.poses.last().unwrap().position_ned;
    assert_eq!(first[2], f.ground_z);
    assert_eq!(last[2], f.ground_z, "landed");
    assert!((last[0] - first[0]).hypot(last[1] - first[1]) < 0.3, "lands near home");
    assert_eq!(f.rotor_rpm[0].rpm, [0.0; 4]);
    assert_eq!(f.rotor_rpm.last().unwrap().rpm, [0.0; 4]);
    // in-flight rotor speeds near hover, as in the real data
    let in_flight: Vec<f64> = f
        .rotor_rpm
        .iter()
        .filter(|r| r.rpm.iter().all(|&x| x > 1000.0))
        .map(|r| (r.rpm.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>() / 4.0).sqrt())
        .collect();
    let med = median(in_flight.clone());
    let hover = QuadrotorParams::blackbird().hover_rpm();
    println!("synthetic in-flight median rpm {med:.0} ({:+.1} % vs hover {hover:.0})", 100.0 * (med / hover - 1.0));
    assert!(in_flight.len() > 8000 && (med / hover - 1.0).abs() < 0.1);

    // The IMU agrees with the poses (the README's own consistency checks, on synthetic data):
    // specific force rotated to NED vs a − g from position differences, gyro vs attitude rates.
    let g = 9.81;
    let rates = bb.body_rates();
    let (mut ea, mut eg, mut n) = (0.0, 0.0, 0.0);
    // Airborne samples only: touch-down is an inelastic impact (one physics step), which the
    // 10 ms differences cannot resolve.
    let airborne = |k: usize| f.poses[k].position_ned[2] < f.ground_z - 0.05;
    for i in (5..f.poses.len() - 5).filter(|&i| (i - 2..=i + 2).all(airborne)) {
        let p = |k: usize| Vector3::from(f.poses[k].position_ned);
        let dt: f64 = 0.01;
        let acc = (p(i + 1) - p(i) * 2.0 + p(i - 1)) / (dt * dt);
        let q = f.attitude(i);
        let imu = &f.imu[i];
        assert_eq!(imu.t_us, f.poses[i].t_us);
        let f_body = Vector3::from(blackbird::frames::imu_to_body(imu.accel_imu));
        let w_body = Vector3::from(blackbird::frames::imu_to_body(imu.gyro_imu));
        ea += (q * f_body - (acc - Vector3::new(0.0, 0.0, g))).norm_squared();
        eg += (w_body - Vector3::from(rates[i])).norm_squared();
        n += 1.0;
    }
    let (ea, eg) = ((ea / n).sqrt(), (eg / n).sqrt());
    println!("synthetic IMU vs poses ({n} airborne samples): specific-force rms {ea:.3} m/s², gyro rms {eg:.4} rad/s");
    assert!(n > 5000.0);
    assert!(ea < 0.3, "specific force disagrees with the poses: {ea}");
    assert!(eg < 0.05, "gyro disagrees with the poses: {eg}");
}

#[test]
fn synthetic_flight_is_reproducible_and_round_trips_through_the_official_files() {
    let a = synth::generate(&SynthConfig { seed: 9, ..SynthConfig::default() });
    let b = synth::generate(&SynthConfig { seed: 9, ..SynthConfig::default() });
    let c = synth::generate(&SynthConfig { seed: 10, ..SynthConfig::default() });
    assert_eq!(a, b);
    assert_ne!(a.poses, c.poses);

    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("synth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let dir = synth::write_synthetic_flight(&root, 9).expect("writes");
    assert!(dir.ends_with(&a.name), "{} vs {}", dir.display(), a.name);
    let back = blackbird::load_flight(&root).expect("the written flight loads");
    assert_eq!(back.name, a.name);
    assert_eq!(back.poses.len(), a.poses.len());
    let worst_p = back
        .poses
        .iter()
        .zip(&a.poses)
        .map(|(x, y)| {
            assert_eq!(x.t_us, y.t_us);
            (Vector3::from(x.position_ned) - Vector3::from(y.position_ned)).abs().max()
        })
        .fold(0.0, f64::max);
    let rpm = back.rpm.as_deref().unwrap();
    assert_eq!(rpm.len(), a.rotor_rpm.len());
    let worst_rpm = rpm
        .iter()
        .zip(&a.rotor_rpm)
        .map(|(x, y)| (0..4).map(|k| f64::from(x.rpm[k] - y.rpm[k]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    let imu = back.imu.as_deref().unwrap();
    assert_eq!(imu.len(), a.imu.len());
    let worst_imu = imu
        .iter()
        .zip(&a.imu)
        .map(|(x, y)| {
            (0..3)
                .map(|k| (x.accel_imu[k] - y.accel_imu[k]).abs().max((x.gyro_imu[k] - y.gyro_imu[k]).abs()))
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    assert_eq!(back.offset, Some([a.home[0], a.home[1], a.ground_z]));
    println!(
        "synthetic round trip via {}: worst position {worst_p:.1e} m, rpm {worst_rpm:.1e}, imu {worst_imu:.1e}",
        dir.display()
    );
    assert!(worst_p <= 5.1e-7 && worst_rpm < 1e-2 && worst_imu < 1e-9);
    let _ = std::fs::remove_dir_all(&root);
}
