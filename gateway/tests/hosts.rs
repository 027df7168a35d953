//! Two hosts on one machine: two iceoryx2 prefixes (their shared memory apart), the server and
//! a `sim-gateway --role server` in host A's, a `sim-gateway --role client` and unchanged
//! clients in host B's, Zenoh between the gateways over TCP on 127.0.0.1: the shipped
//! `zenoh-listen.json5` and `zenoh-connect.json5` with `--listen`/`--connect` on a free port
//! (no multicast scouting, gossip to the one peer only: nothing is ever sent to another
//! address), as README's one-machine recipe runs them.
//!
//! The clients and the server are the main workspace's debug binaries: build them first
//! (`cargo build --workspace --bins` at the repository root, as README's test command does), or
//! point `SPHERETRACK_BIN_DIR` at them. Every test has its own prefixes and port, and every
//! child is killed and reaped (`ChildGuard`) on every path.

mod common;

use common::{logs, main_bin, read, shipped, step_of};
use sim_protocol::{Instance, Side};
use spheretrack_tests::{remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

/// The longest any wait of these tests lasts (a watchdog, not a timing assertion).
const WATCHDOG: Duration = Duration::from_secs(60);

/// A free TCP port on 127.0.0.1 (the OS picks it; it stays free until the gateway binds it, as
/// far as this machine's other tests go: each test picks its own).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0").local_addr().expect("local address").port()
}

/// The two hosts of one test and every process on them.
struct Hosts {
    dir: TestDir,
    a: String,
    b: String,
    instance: String,
    /// Host A's gateway listens on it, host B's connects to it.
    endpoint: String,
    children: Vec<ChildGuard>,
}

impl Hosts {
    fn new(test: &str) -> Self {
        let dir = TestDir::new(&format!("gateway-{test}"));
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let (a, b) = (unique_prefix(&format!("gwa_{test}")), unique_prefix(&format!("gwb_{test}")));
        Hosts { dir, a, b, instance: format!("gw-{test}"), endpoint, children: Vec::new() }
    }

    fn path(&self, name: &str) -> String {
        self.dir.path(name).to_string_lossy().into_owned()
    }

    fn spawn_path(&mut self, name: &str, path: PathBuf, args: &[&str]) -> usize {
        self.children.push(ChildGuard::spawn_path(&self.dir, name, &path, args));
        self.children.len() - 1
    }

    /// `sim-server serve` on host A.
    fn server(&mut self, name: &str, args: &[&str]) -> usize {
        let journal = self.path(&format!("{name}.journal"));
        let (instance, prefix) = (self.instance.clone(), self.a.clone());
        let mut all = vec!["serve", "--instance", &instance, "--prefix", &prefix, "--journal", &journal];
        all.extend_from_slice(args);
        self.spawn_path(name, main_bin("sim-server"), &all)
    }

    /// The gateway of host A (`server`) or B (`client`).
    fn gateway(&mut self, role: &str) -> usize {
        self.gateway_with(role, &[])
    }

    fn gateway_with(&mut self, role: &str, extra: &[&str]) -> usize {
        let (prefix, config, flag) = match role {
            "server" => (self.a.clone(), shipped("zenoh-listen.json5"), "--listen"),
            _ => (self.b.clone(), shipped("zenoh-connect.json5"), "--connect"),
        };
        let (instance, endpoint) = (self.instance.clone(), self.endpoint.clone());
        let mut args = vec!["--role", role, "--instance", &instance, "--prefix", &prefix, "--zenoh-config", &config];
        args.extend_from_slice(&[flag, endpoint.as_str()]);
        args.extend_from_slice(extra);
        self.spawn_path(&format!("gateway-{role}"), PathBuf::from(env!("CARGO_BIN_EXE_sim-gateway")), &args)
    }

    /// A client binary on host B (or A) with the instance and prefix flags added.
    fn client(&mut self, name: &str, bin: &str, on_b: bool, args: &[&str]) -> usize {
        let prefix = if on_b { self.b.clone() } else { self.a.clone() };
        let instance = self.instance.clone();
        let mut all = vec!["--instance", &instance, "--prefix", &prefix];
        all.extend_from_slice(args);
        self.spawn_path(name, main_bin(bin), &all)
    }

