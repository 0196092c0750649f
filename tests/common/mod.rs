//! Shared by the integration tests that read real flights: the clover flight, or the synthetic
//! stand-in written by the project's simulator where it is absent (`blackbird::fixtures`).
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("laplass-test-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// The clover flight directory, and whether it is the real one (see
/// `blackbird::fixtures::clover_or_synthetic`).
pub fn clover_dir() -> &'static (PathBuf, bool) {
    static DIR: OnceLock<(PathBuf, bool)> = OnceLock::new();
    DIR.get_or_init(|| blackbird::fixtures::clover_or_synthetic(&temp_dir("synth")))
}
