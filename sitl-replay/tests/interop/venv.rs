//! The Python that runs the interop scripts beside this file (MAVSDK, and pymavlink for
//! reading tlogs), shared by the
//! sitl-replay and laplass-gcs tests (included with `#[path]`; both crates sit side by side
//! in the workspace, so the paths below hold for either).
//!
//! The virtual environment lives in the workspace's `target/interop-venv`, created and
//! filled from `requirements.txt` on first use and reused after.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

/// This folder: the scripts and `requirements.txt`.
pub const INTEROP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../sitl-replay/tests/interop");

/// A Python with `mavsdk` and `pymavlink` importable, or why there is none (the test then
/// says so and passes without running, so machines without Python or PyPI still build and
/// test; under CI it fails). Made once per test binary: tests run in parallel, and two
/// `python -m venv` into one folder at once fail with "File exists".
pub fn interop_python() -> Result<PathBuf, String> {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PYTHON.get_or_init(make_interop_python).clone()
}

fn make_interop_python() -> Result<PathBuf, String> {
    let venv = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target/interop-venv"));
    let py = venv.join("bin/python");
    let has = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mavsdk.asyncio, pymavlink.mavutil"])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if has(&py) {
        return Ok(py);
    }
    let system = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let made = Command::new(&system).arg("-m").arg("venv").arg(&venv).status();
    if !made.is_ok_and(|s| s.success()) {
        return Err(format!(
            "cannot create a virtual environment with `{system} -m venv` (set PYTHON to a Python 3 with venv)"
        ));
    }
    let pip = Command::new(&py)
        .args(["-m", "pip", "install", "--quiet", "-r"])
        .arg(Path::new(INTEROP).join("requirements.txt"))
        .status();
    if !pip.is_ok_and(|s| s.success()) || !has(&py) {
        return Err(format!(
            "`pip install -r sitl-replay/tests/interop/requirements.txt` failed in {}",
            venv.display()
        ));
    }
    Ok(py)
}

/// [`interop_python`] for a test: None (after saying that `what` was skipped, and why) where
/// there is no such Python; under CI (`CI=true`) a failed test instead, since a green CI run
/// must mean the interop tests ran.
pub fn python_or_skip(what: &str) -> Option<PathBuf> {
    match interop_python() {
        Ok(p) => Some(p),
        Err(why) => {
            blackbird::fixtures::missing(
                &format!("the Python for {what}"),
                &format!("{why}; it needs Python 3 with venv and PyPI reachable"),
            );
            None
        }
    }
}
