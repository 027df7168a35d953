//! The progress bar of long runs (indicatif, as in cargo-style tools): steps, the integration
//! rate in agent-steps/s and the time left, on stderr, only when stderr is a terminal.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

/// A bar for one run.
pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar for `total` steps of `agents` agents; `quiet` or a short run turns it off.
    pub fn new(total: u64, agents: usize, quiet: bool) -> Self {
        if quiet || total < 10_000 {
            return Progress { bar: None };
        }
        // `stderr()` draws nothing when stderr is not a terminal (a log file, a test).
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
        let agents = agents as f64;
        let style = ProgressStyle::with_template("{bar:30} {percent:>3}%  step {pos}/{len}  {rate}  ETA {eta}")
            .expect("a valid template")
            .with_key("rate", move |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.3e} agent-steps/s", s.per_sec() * agents);
            })
            .progress_chars("█▉▊▋▌▍▎▏ ");
        bar.set_style(style);
        Progress { bar: Some(bar) }
    }

    /// Reports `done` steps.
    pub fn update(&mut self, done: u64) {
        if let Some(bar) = &self.bar {
            bar.set_position(done);
        }
    }

    /// Clears the bar.
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}
