//! What a new user meets first: each program's `--help`, a run that ends at the server's
//! `--until`, and a Ctrl-C in `sim-demo`; read from stderr and exit codes, as a user sees them.

use spheretrack_tests::{bin, prefix_files, remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const WATCHDOG: Duration = Duration::from_secs(120);

/// The command, its exit status and both streams, for an assertion's message.
fn shown(what: &str, o: &Output) -> String {
    format!(
        "{what}: {}\n--- stdout\n{}--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn every_help_starts_with_what_that_program_does_and_has_an_example() {
    let crate_description = "A small typed client library";
    for (program, sub) in [
        ("sim-ctl", None),
        ("sim-demo", None),
        ("sim-monitor", None),
        ("sim-plot", None),
        ("sim-drive", None),
        ("sim-latency", None),
        ("sim-server", None),
        ("sim-server", Some("run")),
        ("sim-server", Some("serve")),
        ("sim-server", Some("replay")),
    ] {
        let mut cmd = Command::new(bin(program));
        cmd.args(sub).arg("--help");
        let out = run_with_watchdog(&mut cmd, Duration::from_secs(30));
        let what = format!("{program} {} --help", sub.unwrap_or(""));
        assert!(out.status.success(), "{}", shown(&what, &out));
        let text = String::from_utf8_lossy(&out.stdout);
        let first = text.lines().next().unwrap_or("");
        let name = match sub {
            Some(s) => format!("{program} {s}:"),
            None => format!("{program}:"),
        };
        assert!(first.starts_with(&name), "the first line names the program: {}", shown(&what, &out));
        assert!(!first.contains(crate_description), "{}", shown(&what, &out));
        assert!(text.contains("Examples:"), "an example: {}", shown(&what, &out));
    }
}

/// A lockstep `serve --exit-at-until` with `sim-drive` and `sim-monitor`: both end with exit 0
/// and their summaries when the server finishes, and so does the server.
#[test]
fn clients_of_a_server_that_exits_at_until_end_with_success_and_their_summary() {
    let dir = TestDir::new("exit-at-until");
    let prefix = unique_prefix("exit_at_until");
    remove_prefix(&prefix);
    let at = ["--instance", "x", "--prefix", &prefix];
    let mut server_args = vec!["serve", "--scenario", "paper-complete-exact", "--until", "3", "--exit-at-until"];
    server_args.extend_from_slice(&["--pace", "lockstep", "--min-participants", "2", "--target-control", "external"]);
    server_args.extend_from_slice(&at);
    let mut server = ChildGuard::spawn(&dir, "server", "sim-server", &server_args);
    let mut monitor_args = vec!["--lockstep", "--fit-window", "1,3", "--timeout", "30"];
    monitor_args.extend_from_slice(&at);
    let mut monitor = ChildGuard::spawn(&dir, "monitor", "sim-monitor", &monitor_args);
    let mut drive_args = vec!["--lockstep", "--timeout", "30"];
    drive_args.extend_from_slice(&at);
    let mut drive = ChildGuard::spawn(&dir, "drive", "sim-drive", &drive_args);
    let read = |name: &str| std::fs::read_to_string(dir.path(name)).unwrap_or_default();
    let logs = || {
        ["server", "monitor", "drive"]
            .iter()
            .map(|n| format!("--- {n}\n{}{}", read(&format!("{n}.stdout")), read(&format!("{n}.stderr"))))
            .collect::<String>()
    };
    let start = Instant::now();
    let (d, m, s) = (drive.wait(WATCHDOG), monitor.wait(WATCHDOG), server.wait(WATCHDOG));
    // The clients end at the server's end, not after their 30 s timeout.
    assert!(start.elapsed() < Duration::from_secs(25), "{:?}\n{}", start.elapsed(), logs());
    assert!(s.success() && d.success() && m.success(), "server {s}, drive {d}, monitor {m}\n{}", logs());
    let monitor_out = read("monitor.stdout");
    assert!(monitor_out.contains("final step 300 t 3"), "{}", logs());
    assert!(monitor_out.contains("fitted on t in [1, 3]"), "{}", logs());
    assert!(read("drive.stdout").contains("sim-drive: sent "), "{}", logs());
    for err in [read("monitor.stderr"), read("drive.stderr")] {
        assert!(!err.contains("stopped, stalled or died") && !err.contains("error"), "{}", logs());
    }
    remove_prefix(&prefix);
}

/// Ctrl-C (SIGINT to the demo) mid-run: "interrupted", exit 130, no child left and no file of
/// its prefix left in /dev/shm or /tmp/iceoryx2.
#[test]
fn an_interrupted_demo_says_so_exits_130_and_leaves_no_files() {
    let dir = TestDir::new("demo-interrupted");
    let out = dir.path("out");
    let mut demo = ChildGuard::spawn(&dir, "demo", "sim-demo", &["--out", out.to_str().unwrap(), "--until", "100000"]);
    let prefix = format!("demo_{}_", demo.child.id());
    // Wait until the run is under way: the monitor prints its first live line.
    let start = Instant::now();
    while !std::fs::read_to_string(dir.path("demo.stdout")).unwrap_or_default().contains("d_p ") {
        assert!(start.elapsed() < WATCHDOG, "watchdog: no live line from the demo");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!prefix_files(&prefix).is_empty(), "the run has files under {prefix}");
    demo.signal(2);
    let status = demo.wait(Duration::from_secs(60));
    let err = std::fs::read_to_string(dir.path("demo.stderr")).unwrap_or_default();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("sim-demo: interrupted"), "{err}");
    assert!(!err.contains("failed"), "{err}");
    let left = prefix_files(&prefix);
    assert!(left.is_empty(), "files left: {left:?}");
}

/// `sim-ctl` against a paused server, run in the test's folder: its refusals in sim-ctl's
/// words, sizes and counts explained, a relative save path taken from sim-ctl's directory, and
/// a second server of the same instance told who holds it.
#[test]
fn sim_ctl_speaks_its_own_words_and_saves_relative_to_its_directory() {
    let dir = TestDir::new("ctl-words");
    let prefix = unique_prefix("ctl_words");
    remove_prefix(&prefix);
    let at = ["--instance", "w", "--prefix", &prefix];
    let mut serve = vec!["serve", "--scenario", "paper-complete-exact", "--paused"];
    serve.extend_from_slice(&at);
    let server = ChildGuard::spawn(&dir, "server", "sim-server", &serve);
    let folder = dir.path("");
    let ctl = |args: &[&str]| {
        let mut cmd = Command::new(bin("sim-ctl"));
        cmd.args(at).args(["--timeout", "20"]).args(args).current_dir(&folder);
        let out = run_with_watchdog(&mut cmd, WATCHDOG);
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        (out, text)
    };
    let (out, text) = ctl(&["info"]);
    assert!(out.status.success(), "{}", shown("sim-ctl info", &out));
    assert!(text.contains("(snapshot memory ") && !text.contains("0.0 MiB"), "{text}");
    assert!(text.contains("overruns 0 (real-time steps started"), "{text}");

    let (out, text) = ctl(&["save", "rel.save"]);
    assert!(out.status.success(), "{}", shown("sim-ctl save rel.save", &out));
    assert!(dir.path("rel.save").exists(), "saved beside sim-ctl, not the server: {text}");
    let (out, _) = ctl(&["restore", "rel.save"]);
    assert!(out.status.success(), "{}", shown("sim-ctl restore rel.save", &out));

    for (args, wanted, wire) in [
        (&["step", "0"][..], "the server refused `step`: step needs a count ≥ 1", "`arg`"),
        (&["pace", "warp"][..], "the server refused `pace warp`", "set-pace"),
        (&["restore", "no-such.save"][..], "the server refused `restore ", "restore-state"),
    ] {
        let (out, text) = ctl(args);
        assert_eq!(out.status.code(), Some(2), "{}", shown(&format!("sim-ctl {args:?}"), &out));
        assert!(text.contains(wanted) && !text.contains(wire), "sim-ctl {args:?}: {text}");
    }

    let second = run_with_watchdog(Command::new(bin("sim-server")).args(&serve), WATCHDOG);
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{}", shown("a second server", &second));
    assert!(err.contains("another sim-server already serves --instance w"), "{err}");
    assert!(!err.contains("ExceedsMaxSupportedServers"), "{err}");
    drop(server);
    remove_prefix(&prefix);
}

/// `sim-server run` prints the prediction of its case only (a rate for complete rendezvous, a
/// bound for practical), and says so when the run ends before its fit window.
#[test]
fn run_prints_the_predictions_of_its_case_and_explains_an_empty_fit_window() {
    let run = |args: &[&str]| {
        let out = run_with_watchdog(Command::new(bin("sim-server")).arg("run").args(args).arg("--quiet"), WATCHDOG);
        assert!(out.status.success(), "{}", shown(&format!("sim-server run {args:?}"), &out));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let practical = run(&["--scenario", "paper-practical", "--until", "20"]);
    assert!(practical.contains("practical bound 1.000000 (2/sqrt(c_p)"), "{practical}");
    assert!(!practical.contains("predicted rate") && !practical.contains("decay rate"), "{practical}");
    let complete = run(&["--scenario", "paper-complete-exact", "--until", "30"]);
    assert!(complete.contains("predicted rate  0.050000 (complete rendezvous"), "{complete}");
    assert!(!complete.contains("practical bound") && !complete.contains("2/sqrt(c_p)"), "{complete}");
    assert!(complete.contains("no samples: the run ends at t = 30 before the window t in [40, 150]"), "{complete}");
    assert!(!complete.contains("0.000000e0"), "{complete}");
    // A run past its window whose output rows all miss it (rows every 0.5 of t, window [0.1, 0.375]).
    let sparse = run(&["--scenario", "large-random", "--set", "random.n=500", "--until", "0.5", "--every", "0.5"]);
    assert!(sparse.contains("no output row (one every 50 steps) falls in the window t in [0.1, 0.375]"), "{sparse}");
    assert!(!sparse.contains("before the window"), "{sparse}");
}

#[test]
fn a_demo_too_short_for_its_fit_window_is_refused_before_it_starts() {
    let dir = TestDir::new("demo-short");
    let out = dir.path("out");
    let result = run_with_watchdog(
        Command::new(bin("sim-demo")).args(["--out", out.to_str().unwrap(), "--until", "5"]),
        WATCHDOG,
    );
    let err = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2), "{}", shown("sim-demo --until 5", &result));
    assert!(err.contains("--until 5: the run would end before paper-complete-exact's fit window"), "{err}");
    assert!(err.contains("use an --until above 40"), "{err}");
}

