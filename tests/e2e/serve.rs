use sim_client::sim_protocol::{self, AckStatus, ControlKind, ControlRequest, ControlResponse};
use sim_client::{Ack, ClientError, Connection};
use sim_core::{scenario, Scenario, Vec3, World};
use spheretrack_tests::{bin, prefix_files, remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::process::Command;
use std::time::{Duration, Instant};

const INSTANCE: &str = "t";
const WATCHDOG: Duration = Duration::from_secs(60);
const SIGSTOP: i32 = 19;

/// A server process in its own prefix and folder.
struct Served {
    dir: TestDir,
    prefix: String,
    server: ChildGuard,
}

impl Served {
    fn start(test: &str, args: &[&str]) -> Self {
        let dir = TestDir::new(test);
        let prefix = unique_prefix(test);
        remove_prefix(&prefix);
        let server = spawn_server(&dir, &prefix, "server", args);
        Served { dir, prefix, server }
    }

    fn connect(&self, id: u64) -> Connection {
        Connection::connect(INSTANCE, Some(&self.prefix), id, Duration::from_secs(20)).expect("connect to the server")
    }

    fn journal(&self) -> String {
        std::fs::read_to_string(self.dir.path("journal")).expect("the journal exists")
    }

    /// Waits for a clean exit, checks that it left no shared memory behind but iceoryx2's
    /// per-prefix management file, and returns the complete journal.
    fn stopped(&mut self) -> String {
        let status = self.server.wait(WATCHDOG);
        assert!(status.success(), "server exit {status}: {}", self.stderr());
        let left = prefix_files(&self.prefix);
        assert!(left.iter().all(|p| p.to_string_lossy().ends_with("global_mgmt")), "left behind: {left:?}");
        self.journal()
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(self.dir.path("server.stderr")).unwrap_or_default()
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.server.child.kill();
        let _ = self.server.child.wait();
        remove_prefix(&self.prefix);
    }
}

fn spawn_server(dir: &TestDir, prefix: &str, name: &str, args: &[&str]) -> ChildGuard {
    let journal = dir.path("journal");
    let mut all = vec!["serve", "--instance", INSTANCE, "--prefix", prefix, "--journal", journal.to_str().unwrap()];
    all.extend_from_slice(args);
    ChildGuard::spawn(dir, name, "sim-server", &all)
}

/// Polls the status until `done` holds (watchdog: fails rather than hangs).
fn wait_status(conn: &mut Connection, what: &str, done: impl Fn(&ControlResponse) -> bool) -> ControlResponse {
    let start = Instant::now();
    loop {
        let s = conn.simple(ControlKind::Status, 0).expect("status");
        if done(&s) {
            return s;
        }
        assert!(start.elapsed() < WATCHDOG, "watchdog: waiting for {what}, last status step {}", s.status.step);
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn paused_at(conn: &mut Connection, step: u64) -> ControlResponse {
    wait_status(conn, &format!("pause at step {step}"), |s| {
        s.status.step == step && s.status.flags & sim_protocol::FLAG_PAUSED != 0
    })
}

fn headless(name: &str, overrides: &[&str]) -> World {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::parse(scenario::builtin(name).unwrap(), &o, None).unwrap().world().unwrap()
}

fn hash_lines(journal: &str) -> Vec<String> {
    journal.lines().filter(|l| l.starts_with("hash ")).map(str::to_string).collect()
}

#[test]
fn snapshots_match_a_headless_run_bit_for_bit() {
    let served = Served::start("snapshots", &["--scenario", "paper-complete-exact", "--paused"]);
    let mut conn = served.connect(1);
    assert_eq!(conn.info().n, 6);
    assert_eq!(conn.info().scenario(), "paper-complete-exact");
    conn.simple(ControlKind::RunUntil, 500).unwrap();
    paused_at(&mut conn, 500);
    let snap = conn.next_snapshot(Duration::from_secs(10)).unwrap();
    assert_eq!(snap.header.step, 500);

    let mut world = headless("paper-complete-exact", &[]);
    world.step_n(500);
    assert_eq!(snap.header.state_hash, world.state_hash());
    assert_eq!(snap.header.t, world.time());
    assert_eq!(Vec3::from(snap.header.target_q), world.state().target().q);
    for (i, a) in snap.agents.iter().enumerate() {
        assert_eq!(Vec3::from(a.q), world.state().q().get(i), "agent {i} q");
        assert_eq!(Vec3::from(a.p), world.state().p().get(i), "agent {i} p");
    }
    assert!(snap.header.publish_ns > 0 && snap.received_ns >= snap.header.publish_ns);
}

#[test]
fn commands_apply_exactly_at_their_step_and_late_ones_are_refused() {
    let mut served =
        Served::start("commands", &["--scenario", "paper-complete-exact", "--target-control", "external", "--paused"]);
    let mut conn = served.connect(7);
    let (u1, u2) = ([0.5, 0.0, 0.5], [0.0, -0.4, 0.1]);
    let s1 = conn.send_input(10, u1).unwrap();
    let s2 = conn.send_input(20, u2).unwrap();
    conn.simple(ControlKind::RunUntil, 30).unwrap();
    paused_at(&mut conn, 30);
    let mut seen = Vec::new();
    let a1 = conn.wait_ack(s1, WATCHDOG, &mut seen).unwrap();
    let a2 = conn.wait_ack(s2, WATCHDOG, &mut seen).unwrap();
    assert_eq!((a1.status, a1.step), (AckStatus::Applied, 10));
    assert_eq!((a2.status, a2.step), (AckStatus::Applied, 20));

    let late = conn.send_input(29, u1).unwrap();
    let a = conn.wait_ack(late, WATCHDOG, &mut seen).unwrap();
    assert_eq!((a.status, a.step), (AckStatus::Late, 30), "a command for a step that ran is refused");

    let mut world = headless("paper-complete-exact", &["target_law=external"]);
    world.step_n(10);
    world.hold_input(Vec3::from(u1)).unwrap();
    world.step_n(10);
    world.hold_input(Vec3::from(u2)).unwrap();
    world.step_n(10);
    let snap = conn.next_snapshot(Duration::from_secs(10)).unwrap();
    assert_eq!(snap.header.step, 30);
    assert_eq!(snap.header.state_hash, world.state_hash(), "inputs held from exactly their steps on");
    assert_eq!(snap.header.u, u2);
    let last = snap.header.last_applied[0];
    assert_eq!((last.client_id, last.seq, last.step), (7, s2, 20));
    conn.simple(ControlKind::Shutdown, 0).unwrap();
    drop(conn);
    assert!(served.stopped().contains(&format!("\ninput 10 7 {s1} ")));
}

#[test]
fn control_requests_travel_with_their_answers_and_garbage_is_refused() {
    // The rules are unit-tested on the state machine; this checks the request-response service
    // end to end: the info, the status, refusals with their reasons, and a server that answers on.
    let mut served = Served::start("control", &["--scenario", "paper-practical", "--paused"]);
    let mut conn = served.connect(3);
    let info = conn.simple(ControlKind::Info, 0).unwrap();
    let i = info.info;
    assert_eq!((i.n, i.dt, i.c_q, i.c_p, i.until_step), (6, 0.01, 4.0, 4.0, 20_000));
    assert_eq!((info.protocol_hash, i.max_subscribers), (sim_protocol::protocol_hash(), 8));
    assert_eq!(i.scenario(), "paper-practical");
    assert_eq!(sim_client::model_spec(&i).unwrap(), scenario_spec("paper-practical"));
    assert!(info.status.flags & sim_protocol::FLAG_PAUSED != 0);

    conn.simple(ControlKind::Step, 7).unwrap();
    paused_at(&mut conn, 7);

    let refused = |r: Result<ControlResponse, ClientError>, needle: &str| match r {
        Err(ClientError::Refused { message, .. }) => {
            assert!(message.contains(needle), "`{message}` should mention `{needle}`")
        }
        other => panic!("expected a refusal mentioning `{needle}`, got {other:?}"),
    };
    refused(conn.simple(ControlKind::RunUntil, 1), "not after");
    refused(conn.with_text(ControlKind::SetPace, "warp"), "lockstep");
    let junk = served.dir.path("junk.bin");
    std::fs::write(&junk, b"not a save file").unwrap();
    refused(conn.with_text(ControlKind::RestoreState, junk.to_str().unwrap()), "not a spheretrack save file");
    let mut garbage = ControlRequest::new(ControlKind::Status);
    garbage.kind = 999;
    refused(conn.control_ok(garbage, "garbage"), "unknown control request kind 999");
    // A path that is not UTF-8 is refused, never written under a replaced name.
    let mut save = ControlRequest::new(ControlKind::SaveState);
    let mut path = served.dir.path("state-").into_os_string().into_encoded_bytes();
    path.extend_from_slice(b"\xff\xfe.bin");
    save.text[..path.len()].copy_from_slice(&path);
    refused(conn.control_ok(save, "save-state"), "not valid UTF-8");
    let written = std::fs::read_dir(served.dir.path("")).unwrap().flatten();
    assert!(!written.into_iter().any(|e| e.file_name().to_string_lossy().starts_with("state-")), "nothing saved");

    let pace = conn.with_text(ControlKind::SetPace, "realtime:4").unwrap();
    assert_eq!((pace.status.pace, pace.status.pace_factor), (sim_protocol::PaceKind::Realtime as u32, 4.0));
    let reset = conn.simple(ControlKind::Reset, 0).unwrap();
    assert_eq!((reset.status.step, reset.status.epoch), (0, 1));
    assert_eq!(reset.status.state_hash, headless("paper-practical", &[]).state_hash());

    // Still alive and answering after all that.
    assert_eq!(conn.status().unwrap().step, 0);
    conn.simple(ControlKind::Shutdown, 0).unwrap();
    drop(conn);
    served.stopped();
}

fn scenario_spec(name: &str) -> sim_core::ModelSpec {
    Scenario::parse(scenario::builtin(name).unwrap(), &[], None).unwrap().model().spec().clone()
}

#[test]
fn a_full_snapshot_service_is_named_and_max_subscribers_raises_it() {
    // Eight subscribers by default: the ninth is told which limit it hit, at once.
    let served = Served::start("subs8", &["--scenario", "paper-practical", "--paused"]);
    let eight: Vec<Connection> = (0..8).map(|_| served.connect(0)).collect();
    let start = Instant::now();
    let ninth = Connection::connect(INSTANCE, Some(&served.prefix), 0, Duration::from_secs(20));
    let err = ninth.err().expect("a ninth subscriber is refused").to_string();
    assert!(err.contains("8 snapshot subscribers") && err.contains("--max-subscribers"), "{err}");
    assert!(start.elapsed() < Duration::from_secs(10), "refused, not waited out: {:?}", start.elapsed());
    drop(eight);
    drop(served);

    let served = Served::start("subs16", &["--scenario", "paper-practical", "--paused", "--max-subscribers", "16"]);
    let mut ten: Vec<Connection> = (0..10).map(|_| served.connect(0)).collect();
    assert_eq!(ten[0].info().max_subscribers, 16);
    ten[0].simple(ControlKind::Step, 3).unwrap();
    paused_at(&mut ten[0], 3);
    for (i, c) in ten.iter_mut().enumerate() {
        let snap = c.next_snapshot(WATCHDOG).unwrap_or_else(|e| panic!("subscriber {i}: {e}"));
        assert_eq!(snap.header.step, 3, "subscriber {i} has the newest snapshot");
    }
}

#[test]
fn save_and_restore_continue_bit_identically_to_an_uninterrupted_run() {
    let mut served = Served::start("saverestore", &["--scenario", "paper-complete-exact", "--paused"]);
    let mut conn = served.connect(2);
    conn.simple(ControlKind::RunUntil, 200).unwrap();
    paused_at(&mut conn, 200);
    let save = served.dir.path("state.bin");
    conn.with_text(ControlKind::SaveState, save.to_str().unwrap()).unwrap();
    conn.simple(ControlKind::RunUntil, 400).unwrap();
    let uninterrupted = paused_at(&mut conn, 400).status.state_hash;
    let restored = conn.with_text(ControlKind::RestoreState, save.to_str().unwrap()).unwrap();
    assert_eq!(restored.status.step, 200);
    conn.simple(ControlKind::RunUntil, 400).unwrap();
    assert_eq!(paused_at(&mut conn, 400).status.state_hash, uninterrupted);
    let mut world = headless("paper-complete-exact", &[]);
    world.step_n(400);
    assert_eq!(uninterrupted, world.state_hash());

    // The user's file changes afterwards (saved again at step 400): the journal kept its own copy.
    conn.with_text(ControlKind::SaveState, save.to_str().unwrap()).unwrap();
    conn.simple(ControlKind::Shutdown, 0).unwrap();
    drop(conn);
    let journal = served.stopped();
    assert!(journal.contains("\nrestore 400 "), "the restore is journaled: {journal}");
    let out = run_with_watchdog(
        Command::new(bin("sim-server")).args(["replay", "--journal", served.dir.path("journal").to_str().unwrap()]),
        WATCHDOG,
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.starts_with("identical: 601 hashes checked, final step 400 (closed cleanly at step 400"), "{said}");
}

#[test]
fn bad_commands_leave_the_state_hash_sequence_of_a_clean_run() {
    let run = |test: &str, dirty: bool| {
        let mut served = Served::start(
            test,
            &["--scenario", "paper-complete-exact", "--target-control", "external", "--paused", "--max-u", "10"],
        );
        let mut conn = served.connect(5);
        let mut refusals = Vec::new();
        let mut seen = Vec::new();
        let good = [conn.send_input(10, [0.2, 0.1, 0.0]).unwrap(), conn.send_input(20, [0.0, 0.3, 0.1]).unwrap()];
        if dirty {
            let bad = [
                (conn.send_input(15, [f64::NAN, 0.0, 0.0]).unwrap(), AckStatus::NonFinite),
                (conn.send_input(16, [0.0, f64::INFINITY, 0.0]).unwrap(), AckStatus::NonFinite),
                (conn.send_input(17, [1e9, 0.0, 0.0]).unwrap(), AckStatus::AboveBound),
                (conn.send(77, 18, [0.0; 3]).unwrap(), AckStatus::BadKind),
            ];
            for (seq, want) in bad {
                let a = conn.wait_ack(seq, WATCHDOG, &mut seen).unwrap();
                assert_eq!(a.status, want, "seq {seq}");
                refusals.push(want);
            }
            let mut stranger = Connection::connect(INSTANCE, Some(&served.prefix), 0, WATCHDOG).unwrap();
            stranger.send_input(12, [0.1, 0.1, 0.1]).unwrap();
            let mut garbage = ControlRequest::new(ControlKind::Status);
            garbage.kind = 0xdead;
            assert!(stranger.control_ok(garbage, "garbage").is_err());
        }
        conn.simple(ControlKind::RunUntil, 50).unwrap();
        paused_at(&mut conn, 50);
        for seq in good {
            assert_eq!(conn.wait_ack(seq, WATCHDOG, &mut seen).unwrap().status, AckStatus::Applied);
        }
        if dirty {
            let late = conn.send_input(3, [0.1, 0.0, 0.0]).unwrap();
            assert_eq!(conn.wait_ack(late, WATCHDOG, &mut seen).unwrap().status, AckStatus::Late);
        }
        conn.simple(ControlKind::Shutdown, 0).unwrap();
        drop(conn);
        hash_lines(&served.stopped())
    };
    let clean = run("clean", false);
    let dirty = run("dirty", true);
    assert_eq!(clean.len(), 51);
    assert_eq!(clean, dirty);
}

#[test]
fn sigterm_shuts_down_cleanly_and_flushes_the_journal() {
    let mut served = Served::start("sigterm", &["--scenario", "paper-complete-exact", "--pace", "realtime"]);
    let mut conn = served.connect(4);
    wait_status(&mut conn, "a few steps", |s| s.status.step >= 5);
    let files = prefix_files(&served.prefix);
    assert!(files.len() > 1, "the server has shared memory: {files:?}");
    // iceoryx2's per-prefix management segment is shared by design; the service data is not.
    for f in files.iter().filter(|f| !f.to_string_lossy().ends_with("global_mgmt")) {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(f).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "{} is accessible to others: {mode:o}", f.display());
    }
    drop(conn);
    served.server.signal(15);
    let journal = served.stopped();
    let tail: Vec<&str> = journal.lines().rev().take(2).collect();
    assert!(tail[1].ends_with("exit: signal SIGTERM"), "journal tail: {tail:?}");
    assert!(tail[0].starts_with("end ") && tail[0].ends_with(" signal SIGTERM"), "journal tail: {tail:?}");
}

#[test]
fn bad_serve_flags_fail_with_a_message_naming_the_flag() {
    for (args, needle) in [
        (vec!["--pace", "warp"], "pace"),
        (vec!["--max-u=-1"], "--max-u"),
        (vec!["--instance", "a/b"], "--instance"),
        (vec!["--set", "c_p=-1"], "c_p"),
    ] {
        let mut all = vec!["serve", "--scenario", "paper-complete-exact", "--prefix", "st_badflags_"];
        all.extend_from_slice(&args);
        let out = run_with_watchdog(Command::new(bin("sim-server")).args(&all), WATCHDOG);
        assert!(!out.status.success(), "{args:?} must fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: `{err}` should name {needle}");
    }
    remove_prefix("st_badflags_");
}

#[test]
fn trace_chrome_records_the_hot_loops_spans_and_the_summary_has_percentiles() {
    let out = TestDir::new("trace_out");
    let path = out.path("trace.json");
    let mut served = Served::start(
        "trace",
        &[
            "--scenario",
            "paper-practical",
            "--until",
            "0.5",
            "--exit-at-until",
            "--trace-chrome",
            path.to_str().unwrap(),
        ],
    );
    served.stopped();
    let trace = std::fs::read_to_string(&path).expect("the trace file was written");
    for span in ["integrate", "publish", "apply", "journal"] {
        assert!(trace.contains(&format!("\"name\":\"{span}\"")), "no `{span}` span in the trace");
    }
    let stdout = std::fs::read_to_string(served.dir.path("server.stdout")).unwrap();
    assert!(stdout.contains("p99 µs") && stdout.lines().any(|l| l.starts_with("step ")), "{stdout}");
}

#[test]
fn a_killed_lockstep_participant_is_removed_not_waited_for() {
    // hold with a minute's deadline: before, the server crawled at one step per minute once the
    // participant had died; now its dead node takes it out of lockstep, and --when-empty run
    // steps on without it.
    let served = Served::start(
        "dead-participant",
        &[
            "--scenario",
            "paper-complete-exact",
            "--until",
            "1000000",
            "--pace",
            "lockstep",
            "--target-control",
            "external",
            "--when-empty",
            "run",
        ],
    );
    let at = ["--instance", INSTANCE, "--prefix", &served.prefix];
    let mut drive_args =
        vec!["--lockstep", "--policy", "hold", "--deadline-ms", "60000", "--timeout", "60", "--id", "4"];
    drive_args.extend_from_slice(&at);
    let mut drive = ChildGuard::spawn(&served.dir, "drive", "sim-drive", &drive_args);
    let mut conn = served.connect(0);
    let joined = wait_status(&mut conn, "the drive in lockstep", |s| s.status.participants == 1 && s.status.step > 20);
    assert_eq!(sim_protocol::WhenEmpty::try_from(joined.status.when_empty), Ok(sim_protocol::WhenEmpty::Run));
    drive.signal(9);
    let _ = drive.child.wait();
    let killed = Instant::now();
    let gone = wait_status(&mut conn, "the dead participant removed", |s| s.status.participants == 0);
    let removed_after = killed.elapsed();
    wait_status(&mut conn, "steps without participants", |s| s.status.step > gone.status.step + 100);
    assert!(removed_after < Duration::from_secs(30), "removed after {removed_after:?}, not at its 60 s deadline");
    let journal = served.journal();
    assert!(journal.contains("lockstep client 4 removed: its process is gone"), "{journal}");
    assert!(!journal.contains("missed its 60000 ms deadline"), "removed, not timed out:\n{journal}");
}

#[test]
fn control_needs_no_snapshot_slot() {
    let mut served = Served::start("control-only", &["--scenario", "paper-complete-exact", "--max-subscribers", "1"]);
    let reader = served.connect(0); // takes the only snapshot slot
    let second = Connection::connect(INSTANCE, Some(&served.prefix), 0, Duration::from_secs(5));
    assert!(matches!(second, Err(ClientError::Full { .. })), "the slot is really taken");
    let ctl = |args: &[&str]| {
        let mut all = vec!["--instance", INSTANCE, "--prefix", &served.prefix];
        all.extend_from_slice(args);
        run_with_watchdog(Command::new(bin("sim-ctl")).args(&all), WATCHDOG)
    };
    for request in [&["pause"][..], &["status"], &["shutdown"]] {
        let out = ctl(request);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "sim-ctl {request:?} with every snapshot slot taken: {stderr}");
    }
    drop(reader);
    served.stopped();
}

#[test]
fn a_command_sent_before_a_reset_is_taken_in_before_it() {
    let mut served = Served::start(
        "command-then-reset",
        &["--scenario", "paper-complete-exact", "--target-control", "external", "--paused"],
    );
    let mut conn = served.connect(7);
    let mut ctl = served.connect(0);
    // Both wait in their queues while the server is stopped, so it finds them together: the
    // command was sent first and must be taken in first (then the reset supersedes it).
    served.server.signal(SIGSTOP);
    served.server.wait_state('T', WATCHDOG);
    let seq = conn.send_input(50, [0.0, 0.0, 0.5]).expect("send");
    let pid = served.server.child.id();
    let resume = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        Command::new("kill").arg("-CONT").arg(pid.to_string()).status().expect("kill -CONT")
    });
    let r = ctl.request(ControlRequest::new(ControlKind::Reset), Duration::from_secs(20)).expect("reset answered");
    assert!(resume.join().expect("the resumer").success());
    assert_eq!(r.ok, 1, "{}", r.message());
    let ack = conn.wait_ack(seq, Duration::from_secs(10), &mut Vec::new()).expect("the command's ack");
    assert_eq!(ack.status, AckStatus::Superseded, "the reset came after the command: {ack:?}");
    conn.simple(ControlKind::Shutdown, 0).unwrap();
    drop((conn, ctl));
    served.stopped();
}

