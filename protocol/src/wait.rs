//! How a process waits for the other side: block in the kernel (the default: no CPU while idle,
//! a wake-up of tens of µs per message), spin (a core busy all the time, the reply seen within
//! a µs), or spin a bounded time and then block (fast while messages come quickly, idle after).

use std::time::Duration;

/// A wait strategy (`--wait block|spin|hybrid[:MICROSECONDS]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitStrategy {
    /// Block on the event at once.
    #[default]
    Block,
    /// Poll without ever blocking.
    Spin,
    /// Poll for this long, then block.
    Hybrid(Duration),
}

/// The spin of `hybrid` without a figure: longer than a closed-loop round trip on a quiet
/// machine (tens of µs), short enough that an idle process sleeps at once.
pub const DEFAULT_HYBRID_SPIN: Duration = Duration::from_micros(200);

impl WaitStrategy {
    /// Parses `block`, `spin`, `hybrid` or `hybrid:US`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "block" => Ok(WaitStrategy::Block),
            "spin" => Ok(WaitStrategy::Spin),
            "hybrid" => Ok(WaitStrategy::Hybrid(DEFAULT_HYBRID_SPIN)),
            _ => match s.strip_prefix("hybrid:").map(str::parse::<u64>) {
                Some(Ok(us)) => Ok(WaitStrategy::Hybrid(Duration::from_micros(us))),
                _ => Err(format!("--wait `{s}`: use block, spin, hybrid or hybrid:MICROSECONDS")),
            },
        }
    }

    /// Whether a process idle for `idle` should poll again rather than block.
    pub fn spins_after(self, idle: Duration) -> bool {
        match self {
            WaitStrategy::Block => false,
            WaitStrategy::Spin => true,
            WaitStrategy::Hybrid(budget) => idle < budget,
        }
    }
}

/// One turn of a spinning wait: a CPU pause, and every [`YIELD_EVERY`] turns a `sched_yield`.
/// The yield costs about a µs when the core has nothing else to run, and when it has (the peer
/// process put on the same core by a busy host) it lets the peer run now instead of when the spin
/// budget or the scheduler's time slice runs out: measured with a hybrid:200 server and client
/// sharing a core, every step took the whole 200 µs budget (p50 210 µs, `sim-latency`).
#[inline]
pub fn spin_turn(turns: &mut u32) {
    *turns = turns.wrapping_add(1);
    if (*turns).is_multiple_of(YIELD_EVERY) {
        std::thread::yield_now();
    } else {
        std::hint::spin_loop();
    }
}

/// Spin turns between two yields of [`spin_turn`] (a few µs of spinning).
pub const YIELD_EVERY: u32 = 64;

impl std::fmt::Display for WaitStrategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WaitStrategy::Block => f.write_str("block"),
            WaitStrategy::Spin => f.write_str("spin"),
            WaitStrategy::Hybrid(d) => write!(f, "hybrid:{}", d.as_micros()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_strategy_and_names_the_fix_otherwise() {
        assert_eq!(WaitStrategy::parse("block"), Ok(WaitStrategy::Block));
        assert_eq!(WaitStrategy::parse("hybrid:50"), Ok(WaitStrategy::Hybrid(Duration::from_micros(50))));
        assert_eq!(WaitStrategy::parse("hybrid").map(|w| w.to_string()), Ok("hybrid:200".into()));
        assert!(WaitStrategy::parse("hybrid:x").unwrap_err().contains("hybrid:MICROSECONDS"));
        let h = WaitStrategy::Hybrid(Duration::from_micros(10));
        assert!(h.spins_after(Duration::from_micros(9)) && !h.spins_after(Duration::from_micros(10)));
        assert!(WaitStrategy::Spin.spins_after(Duration::MAX) && !WaitStrategy::Block.spins_after(Duration::ZERO));
    }
}