    /// Runs `sim-ctl` on host B (or A) to completion: (success, stdout + stderr).
    fn ctl(&self, on_b: bool, args: &[&str]) -> (bool, String) {
        let prefix = if on_b { &self.b } else { &self.a };
        let out = run_with_watchdog(
            Command::new(main_bin("sim-ctl")).args(["--instance", &self.instance, "--prefix", prefix]).args(args),
            WATCHDOG,
        );
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        (out.status.success(), text)
    }

    /// Waits until `sim-ctl status` on the host succeeds with output that `done` accepts.
    fn wait_status(&self, on_b: bool, what: &str, done: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let (ok, text) = self.ctl(on_b, &["--timeout", "1", "status"]);
            if ok && done(&text) {
                return text;
            }
            assert!(start.elapsed() < WATCHDOG, "watchdog: {what}; last status: {text}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for a child to exit successfully.
    fn wait_ok(&mut self, i: usize) {
        let status = self.children[i].wait(WATCHDOG);
        assert!(status.success(), "child {i} failed ({status}):\n{}", self.logs());
    }

    fn read(&self, name: &str) -> String {
        read(&self.dir, name)
    }

    /// Every log of the test, for a failure message.
    fn logs(&self) -> String {
        logs(&self.dir)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Kill and reap every child first, then remove what they left in the two prefixes.
        self.children.clear();
        remove_prefix(&self.a);
        remove_prefix(&self.b);
    }
}

/// A field `name N` of a `sim-ctl status` answer.
fn field_of(status: &str, name: &str) -> u64 {
    status.split_whitespace().skip_while(|w| *w != name).nth(1).and_then(|s| s.parse().ok()).unwrap_or(u64::MAX)
}

#[test]
fn a_monitor_across_the_link_records_the_headless_runs_states_bit_for_bit() {
    let mut h = Hosts::new("monitor");
    // Lockstep with the remote monitor as its participant: it sees every step.
    h.server("server", &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "5"]);
    h.gateway("server");
    h.gateway("client");
    let states = h.path("remote.csv");
    let monitor = h.client("monitor", "sim-monitor", true, &["--lockstep", "--states", &states, "--every", "0.5"]);
    h.wait_ok(monitor);
    let headless = h.path("headless.csv");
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
    let (remote, local) = (h.read("remote.csv"), h.read("headless.csv"));
    assert_eq!(remote.lines().count(), local.lines().count(), "rows (11 steps × 7 bodies + header)");
    assert!(remote == local, "the states behind the link differ from the headless run's");
    assert!(h.read("monitor.stdout").contains("missed steps 0"));
}

#[test]
fn sim_ctl_status_pause_and_step_work_across_the_link() {
    let mut h = Hosts::new("ctl");
    // A run far longer than its own 20 000 steps: at pace fast they took less than the two
    // `sim-ctl` round trips from `resume` to `pause` (the pause then found the run finished).
    h.server("server", &["--scenario", "paper-practical", "--paused", "--until", "100000"]);
    h.gateway("server");
    h.gateway("client");
    let status = h.wait_status(true, "the server answers across the link", |s| s.contains("paused"));
    assert_eq!(step_of(&status), 0, "{status}");
    let (ok, text) = h.ctl(true, &["step", "10"]);
    assert!(ok && text.contains("running 10 steps from step 0"), "{text}");
    let status = h.wait_status(true, "ten steps", |s| s.contains("paused") && step_of(s) == 10);
    assert!(status.contains("paused"), "{status}");
    let (ok, text) = h.ctl(true, &["resume"]);
    assert!(ok, "{text}");
    h.wait_status(true, "running", |s| step_of(s) > 10);
    let (ok, text) = h.ctl(true, &["pause"]);
    assert!(ok && text.contains("paused at step"), "{text}");
    // A refusal crosses as it is: the server's reason, not a gateway's.
    let (ok, text) = h.ctl(true, &["run-until", "1"]);
    assert!(!ok && text.contains("is not after the current step"), "{text}");
    let (ok, text) = h.ctl(true, &["info"]);
    assert!(ok && text.contains("scenario paper-practical"), "{text}");
    // The shipped configs start without Zenoh's warning of a peer without gossip.
    for role in ["server", "client"] {
        let log = h.read(&format!("gateway-{role}.stderr"));
        assert!(log.contains("gateway running"), "{log}");
        // (Other warnings may come with the timing: an inbox full at pace fast, a connect
        // that the listener was not up for yet.)
        let routing_warns = log.lines().any(|l| l.contains("WARN") && l.contains("zenoh::net::routing"));
        assert!(!log.contains("Gossip is disabled") && !routing_warns, "gateway {role}: {log}");
    }
}

#[test]
fn lockstep_across_the_link_is_driven_and_replays_identically() {
    let mut h = Hosts::new("lockstep");
    let server = h.server(
        "server",
        &[
            "--scenario",
            "paper-complete-exact",
            "--pace",
            "lockstep",
            "--min-participants",
            "2",
            "--target-control",
            "external",
            "--until",
            "10",
        ],
    );
    h.gateway("server");
    h.gateway("client");
    let metrics = h.path("metrics.csv");
    // Deadlines that allow for the network: the server waits this long for each remote step.
    let monitor = h.client("monitor", "sim-monitor", true, &["--lockstep", "--metrics", &metrics, "--timeout", "20"]);
    let drive = h.client("drive", "sim-drive", true, &["--lockstep", "--deadline-ms", "5000", "--timeout", "20"]);
    h.wait_ok(drive);
    h.wait_ok(monitor);
    assert!(h.read("drive.stdout").contains("sent 1000 inputs, 0 refused"), "{}", h.logs());
    assert!(h.read("monitor.stdout").contains("missed steps 0"));
    let (ok, text) = h.ctl(true, &["shutdown"]);
    assert!(ok, "{text}");
    h.wait_ok(server);
    let journal = h.path("server.journal");
    let out = run_with_watchdog(
        Command::new(main_bin("sim-server")).args(["replay", "--journal", &journal, "--verify"]),
        WATCHDOG,
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.starts_with("identical: 1001 hashes"), "{text}");
    assert!(h.read("server.journal").lines().filter(|l| l.starts_with("input ")).count() >= 1000);
}

#[test]
fn a_killed_clients_gateway_is_reported_there_and_the_server_evicts_by_policy() {
    let mut h = Hosts::new("gatewaykill");
    h.server("server", &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    h.gateway("server");
    let gateway_b = h.gateway("client");
    let drive = h.client(
        "drive",
        "sim-drive",
        true,
        // 3 s, not less: the first lockstep round trips cross a Zenoh link that has just been
        // set up, and on a loaded CI host one took over a second (evicted at step 1).
        &["--lockstep", "--deadline-ms", "3000", "--policy", "evict", "--timeout", "3"],
    );
    let monitor = h.client("monitor", "sim-monitor", true, &["--timeout", "3", "--print-every", "0.05"]);
    h.wait_status(false, "driven steps", |s| step_of(s) > 100 && field_of(s, "participants") == 1);
    let start = Instant::now();
    while h.read("monitor.stdout").is_empty() {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the monitor's first live line");
        std::thread::sleep(Duration::from_millis(10));
    }
    h.children[gateway_b].signal(9);
    h.children[gateway_b].wait(WATCHDOG);
    for (i, name) in [(drive, "drive"), (monitor, "monitor")] {
        let status = h.children[i].wait(WATCHDOG);
        assert_eq!(status.code(), Some(2), "{name} must fail when its gateway dies:\n{}", h.logs());
        let err = h.read(&format!("{name}.stderr"));
        assert!(
            err.contains("the sim-gateway on this host, through which the server was reached, has exited"),
            "{name} names its gateway: {err}"
        );
    }
    // The server, on its host, applies the participant's policy: evicted, it goes on without it.
    let status = h.wait_status(false, "the eviction", |s| field_of(s, "participants") == 0);
    assert!(status.contains("lockstep"), "{status}");
    let (ok, text) = h.ctl(false, &["shutdown"]);
    assert!(ok, "{text}");
    let journal = h.read("server.journal");
    assert!(journal.contains("evicted lockstep client 1"), "{journal}");
}

#[test]
fn a_killed_server_is_reported_on_the_clients_host() {
    let mut h = Hosts::new("serverkill");
    let server = h.server("server", &["--scenario", "paper-practical", "--pace", "realtime:2"]);
    h.gateway("server");
    h.gateway("client");
    let monitor = h.client("monitor", "sim-monitor", true, &["--timeout", "3", "--print-every", "0.05"]);
    h.wait_status(true, "steps across the link", |s| step_of(s) > 20);
    let start = Instant::now();
    while h.read("monitor.stdout").is_empty() {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the monitor's first live line");
        std::thread::sleep(Duration::from_millis(10));
    }
    h.children[server].signal(9);
    h.children[server].wait(WATCHDOG);
    let status = h.children[monitor].wait(WATCHDOG);
    assert_eq!(status.code(), Some(2), "the monitor must fail when the server dies:\n{}", h.logs());
    let err = h.read("monitor.stderr");
    let far = format!("the sim-gateway on the server's host ({}) answers: no sim-server serves instance", h.endpoint);
    assert!(err.contains("the sim-gateway on this host says: ") && err.contains(&far), "{err}");
    // Once the heartbeat goes unanswered, the server is gone for new clients on host B too.
    let start = Instant::now();
    loop {
        let (ok, text) = h.ctl(true, &["--timeout", "1", "status"]);
        if !ok && text.contains("no sim-server serves instance") {
            break;
        }
        assert!(start.elapsed() < WATCHDOG, "watchdog: B still finds the dead server: {text}");
    }
}

/// The state hash the journal recorded for `step`.
fn journal_hash(journal: &str, step: u64) -> String {
    let prefix = format!("hash {step} ");
    journal
        .lines()
        .find_map(|l| l.strip_prefix(&prefix))
        .unwrap_or_else(|| panic!("no hash of step {step} in the journal"))
        .to_string()
}

#[test]
fn a_light_stream_carries_a_summary_of_every_step_and_thin_snapshots_on_request() {
    let mut h = Hosts::new("light");
    let server = h.server("server", &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "3"]);
    h.gateway("server");
    h.gateway_with("client", &["--stream", "light"]);
    h.wait_status(true, "the server answers across the link", |s| s.contains("step 0"));
    let (ok, text) = h.ctl(true, &["thin-every", "100"]);
    assert!(ok && text.contains("snapshot-thin every 100 steps"), "{text}");
    // A reader of snapshot-thin on host B, subscribed before the run steps.
    let instance = Instance::new(&h.instance, Some(&h.b)).expect("instance");
    let node = instance.node("thin-reader").expect("node");
    let thin = sim_protocol::thin_snapshot_service(&node, &instance, Side::Client)
        .expect("snapshot-thin on host B")
        .subscriber_builder()
        .create()
        .expect("thin subscriber");
    // A reader of the full stream there is told what this host carries, not that the server died.
    let plain = h.client("plain", "sim-monitor", true, &["--timeout", "2"]);
    let status = h.children[plain].wait(WATCHDOG);
    assert_eq!(status.code(), Some(2), "{}", h.logs());
    let err = h.read("plain.stderr");
    assert!(err.contains("does not get the full `snapshot` stream") && err.contains("--summary"), "{err}");
    let monitor = h.client("monitor", "sim-monitor", true, &["--summary", "--lockstep", "--timeout", "20"]);
    h.wait_ok(monitor);
    let out = h.read("monitor.stdout");
    assert!(out.contains("missed steps 0"), "a summary of every step: {out}");
    let (ok, text) = h.ctl(true, &["shutdown"]);
    assert!(ok, "{text}");
    h.wait_ok(server);
    let journal = h.read("server.journal");
    let hash = journal_hash(&journal, 300);
    assert!(out.contains("final step 300 t 3: ") && out.contains(&format!("hash {hash}")), "{out}");
    let mut newest = None;
    let start = Instant::now();
    while newest.is_none() {
        while let Some(sample) = thin.receive().expect("receive") {
            newest = Some((*sample.user_header(), sample.payload().len()));
        }
        assert!(start.elapsed() < WATCHDOG, "watchdog: no thin snapshot on host B");
        std::thread::sleep(Duration::from_millis(10));
    }
    let (header, agents) = newest.expect("a thin snapshot");
    assert_eq!(header.step % 100, 0, "thin snapshots come every 100 steps");
    assert_eq!(agents, 6);
    assert_eq!(format!("{:016x}", header.state_hash), journal_hash(&journal, header.step));
}

/// The Python package, unchanged, on host B: connect, status, lockstep with its NumPy state
/// hash checked on every snapshot. Needs an interpreter with the package installed (README's
/// test command makes one, `target/python-venv`, and passes it as `SPHERETRACK_PYTHON`);
/// without it the test says so and passes.
#[test]
fn the_python_package_works_unchanged_across_the_link() {
    let Some(python) = std::env::var_os("SPHERETRACK_PYTHON") else {
        eprintln!("skipped: set SPHERETRACK_PYTHON to a Python with the spheretrack package");
        return;
    };
    let mut h = Hosts::new("python");
    h.server("server", &["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]);
    h.gateway("server");
    h.gateway("client");
    let script = format!(
        r#"
import spheretrack
c = spheretrack.connect({instance:?}, {prefix:?}, timeout=20.0, client_id=7)
assert c.status().step == 0
c.join_lockstep(5000, "evict")
for _ in range(100):
    s = c.snapshot(timeout=10.0)
    assert spheretrack.state_hash(s) == s.state_hash, "the NumPy hash of a snapshot from the other host"
    k = s.step
    c.send([0.0, 0.0, 0.1], k)
c.leave()
c.close()
print("driven through step", k)
"#,
        instance = h.instance,
        prefix = h.b
    );
    let out = run_with_watchdog(Command::new(python).args(["-c", &script]), WATCHDOG);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && text.contains("driven through step 99"), "{text}\n{}", h.logs());
    let status = h.wait_status(false, "the driven steps on host A", |s| step_of(s) >= 99);
    assert!(status.contains("clients 1"), "{status}");
}

#[test]
fn a_request_the_far_side_never_answers_is_refused_with_the_reason_not_left_hanging() {
    let mut h = Hosts::new("noanswer");
    h.server("server", &["--scenario", "paper-practical", "--paused"]);
    let gateway_a = h.gateway("server");
    // A long liveness keeps the server "alive" on host B, so the request is forwarded and
    // goes unanswered: the request timeout must answer it.
    h.gateway_with("client", &["--liveness-ms", "600000", "--request-timeout-ms", "1000"]);
    h.wait_status(true, "the server answers across the link", |s| s.contains("paused"));
    h.children[gateway_a].signal(9);
    h.children[gateway_a].wait(WATCHDOG);
    let (ok, text) = h.ctl(true, &["--timeout", "10", "status"]);
    assert!(!ok, "{text}");
    // Whole: the refusal fits the wire's 192 bytes.
    let far = format!(
        "the sim-gateway on the server's host ({}) did not answer within 1000 ms: it stopped, or the link to it is down",
        h.endpoint
    );
    assert!(text.contains(&far), "{text}");
}

/// The gateway of the server's host dies while a monitor on the clients' host reads: the
/// monitor, `sim-ctl` and the log of the clients' gateway name that gateway (by the endpoint
/// it was reached at), not a server "stalled, paused or gone".
#[test]
fn a_killed_gateway_on_the_servers_host_is_named_on_the_clients_host() {
    let mut h = Hosts::new("fargateway");
    h.server("server", &["--scenario", "paper-practical", "--pace", "realtime:2"]);
    let gateway_a = h.gateway("server");
    h.gateway("client");
    let monitor = h.client("monitor", "sim-monitor", true, &["--timeout", "3", "--print-every", "0.05"]);
    h.wait_status(true, "steps across the link", |s| step_of(s) > 20);
    let start = Instant::now();
    while h.read("monitor.stdout").is_empty() {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the monitor's first live line");
        std::thread::sleep(Duration::from_millis(10));
    }
    h.children[gateway_a].signal(9);
    h.children[gateway_a].wait(WATCHDOG);
    let status = h.children[monitor].wait(WATCHDOG);
    assert_eq!(status.code(), Some(2), "the monitor must fail when the far gateway dies:\n{}", h.logs());
    let silent = format!("the sim-gateway on the server's host ({}) has not answered for ", h.endpoint);
    let err = h.read("monitor.stderr");
    assert!(err.contains("no snapshot from the server within 3s: the sim-gateway on this host says: "), "{err}");
    assert!(err.contains(&silent) && !err.contains("stalled, paused or gone"), "{err}");
    let (ok, text) = h.ctl(true, &["--timeout", "1", "status"]);
    assert!(!ok && text.contains(&silent), "{text}");
    let log = h.read("gateway-client.stderr");
    assert!(
        log.contains("clients here now find the server of instance `gw-fargateway` gone: ") && log.contains(&silent),
        "{log}"
    );
}

#[test]
fn a_missing_zenoh_config_is_reported_with_the_path_the_user_gave() {
    let dir = TestDir::new("gateway-missing-config");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sim-gateway"));
    cmd.args(["--zenoh-config", "no-such-zenoh.json5", "--role", "client", "--prefix", &unique_prefix("nocfg")]);
    let out = run_with_watchdog(cmd.current_dir(dir.path("")), WATCHDOG);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--zenoh-config no-such-zenoh.json5: no such file"), "{err}");
    assert!(!err.contains(".cargo") && !err.contains("registry"), "no path inside a dependency: {err}");
}

/// The Python package behind a gateway whose far side dies: `Unreachable` (a `ServerLost`)
/// with the gateway's account, as the Rust clients. Needs `SPHERETRACK_PYTHON` as
/// [`the_python_package_works_unchanged_across_the_link`].
#[test]
fn the_python_package_names_a_killed_gateway_on_the_servers_host() {
    let Some(python) = std::env::var_os("SPHERETRACK_PYTHON") else {
        eprintln!("skipped: set SPHERETRACK_PYTHON to a Python with the spheretrack package");
        return;
    };
    let mut h = Hosts::new("pyfar");
    h.server("server", &["--scenario", "paper-practical", "--pace", "realtime:2"]);
    let gateway_a = h.gateway("server");
    h.gateway("client");
    let script = format!(
        r#"
import spheretrack
c = spheretrack.connect({instance:?}, {prefix:?}, timeout=20.0)
with c.snapshot(timeout=10.0):
    pass
print("reading", flush=True)
try:
    while True:
        with c.snapshot(timeout=3.0):
            pass
except spheretrack.Unreachable as e:
    assert isinstance(e, spheretrack.ServerLost)
    print("unreachable:", e, flush=True)
c.close()
"#,
        instance = h.instance,
        prefix = h.b
    );
    let reader = h.spawn_path("python", PathBuf::from(python), &["-c", &script]);
    let start = Instant::now();
    while !h.read("python.stdout").contains("reading") {
        assert!(start.elapsed() < WATCHDOG, "watchdog: the Python reader never read:\n{}", h.logs());
        std::thread::sleep(Duration::from_millis(10));
    }
    h.children[gateway_a].signal(9);
    h.children[gateway_a].wait(WATCHDOG);
    let status = h.children[reader].wait(WATCHDOG);
    let out = h.read("python.stdout");
    assert!(status.success(), "{}", h.logs());
    let silent = format!("the sim-gateway on the server's host ({}) has not answered for ", h.endpoint);
    assert!(
        out.contains("unreachable: no snapshot from the server within 3 s: the sim-gateway on this host says: "),
        "{out}"
    );
    assert!(out.contains(&silent), "{out}");
}
