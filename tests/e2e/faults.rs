//! Faults a user causes: job control, stray signals, a participant stopped past its deadline.

use sim_client::sim_protocol::ControlKind;
use sim_client::Connection;
use spheretrack_tests::{remove_prefix, unique_prefix, ChildGuard, TestDir};
use std::time::{Duration, Instant};

const WATCHDOG: Duration = Duration::from_secs(60);
const SIGSTOP: i32 = 19;
const SIGCONT: i32 = 18;
const SIGTSTP: i32 = 20;
const SIGUSR1: i32 = 10;
const SIGWINCH: i32 = 28;
const SIGTERM: i32 = 15;

/// A lockstep server with a driver and a monitor, as processes in their own prefix.
struct Session {
    dir: TestDir,
    prefix: String,
    server: ChildGuard,
    drive: ChildGuard,
    monitor: ChildGuard,
}

impl Session {
    fn start(test: &str, drive_args: &[&str]) -> Self {
        let dir = TestDir::new(test);
        let prefix = unique_prefix(test);
        remove_prefix(&prefix);
        let journal = dir.path("journal");
        let at = |args: &[&str]| {
            let mut all = args.to_vec();
            all.extend_from_slice(&["--instance", "f", "--prefix", &prefix]);
            all.iter().map(|s| s.to_string()).collect::<Vec<_>>()
        };
        let spawn = |name: &str, bin: &str, args: Vec<String>| {
            ChildGuard::spawn(&dir, name, bin, &args.iter().map(String::as_str).collect::<Vec<_>>())
        };
        let server = spawn(
            "server",
            "sim-server",
            at(&[
                "serve",
                "--scenario",
                "paper-complete-exact",
                "--until",
                "1000000",
                "--pace",
                "lockstep",
                "--target-control",
                "external",
                "--journal",
                journal.to_str().unwrap(),
            ]),
        );
        let mut drive = vec!["--lockstep", "--timeout", "30"];
        drive.extend_from_slice(drive_args);
        let drive = spawn("drive", "sim-drive", at(&drive));
        let monitor = spawn("monitor", "sim-monitor", at(&["--timeout", "30", "--print-every", "0.05"]));
        Session { dir, prefix, server, drive, monitor }
    }

    fn connect(&self) -> Connection {
        Connection::connect("f", Some(&self.prefix), 0, Duration::from_secs(20)).expect("connect")
    }