/// A folder of binaries for `sim-demo`, which starts the programs beside its own file: the
/// demo itself (a hard link, so that its path is this folder's) and the real programs, but for
/// those in `fakes`, shell scripts (name, body) that stand in for a phase that would end too
/// soon to be interrupted.
fn demo_folder(dir: &TestDir, fakes: &[(&str, String)]) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let folder = dir.path("bin");
    std::fs::create_dir_all(&folder).expect("the binaries' folder");
    let demo = folder.join("sim-demo");
    if std::fs::hard_link(bin("sim-demo"), &demo).is_err() {
        std::fs::copy(bin("sim-demo"), &demo).expect("copy sim-demo");
    }
    for name in ["sim-server", "sim-drive", "sim-monitor", "sim-plot"] {
        let path = folder.join(name);
        match fakes.iter().find(|(fake, _)| *fake == name) {
            Some((_, body)) => {
                std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).expect("write a stand-in");
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).expect("make it executable");
            }
            None => std::os::unix::fs::symlink(bin(name), &path).expect("link the real program"),
        }
    }
    demo
}

/// Waits for the stand-in's mark (its process id, written when it started) and returns it.
fn wait_mark(mark: &std::path::Path, demo_err: &std::path::Path) -> u32 {
    let start = Instant::now();
    loop {
        if let Some(pid) = std::fs::read_to_string(mark).ok().and_then(|s| s.trim().parse().ok()) {
            return pid;
        }
        let err = std::fs::read_to_string(demo_err).unwrap_or_default();
        assert!(start.elapsed() < WATCHDOG, "watchdog: the stand-in never started; the demo said: {err}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Ctrl-C while the demo replays its journal (SIGINT to the demo alone, as `kill -INT` sends
/// it): the replay is stopped with it, "interrupted", exit 130, no process and no file of the
/// prefix left. The replay stands in as a script that sleeps, since a real one ends within
/// milliseconds; the demo used to wait for it to finish and then go on to the figures.
#[test]
fn a_demo_interrupted_during_its_replay_stops_the_replay_and_exits_130() {
    let dir = TestDir::new("demo-interrupted-replay");
    let mark = dir.path("replay.pid");
    let server = bin("sim-server");
    let body = format!(
        "if [ \"$1\" = replay ]; then echo $$ > '{}'; exec sleep 600; fi\nexec '{}' \"$@\"",
        mark.display(),
        server.display()
    );
    let demo = demo_folder(&dir, &[("sim-server", body)]);
    let out = dir.path("out");
    let mut run = ChildGuard::spawn_path(&dir, "demo", &demo, &["--out", out.to_str().unwrap(), "--until", "41"]);
    let prefix = format!("demo_{}_", run.child.id());
    let replay = wait_mark(&mark, &dir.path("demo.stderr"));
    run.signal(2);
    let status = run.wait(Duration::from_secs(60));
    let err = std::fs::read_to_string(dir.path("demo.stderr")).unwrap_or_default();
    let said = std::fs::read_to_string(dir.path("demo.stdout")).unwrap_or_default();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("sim-demo: interrupted") && !err.contains("error"), "{err}");
    assert!(!said.contains("journal replay") && !said.contains("figures"), "it went on after the replay: {said}");
    assert!(!std::path::Path::new(&format!("/proc/{replay}")).exists(), "the replay (pid {replay}) is still there");
    assert!(!out.join("decay.png").exists(), "a figure was drawn after the interrupt");
    let left = prefix_files(&prefix);
    assert!(left.is_empty(), "files left: {left:?}");
}

/// Ctrl-C in a terminal (SIGINT to the whole job) while the demo draws its figures: the figure
/// being drawn is not left half written, "interrupted", exit 130, no process of the job left.
/// `sim-plot` stands in as a script that writes part of decay.png and then sleeps.
#[test]
fn a_demo_interrupted_while_drawing_leaves_no_half_figure_and_no_process() {
    let dir = TestDir::new("demo-interrupted-plot");
    let mark = dir.path("plot.pid");
    let out = dir.path("out");
    let body = format!(
        "echo $$ > '{}'\nprintf '\\211PNG' > '{}'\nexec sleep 600",
        mark.display(),
        out.join("decay.png").display()
    );
    let demo = demo_folder(&dir, &[("sim-plot", body)]);
    let mut run = ChildGuard::spawn_group(&dir, "demo", &demo, &["--out", out.to_str().unwrap(), "--until", "41"]);
    let prefix = format!("demo_{}_", run.child.id());
    let plot = wait_mark(&mark, &dir.path("demo.stderr"));
    assert!(out.join("decay.png").exists(), "the stand-in began a figure");
    run.signal_group(2);
    let status = run.wait(Duration::from_secs(60));
    let err = std::fs::read_to_string(dir.path("demo.stderr")).unwrap_or_default();
    let said = std::fs::read_to_string(dir.path("demo.stdout")).unwrap_or_default();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("sim-demo: interrupted"), "{err}");
    assert!(!err.contains("failed") && !err.contains("error"), "{err}");
    assert!(said.contains("journal replay            identical"), "the run and its replay were done: {said}");
    assert!(!said.contains("figures "), "{said}");
    assert!(!out.join("decay.png").exists(), "a half-written decay.png is left");
    assert!(!std::path::Path::new(&format!("/proc/{plot}")).exists(), "sim-plot (pid {plot}) is still there");
    assert!(!run.group_alive(), "a process of the demo's job is still there");
    let left = prefix_files(&prefix);
    assert!(left.is_empty(), "files left: {left:?}");
}

/// `sim-monitor` of a practical-rendezvous run: its live lines and its summary put sup d beside
/// the bound 2/sqrt(c_p), never a "predicted" decay rate (the theory predicts none).
#[test]
fn the_monitor_of_a_practical_run_shows_the_bound_not_a_predicted_rate() {
    let dir = TestDir::new("monitor-practical");
    let prefix = unique_prefix("monitor_practical");
    remove_prefix(&prefix);
    let at = ["--instance", "p", "--prefix", &prefix];
    // 20 units of time inside the window [40, 150], so that live lines come from it however fast the run.
    let mut serve = vec!["serve", "--scenario", "paper-practical", "--until", "60", "--exit-at-until"];
    serve.extend_from_slice(&["--pace", "lockstep", "--min-participants", "1"]);
    serve.extend_from_slice(&at);
    let mut server = ChildGuard::spawn(&dir, "server", "sim-server", &serve);
    let mut args = vec!["--lockstep", "--print-every", "0.01", "--timeout", "30"];
    args.extend_from_slice(&at);
    let mut monitor = ChildGuard::spawn(&dir, "monitor", "sim-monitor", &args);
    let (m, s) = (monitor.wait(WATCHDOG), server.wait(WATCHDOG));
    let out = std::fs::read_to_string(dir.path("monitor.stdout")).unwrap_or_default();
    let err = std::fs::read_to_string(dir.path("monitor.stderr")).unwrap_or_default();
    assert!(m.success() && s.success(), "monitor {m}, server {s}: {out}{err}");
    let live: Vec<&str> = out.lines().filter(|l| l.starts_with("t ")).collect();
    assert!(!live.is_empty(), "no live line: {out}");
    assert!(live.iter().all(|l| l.contains("bound 1.00000") && !l.contains("predicted")), "{out}");
    assert!(live.iter().any(|l| l.contains("sup d 0.")), "sup d once the window began: {out}");
    assert!(out.contains("practical bound 2/sqrt(c_p) 1.000000 (no decay predicted)"), "{out}");
    remove_prefix(&prefix);
}
