//! Per-stage timings of the hot loop, summarised as percentiles at exit.

use hdrhistogram::Histogram;
use std::fmt::Write as _;

/// The stages of one server step.
#[derive(Debug, Clone, Copy)]
pub enum Stage {
    /// Applying the commands due at this step.
    Apply = 0,
    /// The RK4 step.
    Integrate = 1,
    /// Hashing the state (snapshot header, journal).
    Hash = 2,
    /// Loan, fill, send, notify.
    Publish = 3,
    /// Journal lines.
    Journal = 4,
}

const NAMES: [&str; 5] = ["apply", "integrate", "hash", "publish", "journal"];

/// A histogram of nanoseconds per stage (allocated once; recording allocates nothing).
pub struct StageTimes {
    hist: Vec<Histogram<u64>>,
}

impl Default for StageTimes {
    fn default() -> Self {
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds");
        StageTimes { hist: (0..NAMES.len()).map(|_| h()).collect() }
    }
}

impl StageTimes {
    /// Records one duration.
    pub fn record(&mut self, stage: Stage, ns: u64) {
        self.hist[stage as usize].saturating_record(ns.max(1));
    }

    /// A table of count, p50, p99 and max per stage, in µs.
    pub fn summary(&self) -> String {
        let mut s = String::from("stage        count      p50 µs      p99 µs      max µs\n");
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
