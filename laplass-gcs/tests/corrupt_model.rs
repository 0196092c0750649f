//! A damaged model stops the ground station before anything connects (finding 1 of the trust
//! issue: a NaN `noise_scale` once made every sample NaN, counted as collision-free, and a plan
//! through the pillar was offered as "risk 0.0000" and flown). Nothing is armed, no vehicle is
//! started, no tlog is written, and the error names the file and the field.

mod common;

use common::*;
use laplass::learn::model::{ModelMetadata, ACCURATE_FILE, LINEAR_FILE};
use laplass_problem::trained::METADATA_FILE;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A copy of the committed model under `tmp`, changed by `damage`, and `missions/avoid.yaml`
/// pointing at it.
fn damaged(tmp: &Path, damage: impl FnOnce(&Path)) -> (PathBuf, PathBuf) {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/blackbird-full");
    let dir = tmp.join("model");
    std::fs::create_dir_all(&dir).unwrap();
    for f in [ACCURATE_FILE, LINEAR_FILE, METADATA_FILE] {
        std::fs::copy(committed.join(f), dir.join(f)).unwrap();
    }
    damage(&dir);
    let text = std::fs::read_to_string(mission("avoid.yaml"))
        .unwrap()
        .replace("path: ../models/blackbird-full", &format!("path: {}", dir.display()));
    let m = tmp.join("avoid.yaml");
    std::fs::write(&m, text).unwrap();
    (m, dir)
}

/// Runs `laplass-gcs --sim --yes` on `mission`; returns the exit code and stderr, and checks
/// that no tlog was written (nothing connected).
fn fly(tmp: &Path, mission: &Path) -> (i32, String) {
    let tlog = tmp.join("never.tlog");
    let c = gcs(tmp, &["--mission", mission.to_str().unwrap(), "--sim", "--yes", "--tlog", tlog.to_str().unwrap()]);
    let (code, _, stderr) = run(c, Duration::from_secs(60));
    assert!(!tlog.exists(), "nothing connected: {stderr}");
    (code, stderr)
}

#[test]
fn a_nan_noise_scale_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let (m, dir) = damaged(tmp.path(), |dir| {
        let path = dir.join(METADATA_FILE);
        let mut meta: ModelMetadata = rmp_serde::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        meta.noise_scale = f64::NAN;
        std::fs::write(&path, rmp_serde::to_vec_named(&meta).unwrap()).unwrap();
    });
    let (code, stderr) = fly(tmp.path(), &m);
    assert_eq!(code, 1, "{stderr}");
    let want = format!("{}: noise_scale is NaN", dir.join(METADATA_FILE).display());
    assert!(stderr.contains(&want), "wanted `{want}` in {stderr}");
}

#[test]
fn a_nan_time_step_is_refused_with_the_mission_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (m, _) = damaged(tmp.path(), |dir| {
        let path = dir.join(METADATA_FILE);
        let mut meta: ModelMetadata = rmp_serde::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        meta.region.dt_s = f64::NAN;
        std::fs::write(&path, rmp_serde::to_vec_named(&meta).unwrap()).unwrap();
    });
    let (code, stderr) = fly(tmp.path(), &m);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains(&format!("{}:", m.display())) && stderr.contains("model.path"), "{stderr}");
    assert!(stderr.contains("dt_s is NaN"), "{stderr}");
}

#[test]
fn flipped_bits_in_the_weights_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let (m, dir) = damaged(tmp.path(), |dir| {
        let path = dir.join(ACCURATE_FILE);
        let mut bytes = std::fs::read(&path).unwrap();
        let k = bytes.len() / 2;
        bytes[k] ^= 0x01;
        std::fs::write(&path, bytes).unwrap();
    });
    let (code, stderr) = fly(tmp.path(), &m);
    assert_eq!(code, 1, "{stderr}");
    let want = format!("{}: SHA-256", dir.join(ACCURATE_FILE).display());
    assert!(stderr.contains(&want) && stderr.contains("does not match"), "wanted `{want}` in {stderr}");
}
