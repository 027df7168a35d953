//! The soak: a lockstep server with a driver and two monitors under a seeded random sequence of
//! faults for a bounded time, then the checks. Shared by the short e2e test and the long
//! `cargo bench -p spheretrack-tests --bench soak -- --seconds N`.
//!
//! Faults: SIGSTOP/SIGCONT of any process (shorter than every deadline and timeout, so nothing
//! may notice but the clock), SIGKILL of a client and its restart, SIGKILL of the server and its
//! restart from the last save file, bursts of bad commands and of bad control requests; beside
//! them all the time, a subscriber that never reads. Checks: no process outlives its watchdog;
//! a client ends only by our hand or because its server died, and says so; every journal
//! replays `identical`; no step is journaled twice or skipped; no shared memory is left.

use sim_client::sim_protocol::{ControlKind, ControlRequest};
use sim_client::Connection;
use spheretrack_tests::{bin, prefix_files, remove_prefix, run_with_watchdog, unique_prefix, ChildGuard, TestDir};
use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

const WATCHDOG: Duration = Duration::from_secs(60);
/// The clients' snapshot timeout: how long a dead server may go unnoticed.
const CLIENT_TIMEOUT: &str = "2";
/// The driver's lockstep deadline (ms); every stop is shorter.
const DEADLINE_MS: &str = "1500";
const INSTANCE: &str = "soak";

/// What a soak did.
#[derive(Debug, Default)]
pub struct Report {
    /// Faults injected, by kind.
    pub faults: BTreeMap<&'static str, u64>,
    /// Steps journaled over every server incarnation.
    pub steps: u64,
    /// Server restarts from a save file.
    pub recoveries: u64,
    /// The longest time from a server kill to the last of its clients reporting it.
    pub worst_detection: Duration,
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let faults: Vec<String> = self.faults.iter().map(|(k, n)| format!("{k} {n}")).collect();
        write!(
            f,
            "faults: {}; steps {}; server recoveries {}; worst detection of a dead server {:.2} s (client timeout {CLIENT_TIMEOUT} s)",
            faults.join(", "),
            self.steps,
            self.recoveries,
            self.worst_detection.as_secs_f64()
        )
    }
}

/// xorshift64*: the fault sequence depends on the seed alone.
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % n
    }
}

const FAULTS: [&str; 5] = ["stop-cont", "kill-client", "kill-server", "bad-commands", "bad-requests"];
const CLIENTS: [&str; 3] = ["drive", "monitor-a", "monitor-b"];

struct Soak {
    dir: TestDir,
    prefix: String,
    server: Option<ChildGuard>,
    clients: BTreeMap<&'static str, ChildGuard>,
    incarnation: usize,
    saves: usize,
    started: Vec<(String, usize)>,
}

impl Soak {
    fn at(&self, args: &[&str]) -> Vec<String> {
        let mut all: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        all.extend(["--instance", INSTANCE, "--prefix", &self.prefix].map(String::from));
        all
    }

    fn spawn(&mut self, name: &str, bin_name: &str, args: &[&str]) -> ChildGuard {
        let args = self.at(args);
        let n = self.started.iter().filter(|(s, _)| s == name).count();
        self.started.push((name.to_string(), n));
        let log = format!("{name}.{n}");
        ChildGuard::spawn(&self.dir, &log, bin_name, &args.iter().map(String::as_str).collect::<Vec<_>>())
    }

    fn log(&self, name: &str) -> String {
        let n = self.started.iter().filter(|(s, _)| s == name).count() - 1;
        std::fs::read_to_string(self.dir.path(&format!("{name}.{n}.stderr"))).unwrap_or_default()
    }

    fn journal(&self, i: usize) -> std::path::PathBuf {
        self.dir.path(&format!("journal-{i}"))
    }

    fn start_server(&mut self) {
        let journal = self.journal(self.incarnation).to_str().unwrap().to_string();
        let args = [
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
            &journal,
        ];
        self.server = Some(self.spawn("server", "sim-server", &args));
    }

