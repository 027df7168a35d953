//! Printing to stdout without a panic when its reader is gone.
//!
//! `println!` panics when stdout is a pipe whose reader has closed it (`sim-server run | head -1`).
//! Rust ignores SIGPIPE, so the write fails with [`io::ErrorKind::BrokenPipe`] instead; the
//! printing programs write through [`print()`] (or the [`out!`](crate::out) and
//! [`outln!`](crate::outln) macros), carry [`StdoutError::Closed`] up with `?`, and end quietly
//! with success when [`closed_by_reader`] finds it, as cargo and ripgrep do. The server keeps
//! SIGPIPE ignored: it writes to files and shared memory and must never be killed by it.

use std::io::{self, Write as _};

/// A write to stdout that failed.
#[derive(Debug, thiserror::Error)]
pub enum StdoutError {
    /// The reader closed the pipe: nobody wants the rest, the program ends quietly.
    #[error("stdout was closed by its reader")]
    Closed,
    /// Any other failure (a full disk behind a redirection, …), worth reporting.
    #[error("cannot write to stdout: {0}")]
    Io(io::Error),
}

/// Writes `args` to stdout and flushes it, so that a closed pipe is seen at this write.
pub fn print(args: std::fmt::Arguments<'_>) -> Result<(), StdoutError> {
    let mut out = io::stdout().lock();
    out.write_fmt(args).and_then(|()| out.flush()).map_err(|e| match e.kind() {
        io::ErrorKind::BrokenPipe => StdoutError::Closed,
        _ => StdoutError::Io(e),
    })
}

/// Whether `err` (or one of its causes) is [`StdoutError::Closed`]: the program should end
/// quietly with success.
pub fn closed_by_reader(err: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(err);
    while let Some(e) = next {
        if matches!(e.downcast_ref::<StdoutError>(), Some(StdoutError::Closed)) {
            return true;
        }
        next = e.source();
    }
    false
}

/// `print!` that returns `Result<(), StdoutError>` instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => { $crate::stdout::print(format_args!($($arg)*)) };
}

/// `println!` that returns `Result<(), StdoutError>` instead of panicking.
#[macro_export]
macro_rules! outln {
    () => { $crate::stdout::print(format_args!("\n")) };
    ($($arg:tt)*) => { $crate::stdout::print(format_args!("{}\n", format_args!($($arg)*))) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("while printing")]
    struct Outer(#[source] StdoutError);

    #[test]
    fn a_closed_stdout_is_found_among_the_causes_and_nothing_else_is() {
        assert!(closed_by_reader(&StdoutError::Closed));
        assert!(closed_by_reader(&Outer(StdoutError::Closed)));
        assert!(!closed_by_reader(&Outer(StdoutError::Io(io::Error::other("disk full")))));
        // A broken pipe elsewhere (a journal written to a FIFO) is an error, not a quiet end.
        assert!(!closed_by_reader(&io::Error::from(io::ErrorKind::BrokenPipe)));
    }
}
