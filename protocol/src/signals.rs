//! Termination requests apart from interrupted waits.
//!
//! iceoryx2 captures a dozen signals (SIGCONT, SIGTSTP, SIGUSR1, …) process-wide as soon as it
//! creates shared memory, and its waits then return "interrupted" for any of them, SIGCONT after
//! a Ctrl-Z included; its own termination check also forgets a SIGTERM once another signal came.
//! So every spheretrack process installs this instead: SIGINT and SIGTERM (and SIGHUP where
//! asked) set a flag that [`termination`] reads and never clears; job control (SIGTSTP, SIGTTIN,
//! SIGTTOU, SIGCONT) gets its default action back, so Ctrl-Z and `fg` stop and continue the
//! process as in any program; every other signal only interrupts a wait, which the loops retry.
//! Nodes and wait sets are built with iceoryx2's own handling disabled.

use core::sync::atomic::{AtomicI32, Ordering};

/// The first termination signal received (0: none).
static TERMINATION: AtomicI32 = AtomicI32::new(0);

extern "C" fn record(signal: libc::c_int) {
    // Async-signal-safe: one atomic store.
    let _ = TERMINATION.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
}

fn set(signal: libc::c_int, handler: libc::sighandler_t) {
    // SAFETY: a zeroed sigaction is valid (empty mask, no flags); `handler` is SIG_DFL or
    // `record`, which is async-signal-safe. No SA_RESTART, so a blocked wait returns at once.
    unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = handler;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(signal, &action, core::ptr::null_mut());
    }
}

/// Installs the handling described above; `hangup` also ends the process on SIGHUP (for
/// interactive clients, whose terminal went away). Call it once, early in `main`.
pub fn install(hangup: bool) {
    // iceoryx2 installs its capture handlers once, when first needed; make that happen now, so
    // that it cannot replace ours later.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
    let handler = record as extern "C" fn(libc::c_int) as libc::sighandler_t;
    set(libc::SIGINT, handler);
    set(libc::SIGTERM, handler);
    if hangup {
        set(libc::SIGHUP, handler);
    }
    for job_control in [libc::SIGTSTP, libc::SIGTTIN, libc::SIGTTOU, libc::SIGCONT] {
        set(job_control, libc::SIG_DFL);
    }
}

/// The termination signal received, if any (it stays set).
pub fn termination() -> Option<i32> {
    match TERMINATION.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The name of a termination signal, for messages.
pub fn name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "a signal",
    }
}
