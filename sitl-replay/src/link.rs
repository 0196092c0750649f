//! Seeded link-fault injection for MAVLink frames: loss, duplication, reordering, fixed delay
//! and bit corruption.
//!
//! [`FaultyLink`] is a pure component: it holds no socket and reads no clock. The caller feeds
//! it frames with the current time ([`FaultyLink::submit`]) and collects the frames that are due
//! ([`FaultyLink::poll`]), sleeping until [`FaultyLink::next_due`] in between. The same seed and
//! the same inputs give the same outputs, so a failing fault test can be replayed exactly. The
//! replay runner keeps one instance per direction (outgoing telemetry, incoming frames).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Fault probabilities (each in `[0, 1]`) and the fixed one-way delay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultConfig {
    /// Probability that a frame is dropped.
    pub loss: f64,
    /// Probability that a (not dropped) frame is delivered twice.
    pub dup: f64,
    /// Probability that a frame is held back and delivered after the frame that follows it.
    pub reorder: f64,
    /// Probability that one random bit of a frame is flipped (the receiver's CRC check should
    /// then drop it).
    pub corrupt: f64,
    /// Fixed delay added to every frame, milliseconds.
    pub delay_ms: f64,
}

impl FaultConfig {
    /// True when the link passes frames through unchanged.
    pub fn is_clean(&self) -> bool {
        self.loss == 0.0 && self.dup == 0.0 && self.reorder == 0.0 && self.corrupt == 0.0 && self.delay_ms == 0.0
    }

    /// Checks that the probabilities are probabilities and the delay is a duration.
    pub fn validate(&self) -> Result<(), String> {
        for (name, p) in
            [("--loss", self.loss), ("--dup", self.dup), ("--reorder", self.reorder), ("--corrupt", self.corrupt)]
        {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{name} is a probability and must be between 0 and 1, got {p}"));
            }
        }
        if !(self.delay_ms >= 0.0 && self.delay_ms.is_finite()) {
            return Err(format!("--delay-ms must be a non-negative number of milliseconds, got {}", self.delay_ms));
        }
        Ok(())
    }
}

/// What the link did, for the run summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultStats {
    /// Frames handed to the link.
    pub submitted: u64,
    /// Frames handed back for delivery (duplicates included).
    pub delivered: u64,
    /// Frames dropped.
    pub dropped: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Frames held back behind their successor.
    pub reordered: u64,
    /// Copies handed over with a flipped bit (a duplicated corrupt frame counts twice).
    pub corrupted: u64,
}

/// How long a frame held for reordering waits for a successor before it goes out anyway, so a
/// quiet link does not swallow the last frame. Microseconds.
const REORDER_HOLD_US: u64 = 50_000;

/// A seeded, clock-free model of a faulty one-way link. Times are microseconds on any
/// monotonic clock the caller chooses.
#[derive(Debug)]
pub struct FaultyLink {
    config: FaultConfig,
    rng: Pcg64,
    /// Frames in flight with their delivery times, in delivery order.
    queue: VecDeque<(u64, Vec<u8>)>,
    /// A frame held back to be swapped with the next one, and when it stops waiting.
    held: Option<(u64, Vec<u8>)>,
    stats: FaultStats,
}

impl FaultyLink {
    /// A link with the given faults; `seed` fixes every random choice.
    pub fn new(config: FaultConfig, seed: u64) -> Self {
        Self {
            config,
            rng: Pcg64::seed_from_u64(seed),
            queue: VecDeque::new(),
            held: None,
            stats: FaultStats::default(),
        }
    }

    /// The configuration this link was built with.
    pub fn config(&self) -> &FaultConfig {
        &self.config
    }