    /// Waits until the server has taken `more` steps past now.
    fn steps_on(&self, more: u64) -> u64 {
        let mut conn = self.connect();
        let start = conn.status().expect("status").step;
        let begun = Instant::now();
        loop {
            let now = conn.status().expect("status");
            if now.step >= start + more {
                return now.step;
            }
            assert!(
                begun.elapsed() < WATCHDOG,
                "watchdog: stuck at step {} ({} participants)",
                now.step,
                now.participants
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.path(name)).unwrap_or_default()
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        for c in [&mut self.drive, &mut self.monitor, &mut self.server] {
            let _ = c.child.kill();
            let _ = c.child.wait();
        }
        remove_prefix(&self.prefix);
    }
}

/// Whether this test's process group is orphaned (started under `setsid` or by a parent that
/// left, as some CI runners do): the kernel then discards SIGTSTP instead of stopping the process,
/// so only SIGSTOP can show the stop; SIGTSTP must still not end it.
fn orphaned_process_group() -> bool {
    let stat = |pid: &str| std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name: state ppid pgrp session …
    let fields = |text: String| -> Vec<String> {
        text.rsplit_once(") ").map(|(_, rest)| rest.split(' ').map(String::from).collect()).unwrap_or_default()
    };
    let me = fields(stat("self"));
    let (Some(pgrp), Some(session)) = (me.get(2).cloned(), me.get(3).cloned()) else { return true };
    // Orphaned unless some member of the group has a parent in another group of the session.
    let Ok(procs) = std::fs::read_dir("/proc") else { return true };
    !procs.flatten().any(|e| {
        let f = fields(stat(&e.file_name().to_string_lossy()));
        if f.get(2) != Some(&pgrp) {
            return false;
        }
        let parent = f.get(1).map(|p| fields(stat(p))).unwrap_or_default();
        parent.get(2).is_some_and(|g| *g != pgrp) && parent.get(3) == Some(&session)
    })
}

#[test]
fn stop_and_continue_or_a_stray_signal_never_end_a_process() {
    let mut s = Session::start("jobcontrol", &["--deadline-ms", "20000"]);
    s.steps_on(50);
    for who in ["server", "drive", "monitor"] {
        let child = match who {
            "server" => &s.server,
            "drive" => &s.drive,
            _ => &s.monitor,
        };
        // What Ctrl-Z and `fg` do (SIGTSTP must really stop it: its default action is back),
        // then kill -STOP / -CONT, then signals that only interrupt a wait.
        for stop in [SIGTSTP, SIGSTOP] {
            child.signal(stop);
            if stop == SIGSTOP || !orphaned_process_group() {
                child.wait_state('T', WATCHDOG);
            }
            std::thread::sleep(Duration::from_millis(300));
            child.signal(SIGCONT);
        }
        child.signal(SIGUSR1);
        child.signal(SIGWINCH);
        s.steps_on(50);
        for c in [&mut s.server, &mut s.drive, &mut s.monitor] {
            assert!(c.child.try_wait().unwrap().is_none(), "a process ended after {who} was stopped and continued");
        }
    }
    s.connect().simple(ControlKind::Shutdown, 0).expect("shutdown");
    for (name, c) in [("server", &mut s.server), ("drive", &mut s.drive), ("monitor", &mut s.monitor)] {
        let status = c.wait(WATCHDOG);
        // The clients see the server go away once it shut down; that is their only error.
        let err = std::fs::read_to_string(s.dir.path(&format!("{name}.stderr"))).unwrap_or_default();
        assert!(!err.contains("InterruptSignal") && !err.contains("evicted"), "{name}: {err}");
        if name == "server" {
            assert!(status.success(), "server: {err}");
        }
    }
    let journal = s.read("journal");
    assert!(
        journal.contains(" exit: shutdown request\nend ") && journal.ends_with(" shutdown request\n"),
        "{}",
        &journal[journal.len().saturating_sub(300)..]
    );
    assert!(!journal.contains("missed its"), "no deadline was missed: {journal}");
}

#[test]
fn a_participant_stopped_past_its_deadline_learns_it_was_evicted() {
    let mut s = Session::start("evicted", &["--deadline-ms", "300", "--policy", "evict"]);
    s.steps_on(20);
    s.drive.signal(SIGSTOP);
    s.drive.wait_state('T', WATCHDOG);
    std::thread::sleep(Duration::from_millis(1000));
    s.drive.signal(SIGCONT);
    let status = s.drive.wait(WATCHDOG);
    let err = s.read("drive.stderr");
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("evicted from lockstep at step") && err.contains("missed the 300 ms deadline"), "{err}");
    let status = s.connect().status().expect("the server is alive");
    assert_eq!(status.participants, 0);
    let journal = s.read("journal");
    assert!(journal.contains("no lockstep participant left: the server holds until one joins"), "{journal}");
    // SIGTERM still ends a client, cleanly, and says so.
    s.monitor.signal(SIGTERM);
    let status = s.monitor.wait(WATCHDOG);
    assert_eq!(status.code(), Some(128 + SIGTERM as u8 as i32), "{}", s.read("monitor.stderr"));
    assert!(s.read("monitor.stderr").contains("stopped by SIGTERM"));
}

#[test]
fn a_short_soak_of_every_fault_keeps_every_promise() {
    // The long soak is `cargo bench -p spheretrack-tests --bench soak -- --seconds 60`.
    let report = crate::soak::run("soak", 20.0, 0x5eed);
    eprintln!("soak: {report}"); // shown with --nocapture, or when the test fails
    for kind in ["stop-cont", "kill-client", "kill-server", "bad-commands", "bad-requests"] {
        assert!(report.faults.get(kind).is_some_and(|n| *n > 0), "no {kind} in {report}");
    }
    assert!(report.steps > 0 && report.recoveries > 0, "{report}");
}

#[test]
fn a_driver_that_outlives_its_server_is_told_the_new_one_does_not_know_it() {
    let dir = TestDir::new("forgotten");
    let prefix = unique_prefix("forgotten");
    remove_prefix(&prefix);
    let serve = |name: &str| {
        let args = ["serve", "--scenario", "paper-complete-exact", "--until", "1000000", "--pace", "realtime:20"];
        let mut all = args.to_vec();
        all.extend_from_slice(&["--target-control", "external", "--instance", "g", "--prefix", &prefix]);
        ChildGuard::spawn(&dir, name, "sim-server", &all)
    };
    let mut server = serve("server");
    let mut drive =
        ChildGuard::spawn(&dir, "drive", "sim-drive", &["--instance", "g", "--prefix", &prefix, "--timeout", "30"]);
    let wait_steps = || {
        let mut conn = Connection::connect("g", Some(&prefix), 0, Duration::from_secs(20)).expect("connect");
        let begun = Instant::now();
        // The driver registered and drove a while (else it would meet only the new server).
        while conn.status().map_or(true, |s| s.clients == 0 || s.step < 20) {
            assert!(begun.elapsed() < WATCHDOG, "watchdog: no steps");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    wait_steps();
    server.signal(9);
    server.wait(WATCHDOG);
    let mut again = serve("server2");
    let status = drive.wait(WATCHDOG);
    let err = std::fs::read_to_string(dir.path("drive.stderr")).unwrap_or_default();
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("the server no longer knows client 1"), "{err}");
    again.signal(SIGTERM);
    assert!(again.wait(WATCHDOG).success());
    remove_prefix(&prefix);
}
