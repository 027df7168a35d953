use sim_client::sim_protocol::ControlKind;
use sim_client::Connection;
use sim_core::fit_decay_rate;
use spheretrack_tests::{bin, prefix_files, remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::process::Command;
use std::time::{Duration, Instant};

const WATCHDOG: Duration = Duration::from_secs(120);

/// A server and its clients as processes in one prefix; everything is killed and reaped on drop.
struct Group {
    dir: TestDir,
    prefix: String,
    children: Vec<ChildGuard>,
}

impl Group {
    fn new(test: &str) -> Self {
        let prefix = unique_prefix(test);
        remove_prefix(&prefix);
        Group { dir: TestDir::new(test), prefix, children: Vec::new() }
    }

    fn path(&self, name: &str) -> String {
        self.dir.path(name).to_str().unwrap().to_string()
    }

    /// Starts `bin` with the group's instance and prefix; returns its index.
    fn spawn(&mut self, name: &str, bin_name: &str, args: &[&str]) -> usize {
        let mut all: Vec<&str> = args.to_vec();
        all.extend_from_slice(&["--instance", "p", "--prefix", &self.prefix]);
        self.children.push(ChildGuard::spawn(&self.dir, name, bin_name, &all));
        self.children.len() - 1
    }

    fn server(&mut self, name: &str, args: &[&str]) -> usize {
        let journal = self.path(&format!("{name}.journal"));
        let mut all = vec!["serve", "--journal", &journal];
        all.extend_from_slice(args);
        self.spawn(name, "sim-server", &all)
    }

    fn connect(&self) -> Connection {
        Connection::connect("p", Some(&self.prefix), 0, Duration::from_secs(20)).expect("connect")
    }

    fn wait_ok(&mut self, i: usize) {
        let status = self.children[i].wait(WATCHDOG);
        assert!(status.success(), "child {i} exited with {status}; logs:\n{}", self.stderr_logs());
    }

    /// Every child's stderr, for failure messages.
    fn stderr_logs(&self) -> String {
        let entries = std::fs::read_dir(self.dir.path("")).unwrap();
        let mut logs: Vec<_> =
            entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "stderr")).collect();
        logs.sort();
        logs.iter().map(|p| format!("{}:\n{}", p.display(), std::fs::read_to_string(p).unwrap_or_default())).collect()
    }

    fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    fn shutdown(&mut self, server: usize) {
        let mut ctl = self.connect();
        ctl.simple(ControlKind::Shutdown, 0).expect("shutdown request");
        drop(ctl);
        self.wait_ok(server);
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.children.clear();
        remove_prefix(&self.prefix);
    }
}

/// Wait until the server's status satisfies `done` (a watchdog, not a timing assertion).
fn wait_status(g: &Group, what: &str, done: impl Fn(&sim_client::sim_protocol::ControlResponse) -> bool) {
    let mut conn = g.connect();
    let start = Instant::now();
    loop {
        let s = conn.simple(ControlKind::Status, 0).expect("status");
        if done(&s) {
            return;
        }
        assert!(start.elapsed() < WATCHDOG, "watchdog: {what} (step {})", s.status.step);
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// (t, d) from a metrics CSV.
fn distances(metrics: &str) -> Vec<(f64, f64)> {
    metrics
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').take(3).map(|x| x.parse().unwrap()).collect();
            (f[1], f[2])
        })
        .collect()
}

/// A lockstep server with `sim-drive` and a recording `sim-monitor`; returns the metrics CSV and
/// the journal.
fn driven_run(test: &str, scenario: &str, sets: &[&str], until: &str) -> (String, String) {
    let mut g = Group::new(test);
    // Both clients must have joined before the first step, or the run depends on who came first.
    let mut args = vec![
        "--scenario",
        scenario,
        "--pace",
        "lockstep",
        "--min-participants",
        "2",
        "--target-control",
        "external",
        "--until",
        until,
    ];
    for s in sets {
        args.extend_from_slice(&["--set", s]);
    }
    let server = g.server("server", &args);
    let metrics = g.path("metrics.csv");
    let monitor = g.spawn("monitor", "sim-monitor", &["--lockstep", "--metrics", &metrics, "--timeout", "20"]);
    let drive = g.spawn("drive", "sim-drive", &["--lockstep", "--timeout", "20"]);
    g.wait_ok(drive);
    g.wait_ok(monitor);
    g.shutdown(server);
    let out = g.read("monitor.stdout");
    assert!(out.contains("missed steps 0"), "a lockstep recorder misses nothing: {out}");
    (g.read("metrics.csv"), g.read("server.journal"))
}