    /// Counters so far.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// Hands `frame` to the link at time `now_us`.
    pub fn submit(&mut self, now_us: u64, mut frame: Vec<u8>) {
        self.stats.submitted += 1;
        let c = self.config;
        // Each fault draws its own random number whether or not it fires, so changing one
        // probability does not reshuffle the decisions of the others for the same seed.
        let lose = self.rng.random::<f64>() < c.loss;
        let corrupt = self.rng.random::<f64>() < c.corrupt;
        let dup = self.rng.random::<f64>() < c.dup;
        let reorder = self.rng.random::<f64>() < c.reorder;
        let bit = self.rng.random::<u64>();
        if lose {
            self.stats.dropped += 1;
            return;
        }
        let corrupt = corrupt && !frame.is_empty();
        if corrupt {
            let pos = (bit >> 3) as usize % frame.len();
            frame[pos] ^= 1 << (bit & 7);
        }
        // Counted per copy handed over, so `delivered - corrupted` is what a receiver with a
        // CRC check can decode.
        let copies = if dup { 2 } else { 1 };
        if corrupt {
            self.stats.corrupted += copies;
        }
        let due = now_us + (c.delay_ms * 1000.0).round() as u64;
        // A frame that arrives while another is held goes first, then the held one: the pair
        // is swapped. Releasing the held frame before holding a new one keeps at most one back.
        let released = self.held.take();
        if reorder && released.is_none() {
            self.stats.reordered += 1;
            if dup {
                self.stats.duplicated += 1;
                self.enqueue(due, frame.clone());
            }
            self.held = Some((due + REORDER_HOLD_US, frame));
            return;
        }
        if dup {
            self.stats.duplicated += 1;
            self.enqueue(due, frame.clone());
        }
        self.enqueue(due, frame);
        if let Some((_, held)) = released {
            self.enqueue(due, held);
        }
    }

    fn enqueue(&mut self, due: u64, frame: Vec<u8>) {
        // Delivery times only grow with a fixed delay, except for a held frame released by
        // timeout; insert in order so `poll` can pop from the front.
        let pos = self.queue.partition_point(|(t, _)| *t <= due);
        self.queue.insert(pos, (due, frame));
    }

    /// The earliest time something becomes due, if anything is in flight.
    pub fn next_due(&self) -> Option<u64> {
        let q = self.queue.front().map(|(t, _)| *t);
        let h = self.held.as_ref().map(|(t, _)| *t);
        match (q, h) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Frames due at `now_us`, in delivery order.
    pub fn poll(&mut self, now_us: u64) -> Vec<Vec<u8>> {
        if self.held.as_ref().is_some_and(|(t, _)| *t <= now_us) {
            let (t, f) = self.held.take().expect("checked");
            self.enqueue(t, f);
        }
        let mut out = Vec::new();
        while self.queue.front().is_some_and(|(t, _)| *t <= now_us) {
            out.push(self.queue.pop_front().expect("checked").1);
        }
        self.stats.delivered += out.len() as u64;
        out
    }

    /// True when nothing is in flight.
    pub fn is_idle(&self) -> bool {
        self.queue.is_empty() && self.held.is_none()
    }

    /// Everything still in flight, delivered now regardless of its due time (used at exit).
    pub fn flush(&mut self) -> Vec<Vec<u8>> {
        self.poll(u64::MAX)
    }
}

/// A scheduled link cut: nothing gets through in either direction for `for_us`, starting
/// `after_us` after [`LinkCut::trigger`] (the runner triggers it when the vehicle first enters
/// offboard, so a test cuts the link mid-flight however long the ground station took to get
/// there). Clock-free like [`FaultyLink`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkCut {
    pub after_us: u64,
    pub for_us: u64,
    /// When the cut starts (set by the trigger).
    pub start_us: Option<u64>,
    /// Frames dropped by the cut, vehicle to ground station and back.
    pub dropped_out: u64,
    pub dropped_in: u64,
}

impl LinkCut {
    pub fn new(after_us: u64, for_us: u64) -> Self {
        LinkCut { after_us, for_us, ..Default::default() }
    }

    /// Starts the countdown at `now_us`; later calls change nothing.
    pub fn trigger(&mut self, now_us: u64) {
        self.start_us.get_or_insert(now_us + self.after_us);
    }