#[test]
fn a_client_without_an_id_is_given_one() {
    let served = Served::start("assigned-id", &["--scenario", "paper-complete-exact", "--target-control", "external"]);
    let mut a = served.connect(0);
    let mut b = served.connect(0);
    let (ia, ib) = (a.register(0).expect("register"), b.register(0).expect("register"));
    assert!(ia >= 1 << 32 && ib >= 1 << 32 && ia != ib, "{ia} {ib}");
    let k = a.status().unwrap().step + 100_000;
    let seq = a.send_input(k, [0.0, 0.0, 0.1]).unwrap();
    let mut seen = Vec::new();
    assert!(
        matches!(a.wait_ack(seq, Duration::from_millis(500), &mut seen), Err(ClientError::Timeout { .. })),
        "accepted, waits for its step: {seen:?}"
    );
    assert_eq!(a.status().unwrap().clients, 2);
}

#[test]
fn under_a_flood_no_command_disappears_unknown() {
    // Commands for a step that has run are refused as late, one ack each, at once; those the
    // full `commands` buffer dropped are reported by `lost` notices. Every seq gets one answer.
    let served =
        Served::start("flood", &["--scenario", "paper-complete-exact", "--target-control", "external", "--paused"]);
    let mut conn = served.connect(3);
    conn.simple(ControlKind::Step, 5).unwrap();
    paused_at(&mut conn, 5);
    const N: u64 = 20_000;
    const STOPPED: u64 = 1_000;
    let mut answers: Vec<Ack> = Vec::new();
    // First a burst the server cannot see as it comes (stopped): at most the newest 256 reach it.
    served.server.signal(SIGSTOP);
    served.server.wait_state('T', WATCHDOG);
    for _ in 0..STOPPED {
        conn.send_input(0, [0.0, 0.0, 0.1]).unwrap();
    }
    served.server.signal(18); // SIGCONT
    let mut seen = Vec::new();
    let first = conn.wait_ack(1, Duration::from_secs(20), &mut seen).expect("an answer for seq 1");
    let second = conn.wait_ack(2, Duration::from_secs(20), &mut seen).expect("an answer for seq 2");
    assert_eq!(first.status, AckStatus::Lost, "{first:?}");
    assert_eq!(second, first, "one notice answers every seq of its range");
    assert!(first.apply_at_step >= STOPPED - 256, "at most 256 of the burst were buffered: {first:?}");
    answers.append(&mut seen);
    for _ in STOPPED..N {
        conn.send_input(0, [0.0, 0.0, 0.1]).unwrap();
        answers.extend(conn.acks().unwrap());
    }
    std::thread::sleep(Duration::from_millis(200));
    // One more, after a pause: a gap right before it shows the last ones lost.
    let marker = conn.send_input(0, [0.0, 0.0, 0.1]).unwrap();
    let mut seen = Vec::new();
    let last = conn.wait_ack(marker, Duration::from_secs(20), &mut seen).expect("the marker's ack");
    answers.extend(seen);
    answers.extend(conn.acks().unwrap());
    let mut times = vec![0u32; N as usize + 2];
    let mut lost = 0;
    for a in answers.iter().chain([&last]) {
        match a.status {
            AckStatus::Late => times[a.seq as usize] += 1,
            AckStatus::Lost => {
                for s in a.seq..=a.apply_at_step {
                    times[s as usize] += 1;
                    lost += 1;
                }
            }
            other => panic!("unexpected answer {other:?}: {a:?}"),
        }
    }
    let unanswered: Vec<usize> = (1..=N as usize + 1).filter(|s| times[*s] != 1).collect();
    assert!(
        unanswered.is_empty(),
        "{} seqs without exactly one answer, first {:?}",
        unanswered.len(),
        &unanswered[..unanswered.len().min(5)]
    );
    assert!(lost >= STOPPED - 256, "the stopped burst lost some: {lost}");
    assert_eq!(conn.status().unwrap().lost, lost, "the status counts the lost ones");
    eprintln!("flood: {lost} of {N} commands lost and reported");
}

