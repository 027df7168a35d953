//! Closed-loop latency: a lockstep step with one external controller process (N = 6), with the
//! server and the controller waiting by blocking, spinning or both (`--wait`), against a raw
//! iceoryx2 ping-pong between two processes that waits by event wake-ups and one that
//! busy-spins (the floor). Then `sim-demo`'s whole closed loop (server, controller, recorder)
//! idle and beside a CPU hog on both cores that the benchmark starts and stops, with the
//! controller and recorder batched (the default) and waited for at every step (the previous
//! design). All in one run.
//!
//!     cargo build --release --workspace --bins && cargo bench -p spheretrack-clients --bench closed_loop
//!
//! Prints round-trip percentiles (µs), steps per second and wall times; `--quick` does 500
//! round trips and skips the demo.
#![allow(clippy::print_stdout, reason = "a benchmark prints its figures")]

use hdrhistogram::Histogram;
use sim_client::sim_protocol::iceoryx2::prelude::*;
use sim_client::sim_protocol::WaitStrategy;
use sim_client::{Connection, TimeoutPolicy};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PONG_ENV: &str = "SPHERETRACK_PONG";

struct Side {
    publisher: sim_client::sim_protocol::iceoryx2::port::publisher::Publisher<ipc::Service, u64, ()>,
    subscriber: sim_client::sim_protocol::iceoryx2::port::subscriber::Subscriber<ipc::Service, u64, ()>,
    notifier: sim_client::sim_protocol::iceoryx2::port::notifier::Notifier<ipc::Service>,
    listener: sim_client::sim_protocol::iceoryx2::port::listener::Listener<ipc::Service>,
    _node: Node<ipc::Service>,
}

fn side(prefix: &str, send: &str, recv: &str) -> Side {
    set_log_level(LogLevel::Error);
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    let node = NodeBuilder::new().config(&config).create::<ipc::Service>().unwrap();
    let service = |name: &str| {
        node.service_builder(&name.try_into().unwrap())
            .publish_subscribe::<u64>()
            .history_size(0)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .unwrap()
    };
    let event = |name: &str| node.service_builder(&name.try_into().unwrap()).event().open_or_create().unwrap();
    Side {
        publisher: service(send).publisher_builder().create().unwrap(),
        subscriber: service(recv).subscriber_builder().create().unwrap(),
        notifier: event(send).notifier_builder().create().unwrap(),
        listener: event(recv).listener_builder().create().unwrap(),
        _node: node,
    }
}

impl Side {
    fn send(&self, v: u64) {
        self.publisher.send_copy(v).unwrap();
        self.notifier.notify().unwrap();
    }

    /// Waits for the next value: on the event (`spin` false) or by polling.
    fn recv(&self, spin: bool) -> u64 {
        loop {
            if let Some(s) = self.subscriber.receive().unwrap() {
                return *s.payload();
            }
            if spin {
                std::hint::spin_loop();
            } else {
                self.listener.timed_wait(|_| {}, Duration::from_millis(100)).unwrap();
            }
        }
    }
}

fn pong(prefix: &str, spin: bool) {
    let s = side(prefix, "pp/pong", "pp/ping");
    loop {
        let v = s.recv(spin);
        s.send(v);
        if v == u64::MAX {
            return;
        }
    }
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap()
}

fn report(name: &str, h: &Histogram<u64>) {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    println!(
        "{name:<40} n {:>6}  p50 {:>8.2} µs  p90 {:>8.2}  p99 {:>8.2}  mean {:>8.2}  rate {:>9.0}/s",
        h.len(),
        us(0.5),
        us(0.9),
        us(0.99),
        h.mean() / 1e3,
        1e9 / h.mean()
    );
}

fn ping_pong(rounds: usize, spin: bool) -> Histogram<u64> {
    let prefix = format!("pp_{}_{}_", std::process::id(), spin as u8);
    let mut child: Child = Command::new(std::env::current_exe().unwrap())
        .env(PONG_ENV, format!("{prefix}:{}", spin as u8))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let s = side(&prefix, "pp/ping", "pp/pong");
    // Wait for the pong side to connect.
    let start = Instant::now();
    while s.publisher.send_copy(0).unwrap() == 0 {
        assert!(start.elapsed() < Duration::from_secs(10), "the pong process did not connect");
        std::thread::sleep(Duration::from_millis(5));
    }
    s.notifier.notify().unwrap();
    s.recv(spin);
    let mut h = histogram();
    for i in 0..rounds + 200 {
        let t = Instant::now();
        s.send(i as u64 + 1);
        s.recv(spin);
        if i >= 200 {
            h.record(t.elapsed().as_nanos() as u64).unwrap();
        }
    }
    s.send(u64::MAX);
    let _ = child.wait();
    h
}

