//! Where the real Blackbird flights are, and what a test does when they are not there.
//!
//! The flights live in `../shared/blackbird` beside the workspace, or wherever
//! `$LAPLASS_BLACKBIRD` points ([`real_flight`]). Where they are absent, a test that needs the
//! real flight skips ([`require_flight`], [`missing`]) and one that can runs on a synthetic
//! flight ([`crate::synth`], [`clover_or_synthetic`], [`fall_back`]), each saying so; under CI
//! (`CI=true`) the fixtures must be present and a missing one fails the test, so that a green
//! CI run means the real-flight tests ran.

use std::path::{Path, PathBuf};

/// The environment variable that overrides the fixtures' location.
pub const ENV_VAR: &str = "LAPLASS_BLACKBIRD";

/// The clover flight, the only one with rotor speeds.
pub const CLOVER: &str = "clover/yawForward/maxSpeed5p0";
/// The egg flight (poses and IMU).
pub const EGG: &str = "egg/yawForward/maxSpeed8p0";
/// The picasso flight (poses only).
pub const PICASSO: &str = "picasso/yawConstant/maxSpeed1p0";

/// What to do when the flights are missing.
const HOW_TO_GET: &str =
    "put the Blackbird flights in ../shared/blackbird beside the workspace, or point LAPLASS_BLACKBIRD at them";

/// The root of the Blackbird flights: `$LAPLASS_BLACKBIRD`, else `../shared/blackbird` beside
/// the workspace.
pub fn root() -> PathBuf {
    std::env::var_os(ENV_VAR)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/blackbird")))
}

/// The flight directory `name` (like [`CLOVER`]) under [`root`], if its poses are there.
pub fn real_flight(name: &str) -> Option<PathBuf> {
    let dir = root().join(name);
    dir.join(crate::log::POSES_FILE).is_file().then_some(dir)
}

/// The flight directory `name` under [`root`] for a test that needs the real flight: `None`
/// (after a `SKIPPED:` line) where it is absent, and a failed test under CI (see [`missing`]).
pub fn require_flight(name: &str) -> Option<PathBuf> {
    let dir = real_flight(name);
    if dir.is_none() {
        missing(&format!("the Blackbird flight {}", root().join(name).display()), HOW_TO_GET);
    }
    dir
}

/// Whether this is a CI run (`CI=true`), where every fixture and tool must be present.
pub fn under_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true" || v == "1")
}

/// Reports that `what` is missing and how to get it, for a test that then skips: under CI a
/// panic, so the test fails; elsewhere a `SKIPPED:` line on standard output.
pub fn missing(what: &str, how_to_get: &str) {
    fail_under_ci(under_ci(), what, how_to_get);
    println!("SKIPPED: {what} is missing ({how_to_get})");
}

fn fail_under_ci(ci: bool, what: &str, how_to_get: &str) {
    if ci {
        panic!("{what} is missing, and under CI (CI=true) every test must run: {how_to_get}");
    }
}

/// For a test that falls back where the real flight `name` is absent: under CI a panic;
/// elsewhere a `NOTE:` line saying what runs `instead`.
pub fn fall_back(name: &str, instead: &str) {
    let what = format!("the Blackbird flight {}", root().join(name).display());
    fail_under_ci(under_ci(), &what, HOW_TO_GET);
    println!("NOTE: {what} is missing ({HOW_TO_GET}): {instead}");
}

/// The clover flight and `true`, or, where it is absent (and not under CI), a synthetic flight
/// written under `scratch` and `false`, saying so.
pub fn clover_or_synthetic(scratch: &Path) -> (PathBuf, bool) {
    if let Some(dir) = real_flight(CLOVER) {
        return (dir, true);
    }
    // Said (and, under CI, failed) before any flight is written.
    fall_back(CLOVER, "running on a synthetic flight written by the simulator instead");
    let dir = crate::synth::write_synthetic_flight(scratch, 7).expect("write a synthetic flight");
    println!("synthetic flight: {}", dir.display());
    (dir, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[should_panic(expected = "under CI (CI=true) every test must run: install it")]
    fn a_missing_fixture_fails_under_ci() {
        fail_under_ci(true, "the thing", "install it");
    }

    #[test]
    fn a_missing_fixture_is_no_failure_elsewhere() {
        fail_under_ci(false, "the thing", "install it");
    }

    #[test]
    fn a_flight_that_is_not_there_is_not_found() {
        assert_eq!(real_flight("no/such/flight"), None);
    }
}
