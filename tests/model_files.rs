//! A model directory is data from disk: damaged or hostile metadata and weights are refused
//! with the file and the field, before any plan is made with them. Each case starts from a copy
//! of the committed model (`models/blackbird-full`) with one thing changed.

use laplass::learn::model::{Checksums, LearnedModel, ModelMetadata, ACCURATE_FILE, LINEAR_FILE};
use laplass_problem::mission;
use laplass_problem::trained::METADATA_FILE;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

mod common;
use common::temp_dir;

/// The most one load of a damaged model may allocate at once [bytes], over what it held
/// before: the metadata file is capped at 16 MiB, and serde caps what a length prefix
/// preallocates.
const ALLOCATION_BOUND: isize = 64 << 20;

/// Counts the bytes held by each thread (the tests of this file run side by side, and the
/// fuzz test's loads run on its own thread; libtorch's own allocations are not Rust's and
/// are bounded by the weights files' cap).
struct Counting;

thread_local! {
    static HELD: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn count(delta: isize) {
    // `try_with`: a thread's last frees come after its locals are gone.
    let _ = HELD.try_with(|h| {
        let now = h.get() + delta;
        h.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size() as isize);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(-(layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The most `f` allocated at once on this thread beyond what was held before, and its value.
fn peak_allocation<T>(f: impl FnOnce() -> T) -> (isize, T) {
    let before = HELD.with(Cell::get);
    PEAK.with(|p| p.set(before));
    let out = f();
    (PEAK.with(Cell::get) - before, out)
}

fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/blackbird-full")
}

/// A copy of the committed model in a fresh directory named `tag`.
fn copy(tag: &str) -> PathBuf {
    let dir = temp_dir(tag).join("model");
    std::fs::create_dir_all(&dir).unwrap();
    for f in [ACCURATE_FILE, LINEAR_FILE, METADATA_FILE] {
        std::fs::copy(committed().join(f), dir.join(f)).unwrap();
    }
    dir
}

/// The metadata as stored, read without the checks (as a hostile writer would see it).
fn raw_metadata(dir: &Path) -> ModelMetadata {
    rmp_serde::from_slice(&std::fs::read(dir.join(METADATA_FILE)).unwrap()).unwrap()
}

fn write_metadata(dir: &Path, meta: &ModelMetadata) {
    std::fs::write(dir.join(METADATA_FILE), rmp_serde::to_vec_named(meta).unwrap()).unwrap();
}

/// `missions/avoid.yaml` with its model at `dir`, written beside it.
fn avoid_mission_for(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/avoid.yaml")).unwrap();
    let text = text.replace("path: ../models/blackbird-full", &format!("path: {}", dir.display()));
    let path = dir.parent().unwrap().join("avoid.yaml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_committed_model_carries_the_checksums_of_its_files() {
    let meta = ModelMetadata::read(&committed()).unwrap();
    assert_eq!(meta.checksums, Some(Checksums::of(&committed(), &meta).unwrap()));
    LearnedModel::load(&committed()).unwrap();
}

#[test]
fn metadata_out_of_range_is_refused_with_the_field() {
    type Change = fn(&mut ModelMetadata);
    let cases: [(&str, Change, &str); 12] = [
        ("noise-nan", |m| m.noise_scale = f64::NAN, "noise_scale is NaN"),
        ("noise-huge", |m| m.noise_scale = 1e300, "noise_scale is 1e300"),
        ("process-inf", |m| m.process_noise = f64::INFINITY, "process_noise is inf"),
        ("decay-1.5", |m| m.process_noise_decay = Some(1.5), "process_noise_decay is 1.5"),
        ("dt-nan", |m| m.region.dt_s = f64::NAN, "dt_s is NaN"),
        ("short-min", |m| m.region.state_min.truncate(3), "state_min and state_max have 3 and 13 entries"),
        ("nan-max", |m| m.region.control_max[2] = f64::NAN, "control_max[2] = NaN"),
        ("width-0", |m| m.architecture.width = 0, "architecture.width is 0"),
        ("width-huge", |m| m.architecture.width = 1 << 40, "architecture.width is 1099511627776"),
        ("state-dim", |m| m.architecture.state_dim = 7, "architecture.state_dim 7"),
        ("std-zero", |m| m.normalization.state_std[4] = 0.0, "normalization.state_mean[4]"),
        ("short-mean", |m| m.normalization.control_mean.pop().map_or((), drop), "normalization.control_mean"),
    ];
    for (tag, change, says) in cases {
        let dir = copy(tag);
        let mut meta = raw_metadata(&dir);
        change(&mut meta);
        write_metadata(&dir, &meta);
        let file = dir.join(METADATA_FILE).display().to_string();
        let e = LearnedModel::load(&dir).unwrap_err().to_string();
        assert!(e.starts_with(&file) && e.contains(says), "{tag}: {e}");
        assert!(ModelMetadata::read(&dir).is_err(), "{tag}");
        // A mission names the model and why; the region's own checks run without libtorch.
        let e = mission::load(&avoid_mission_for(&dir)).and_then(|m| {
            laplass::plan::MissionPlanner::new(&m).map(drop).map_err(|e| mission::MissionError::Invalid {
                origin: "planner".into(),
                line: 0,
                field: String::new(),
                message: e.to_string(),
            })
        });
        let e = e.unwrap_err().to_string();
        assert!(e.contains(&file) && e.contains(says), "{tag}: {e}");
    }
}

#[test]
fn a_changed_weights_file_fails_its_checksum() {
    let dir = copy("bitflip");
    let path = dir.join(ACCURATE_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    let k = bytes.len() - 100;
    bytes[k] ^= 0x10;
    std::fs::write(&path, bytes).unwrap();
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.starts_with(&path.display().to_string()) && e.contains("does not match"), "{e}");
}

#[test]
fn a_non_finite_weight_is_refused_even_with_a_matching_checksum() {
    let dir = copy("nanweight");
    let path = dir.join(LINEAR_FILE);
    let mut bytes = std::fs::read(&path).unwrap();
    // The last four bytes are the last f32 of the last tensor (safetensors: header, then data).
    let n = bytes.len();
    bytes[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    let mut meta = raw_metadata(&dir);
    meta.checksums = Some(Checksums::of(&dir, &meta).unwrap());
    write_metadata(&dir, &meta);
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.starts_with(&path.display().to_string()) && e.contains("non-finite"), "{e}");
}

#[test]
fn a_model_without_a_checksum_is_refused_until_upgraded() {
    let dir = copy("nochecksum");
    let mut meta = raw_metadata(&dir);
    meta.checksums = None;
    write_metadata(&dir, &meta);
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains(&format!("laplass upgrade-model {}", dir.display())), "{e}");
    let digest = LearnedModel::upgrade(&dir).unwrap();
    assert_eq!(Some(digest), ModelMetadata::read(&committed()).unwrap().checksums);
    LearnedModel::load(&dir).unwrap();
}

#[cfg(unix)]
#[test]
fn model_files_must_be_regular_files() {
    let dir = copy("fifo");
    let metadata = dir.join(METADATA_FILE);
    std::fs::remove_file(&metadata).unwrap();
    let status = std::process::Command::new("mkfifo").arg(&metadata).status().unwrap();
    assert!(status.success());
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains("not a regular file"), "{e}");

    let dir = copy("devzero");
    let weights = dir.join(ACCURATE_FILE);
    std::fs::remove_file(&weights).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &weights).unwrap();
    let e = LearnedModel::load(&dir).unwrap_err().to_string();
    assert!(e.starts_with(&weights.display().to_string()) && e.contains("not a regular file"), "{e}");
}

/// Random damage (flipped and overwritten bytes, cuts, insertions) as proptest draws it: a
/// list of edits that [`damaged`] applies.
fn damage() -> impl proptest::strategy::Strategy<Value = Vec<(u8, usize, Vec<u8>)>> {
    use proptest::prelude::*;
    let edit = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(k, b)| (0u8, k, vec![b])),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(k, v)| (1u8, k, v)),
        any::<usize>().prop_map(|k| (2u8, k, vec![])),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..64)).prop_map(|(k, v)| (3u8, k, v)),
    ];
    proptest::collection::vec(edit, 1..4)
}