    /// Whether the link is cut at `now_us`.
    pub fn is_cut(&self, now_us: u64) -> bool {
        self.start_us.is_some_and(|s| now_us >= s && now_us < s + self.for_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cut_window_follows_the_trigger() {
        let mut c = LinkCut::new(1_000, 5_000);
        assert!(!c.is_cut(0), "not triggered yet");
        c.trigger(10_000);
        c.trigger(20_000);
        assert_eq!(c.start_us, Some(11_000));
        assert!(!c.is_cut(10_999) && c.is_cut(11_000) && c.is_cut(15_999) && !c.is_cut(16_000));
    }

    /// Sends `n` numbered frames 1 ms apart and returns the numbers in arrival order.
    fn run(config: FaultConfig, seed: u64, n: u32) -> (Vec<u32>, FaultStats) {
        let mut link = FaultyLink::new(config, seed);
        let mut got = Vec::new();
        for i in 0..n {
            let now = i as u64 * 1000;
            link.submit(now, i.to_le_bytes().to_vec());
            for f in link.poll(now) {
                got.push(u32::from_le_bytes(f[..4].try_into().unwrap()));
            }
        }
        for f in link.flush() {
            got.push(u32::from_le_bytes(f[..4].try_into().unwrap()));
        }
        (got, link.stats())
    }

    /// |observed - expected| within 4 binomial standard deviations (false alarm ~ 6e-5).
    fn close(observed: u64, n: u64, p: f64) {
        let expected = n as f64 * p;
        let sd = (n as f64 * p * (1.0 - p)).sqrt();
        assert!(
            (observed as f64 - expected).abs() <= 4.0 * sd + 1.0,
            "observed {observed}, expected {expected:.0} ± {:.0}",
            4.0 * sd
        );
    }

    #[test]
    fn clean_link_is_transparent() {
        let (got, stats) = run(FaultConfig::default(), 1, 1000);
        assert_eq!(got, (0..1000).collect::<Vec<_>>());
        assert_eq!(stats.delivered, 1000);
    }

    #[test]
    fn loss_rate_matches() {
        let n = 20_000;
        let (got, stats) = run(FaultConfig { loss: 0.2, ..Default::default() }, 7, n);
        close(stats.dropped, n as u64, 0.2);
        assert_eq!(got.len() as u64, n as u64 - stats.dropped);
        // Survivors keep their order.
        assert!(got.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn duplicates_and_reorders_match() {
        let n = 20_000u32;
        let (got, stats) = run(FaultConfig { dup: 0.1, reorder: 0.15, ..Default::default() }, 11, n);
        close(stats.duplicated, n as u64, 0.1);
        // A frame drawn for reordering while another is held is not held (at most one is held),
        // so the effective rate is p / (1 + p).
        close(stats.reordered, n as u64, 0.15 / 1.15);
        assert_eq!(got.len() as u64, n as u64 + stats.duplicated);
        // Every frame arrives at least once, none is lost.
        let mut seen = got.clone();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), n as usize);
        // Each held frame shows up as exactly one inversion against its successor.
        let inversions = got.windows(2).filter(|w| w[0] > w[1]).count() as u64;
        assert_eq!(inversions, stats.reordered);
    }

    #[test]
    fn corruption_flips_exactly_one_bit() {
        let mut link = FaultyLink::new(FaultConfig { corrupt: 0.3, ..Default::default() }, 3);
        let n = 10_000;
        let mut flipped = 0;
        for i in 0..n {
            let frame = vec![0u8; 20];
            link.submit(i, frame);
            for f in link.poll(i) {
                let bits: u32 = f.iter().map(|b| b.count_ones()).sum();
                assert!(bits <= 1);
                flipped += bits as u64;
            }
        }
        assert_eq!(flipped, link.stats().corrupted);
        close(flipped, n, 0.3);
    }

    #[test]
    fn delay_holds_frames_until_due() {
        let mut link = FaultyLink::new(FaultConfig { delay_ms: 25.0, ..Default::default() }, 0);
        link.submit(1_000, vec![1]);
        assert!(link.poll(25_999).is_empty());
        assert_eq!(link.next_due(), Some(26_000));
        assert_eq!(link.poll(26_000), vec![vec![1]]);
        assert!(link.is_idle());
    }

    #[test]
    fn held_frame_is_released_on_a_quiet_link() {
        let mut link = FaultyLink::new(FaultConfig { reorder: 1.0, ..Default::default() }, 0);
        link.submit(0, vec![9]);
        assert!(link.poll(0).is_empty());
        assert_eq!(link.next_due(), Some(REORDER_HOLD_US));
        assert_eq!(link.poll(REORDER_HOLD_US), vec![vec![9]]);
    }

    #[test]
    fn same_seed_same_faults() {
        let c = FaultConfig { loss: 0.3, dup: 0.2, reorder: 0.2, corrupt: 0.1, delay_ms: 3.0 };
        assert_eq!(run(c, 42, 2000), run(c, 42, 2000));
        assert_ne!(run(c, 42, 2000).0, run(c, 43, 2000).0);
    }

    #[test]
    fn rejects_bad_probabilities() {
        assert!(FaultConfig { loss: 1.5, ..Default::default() }.validate().is_err());
        assert!(FaultConfig { delay_ms: -1.0, ..Default::default() }.validate().is_err());
        assert!(FaultConfig { reorder: 0.5, ..Default::default() }.validate().is_ok());
    }
}
