//! Shared by the integration tests that read real flights: where the Blackbird fixtures are
//! (`../shared/blackbird`, or `$LAPLASS_BLACKBIRD`), and the synthetic stand-in written by the
//! project's simulator in the same file layout when they are absent.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

pub fn blackbird_root() -> PathBuf {
    std::env::var_os("LAPLASS_BLACKBIRD")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/blackbird")))
}

pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("laplass-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// The clover flight directory, and whether it is the real one.
pub fn clover_dir() -> &'static (PathBuf, bool) {
    static DIR: OnceLock<(PathBuf, bool)> = OnceLock::new();
    DIR.get_or_init(|| {
        let real = blackbird_root().join("clover/yawForward/maxSpeed5p0");
        if real.join("groundTruthPoses.csv").is_file() {
            (real, true)
        } else {
            let dir = temp_dir("synth");
            let flight = sitl_replay::synth::write_synthetic_flight(&dir, 7).expect("write synthetic flight");
            println!(
                "no Blackbird clover flight at {}: using a synthetic flight written to {}",
                real.display(),
                flight.display()
            );
            (flight, false)
        }
    })
}
