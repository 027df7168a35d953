//! Hosts as real as one machine makes them: each "machine" is a network namespace and a mount
//! namespace of its own, with private tmpfs mounts on `/dev/shm` and `/tmp/iceoryx2`, so that
//! iceoryx2's files are truly apart and every machine uses the default prefix. The server's
//! machine A is joined to each clients' machine B1, B2 by a veth pair (addresses only inside
//! the namespaces, no route out). Faults are made there: a gateway killed and restarted, the
//! link cut with iptables (`-j DROP`) and random loss (`-m statistic`).
//!
//! Needs root (namespaces, mounts, veth): otherwise every test says so and passes. `iptables`
//! comes with the test command (`gateway/run-tests.sh` installs Debian's package when missing);
//! without it the tests that need it say so and pass. The clients and the server are the main
//! workspace's debug binaries, as for `tests/hosts.rs`.

mod common;

use common::{logs, main_bin, read, shipped, step_of};
use spheretrack_tests::{run_with_watchdog, ChildGuard, TestDir};
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The longest any wait of these tests lasts (a watchdog, not a timing assertion).
const WATCHDOG: Duration = Duration::from_secs(90);
/// The Zenoh port of machine A's gateway (each test has namespaces of its own).
const PORT: u16 = 7447;

/// Why the machines cannot be made here, if they cannot.
fn unavailable() -> Option<String> {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let root = status.lines().any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"));
    if !root {
        return Some("not root: network and mount namespaces need it (CI runs as root)".into());
    }
    for (tool, version) in [("unshare", "--version"), ("nsenter", "--version"), ("ip", "-V")] {
        if !Command::new(tool).arg(version).output().is_ok_and(|o| o.status.success()) {
            return Some(format!("`{tool}` is missing (util-linux, iproute2)"));
        }
    }
    None
}

fn iptables_missing() -> bool {
    !Command::new("iptables").arg("--version").output().is_ok_and(|o| o.status.success())
}

/// Says why a test does not run, and that it passes without running.
fn skip(test: &str, why: &str) {
    eprintln!("SKIPPED {test}: {why}");
}

/// One simulated machine: a process that holds its namespaces (`sleep`, after the mounts), and
/// every process started there enters them with `nsenter`.
struct Machine {
    name: String,
    holder: ChildGuard,
}

impl Machine {
    fn new(dir: &TestDir, name: &str) -> Self {
        // The mount points exist on the shared /tmp; the tmpfs over them is this machine's.
        let script = "mount -t tmpfs -o size=1g tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && \
                      mount -t tmpfs -o size=64m tmpfs /tmp/iceoryx2 && ip link set lo up && \
                      echo ready && exec sleep 100000";
        let holder = ChildGuard::spawn_path(
            dir,
            &format!("machine-{name}"),
            Path::new("unshare"),
            &["--net", "--mount", "--propagation", "private", "--", "sh", "-c", script],
        );
        let ready = dir.path(&format!("machine-{name}.stdout"));
        let start = Instant::now();
        while !std::fs::read_to_string(&ready).unwrap_or_default().contains("ready") {
            let err = std::fs::read_to_string(dir.path(&format!("machine-{name}.stderr"))).unwrap_or_default();
            assert!(start.elapsed() < WATCHDOG && err.is_empty(), "machine {name} did not start: {err}");
            std::thread::sleep(Duration::from_millis(10));
        }
        Machine { name: name.to_string(), holder }
    }

    fn pid(&self) -> String {
        self.holder.child.id().to_string()
    }

    /// `nsenter`'s arguments that run `program` on this machine.
    fn enter(&self, program: &Path) -> Vec<String> {
        let mut args: Vec<String> = ["--target", &self.pid(), "--net", "--mount", "--"].map(String::from).to_vec();
        args.push(program.to_string_lossy().into_owned());
        args
    }

    /// Runs a network command (`ip`, `iptables`) in this machine's network namespace.
    fn net(&self, args: &[&str]) {
        let out = run_with_watchdog(
            Command::new("nsenter").args(["--target", &self.pid(), "--net", "--"]).args(args),
            WATCHDOG,
        );
        assert!(out.status.success(), "{} on {}: {}", args.join(" "), self.name, String::from_utf8_lossy(&out.stderr));
    }
}