    fn start_client(&mut self, name: &'static str) {
        let child = match name {
            "drive" => self.spawn(
                name,
                "sim-drive",
                &["--lockstep", "--deadline-ms", DEADLINE_MS, "--policy", "hold", "--timeout", CLIENT_TIMEOUT],
            ),
            _ => self.spawn(name, "sim-monitor", &["--timeout", CLIENT_TIMEOUT, "--print-every", "1"]),
        };
        self.clients.insert(name, child);
    }

    fn connect(&self, id: u64) -> Connection {
        Connection::connect(INSTANCE, Some(&self.prefix), id, Duration::from_secs(20)).expect("connect to the server")
    }

    /// Every client must still run: an exit we did not cause is a failure, with its reason.
    fn all_alive(&mut self) {
        let dead = self.clients.iter_mut().find_map(|(name, c)| Some((*name, c.child.try_wait().unwrap()?)));
        if let Some((name, status)) = dead {
            panic!("{name} exited on its own with {status}: {}", self.log(name));
        }
        if let Some(status) = self.server.as_mut().unwrap().child.try_wait().unwrap() {
            panic!("the server exited on its own with {status}: {}", self.log("server"));
        }
    }

    fn save(&mut self, ctl: &mut Connection) -> String {
        self.saves += 1;
        let path = self.dir.path(&format!("save-{}.bin", self.saves)).to_str().unwrap().to_string();
        ctl.with_text(ControlKind::SaveState, &path).expect("save");
        path
    }
}

