//! The gateway's log: `tracing` for its own lines, and iceoryx2's (the link's) forwarded to it,
//! each repeated message printed once per window with the count of the repeats it stood for.
//!
//! At pace fast the link on a clients' host can drop an arrival per step ("the inbox is full"),
//! a thousand identical lines a minute; a user needs to read it once, with how often and what to
//! do about it.

use sim_protocol::iceoryx2::prelude::{set_log_level_from_env_or, set_logger, LogLevel};
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Logs to stderr through `tracing`, filtered by `RUST_LOG` (Zenoh's own chatter at warn), and
/// iceoryx2's log (the link's) through [`LINK_LOG`].
pub(crate) fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh_transport=warn"));
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(filter)
        .try_init();
    // iceoryx2 (the link) logs through tracing too, its repeats counted instead of printed
    // again; its warnings and errors are worth seeing. Set before anything of iceoryx2 logs.
    let _ = set_logger(&LINK_LOG);
    set_log_level_from_env_or(LogLevel::Warn);
}

/// How long a message is kept quiet after it was printed.
const WINDOW: Duration = Duration::from_secs(10);

/// The most distinct messages remembered (texts with numbers in them are all distinct); beyond
/// it the memory starts again.
const REMEMBERED: usize = 256;

/// What to do about a message of the link, by its text.
const HINTS: &[(&str, &str)] = &[(
    "the inbox is full",
    "the gateway falls behind what the link delivers, so readers here miss samples; use --stream light on this host or a slower --pace on the server",
)];

/// When a message was last printed, and how often it came since.
struct Seen {
    printed: Instant,
    repeats: u64,
}

/// iceoryx2's logger for the gateway.
pub(crate) struct Throttled {
    seen: Mutex<Option<HashMap<String, Seen>>>,
}

/// The one instance, handed to iceoryx2 at start.
pub(crate) static LINK_LOG: Throttled = Throttled { seen: Mutex::new(None) };

impl Throttled {
    /// The line to print for `text` now, or `None` while it is kept quiet.
    fn admit(&self, text: &str, now: Instant) -> Option<String> {
        let mut guard = self.seen.lock().unwrap_or_else(|e| e.into_inner());
        let seen = guard.get_or_insert_with(HashMap::new);
        if let Some(s) = seen.get_mut(text) {
            if now.duration_since(s.printed) < WINDOW {
                s.repeats += 1;
                return None;
            }
            let repeats = std::mem::take(&mut s.repeats);
            s.printed = now;
            return Some(match repeats {
                0 => text.to_string(),
                n => format!("{text} (and {n} times more in the last {} s)", WINDOW.as_secs()),
            });
        }
        if seen.len() >= REMEMBERED {
            seen.clear();
        }
        seen.insert(text.to_string(), Seen { printed: now, repeats: 0 });
        let hint = HINTS.iter().find(|(key, _)| text.contains(key)).map(|(_, hint)| hint);
        Some(match hint {
            Some(hint) => format!("{text}: {hint} (repeats are counted, one line per {} s)", WINDOW.as_secs()),
            None => text.to_string(),
        })
    }
}

impl iceoryx2_log::Log for Throttled {
    fn log(&self, level: LogLevel, origin: std::fmt::Arguments, message: std::fmt::Arguments) {
        let Some(line) = self.admit(&message.to_string(), Instant::now()) else { return };
        match level {
            LogLevel::Trace => tracing::trace!(target: "iceoryx2", "{origin}: {line}"),
            LogLevel::Debug => tracing::debug!(target: "iceoryx2", "{origin}: {line}"),
            LogLevel::Info => tracing::info!(target: "iceoryx2", "{line}"),
            LogLevel::Warn => tracing::warn!(target: "iceoryx2", "{line}"),
            LogLevel::Error | LogLevel::Fatal => tracing::error!(target: "iceoryx2", "{line} ({origin})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_message_is_printed_once_per_window_with_its_count() {
        let sut = Throttled { seen: Mutex::new(None) };
        let t0 = Instant::now();
        let first = sut.admit("An arrival was dropped, the inbox is full", t0).expect("the first is printed");
        assert!(first.contains("--stream light"), "{first}");
        for k in 1..=1000 {
            assert_eq!(sut.admit("An arrival was dropped, the inbox is full", t0 + Duration::from_millis(k)), None);
        }
        assert_eq!(sut.admit("another message", t0).as_deref(), Some("another message"));
        let later = sut.admit("An arrival was dropped, the inbox is full", t0 + WINDOW).expect("printed again");
        assert_eq!(later, "An arrival was dropped, the inbox is full (and 1000 times more in the last 10 s)");
    }
}
