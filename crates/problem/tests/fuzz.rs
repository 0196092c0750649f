//! Hostile mission files: the committed missions with random edits and hostile values (NaN,
//! 1e308, huge counts, `null`, deep nesting, control characters, long strings) put where
//! numbers and keys go. Every case must come back as a mission or as an error that names the
//! file, without a panic and without allocating more than [`ALLOCATION_BOUND`] (measured by a
//! counting allocator: this file is its own test binary, with one test, so nothing else
//! allocates beside it).

use laplass_problem::mission;
use proptest::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The most a mission may make the reader allocate at once [bytes]: the file is at most 1 MiB,
/// and nothing it says is allocated before it is checked.
const ALLOCATION_BOUND: usize = 64 << 20;
/// Cases per run.
const CASES: u32 = 1500;

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let now = CURRENT.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(now, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn missions() -> Vec<(String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../missions");
    ["dubins.yaml", "avoid.yaml", "avoid2.yaml"]
        .iter()
        .map(|f| {
            let path = dir.join(f);
            (path.display().to_string(), std::fs::read_to_string(&path).unwrap())
        })
        .collect()
}

/// Values an attacker or a careless editor puts where a number or a section goes.
fn hostile_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(".nan".to_string()),
        Just("-.inf".to_string()),
        Just("1e308".to_string()),
        Just("-1e308".to_string()),
        Just("1000000000000".to_string()),
        Just("18446744073709551616".to_string()),
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("null".to_string()),
        Just("~".to_string()),
        Just("[]".to_string()),
        Just("{}".to_string()),
        Just("\"\\e[2J\\u0007\"".to_string()),
        (1usize..200).prop_map(|n| format!("{}{}", "[".repeat(n), "]".repeat(n))),
        (1usize..2000).prop_map(|n| format!("[{}]", vec!["1e300"; n].join(", "))),
        (1usize..5000).prop_map(|n| "x".repeat(n)),
        "[a-z_]{1,12}",
        any::<f64>().prop_map(|x| format!("{x:e}")),
    ]
}

/// One edit of a mission's text.
#[derive(Debug, Clone)]
enum Edit {
    /// Replace the `k`-th number in the text.
    Number(usize, String),
    /// Replace the value after the `k`-th `key:`.
    Value(usize, String),
    /// Delete, duplicate or swap lines.
    DeleteLine(usize),
    DuplicateLine(usize, usize),
    /// Flip one byte.
    Byte(usize, u8),
    /// Cut the file at a point.
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<usize>(), hostile_value()).prop_map(|(k, v)| Edit::Number(k, v)),
        3 => (any::<usize>(), hostile_value()).prop_map(|(k, v)| Edit::Value(k, v)),
        1 => any::<usize>().prop_map(Edit::DeleteLine),
        1 => (any::<usize>(), 1usize..2000).prop_map(|(k, n)| Edit::DuplicateLine(k, n)),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(k, b)| Edit::Byte(k, b)),
        1 => any::<usize>().prop_map(Edit::Truncate),
    ]
}

/// Byte ranges of the numbers in `text`.
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = (b[i].is_ascii_digit() || b[i] == b'-') && (i == 0 || !b[i - 1].is_ascii_alphanumeric());
        if starts {
            let j =
                (i + 1..b.len()).find(|&j| !(b[j].is_ascii_digit() || b"._eE-+".contains(&b[j]))).unwrap_or(b.len());
            if b[i..j].iter().any(u8::is_ascii_digit) {
                out.push((i, j));
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn apply(text: &str, edit: &Edit) -> Vec<u8> {
    let lines: Vec<&str> = text.lines().collect();
    if lines.is_empty() {
        return text.into();
    }
    match edit {
        Edit::Number(k, v) => {
            let n = numbers(text);
            let Some(&(a, b)) = n.get(k % n.len().max(1)) else { return text.into() };
            format!("{}{v}{}", &text[..a], &text[b..]).into_bytes()
        }
        Edit::Value(k, v) => {
            let keys: Vec<usize> = text.match_indices(": ").map(|(i, _)| i + 2).collect();
            let Some(&a) = keys.get(k % keys.len().max(1)) else { return text.into() };
            let b = text[a..].find([',', '}', '\n']).map_or(text.len(), |e| a + e);
            format!("{}{v}{}", &text[..a], &text[b..]).into_bytes()
        }
        Edit::DeleteLine(k) => {
            let mut l = lines.clone();
            l.remove(k % lines.len());
            l.join("\n").into_bytes()
        }
        Edit::DuplicateLine(k, n) => {
            let mut l = lines.clone();
            let line = lines[k % lines.len()];
            for _ in 0..*n {
                l.insert(k % lines.len(), line);
            }
            l.join("\n").into_bytes()
        }
        Edit::Byte(k, b) => {
            let mut bytes = text.as_bytes().to_vec();
            let k = k % bytes.len();
            bytes[k] = *b;
            bytes
        }
        Edit::Truncate(k) => text.as_bytes()[..k % text.len()].to_vec(),
    }
}

#[test]
fn hostile_mission_files_are_refused_by_name_without_panics_or_large_allocations() {
    let missions = missions();
    let dir = tempfile::tempdir().unwrap();
    let (accepted, refused) = (std::cell::Cell::new(0usize), std::cell::Cell::new(0usize));
    let mut runner =
        proptest::test_runner::TestRunner::new(ProptestConfig { cases: CASES, ..ProptestConfig::default() });
    let strategy = (0..missions.len(), proptest::collection::vec(edit(), 1..4));
    runner
        .run(&strategy, |(which, edits)| {
            let (origin, text) = &missions[which];
            let mut bytes = text.clone().into_bytes();
            for e in &edits {
                let t = String::from_utf8_lossy(&bytes).into_owned();
                if t.is_empty() {
                    break;
                }
                bytes = apply(&t, e);
            }
            // Written beside nothing: a learned mission's relative model path then names a
            // model that is not there, so parse from the original location as well.
            let file = dir.path().join("case.yaml");
            std::fs::write(&file, &bytes).unwrap();
            let base = CURRENT.load(Ordering::Relaxed);
            PEAK.store(base, Ordering::Relaxed);
            let from_file = mission::load(&file);
            let text = String::from_utf8_lossy(&bytes);
            let in_place = mission::parse(&text, origin);
            let peak = PEAK.load(Ordering::Relaxed) - base;
            prop_assert!(peak <= ALLOCATION_BOUND, "{peak} bytes allocated for {edits:?}");
            match &from_file {
                Ok(_) => {}
                Err(e) => prop_assert!(e.to_string().starts_with(&file.display().to_string()), "{e}"),
            }
            match in_place {
                Ok(m) => {
                    accepted.set(accepted.get() + 1);
                    prop_assert!(!m.name.chars().any(char::is_control), "{:?}", m.name);
                }
                Err(e) => {
                    refused.set(refused.get() + 1);
                    prop_assert!(e.to_string().starts_with(origin.as_str()), "{e}");
                }
            }
            Ok(())
        })
        .unwrap();
    let (accepted, refused) = (accepted.get(), refused.get());
    println!("{} hostile mission files: {accepted} accepted, {refused} refused by name", accepted + refused);
    assert!(refused > accepted, "most edits break a mission: {accepted} accepted, {refused} refused");
}