/// Runs a soak of `seconds` from `seed`; panics with the reason when a check fails.
pub fn run(test: &str, seconds: f64, seed: u64) -> Report {
    let prefix = unique_prefix(test);
    remove_prefix(&prefix);
    let mut s = Soak {
        dir: TestDir::new(test),
        prefix,
        server: None,
        clients: BTreeMap::new(),
        incarnation: 0,
        saves: 0,
        started: Vec::new(),
    };
    let mut report = Report::default();
    let mut rng = Rng(seed | 1);
    s.start_server();
    for name in CLIENTS {
        s.start_client(name);
    }
    let mut ctl = s.connect(0);
    let mut stranger = s.connect(998);
    let mut lazy = Some(s.connect(0)); // subscribes and never reads
    let mut last_save = s.save(&mut ctl);
    let until = Instant::now() + Duration::from_secs_f64(seconds);
    // Faults come in rounds, each a random order of every kind: a short soak sees them all.
    let mut round: Vec<&'static str> = Vec::new();
    while Instant::now() < until {
        if round.is_empty() {
            round = FAULTS.to_vec();
            for i in (1..round.len()).rev() {
                round.swap(i, rng.below(i as u64 + 1) as usize);
            }
        }
        let fault = round.pop().unwrap();
        *report.faults.entry(fault).or_default() += 1;
        match fault {
            "stop-cont" => {
                let who = rng.below(4);
                let child = match who {
                    0 => s.server.as_ref().unwrap(),
                    i => &s.clients[CLIENTS[i as usize - 1]],
                };
                child.signal(19);
                child.wait_state('T', WATCHDOG);
                std::thread::sleep(Duration::from_millis(50 + rng.below(350)));
                child.signal(18);
            }
            "kill-client" => {
                let name = CLIENTS[rng.below(3) as usize];
                let c = s.clients.get_mut(name).unwrap();
                c.signal(9);
                c.wait(WATCHDOG);
                s.start_client(name);
            }
            "kill-server" => {
                drop(ctl);
                drop(stranger);
                let killed = Instant::now();
                let server = s.server.as_mut().unwrap();
                server.signal(9);
                server.wait(WATCHDOG);
                // Every client reports the dead server within its timeout, and says so.
                for name in CLIENTS {
                    let status = s.clients.get_mut(name).unwrap().wait(WATCHDOG);
                    let err = s.log(name);
                    assert_eq!(status.code(), Some(2), "{name} after the server's kill: {err}");
                    assert!(err.contains("stopped, stalled or died"), "{name} must name the dead server: {err}");
                }
                report.worst_detection = report.worst_detection.max(killed.elapsed());
                s.incarnation += 1;
                s.start_server();
                ctl = s.connect(0);
                ctl.with_text(ControlKind::RestoreState, &last_save).expect("restore the last save");
                stranger = s.connect(998);
                for name in CLIENTS {
                    s.start_client(name);
                }
                report.recoveries += 1;
            }
            "bad-commands" => {
                let k = ctl.status().expect("status").step;
                for _ in 0..20 {
                    stranger.send_input(k + 5, [f64::NAN, 0.0, 0.0]).unwrap();
                    stranger.send_input(k + 5, [1e9, 0.0, 0.0]).unwrap();
                    stranger.send(77, k + 5, [0.0; 3]).unwrap();
                    stranger.send_input(0, [f64::INFINITY; 3]).unwrap();
                }
                let _ = stranger.acks();
            }
            "bad-requests" => {
                let mut garbage = ControlRequest::new(ControlKind::Status);
                garbage.kind = 0xbad;
                let mut utf8 = ControlRequest::new(ControlKind::SaveState);
                utf8.text[..3].copy_from_slice(b"\xff\xfe/");
                for req in [
                    garbage,
                    utf8,
                    ControlRequest::new(ControlKind::Step),
                    ControlRequest::new(ControlKind::RunUntil),
                    ControlRequest::new(ControlKind::SetPace).with_text("warp").unwrap(),
                    ControlRequest::new(ControlKind::RestoreState).with_text("/nonexistent/save").unwrap(),
                    ControlRequest::new(ControlKind::Leave).with_client(4242),
                ] {
                    let r = stranger.request(req, WATCHDOG).expect("an answer");
                    assert_eq!(r.ok, 0, "{req:?} must be refused: {}", r.message());
                }
            }
            _ => unreachable!(),
        }
        std::thread::sleep(Duration::from_millis(100 + rng.below(400)));
        s.all_alive();
        last_save = s.save(&mut ctl);
    }

    // The end: clients first (a termination request ends them cleanly, and they say so), then
    // the server by request.
    for name in CLIENTS {
        let c = s.clients.get_mut(name).unwrap();
        c.signal(15);
        let status = c.wait(WATCHDOG);
        let err = s.log(name);
        assert_eq!(status.code(), Some(128 + 15), "{name}: {err}");
        assert!(err.contains("stopped by SIGTERM"), "{name}: {err}");
    }
    drop(lazy.take());
    drop(stranger);
    ctl.simple(ControlKind::Shutdown, 0).expect("shutdown");
    drop(ctl);
    let status = s.server.as_mut().unwrap().wait(WATCHDOG);
    assert!(status.success(), "server: {}", s.log("server"));

    for i in 0..=s.incarnation {
        let path = s.journal(i);
        let journal = std::fs::read_to_string(&path).expect("a journal per server");
        report.steps += check_steps(&journal, i);
        let out = run_with_watchdog(
            Command::new(bin("sim-server")).args(["replay", "--journal", path.to_str().unwrap(), "--verify"]),
            WATCHDOG,
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success() && text.starts_with("identical"), "journal {i} does not replay: {text}{err}");
    }
    let left = prefix_files(&s.prefix);
    assert!(left.iter().all(|p| p.to_string_lossy().ends_with("global_mgmt")), "left behind: {left:?}");
    report
}

/// Checks that a journal's hashes come one per step, none twice, none skipped (a reset or a
/// restore starts the count again at its new step); returns the steps taken.
fn check_steps(journal: &str, i: usize) -> u64 {
    let mut next: Option<u64> = None;
    let mut steps = 0;
    for line in journal.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        match f[0] {
            "hash" => {
                let k: u64 = f[1].parse().unwrap();
                if let Some(want) = next {
                    assert_eq!(k, want, "journal {i}: the hash of step {want} is followed by step {k}: {line}");
                    steps += 1;
                }
                next = Some(k + 1);
            }
            // A restore continues at its new step; a reset is followed by the hash of its start.
            "restore" => next = Some(f[3].parse::<u64>().unwrap() + 1),
            "reset" => next = None,
            _ => {}
        }
    }
    steps
}
