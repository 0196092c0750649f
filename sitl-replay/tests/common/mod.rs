//! Shared helpers for the integration tests: where the real Blackbird fixtures are, and a
//! fallback flight for machines without them.
#![allow(dead_code)]

pub mod gcs;

use blackbird::log::{Flight, Pose, RotorRpm};
use std::path::{Path, PathBuf};

// Each test binary uses a part of this module.
#[allow(unused_imports)]
pub use blackbird::fixtures::{real_flight, require_flight, root as fixtures_dir, CLOVER, EGG, PICASSO};

/// A simple stand-in flight: 20 s at 100 Hz, hovering 1 m up while drifting north at
/// 0.25 m/s with a slow yaw, rotors at a hover-like ~10.5k rpm sampled at ~190 Hz.
pub fn hover_flight() -> Flight {
    let t0 = 1_600_000_000_000_000i64;
    let poses = (0..2000)
        .map(|i| {
            let t = i as f64 * 0.01;
            let yaw = 0.1 * t;
            Pose {
                t_us: t0 + i * 10_000,
                position_ned: [0.25 * t, 0.5, -1.0],
                q_body_to_ned: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
            }
        })
        .collect();
    let rpm = (0..3790)
        .map(|i| {
            let t = i as f64 * 0.005277;
            let wobble = (t * 3.0).sin() as f32 * 50.0;
            RotorRpm {
                t_us: t0 + (t * 1e6).round() as i64,
                rpm: [10_500.0 + wobble, 10_480.0 - wobble, 10_510.0 + wobble, 10_470.0 - wobble],
            }
        })
        .collect();
    Flight {
        name: "synthetic/yawForward/maxSpeed0p25".into(),
        poses,
        rpm: Some(rpm),
        imu: None,
        targets: None,
        offset: None,
    }
}

/// Writes [`hover_flight`] in the official layout under `root`; returns its flight directory.
pub fn write_hover_flight(root: &Path) -> PathBuf {
    let f = hover_flight();
    let dir = root.join(&f.name);
    blackbird::write_flight(&dir, &f).expect("write the fallback flight");
    dir
}

/// A flight to test with: the real one when present, else a synthetic flight from the
/// simulator (`sitl-replay synth`, i.e. [`blackbird::synth::write_synthetic_flight`])
/// written to `tmp`, saying so on the test output. Returns the directory and whether it is real.
pub fn flight_or_fallback(name: &str, tmp: &Path) -> (PathBuf, bool) {
    match real_flight(name) {
        Some(d) => (d, true),
        None => {
            blackbird::fixtures::fall_back(name, "testing with a synthetic flight (sitl-replay synth) instead");
            (synthetic_flight(tmp), false)
        }
    }
}

/// The synthetic flight of seed 0 (take-off from the ground at NED z -0.88, a clover-like
/// loop, landing; rotor rpm and IMU) written under `tmp`; returns its flight directory.
pub fn synthetic_flight(tmp: &Path) -> PathBuf {
    blackbird::synth::write_synthetic_flight(tmp, 0).expect("write the synthetic flight")
}
