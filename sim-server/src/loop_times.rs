//! Where the serving loop's time goes, by phase, summarised as percentiles at exit. (The IO
//! loop takes the times: the machine reads no clock. A Chrome trace, `--trace-chrome`, splits
//! a step further into its spans: apply, integrate, hash.)

use hdrhistogram::Histogram;
use std::fmt::Write as _;

/// The phases of one turn of the loop that does something.
#[derive(Debug, Clone, Copy)]
pub enum Phase {
    /// A step: the commands due applied, the RK4 step, the state hash.
    Step = 0,
    /// A snapshot out: loan, fill, send, notify.
    Publish = 1,
    /// Journal lines.
    Journal = 2,
}

const NAMES: [&str; 3] = ["step", "publish", "journal"];

/// A histogram of nanoseconds per phase (allocated once; recording allocates nothing).
pub struct LoopTimes {
    hist: Vec<Histogram<u64>>,
}

impl Default for LoopTimes {
    fn default() -> Self {
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds");
        LoopTimes { hist: (0..NAMES.len()).map(|_| h()).collect() }
    }
}

impl LoopTimes {
    /// Records one duration.
    pub fn record(&mut self, phase: Phase, took: std::time::Duration) {
        let ns = u64::try_from(took.as_nanos()).unwrap_or(u64::MAX);
        self.hist[phase as usize].saturating_record(ns.max(1));
    }

    /// A table of count, p50, p99 and max per phase, in µs.
    pub fn summary(&self) -> String {
        let mut s = String::from("phase        count      p50 µs      p99 µs      max µs\n");
        for (name, h) in NAMES.iter().zip(&self.hist) {
            if h.is_empty() {
                continue;
            }
            let us = |v: u64| v as f64 / 1000.0;
            let _ = writeln!(
                s,
                "{name:<10} {:>7} {:>11.3} {:>11.3} {:>11.3}",
                h.len(),
                us(h.value_at_quantile(0.5)),
                us(h.value_at_quantile(0.99)),
                us(h.max())
            );
        }
        s
    }
}