#[test]
fn a_server_killed_during_a_save_leaves_the_old_file_or_the_whole_new_one() {
    // 300 000 agents: a 14 MB save, long enough for a SIGKILL to land in the middle of it.
    let dir = TestDir::new("kill-save");
    let prefix = unique_prefix("kill-save");
    remove_prefix(&prefix);
    let save = dir.path("state.save");
    let save = save.to_str().unwrap();
    let args = [
        "serve",
        "--instance",
        INSTANCE,
        "--prefix",
        &prefix,
        "--scenario",
        "large-random",
        "--set",
        "random.n=300000",
        "--max-subscribers",
        "1",
        "--paused",
    ];
    let mut restored = Vec::new();
    // Kills at fractions of a whole save's time (measured in the first round): before the file
    // is written, while it is, around its rename, and well after.
    let mut whole = Duration::ZERO;
    for (round, fraction) in [0.6, 0.85, 0.95, 1.05, 3.0].into_iter().enumerate() {
        let mut server = ChildGuard::spawn(&dir, &format!("server{round}"), "sim-server", &args);
        let mut conn = Connection::connect_control(INSTANCE, Some(&prefix), Duration::from_secs(60)).expect("connect");
        if round > 0 {
            // What the last kill left is a whole save file: it restores.
            let r = conn.with_text(ControlKind::RestoreState, save).expect("the file left by the kill restores");
            restored.push(r.status.step);
        }
        conn.simple(ControlKind::Step, 2).unwrap();
        paused_at(&mut conn, restored.last().copied().unwrap_or(0) + 2);
        if round == 0 {
            let t = Instant::now();
            conn.with_text(ControlKind::SaveState, save).expect("a first, whole save");
            whole = t.elapsed();
        }
        conn.simple(ControlKind::Step, 1).unwrap();
        paused_at(&mut conn, restored.last().copied().unwrap_or(0) + 3);
        let pid = server.child.id();
        let delay = whole.mul_f64(fraction);
        let killer = std::thread::spawn(move || {
            std::thread::sleep(delay);
            Command::new("kill").arg("-9").arg(pid.to_string()).status().expect("kill -9")
        });
        let req = ControlRequest::new(ControlKind::SaveState).with_text(save).unwrap();
        let _ = conn.request(req, Duration::from_secs(5)); // answered, or not: the kill decides
        assert!(killer.join().unwrap().success());
        server.wait(WATCHDOG);
        drop(conn);
    }
    // Each restore found the state of one save or the other: the file before the kill (the
    // last restored step, or step 2 of the first round's whole save) or the interrupted save's
    // (3 steps later), never a damaged file (the restore would have been refused).
    let mut before = 2;
    for (i, step) in restored.iter().enumerate() {
        let first = if i == 0 { [2, 3] } else { [before, before + 3] };
        assert!(first.contains(step), "round {}: restored step {step}, expected {first:?} ({restored:?})", i + 1);
        before = *step;
    }
    let partial = std::fs::read_dir(dir.path(""))
        .unwrap()
        .filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().ends_with(".partial")));
    eprintln!("kill-save: a whole save {whole:?}, restored steps {restored:?}, {} saves cut", partial.count());
    remove_prefix(&prefix);
}