fn damaged(original: &[u8], edits: &[(u8, usize, Vec<u8>)]) -> Vec<u8> {
    let mut bytes = original.to_vec();
    for (kind, k, v) in edits {
        let k = k % bytes.len().max(1);
        match kind {
            0 => bytes[k] = v[0],
            1 => bytes.splice(k..(k + v.len()).min(bytes.len()), v.iter().copied()).for_each(drop),
            2 => bytes.truncate(k),
            _ => bytes.splice(k..k, v.iter().copied()).for_each(drop),
        }
        if bytes.is_empty() {
            break;
        }
    }
    bytes
}

/// Runs `cases` damaged files through `load`: each ends in a model or an error that names a
/// file of `dir`, never a panic, and never allocates more than [`ALLOCATION_BOUND`] at once.
/// Returns how many loaded and the largest allocation [bytes].
fn fuzz(
    cases: u32,
    dir: &Path,
    write: impl Fn(&[(u8, usize, Vec<u8>)]),
    load: impl Fn() -> Result<(), String>,
) -> (usize, isize) {
    use proptest::prelude::*;
    let name = dir.display().to_string();
    let (loaded, peak) = (Cell::new(0usize), Cell::new(0isize));
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    runner
        .run(&damage(), |edits| {
            write(&edits);
            let (bytes, result) = peak_allocation(&load);
            peak.set(peak.get().max(bytes));
            prop_assert!(bytes <= ALLOCATION_BOUND, "a load allocated {bytes} bytes at once");
            match result {
                Ok(()) => loaded.set(loaded.get() + 1),
                Err(e) => prop_assert!(e.starts_with(&name), "{e}"),
            }
            Ok(())
        })
        .unwrap();
    (loaded.get(), peak.get())
}