/// A workspace binary beside this benchmark's folder.
fn sibling(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().and_then(|d| d.parent()).unwrap().join(name);
    assert!(path.exists(), "{} is missing: cargo build --release --workspace --bins", path.display());
    path
}

fn lockstep(rounds: usize, wait: WaitStrategy) -> Histogram<u64> {
    let server = sibling("sim-server");
    let prefix = format!("ls_{}_{}_", std::process::id(), wait.to_string().replace(':', ""));
    let child = Command::new(&server)
        .args(["serve", "--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"])
        .args(["--wait", &wait.to_string()])
        // Far beyond the rounds measured: at --until the server holds and the loop would stall.
        .args(["--until", "100000"])
        .args(["--instance", "bench", "--prefix", &prefix])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut child = KillOnDrop(child);
    let mut conn = Connection::connect("bench", Some(&prefix), 9, Duration::from_secs(10)).unwrap();
    conn.set_wait(wait);
    conn.join(Duration::from_secs(5), TimeoutPolicy::Abort).unwrap();
    let mut h = histogram();
    let mut previous: Option<Instant> = None;
    for i in 0..rounds + 200 {
        let snap = conn.next_snapshot(Duration::from_secs(5)).unwrap();
        let now = Instant::now();
        if let (Some(p), true) = (previous, i > 200) {
            h.record((now - p).as_nanos() as u64).unwrap();
        }
        previous = Some(now);
        let t = snap.header.t;
        conn.send_input(snap.header.step, [0.5 * t.cos(), 0.5 * t.sin(), 0.5]).unwrap();
    }
    let _ = conn.simple(sim_client::sim_protocol::ControlKind::Shutdown, 0);
    drop(conn);
    let _ = child.0.wait();
    h
}

/// The server process dies with the benchmark, whatever happens.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn main() {
    if let Ok(arg) = std::env::var(PONG_ENV) {
        let (prefix, spin) = arg.rsplit_once(':').unwrap();
        pong(prefix, spin == "1");
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    // `cargo test --benches` passes no --bench flag: run a short check then.
    let quick = args.iter().any(|a| a == "--quick") || !args.iter().any(|a| a == "--bench");
    let rounds = if quick { 500 } else { 20_000 };
    let events = ping_pong(rounds, false);
    let spin = ping_pong(rounds, true);
    let waits = [WaitStrategy::Block, WaitStrategy::Hybrid(Duration::from_micros(200)), WaitStrategy::Spin];
    let steps: Vec<Histogram<u64>> = waits.iter().map(|w| lockstep(rounds, *w)).collect();
    println!("closed-loop round trips, two processes, {rounds} each:");
    report("raw iceoryx2 ping-pong, event wake-ups", &events);
    report("raw iceoryx2 ping-pong, busy-spinning", &spin);
    for (w, h) in waits.iter().zip(&steps) {
        report(&format!("sim-server lockstep step (N = 6), --wait {w}"), h);
    }
    println!(
        "lockstep (block) / raw (event): p50 {:.2}x, mean {:.2}x; lockstep (spin) / raw (spin): p50 {:.2}x",
        steps[0].value_at_quantile(0.5) as f64 / events.value_at_quantile(0.5) as f64,
        steps[0].mean() / events.mean(),
        steps[2].value_at_quantile(0.5) as f64 / spin.value_at_quantile(0.5) as f64,
    );
    if !quick {
        demo_under_contention();
    }
}

/// `sim-demo`'s wall time idle and beside a busy loop on every core, per design.
fn demo_under_contention() {
    let demo = sibling("sim-demo");
    let run = |args: &[&str]| {
        let out = std::env::temp_dir().join(format!("closed_loop_demo_{}", std::process::id()));
        let t = Instant::now();
        let status = Command::new(&demo)
            .args(["--out", out.to_str().unwrap()])
            .args(args)
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success(), "sim-demo {args:?} failed");
        let _ = std::fs::remove_dir_all(&out);
        t.elapsed().as_secs_f64()
    };
    let hogged = |args: &[&str]| {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let hogs: Vec<_> = (0..cores)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                })
            })
            .collect();
        let t = run(args);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        hogs.into_iter().for_each(|h| h.join().unwrap());
        t
    };
    println!("sim-demo (t = 200, 20 000 lockstep steps), wall seconds, idle and beside a busy loop per core:");
    for (name, args) in [
        ("batched (default)", &[][..]),
        ("every step (--ahead 0 --snapshot-buffer 1)", &["--ahead", "0", "--snapshot-buffer", "1"][..]),
    ] {
        let (idle, hog) = (run(args), hogged(args));
        println!("  {name:<45} idle {idle:>7.2} s  hogged {hog:>7.2} s  ratio {:>6.1}x", hog / idle);
    }
}