#[test]
fn a_journal_started_from_an_init_file_replays_after_the_file_is_gone() {
    let dir = TestDir::new("init-kept");
    let states = dir.path("states.csv");
    let states = states.to_str().unwrap();
    let run = ["run", "--scenario", "paper-complete-exact", "--until", "1", "--every", "0.5", "--states", states];
    let out = run_with_watchdog(Command::new(bin("sim-server")).args(run), WATCHDOG);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut served = Served::start(
        "init-kept-serve",
        &[
            "--scenario",
            "paper-complete-exact",
            "--init",
            states,
            "--init-step",
            "50",
            "--until",
            "2",
            "--exit-at-until",
        ],
    );
    served.stopped();
    let journal = served.dir.path("journal");
    // The journal kept the CSV it started from; the file itself may change or go.
    std::fs::write(states, "step,t,body,qx,qy,qz,px,py,pz\n").unwrap();
    let out = run_with_watchdog(
        Command::new(bin("sim-server")).args(["replay", "--verify", "--journal", journal.to_str().unwrap()]),
        WATCHDOG,
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && said.starts_with("identical: "), "{said}{}", String::from_utf8_lossy(&out.stderr));
    let text = served.journal();
    let line = text.lines().find(|l| l.starts_with("init-file 50 ")).expect("an init-file line");
    assert!(!line.contains(states), "the line names the kept copy by digest, not the path: {line}");
}
