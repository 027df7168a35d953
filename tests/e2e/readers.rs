//! Readers of the streams a `sim-gateway --stream light` carries, run on one host: `sim-monitor
//! --thin` records `snapshot-thin` as `sim-server run` records the same steps, a stream the server
//! does not publish is named with its fix, and a monitor's exit code tells a run that reached its
//! `--until` (`--exit-at-until`) from a server that stopped before.

use sim_client::sim_protocol::iceoryx2::prelude::PortFactory as _;
use sim_client::sim_protocol::{self, ControlKind, Instance};
use sim_client::Connection;
use spheretrack_tests::{bin, remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

const WATCHDOG: Duration = Duration::from_secs(120);

/// One server and its clients in a prefix of their own; killed, reaped and cleaned on drop.
struct Run {
    dir: TestDir,
    prefix: String,
    server: ChildGuard,
}

impl Run {
    /// `sim-server serve` with `args`, instance `r`.
    fn serve(test: &str, args: &[&str]) -> Self {
        let (dir, prefix) = (TestDir::new(test), unique_prefix(test));
        remove_prefix(&prefix);
        let mut all = vec!["serve", "--instance", "r", "--prefix", &prefix];
        all.extend_from_slice(args);
        let server = ChildGuard::spawn(&dir, "server", "sim-server", &all);
        Run { dir, prefix, server }
    }

    /// A client program with this run's instance and prefix.
    fn spawn(&self, name: &str, program: &str, args: &[&str]) -> ChildGuard {
        let mut all = vec!["--instance", "r", "--prefix", &self.prefix];
        all.extend_from_slice(args);
        ChildGuard::spawn(&self.dir, name, program, &all)
    }

    /// `sim-ctl <args>`, which must succeed.
    fn ctl(&self, args: &[&str]) {
        let mut all = vec!["--instance", "r", "--prefix", &self.prefix, "--timeout", "20"];
        all.extend_from_slice(args);
        let out = run_with_watchdog(Command::new(bin("sim-ctl")).args(&all), WATCHDOG);
        assert!(out.status.success(), "sim-ctl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }

    fn connect(&self) -> Connection {
        Connection::connect_control("r", Some(&self.prefix), Duration::from_secs(20)).expect("connect")
    }

    /// Waits until `service` (a builder of sim_protocol) has `n` subscribers: the readers are in
    /// place before the run moves (a watchdog, not a timing assertion).
    fn wait_subscribers(&self, conn: &Connection, leaf: &str, n: usize) {
        let inst = Instance::new("r", Some(&self.prefix)).unwrap();
        let start = Instant::now();
        loop {
            let count = match leaf {
                "snapshot-thin" => sim_protocol::thin_snapshot_service(conn.node(), &inst, sim_protocol::Side::Client)
                    .map(|s| s.dynamic_config().number_of_subscribers()),
                "summary" => sim_protocol::summary_service(conn.node(), &inst, sim_protocol::Side::Client)
                    .map(|s| s.dynamic_config().number_of_subscribers()),
                _ => sim_protocol::snapshot_service(conn.node(), &inst, sim_protocol::Side::Client)
                    .map(|s| s.dynamic_config().number_of_subscribers()),
            };
            if count.as_ref().is_ok_and(|c| *c >= n) {
                return;
            }
            assert!(start.elapsed() < WATCHDOG, "watchdog: {n} subscribers of {leaf} ({count:?})\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.path(name)).unwrap_or_default()
    }

    fn path(&self, name: &str) -> String {
        self.dir.path(name).to_str().unwrap().to_string()
    }

    /// Every process's output, for failure messages.
    fn logs(&self) -> String {
        let mut names: Vec<_> = std::fs::read_dir(self.dir.path(""))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".stdout") || n.ends_with(".stderr"))
            .collect();
        names.sort();
        names.iter().map(|n| format!("--- {n}\n{}", self.read(n))).collect()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        remove_prefix(&self.prefix);
    }
}

/// The rows of a CSV by their first field (the step); the header left out.
fn rows_by_step(csv: &str) -> Vec<(u64, String)> {
    csv.lines().skip(1).map(|l| (l.split(',').next().unwrap().parse().unwrap(), l.to_string())).collect()
}

fn exited(status: ExitStatus) -> String {
    status.code().map_or_else(|| status.to_string(), |c| format!("exit {c}"))
}

/// `sim-ctl thin-every 7`, then `sim-monitor --thin --metrics --states` of a run that ends at
/// step 305 (`--exit-at-until`; no multiple of 7): every row is of a multiple of 7, each one the
/// same bytes as the row of that step of a headless `sim-server run` of the scenario, one row
/// per thin snapshot read; the monitor ends with exit 0 although no thin snapshot carries the
/// until step (the server's summaries showed the run finished).
#[test]
fn a_thin_monitor_records_every_kth_step_as_a_headless_run_does_and_ends_with_the_run() {
    const K: u64 = 7;
    let until = "3.05";
    let mut run = Run::serve(
        "thin-record",
        &[
            "--scenario",
            "paper-complete-exact",
            "--until",
            until,
            "--exit-at-until",
            "--pace",
            "realtime:2",
            "--paused",
        ],
    );
    run.ctl(&["thin-every", &K.to_string()]);
    let (metrics, states) = (run.path("m.csv"), run.path("s.csv"));
    let mut monitor =
        run.spawn("monitor", "sim-monitor", &["--thin", "--metrics", &metrics, "--states", &states, "--timeout", "20"]);
    let mut conn = run.connect();
    run.wait_subscribers(&conn, "snapshot-thin", 1);
    conn.simple(ControlKind::Resume, 0).expect("resume");
    drop(conn);
    let status = monitor.wait(WATCHDOG);
    assert!(status.success(), "monitor {}\n{}", exited(status), run.logs());
    assert!(run.server.wait(WATCHDOG).success(), "{}", run.logs());

    let (hm, hs) = (run.dir.path("headless-m.csv"), run.dir.path("headless-s.csv"));
    let headless = run_with_watchdog(
        Command::new(bin("sim-server")).args([
            "run",
            "--scenario",
            "paper-complete-exact",
            "--until",
            until,
            "--every",
            "0.01",
            "--metrics",
            hm.to_str().unwrap(),
            "--states",
            hs.to_str().unwrap(),
        ]),
        WATCHDOG,
    );
    assert!(headless.status.success(), "{}", String::from_utf8_lossy(&headless.stderr));
    let (monitor_m, headless_m) = (run.read("m.csv"), std::fs::read_to_string(&hm).unwrap());
    assert_eq!(monitor_m.lines().next(), headless_m.lines().next(), "the same columns");
    let recorded = rows_by_step(&monitor_m);
    let expected = rows_by_step(&headless_m);
    assert!(
        recorded.len() >= 22,
        "at least half of the 43 thin snapshots of steps 7..=301: {}\n{}",
        recorded.len(),
        run.logs()
    );
    assert!(recorded.windows(2).all(|w| w[0].0 < w[1].0), "steps in order: {recorded:?}");
    for (step, row) in &recorded {
        assert!(step.is_multiple_of(K), "only multiples of K: {row}");
        let want = expected.iter().find(|(s, _)| s == step).map(|(_, r)| r);
        assert_eq!(Some(row), want, "step {step}: the monitor's row, then the headless run's");
    }
    // The states: each body's row of a recorded step as the headless run wrote it.
    let headless_s = std::fs::read_to_string(&hs).unwrap();
    let monitor_s = run.read("s.csv");
    let steps_s: Vec<u64> = rows_by_step(&monitor_s).iter().map(|(s, _)| *s).collect();
    assert!(steps_s.iter().all(|s| s.is_multiple_of(K)), "{steps_s:?}");
    for line in monitor_s.lines().skip(1) {
        assert!(headless_s.lines().any(|h| h == line), "a state row the headless run did not write: {line}");
    }
    let out = run.read("monitor.stdout");
    assert!(out.contains(&format!("thin snapshots read {}", recorded.len())), "a row per thin snapshot read: {out}");
}

/// `sim-monitor --thin` against a server that publishes no thin snapshots (no `thin-every`):
/// exit 2, and the message says to run `sim-ctl thin-every K`, not that the server died.
#[test]
fn a_thin_monitor_without_thin_every_says_to_run_it() {
    let run = Run::serve("thin-off", &["--scenario", "paper-complete-exact", "--pace", "realtime:2"]);
    let mut monitor = run.spawn("monitor", "sim-monitor", &["--thin", "--timeout", "1"]);
    let status = monitor.wait(WATCHDOG);
    let err = run.read("monitor.stderr");
    assert_eq!(status.code(), Some(2), "{}", run.logs());
    assert!(err.contains("no thin snapshot (snapshot-thin) within 1s, yet the server is there"), "{err}");
    assert!(err.contains("run `sim-ctl thin-every K`"), "{err}");
    assert!(!err.contains("stopped, stalled or died"), "{err}");
}

/// A server with `--exit-at-until`, read by a plain monitor, a `--summary` one and a `--thin`
/// one (K = 7, the until step 300 no multiple of it): all three see the run end and exit 0.
#[test]
fn every_kind_of_monitor_ends_with_success_at_the_servers_exit_at_until() {
    let run = Run::serve(
        "exit-at-until-readers",
        &["--scenario", "paper-complete-exact", "--until", "3", "--exit-at-until", "--pace", "realtime:2", "--paused"],
    );
    run.ctl(&["thin-every", "7"]);
    let mut monitors: Vec<(&str, ChildGuard)> =
        [("plain", &[][..]), ("summary", &["--summary"][..]), ("thin", &["--thin"][..])]
            .into_iter()
            .map(|(name, flags)| {
                let mut args = vec!["--timeout", "20", "--fit-window", "1,3"];
                args.extend_from_slice(flags);
                (name, run.spawn(name, "sim-monitor", &args))
            })
            .collect();
    let mut conn = run.connect();
    run.wait_subscribers(&conn, "snapshot-thin", 1);
    // The summary monitor registers after it subscribed, the plain one holds a snapshot slot.
    run.wait_subscribers(&conn, "summary", 2);
    run.wait_subscribers(&conn, "snapshot", 3);
    conn.simple(ControlKind::Resume, 0).expect("resume");
    drop(conn);
    for (name, monitor) in monitors.iter_mut() {
        let status = monitor.wait(WATCHDOG);
        assert!(status.success(), "the {name} monitor: {}\n{}", exited(status), run.logs());
        let out = run.read(&format!("{name}.stdout"));
        assert!(out.contains("final step "), "{name}: {out}");
    }
    assert!(run.read("plain.stdout").contains("final step 300 t 3"), "{}", run.logs());
    assert!(run.read("summary.stdout").contains("final step 300 t 3"), "{}", run.logs());
    // The thin monitor's last step is the last multiple of 7 it read (294 unless it missed it).
    let thin = run.read("thin.stdout");
    let last: u64 = thin.split("final step ").nth(1).and_then(|r| r.split(' ').next()).unwrap().parse().unwrap();
    assert!(last.is_multiple_of(7) && last <= 294, "{thin}");
}

/// A server that stops before its `--until` (SIGTERM mid-run: a clean exit, its node removed as
/// at `--exit-at-until`) is no finished run: the plain and the thin monitor exit 2 and say the
/// server stopped.
#[test]
fn monitors_of_a_server_stopped_before_its_until_exit_non_zero() {
    let run = Run::serve(
        "stopped-early",
        &["--scenario", "paper-complete-exact", "--until", "1000", "--exit-at-until", "--pace", "realtime:2"],
    );
    run.ctl(&["thin-every", "7"]);
    let mut plain = run.spawn("plain", "sim-monitor", &["--timeout", "2"]);
    let mut thin = run.spawn("thin", "sim-monitor", &["--thin", "--timeout", "2"]);
    let conn = run.connect();
    run.wait_subscribers(&conn, "snapshot-thin", 1);
    run.wait_subscribers(&conn, "snapshot", 2);
    drop(conn);
    // Once both have read (their first live line), the server stops cleanly.
    let start = Instant::now();
    while !(run.read("plain.stdout").contains("d_p ") && run.read("thin.stdout").contains("d_p ")) {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the monitors' first live lines\n{}", run.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    run.server.signal(15);
    for (name, monitor) in [("plain", &mut plain), ("thin", &mut thin)] {
        let status = monitor.wait(WATCHDOG);
        assert_eq!(status.code(), Some(2), "the {name} monitor of a stopped server\n{}", run.logs());
        let err = run.read(&format!("{name}.stderr"));
        assert!(err.contains("stopped, stalled or died"), "{name}: {err}");
    }
}