fn mib(bytes: isize) -> f64 {
    bytes as f64 / (1 << 20) as f64
}

/// Damaged metadata: its checksum refuses almost all of it; the rest is checked field by field.
#[test]
fn damaged_metadata_is_refused_by_name_without_panics() {
    let original = std::fs::read(committed().join(METADATA_FILE)).unwrap();
    let dir = copy("fuzz");
    let (loaded, peak) = fuzz(
        400,
        &dir,
        |edits| std::fs::write(dir.join(METADATA_FILE), damaged(&original, edits)).unwrap(),
        || LearnedModel::load(&dir).map(drop).map_err(|e| e.to_string()),
    );
    println!(
        "400 damaged metadata files: {loaded} loaded (a change that decodes to the same content), the rest refused \
         by name; largest allocation at once {:.2} MiB (bound {} MiB)",
        mib(peak),
        ALLOCATION_BOUND >> 20
    );
}

/// Damaged weights with no checksum to catch them, as `laplass upgrade-model` reads them: the
/// weights file itself is parsed (header, shapes against the architecture, values).
#[test]
fn damaged_weights_without_a_checksum_are_refused_by_name_without_panics() {
    let original = std::fs::read(committed().join(ACCURATE_FILE)).unwrap();
    let dir = copy("fuzz-weights");
    let mut meta = raw_metadata(&dir);
    meta.checksums = None;
    let (loaded, peak) = fuzz(
        300,
        &dir,
        |edits| {
            std::fs::write(dir.join(ACCURATE_FILE), damaged(&original, edits)).unwrap();
            write_metadata(&dir, &meta);
        },
        || LearnedModel::upgrade(&dir).map(drop).map_err(|e| e.to_string()),
    );
    println!(
        "300 damaged weights files: {loaded} loaded (changed values that are finite), the rest refused by name; \
         largest allocation at once {:.2} MiB (bound {} MiB)",
        mib(peak),
        ALLOCATION_BOUND >> 20
    );
}