/// Joins machines `a` and `b` by a veth pair, `a` at `10.77.<k>.1/24`, `b` at `.2`.
fn wire(a: &Machine, b: &Machine, k: u8) {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    // Interface names live briefly in this (the root) namespace: unique there, ≤ 15 bytes.
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let (ea, eb) =
        (format!("sa{}x{n}", std::process::id() % 100_000), format!("sb{}x{n}", std::process::id() % 100_000));
    let ok = |args: &[&str]| {
        let out = run_with_watchdog(Command::new("ip").args(args), WATCHDOG);
        assert!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    };
    ok(&["link", "add", &ea, "type", "veth", "peer", "name", &eb]);
    ok(&["link", "set", &ea, "netns", &a.pid()]);
    ok(&["link", "set", &eb, "netns", &b.pid()]);
    for (m, e, host) in [(a, &ea, 1), (b, &eb, 2)] {
        m.net(&["ip", "addr", "add", &format!("10.77.{k}.{host}/24"), "dev", e]);
        m.net(&["ip", "link", "set", e, "up"]);
    }
}

/// A test's machines: A (the server's) and the clients' machines B1, B2, …, every process on
/// them, and their logs.
struct Lab {
    dir: TestDir,
    instance: String,
    a: Machine,
    bs: Vec<Machine>,
    children: Vec<ChildGuard>,
}

impl Lab {
    fn new(test: &str, clients: u8) -> Self {
        let dir = TestDir::new(&format!("machines-{test}"));
        let a = Machine::new(&dir, "a");
        let bs: Vec<Machine> = (1..=clients).map(|k| Machine::new(&dir, &format!("b{k}"))).collect();
        for (k, b) in bs.iter().enumerate() {
            wire(&a, b, k as u8 + 1);
        }
        Lab { dir, instance: format!("m-{test}"), a, bs, children: Vec::new() }
    }

    fn path(&self, name: &str) -> String {
        self.dir.path(name).to_string_lossy().into_owned()
    }

    fn machine(&self, on: usize) -> &Machine {
        if on == 0 {
            &self.a
        } else {
            &self.bs[on - 1]
        }
    }

    /// Starts `program` with `args` on machine `on` (0 = A, k = Bk).
    fn spawn(&mut self, on: usize, name: &str, program: &Path, args: &[&str]) -> usize {
        let mut all = self.machine(on).enter(program);
        all.extend(args.iter().map(|s| s.to_string()));
        let all: Vec<&str> = all.iter().map(String::as_str).collect();
        self.children.push(ChildGuard::spawn_path(&self.dir, name, Path::new("nsenter"), &all));
        self.children.len() - 1
    }

    /// `sim-server serve` on machine A, journaled.
    fn server(&mut self, args: &[&str]) -> usize {
        let journal = self.path("server.journal");
        let instance = self.instance.clone();
        let mut all = vec!["serve", "--instance", &instance, "--journal", &journal];
        all.extend_from_slice(args);
        self.spawn(0, "server", &main_bin("sim-server"), &all)
    }

    /// The gateway of machine `on`: A's listens on its address on every wire, Bk's connects to
    /// A's address on its own.
    fn gateway(&mut self, on: usize, name: &str, extra: &[&str]) -> usize {
        self.gateway_to(on, name, &format!("tcp/10.77.{on}.1:{PORT}"), extra)
    }

    /// As [`Lab::gateway`], a clients' machine's connecting to `endpoint` instead.
    fn gateway_to(&mut self, on: usize, name: &str, endpoint: &str, extra: &[&str]) -> usize {
        let instance = self.instance.clone();
        let mut args: Vec<String> = vec!["--instance".into(), instance];
        if on == 0 {
            args.extend(["--role", "server", "--zenoh-config"].map(String::from));
            args.push(shipped("zenoh-listen.json5"));
            for k in 1..=self.bs.len() {
                args.extend(["--listen".to_string(), format!("tcp/10.77.{k}.1:{PORT}")]);
            }
        } else {
            args.extend(["--role", "client", "--zenoh-config"].map(String::from));
            args.push(shipped("zenoh-connect.json5"));
            args.extend(["--connect".to_string(), endpoint.to_string()]);
        }
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        self.spawn(on, name, Path::new(env!("CARGO_BIN_EXE_sim-gateway")), &args)
    }

