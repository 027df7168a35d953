//! A progress bar on stderr, drawn only when stderr is a terminal and the run is long.

use std::io::{IsTerminal, Write};

/// Draws `[#####     ] 42%` on stderr at most a hundred times per run.
pub struct Progress {
    total: u64,
    shown: Option<u64>,
    enabled: bool,
}

impl Progress {
    /// A bar for `total` steps; `quiet` turns it off.
    pub fn new(total: u64, quiet: bool) -> Self {
        let enabled = !quiet && total >= 10_000 && std::io::stderr().is_terminal();
        Progress { total, shown: None, enabled }
    }

    /// Reports `done` steps.
    pub fn update(&mut self, done: u64) {
        if !self.enabled {
            return;
        }
        let pct = done * 100 / self.total.max(1);
        if self.shown == Some(pct) {
            return;
        }
        self.shown = Some(pct);
        let filled = (pct / 4) as usize;
        let _ = write!(std::io::stderr(), "\r[{}{}] {pct:3}%", "#".repeat(filled), " ".repeat(25 - filled));
    }

    /// Clears the bar.
    pub fn finish(&mut self) {
        if self.enabled && self.shown.is_some() {
            let _ = write!(std::io::stderr(), "\r{}\r", " ".repeat(32));
        }
    }
}