#[test]
fn exponential_decay_with_driver_and_monitor_processes() {
    let (metrics, _) = driven_run("decay", "paper-complete-exact", &[], "200");
    let fit = fit_decay_rate(distances(&metrics), 40.0, 150.0).unwrap();
    let predicted = 0.1 / 2.0;
    assert!((fit.rate / predicted - 1.0).abs() < 0.05, "fitted {} vs predicted {predicted}", fit.rate);
}

#[test]
fn practical_rendezvous_driven_externally_stays_below_the_bound() {
    let mut previous = f64::INFINITY;
    for c in ["2", "8", "32"] {
        let (metrics, _) =
            driven_run(&format!("practical{c}"), "paper-practical", &[&format!("c_p={c}"), &format!("c_q={c}")], "200");
        let sup =
            distances(&metrics).iter().filter(|(t, _)| (50.0..=200.0).contains(t)).map(|x| x.1).fold(0.0, f64::max);
        let bound = 2.0 / c.parse::<f64>().unwrap().sqrt();
        assert!(sup < bound, "c_p = c_q = {c}: sup d = {sup} ≥ {bound}");
        assert!(sup < previous, "c_p = {c}: sup d = {sup} did not decrease from {previous}");
        previous = sup;
    }
}

#[test]
fn two_lockstep_runs_across_processes_are_bit_identical_and_replay_catches_tampering() {
    let hashes =
        |journal: &str| journal.lines().filter(|l| l.starts_with("hash ")).map(String::from).collect::<Vec<_>>();
    let (_, a) = driven_run("determinism_a", "paper-complete-exact", &[], "20");
    let (_, b) = driven_run("determinism_b", "paper-complete-exact", &[], "20");
    assert_eq!(hashes(&a).len(), 2001);
    assert_eq!(hashes(&a), hashes(&b));
    let dir = TestDir::new("determinism_replay");
    let replay = |name: &str, journal: &str| {
        let path = dir.path(name);
        std::fs::write(&path, journal).unwrap();
        let out = run_with_watchdog(
            Command::new(bin("sim-server")).args(["replay", "--journal", path.to_str().unwrap(), "--verify"]),
            WATCHDOG,
        );
        (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned())
    };
    for (name, journal) in [("a", &a), ("b", &b)] {
        let (ok, text) = replay(name, journal);
        assert!(ok && text.starts_with("identical: 2001 hashes"), "journal {name}: {text}");
    }
    // Change the input applied at step 100: the state at step 101 must differ.
    let tampered: String = a
        .lines()
        .map(|l| {
            if l.starts_with("input 100 ") {
                let mut f: Vec<String> = l.split(' ').map(str::to_string).collect();
                // A low mantissa bit of u would vanish below the state's rounding; flip one at ~1e-4.
                let x = u64::from_str_radix(&f[4], 16).unwrap() ^ (1 << 38);
                f[4] = format!("{x:016x}");
                f.join(" ")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(tampered, a, "the run applied an input at step 100");
    let (ok, text) = replay("tampered", &tampered);
    assert!(!ok && text.starts_with("differs at step 101"), "--verify must catch the change: {text}");
}

#[test]
fn a_killed_monitor_does_not_stop_the_server_and_a_late_monitor_gets_the_newest_snapshot() {
    let mut g = Group::new("latejoin");
    let server = g.server("server", &["--scenario", "paper-practical", "--pace", "realtime:20"]);
    let first = g.spawn("monitor1", "sim-monitor", &["--timeout", "20"]);
    wait_status(&g, "steps", |s| s.status.step > 50);
    g.children[first].signal(9);
    g.children[first].wait(WATCHDOG);
    let mut conn = g.connect();
    let before = conn.status().unwrap().step;
    wait_status(&g, "steps after the kill", |s| s.status.step > before + 50);
    let paused = conn.simple(ControlKind::Pause, 0).unwrap().status.step;
    drop(conn);
    let late = g.spawn("monitor2", "sim-monitor", &["--until", "0", "--timeout", "20"]);
    g.wait_ok(late);
    let out = g.read("monitor2.stdout");
    assert!(out.contains(&format!("final step {paused} ")), "the late monitor must see step {paused}: {out}");
    g.shutdown(server);
}

#[test]
fn a_killed_server_is_reported_by_its_clients_and_restarts_in_the_same_prefix() {
    let mut g = Group::new("serverkill");
    let server = g.server(
        "server",
        &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"],
    );
    let drive = g.spawn("drive", "sim-drive", &["--lockstep", "--timeout", "2"]);
    let monitor = g.spawn("monitor", "sim-monitor", &["--timeout", "2", "--print-every", "0.05"]);
    wait_status(&g, "driven steps", |s| s.status.step > 100);
    // Kill only once the monitor receives snapshots (its live line): killed during its connect,
    // it would rightly report the connect's unanswered request instead.
    let start = Instant::now();
    while std::fs::read_to_string(g.dir.path("monitor.stdout")).map_or(true, |s| s.is_empty()) {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the monitor's first live line");
        std::thread::sleep(Duration::from_millis(10));
    }
    g.children[server].signal(9);
    g.children[server].wait(WATCHDOG);
    for (i, name) in [(drive, "drive"), (monitor, "monitor")] {
        let status = g.children[i].wait(WATCHDOG);
        assert_eq!(status.code(), Some(2), "{name} must fail when its server dies");
        let err = g.read(&format!("{name}.stderr"));
        assert!(err.contains("stopped, stalled or died"), "{name}: {err}");
    }
    let again = g.server("server2", &["--scenario", "paper-complete-exact"]);
    wait_status(&g, "the restarted server steps", |s| s.status.step > 0);
    g.shutdown(again);
    for i in [drive, monitor] {
        g.children[i].wait(WATCHDOG);
    }
    // Nothing of the killed server is left once its successor exits cleanly.
    let left = prefix_files(&g.prefix);
    assert!(left.iter().all(|p| p.to_string_lossy().ends_with("global_mgmt")), "stale files: {left:?}");
}

#[test]
fn a_killed_lockstep_participant_is_removed_before_its_deadline_and_journaled() {
    let mut g = Group::new("participantkill");
    let server = g.server(
        "server",
        &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"],
    );
    // A deadline longer than the watchdog: only its dead node can take it out of lockstep.
    let drive = g.spawn("drive", "sim-drive", &["--lockstep", "--deadline-ms", "600000", "--policy", "evict"]);
    wait_status(&g, "driven steps", |s| s.status.step > 100 && s.status.participants == 1);
    g.children[drive].signal(9);
    g.children[drive].wait(WATCHDOG);
    wait_status(&g, "the dead participant removed", |s| s.status.participants == 0);
    g.shutdown(server);
    let journal = g.read("server.journal");
    assert!(journal.contains("lockstep client 1 removed: its process is gone"), "{journal}");
    assert!(!journal.contains("evicted lockstep client 1"), "removed as dead, not evicted: {journal}");
}

/// The client library's example (`clients/sim-client/examples/controller.rs`) drives a lockstep server
/// through 1000 steps reading each snapshot in place, and every input is applied.
#[test]
fn the_controller_example_drives_a_lockstep_server() {
    let mut g = Group::new("example");
    let server =
        g.server("server", &["--scenario", "paper-complete", "--pace", "lockstep", "--target-control", "external"]);
    let prefix = g.prefix.clone();
    g.children.push(ChildGuard::spawn(&g.dir, "controller", "examples/controller", &["p", &prefix]));
    let example = g.children.len() - 1;
    g.wait_ok(example);
    let stderr = g.read("controller.stderr");
    assert!(!stderr.contains("refused"), "every input is applied: {stderr}");
    // Snapshots 0..=999 read and answered; the last answer may reach the server after the
    // controller left lockstep, and a lockstep run without participants holds.
    wait_status(&g, "the server at step 999", |s| s.status.step >= 999);
    g.shutdown(server);
}

#[test]
fn sim_latency_reports_percentiles_as_json() {
    let mut g = Group::new("latency");
    let server = g.server(
        "server",
        &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"],
    );
    let json = g.path("latency.json");
    let lat = g.spawn("latency", "sim-latency", &["--steps", "300", "--json", &json]);
    g.wait_ok(lat);
    g.shutdown(server);
    let text = g.read("latency.json");
    for key in ["snapshot_publish_to_receive", "command_send_to_ack", "lockstep_step_round_trip", "steps_per_second"] {
        assert!(text.contains(&format!("\"{key}\"")), "{key} missing: {text}");
    }
    // Percentiles are ordered and counted.
    let field = |section: &str, name: &str| -> u64 {
        let s = &text[text.find(section).unwrap()..];
        let s = &s[s.find(&format!("\"{name}\": ")).unwrap() + name.len() + 4..];
        s[..s.find([',', '}']).unwrap()].trim().parse().unwrap()
    };
    for section in ["snapshot_publish_to_receive", "command_send_to_ack", "lockstep_step_round_trip"] {
        let (p50, p99, max) = (field(section, "p50_ns"), field(section, "p99_ns"), field(section, "max_ns"));
        assert!(p50 > 0 && p50 <= p99 && p99 <= max, "{section}: {p50} {p99} {max}");
    }
    assert_eq!(field("command_send_to_ack", "count"), 300);
}

fn check_png(path: &str) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder.read_info().expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("a decodable PNG frame");
    assert!(info.width >= 400 && info.height >= 300, "{path}: {}x{}", info.width, info.height);
    let first = &buf[..3];
    assert!(buf.chunks(3).any(|px| px != first), "{path} is a blank image");
}

fn check_svg(path: &str, texts: &[&str]) {
    let svg = std::fs::read_to_string(path).unwrap();
    assert!(
        svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
        "{path} is not an SVG document"
    );
    for t in texts {
        assert!(svg.contains(t), "{path} should show `{t}`");
    }
}

#[test]
fn sim_plot_writes_decodable_png_and_svg_figures() {
    let g = Group::new("plots");
    let (m, s) = (g.path("m.csv"), g.path("s.csv"));
    let ok = |args: &[&str]| {
        let out = run_with_watchdog(Command::new(bin(args[0])).args(&args[1..]), WATCHDOG);
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    ok(&["sim-server", "run", "--scenario", "paper-complete-exact", "--until", "60", "--metrics", &m, "--states", &s]);
    let title = "paper-complete-exact: c_p = 0.1";
    ok(&[
        "sim-plot",
        "decay",
        "--metrics",
        &m,
        "--window",
        "20,60",
        "--predicted",
        "0.05",
        "--title",
        title,
        "--out",
        &g.path("decay"),
    ]);
    ok(&["sim-plot", "sphere", "--states", &s, "--times", "0,5,25,60", "--out", &g.path("sphere")]);
    // A time past the run is refused, not drawn as an empty panel.
    let past = run_with_watchdog(
        Command::new(bin("sim-plot")).args(["sphere", "--states", &s, "--times", "0,300", "--out", &g.path("past")]),
        WATCHDOG,
    );
    let err = String::from_utf8_lossy(&past.stderr);
    assert_eq!(past.status.code(), Some(2), "{err}");
    assert!(err.contains("--times: t = 300 is outside the recorded run (t from 0 to 60)"), "{err}");
    let (p2, p8) = (g.path("p2.csv"), g.path("p8.csv"));
    ok(&["sim-server", "run", "--scenario", "paper-practical", "--until", "60", "--set", "c_p=2", "--metrics", &p2]);
    ok(&["sim-server", "run", "--scenario", "paper-practical", "--until", "60", "--set", "c_p=8", "--metrics", &p8]);
    ok(&[
        "sim-plot",
        "sweep",
        "--run",
        &format!("2={p2}"),
        "--run",
        &format!("8={p8}"),
        "--window",
        "20,60",
        "--out",
        &g.path("sweep"),
    ]);
    for (name, texts) in [
        (
            "decay",
            &["paper-complete-exact: c_p = 0.1", "d and d_p, log scale", "predicted rate", "fit on [20, 60]"][..],
        ),
        ("sphere", &["t = 25", "target"][..]),
        ("sweep", &["c_p (log scale)", "2/√c_p"][..]),
    ] {
        check_png(&g.path(&format!("{name}.png")));
        check_svg(&g.path(&format!("{name}.svg")), texts);
    }
}

#[test]
fn sim_demo_runs_the_main_job_end_to_end() {
    let g = Group::new("demo");
    let out = g.path("demo-out");
    let result = run_with_watchdog(Command::new(bin("sim-demo")).args(["--out", &out, "--until", "60"]), WATCHDOG);
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(result.status.success(), "{stdout}{}", String::from_utf8_lossy(&result.stderr));
    assert!(stdout.contains("measured decay rate of d") && stdout.contains("theory's prediction"), "{stdout}");
    assert!(stdout.contains("journal replay            identical"), "{stdout}");
    for f in ["decay.png", "decay.svg", "sphere.png", "sphere.svg", "metrics.csv", "states.csv", "journal.txt"] {
        assert!(std::path::Path::new(&out).join(f).exists(), "{f} missing");
    }
    // The recorder, batched (it reads from its queue), missed no step: a row every 0.1.
    assert!(stdout.contains("missed steps 0"), "{stdout}");
    let metrics = std::fs::read_to_string(std::path::Path::new(&out).join("metrics.csv")).unwrap();
    let steps: Vec<u64> = metrics.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert_eq!(steps, (0..=600).map(|i| 10 * i).collect::<Vec<u64>>());
    // Batching changes the wake-ups, not the bits: the per-step design gives the same hashes.
    let per_step = g.path("per-step-out");
    let args = ["--out", &per_step, "--until", "60", "--ahead", "0", "--snapshot-buffer", "1"];
    let result = run_with_watchdog(Command::new(bin("sim-demo")).args(args), WATCHDOG);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let hashes = |dir: &str| {
        let journal = std::fs::read_to_string(std::path::Path::new(dir).join("journal.txt")).unwrap();
        journal.lines().filter(|l| l.starts_with("hash ")).map(String::from).collect::<Vec<_>>()
    };
    assert_eq!(hashes(&out).len(), 6001);
    assert_eq!(hashes(&out), hashes(&per_step));
}