    /// A client binary on machine `on`, with the instance flag added.
    fn client(&mut self, on: usize, name: &str, bin: &str, args: &[&str]) -> usize {
        let instance = self.instance.clone();
        let mut all = vec!["--instance", instance.as_str()];
        all.extend_from_slice(args);
        self.spawn(on, name, &main_bin(bin), &all)
    }

    /// `sim-ctl` on machine `on`, to completion: (success, stdout + stderr).
    fn ctl(&self, on: usize, args: &[&str]) -> (bool, String) {
        let mut cmd = Command::new("nsenter");
        cmd.args(self.machine(on).enter(&main_bin("sim-ctl"))).args(["--instance", &self.instance]).args(args);
        let out = run_with_watchdog(&mut cmd, WATCHDOG);
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        (out.status.success(), text)
    }

    /// Waits until `sim-ctl status` on machine `on` succeeds with output that `done` accepts.
    fn wait_status(&self, on: usize, what: &str, done: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let (ok, text) = self.ctl(on, &["--timeout", "1", "status"]);
            if ok && done(&text) {
                return text;
            }
            assert!(start.elapsed() < WATCHDOG, "watchdog: {what}; last status: {text}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_ok(&mut self, i: usize) {
        let status = self.children[i].wait(WATCHDOG);
        assert!(status.success(), "child {i} failed ({status}):\n{}", self.logs());
    }

    fn read(&self, name: &str) -> String {
        read(&self.dir, name)
    }

    fn logs(&self) -> String {
        logs(&self.dir)
    }

    /// Shuts the server down from machine A and checks the run: nobody evicted, the journal
    /// replaying `identical`.
    fn shut_down_unevicted(&mut self, server: usize) {
        let (ok, text) = self.ctl(0, &["shutdown"]);
        assert!(ok, "{text}");
        self.wait_ok(server);
        let journal = self.read("server.journal");
        assert!(!journal.contains("evicted"), "nobody was evicted:\n{journal}");
        assert!(self.replay().starts_with("identical"), "{}", self.logs());
    }

    /// `sim-server replay --verify` of the server's journal: its first line.
    fn replay(&self) -> String {
        let out = run_with_watchdog(
            Command::new(main_bin("sim-server")).args([
                "replay",
                "--journal",
                &self.path("server.journal"),
                "--verify",
            ]),
            WATCHDOG,
        );
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "replay: {text}{}", String::from_utf8_lossy(&out.stderr));
        text
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        // Every process on the machines first; the machines (and with them their tmpfs mounts,
        // namespaces and veth pairs) when their holders go.
        self.children.clear();
    }
}

#[test]
fn a_monitor_on_another_machine_records_the_headless_runs_bits_and_sim_ctl_steers_from_there() {
    if let Some(why) = unavailable() {
        return skip("machines: monitor", &why);
    }
    let mut lab = Lab::new("monitor", 1);
    lab.server(&["--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "5"]);
    lab.gateway(0, "gateway-a", &[]);
    lab.gateway(1, "gateway-b1", &[]);
    let states = lab.path("remote.csv");
    let monitor = lab.client(
        1,
        "monitor",
        "sim-monitor",
        &["--lockstep", "--states", &states, "--every", "0.5", "--timeout", "20"],
    );
    lab.wait_ok(monitor);
    let headless = lab.path("headless.csv");
    let out = run_with_watchdog(
        Command::new(main_bin("sim-server")).args([
            "run",
            "--scenario",
            "paper-complete-exact",
            "--until",
            "5",
            "--every",
            "0.5",
            "--states",
            &headless,
            "--quiet",
        ]),
        WATCHDOG,
    );
    assert!(out.status.success(), "headless run: {}", String::from_utf8_lossy(&out.stderr));
    let (remote, local) = (lab.read("remote.csv"), lab.read("headless.csv"));
    assert_eq!(remote.lines().count(), 11 * 7 + 1, "11 steps × 7 bodies + header:\n{remote}");
    assert!(remote == local, "the states on machine B1 differ from the headless run's");
    assert!(lab.read("monitor.stdout").contains("missed steps 0"), "{}", lab.logs());
    // Steering from machine B1: the server waits at its --until, step 500.
    let status = lab.wait_status(1, "status from B1", |s| step_of(s) == 500);
    assert!(status.contains("lockstep"), "{status}");
    let (ok, text) = lab.ctl(1, &["info"]);
    assert!(ok && text.contains("scenario paper-complete-exact"), "{text}");
    let (ok, text) = lab.ctl(1, &["run-until", "1"]);
    assert!(!ok && text.contains("is not after the current step"), "a refusal crosses as it is: {text}");
    let (ok, text) = lab.ctl(1, &["shutdown"]);
    assert!(ok, "{text}");
    assert!(lab.replay().starts_with("identical: 501 hashes"), "{}", lab.logs());
}

#[test]
fn two_client_machines_at_once_drive_and_record_one_lockstep_run() {
    if let Some(why) = unavailable() {
        return skip("machines: two clients' machines", &why);
    }
    let mut lab = Lab::new("two", 2);
    let server = lab.server(&[
        "--scenario",
        "paper-complete-exact",
        "--pace",
        "lockstep",
        "--min-participants",
        "2",
        "--target-control",
        "external",
        "--until",
        "5",
    ]);
    lab.gateway(0, "gateway-a", &[]);
    lab.gateway(1, "gateway-b1", &[]);
    lab.gateway(2, "gateway-b2", &[]);
    let metrics = lab.path("metrics.csv");
    let drive = lab.client(1, "drive", "sim-drive", &["--lockstep", "--deadline-ms", "10000", "--timeout", "30"]);
    let monitor = lab.client(2, "monitor", "sim-monitor", &["--lockstep", "--metrics", &metrics, "--timeout", "30"]);
    // Both machines see the same run while it is driven.
    let b1 = lab.wait_status(1, "status from B1", |s| s.contains("participants 2"));
    let b2 = lab.wait_status(2, "status from B2", |s| s.contains("participants 2"));
    assert!(b1.contains("lockstep") && b2.contains("lockstep"), "{b1}\n{b2}");
    lab.wait_ok(drive);
    lab.wait_ok(monitor);
    assert!(lab.read("drive.stdout").contains("sent 500 inputs, 0 refused"), "{}", lab.logs());
    assert!(lab.read("monitor.stdout").contains("missed steps 0"), "{}", lab.logs());
    assert_eq!(lab.read("metrics.csv").lines().count(), 51 + 1, "a row every 0.1 from 0 to 5, and the header");
    let (ok, text) = lab.ctl(2, &["shutdown"]);
    assert!(ok, "{text}");
    lab.wait_ok(server);
    assert!(lab.replay().starts_with("identical: 501 hashes"), "{}", lab.logs());
}

/// Finding 1 of issue 24: a snapshot published while the clients' machine had no gateway was
/// lost, and lockstep waited for it until the deadline. Now the server's machine hands it over
/// again when the restarted gateway says it lacks it (`handover`).
#[test]
fn lockstep_survives_a_restart_of_the_client_machines_gateway() {
    if let Some(why) = unavailable() {
        return skip("machines: gateway restart", &why);
    }
    let mut lab = Lab::new("restart", 1);
    let server =
        lab.server(&["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    lab.gateway(0, "gateway-a", &[]);
    let gateway_b = lab.gateway(1, "gateway-b1", &[]);
    // Deadlines that cover the restart: nothing is evicted, the drive waits.
    let drive = lab.client(
        1,
        "drive",
        "sim-drive",
        &["--lockstep", "--deadline-ms", "30000", "--timeout", "30", "--until", "3"],
    );
    lab.wait_status(0, "driven steps", |s| step_of(s) > 50);
    // Held between two steps (the drive's answer for this one is in), so the next snapshot
    // comes exactly while machine B1 has no gateway.
    let (ok, text) = lab.ctl(0, &["pause"]);
    assert!(ok && text.contains("paused at step"), "{text}");
    let paused = step_of(&lab.wait_status(0, "paused", |s| s.contains("paused")));
    lab.children[gateway_b].signal(9);
    lab.children[gateway_b].wait(WATCHDOG);
    let (ok, text) = lab.ctl(0, &["resume"]);
    assert!(ok, "{text}");
    lab.wait_status(0, "the step published with no gateway on B1", |s| step_of(s) == paused + 1);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(step_of(&lab.wait_status(0, "still waiting", |_| true)), paused + 1, "the server waits for the drive");
    lab.gateway(1, "gateway-b1-again", &[]);
    lab.wait_ok(drive);
    assert!(lab.read("drive.stdout").contains("sent 300 inputs, 0 refused"), "{}", lab.logs());
    // The step reaches B1 either as the history of the server's snapshot service (the link of
    // machine A subscribes anew for the new peer, and the waiting server hands its newest to
    // that subscriber) or as a hand-over on `control-relay/snapshots`, whichever comes first.
    let handed = lab.read("gateway-b1-again.stderr").contains(&format!("published step {} handed over", paused + 1));
    eprintln!(
        "step {} reached machine B1 {}",
        paused + 1,
        if handed { "as a hand-over" } else { "as the service's history" }
    );
    lab.shut_down_unevicted(server);
}

/// A readiness command that dies with the clients' machine's gateway: the drive's input for the
/// step the server waits for sits in the queue of B1's gateway, stopped, and is killed with it.
/// The drive sends it again with the next seq (sim_client, PROTOCOL.md §9, "A readiness command
/// lost on the way") once the restarted gateway carries it: the server tells the first one lost,
/// takes the copy, and the run goes on, nobody evicted, replaying bit for bit. Without the resend
/// the drive waits for a snapshot that never comes until its deadline evicts it.
#[test]
fn lockstep_survives_a_readiness_command_lost_with_the_client_machines_gateway() {
    if let Some(why) = unavailable() {
        return skip("machines: readiness lost with the gateway", &why);
    }
    let mut lab = Lab::new("resend", 1);
    let server =
        lab.server(&["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    lab.gateway(0, "gateway-a", &[]);
    let gateway_b = lab.gateway(1, "gateway-b1", &[]);
    // A deadline that covers the restart and a few resends (a quarter of it apart); the drive
    // logs every command it sends (sim_client at debug), which says when its answer is queued.
    let mut drive_args = vec!["RUST_LOG=sim_client=debug".to_string(), main_bin("sim-drive").display().to_string()];
    drive_args.extend(["--instance".to_string(), lab.instance.clone()]);
    drive_args.extend(["--lockstep", "--deadline-ms", "20000", "--timeout", "40", "--until", "3"].map(String::from));
    let drive_args: Vec<&str> = drive_args.iter().map(String::as_str).collect();
    let drive = lab.spawn(1, "drive", Path::new("env"), &drive_args);
    lab.wait_status(0, "driven steps", |s| step_of(s) > 50);
    // The drive stopped: the server comes to rest at a step whose answer has not been sent, and
    // that step's snapshot reaches machine B1 (its gateway runs; the server sends it again
    // every 250 ms while it waits).
    const SIGSTOP: i32 = 19;
    const SIGCONT: i32 = 18;
    lab.children[drive].signal(SIGSTOP);
    let waiting = loop {
        let before = step_of(&lab.wait_status(0, "the server waits for the drive", |_| true));
        std::thread::sleep(Duration::from_millis(500));
        if step_of(&lab.wait_status(0, "the server waits for the drive", |_| true)) == before {
            break before;
        }
    };
    // B1's gateway stopped, the drive goes on: it reads that snapshot and answers into the
    // gateway's queue, where the answer stays.
    lab.children[gateway_b].signal(SIGSTOP);
    lab.children[drive].signal(SIGCONT);
    let answered = format!(" apply_at_step={waiting}");
    let start = Instant::now();
    while !lab.read("drive.stderr").lines().any(|l| l.contains("command sent") && l.ends_with(&answered)) {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the drive's answer for step {waiting}\n{}", lab.logs());
        std::thread::sleep(Duration::from_millis(20));
    }
    lab.children[gateway_b].signal(9);
    lab.children[gateway_b].wait(WATCHDOG);
    let status = lab.wait_status(0, "still waiting", |_| true);
    assert!(step_of(&status) == waiting && status.contains("lost commands 0"), "the answer died unseen: {status}");
    lab.gateway(1, "gateway-b1-again", &[]);
    lab.wait_ok(drive);
    let said = lab.read("drive.stderr");
    let resent: Vec<&str> = said.lines().filter(|l| l.contains("sent it again as seq")).collect();
    assert!(!resent.is_empty() && resent[0].contains(&format!("for step {waiting} (seq ")), "{said}");
    eprintln!("the drive: {}", resent.join("\n"));
    assert!(lab.read("drive.stdout").contains("sent 300 inputs, 0 refused"), "{}", lab.logs());
    let status = lab.wait_status(0, "the run at its end", |s| step_of(s) >= 300);
    let lost: u64 = status
        .split("lost commands ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no lost count in {status}"));
    // The first sending, and any copy sent while the restarted gateway was not up yet.
    assert!(lost >= 1, "the first sending told lost: {status}");
    lab.shut_down_unevicted(server);
}

/// Finding 3 (and the loss row of the table): a link outage shorter than the deadlines,
/// with 1 % of the packets lost each way all along. Nothing is lost, nobody is evicted, and the
/// run replays bit for bit.
#[test]
fn lockstep_survives_an_outage_and_loss_on_the_link() {
    if let Some(why) = unavailable() {
        return skip("machines: outage", &why);
    }
    if iptables_missing() {
        return skip("machines: outage", "iptables is missing: gateway/run-tests.sh installs it");
    }
    let mut lab = Lab::new("outage", 1);
    let server =
        lab.server(&["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    lab.gateway(0, "gateway-a", &[]);
    lab.gateway(1, "gateway-b1", &[]);
    // Rule 1 lets the machine's own loopback be; rule 2 drops 1 % of the rest.
    let b1 = &lab.bs[0];
    b1.net(&["iptables", "-A", "INPUT", "-i", "lo", "-j", "ACCEPT"]);
    b1.net(&["iptables", "-A", "OUTPUT", "-o", "lo", "-j", "ACCEPT"]);
    for chain in ["INPUT", "OUTPUT"] {
        b1.net(&[
            "iptables",
            "-A",
            chain,
            "-m",
            "statistic",
            "--mode",
            "random",
            "--probability",
            "0.01",
            "-j",
            "DROP",
        ]);
    }
    let drive = lab.client(
        1,
        "drive",
        "sim-drive",
        &["--lockstep", "--deadline-ms", "30000", "--timeout", "30", "--until", "3"],
    );
    lab.wait_status(0, "driven steps", |s| step_of(s) > 50);
    // The outage: every packet of B1's wire dropped for 3 s (longer than the gateway's
    // liveness, 1.5 s: machine B1 finds the server gone meanwhile).
    for chain in ["INPUT", "OUTPUT"] {
        lab.bs[0].net(&["iptables", "-I", chain, "2", "-j", "DROP"]);
    }
    let cut = step_of(&lab.wait_status(0, "status during the outage", |_| true));
    std::thread::sleep(Duration::from_secs(3));
    let during = step_of(&lab.wait_status(0, "status during the outage", |_| true));
    assert!(during <= cut + 1, "the server waited for the drive during the outage ({cut} → {during})");
    for chain in ["INPUT", "OUTPUT"] {
        lab.bs[0].net(&["iptables", "-D", chain, "2"]);
    }
    lab.wait_ok(drive);
    assert!(lab.read("drive.stdout").contains("sent 300 inputs, 0 refused"), "{}", lab.logs());
    lab.shut_down_unevicted(server);
}

/// Finding 2: at N = 10⁵ (4.8 MB snapshots) on the full stream, snapshots were dropped on the way
/// with no word, and each drop stalled lockstep until its deadline. Now every step reaches the
/// monitor on B1 (a drop is handed over again, and counted on both sides), and the liveness of
/// the server never lapses on B1 while megabytes cross.
#[test]
fn large_snapshots_in_lockstep_all_reach_the_other_machine() {
    if let Some(why) = unavailable() {
        return skip("machines: large snapshots", &why);
    }
    let mut lab = Lab::new("large", 1);
    let server =
        lab.server(&["--scenario", "large-random", "--set", "random.n=100000", "--pace", "lockstep", "--until", "1"]);
    lab.gateway(0, "gateway-a", &[]);
    lab.gateway(1, "gateway-b1", &[]);
    let monitor = lab.client(
        1,
        "monitor",
        "sim-monitor",
        &["--lockstep", "--deadline-ms", "30000", "--timeout", "60", "--fit-window", "0,1"],
    );
    lab.wait_ok(monitor);
    let out = lab.read("monitor.stdout");
    assert!(out.contains("missed steps 0"), "{}", lab.logs());
    let b1 = lab.read("gateway-b1.stderr");
    assert!(
        !b1.contains("now find the server") && !b1.contains("gone"),
        "the server's liveness lapsed on B1:\n{}",
        lab.logs()
    );
    let (ok, text) = lab.ctl(1, &["shutdown"]);
    assert!(ok, "{text}\n{}", lab.logs());
    lab.wait_ok(server);
    let handovers = lab.read("gateway-a.stderr").matches("handed step").count();
    eprintln!("large snapshots: {handovers} hand-overs; B1's log:\n{b1}");
}

/// A long link: B1's gateway reaches A's through a relay on B1 that holds every byte 150 ms
/// each way (`examples/delay_relay.rs`; this kernel has no netem). With every default, the
/// server stays alive on B1, `sim-ctl` works from there, and a lockstep drive finishes
/// unevicted and replays identically; each of its steps takes at least the round trip, which
/// shows that the relay was in the path.
#[test]
fn lockstep_rides_a_long_link_with_the_defaults() {
    if let Some(why) = unavailable() {
        return skip("machines: long link", &why);
    }
    let delay = Duration::from_millis(150);
    // Examples are built by `cargo test`, beside the test binaries' `deps/`.
    let relay = std::env::current_exe()
        .ok()
        .and_then(|e| Some(e.parent()?.parent()?.join("examples").join("delay_relay")))
        .filter(|p| p.is_file())
        .expect("the delay_relay example, built by cargo test");
    let mut lab = Lab::new("long", 1);
    let server =
        lab.server(&["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    lab.gateway(0, "gateway-a", &[]);
    let to = format!("10.77.1.1:{PORT}");
    let ms = delay.as_millis().to_string();
    lab.spawn(1, "relay", &relay, &["--listen", "127.0.0.1:7448", "--to", &to, "--delay-ms", &ms]);
    lab.gateway_to(1, "gateway-b1", "tcp/127.0.0.1:7448", &[]);
    let info = lab.wait_status(1, "the server's status from B1", |s| s.contains("pace"));
    assert!(info.contains("lockstep"), "{info}");
    let steps = 20;
    let start = Instant::now();
    let drive = lab.client(1, "drive", "sim-drive", &["--lockstep", "--until", &format!("{}", steps as f64 * 0.01)]);
    lab.wait_ok(drive);
    let took = start.elapsed();
    assert!(lab.read("drive.stdout").contains(&format!("sent {steps} inputs, 0 refused")), "{}", lab.logs());
    assert!(took >= 2 * delay * steps, "{steps} lockstep steps in {took:?}: the relay was not in the path");
    let b1 = lab.read("gateway-b1.stderr");
    assert!(!b1.contains("gone"), "the server's liveness lapsed on B1:\n{}", lab.logs());
    eprintln!("long link: {steps} lockstep steps in {took:?} through {delay:?} each way");
    lab.shut_down_unevicted(server);
}
