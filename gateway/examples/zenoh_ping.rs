//! Raw Zenoh, for the gateway's latency to be measured against (BENCHMARKS.md, "Across hosts"):
//! a ping-pong of publish-subscribe messages between two processes over the same kind of session
//! the gateways open (peer mode, TCP, no scouting), with Zenoh's own defaults otherwise. The
//! `ping` side prints the round trip and the one-way time (publish → the pong side's receive;
//! both on one machine, so their CLOCK_MONOTONIC agree) as p50 and p99 in µs.
//!
//! ```text
//! cargo build --release --examples
//! target/release/examples/zenoh_ping pong --listen tcp/127.0.0.1:7450 &
//! target/release/examples/zenoh_ping ping --connect tcp/127.0.0.1:7450 --count 5000 --size 512
//! ```

use std::time::{Duration, Instant};
use zenoh::Wait;

fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
}

fn session(listen: &str, connect: &str) -> zenoh::Session {
    let list = |e: &str| if e.is_empty() { String::new() } else { format!("\"{e}\"") };
    let json = format!(
        "{{ mode: \"peer\", listen: {{ endpoints: [{}] }}, connect: {{ endpoints: [{}] }}, \
         scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: true, multihop: false, autoconnect: [] }} }} }}",
        list(listen),
        list(connect)
    );
    let config = zenoh::Config::from_json5(&json).expect("a valid Zenoh config");
    zenoh::open(config).wait().expect("open the Zenoh session")
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize] as f64 / 1e3
}

fn main() {
    let role = std::env::args().nth(1).unwrap_or_default();
    let (listen, connect) = (arg("--listen", ""), arg("--connect", ""));
    let s = session(&listen, &connect);
    match role.as_str() {
        // Sends every ping back at once, its payload with the receive time written at bytes 8..16.
        "pong" => {
            let back = s.declare_publisher("spheretrack-bench/pong").wait().expect("publisher");
            let pings = s.declare_subscriber("spheretrack-bench/ping").wait().expect("subscriber");
            while let Ok(sample) = pings.recv() {
                let received = sim_protocol::monotonic_ns();
                let mut bytes = sample.payload().to_bytes().into_owned();
                if bytes.len() >= 16 {
                    bytes[8..16].copy_from_slice(&received.to_le_bytes());
                }
                back.put(bytes).wait().expect("put");
            }
        }
        "ping" => {
            let count: usize = arg("--count", "5000").parse().expect("--count N");
            let size: usize = arg("--size", "512").parse::<usize>().expect("--size BYTES").max(16);
            let out = s.declare_publisher("spheretrack-bench/ping").wait().expect("publisher");
            let pongs = s.declare_subscriber("spheretrack-bench/pong").wait().expect("subscriber");
            // Until the pong side answers (its subscriber may not be declared here yet).
            let start = Instant::now();
            loop {
                out.put(vec![0u8; size]).wait().expect("put");
                if pongs.recv_timeout(Duration::from_millis(100)).is_ok_and(|s| s.is_some()) {
                    break;
                }
                assert!(start.elapsed() < Duration::from_secs(30), "no pong within 30 s");
            }
            while pongs.try_recv().is_ok_and(|s| s.is_some()) {}
            let (mut round, mut one_way) = (Vec::with_capacity(count), Vec::with_capacity(count));
            let mut payload = vec![0u8; size];
            for _ in 0..count {
                let sent = sim_protocol::monotonic_ns();
                payload[..8].copy_from_slice(&sent.to_le_bytes());
                out.put(payload.clone()).wait().expect("put");
                let back = pongs.recv().expect("a pong");
                let now = sim_protocol::monotonic_ns();
                let bytes = back.payload().to_bytes();
                let received = u64::from_le_bytes(bytes[8..16].try_into().expect("16 bytes"));
                round.push(now - sent);
                one_way.push(received.saturating_sub(sent));
            }
            round.sort_unstable();
            one_way.sort_unstable();
            println!(
                "raw zenoh, {count} pings of {size} B: round trip p50 {:.1} µs p99 {:.1} µs; one way p50 {:.1} µs p99 {:.1} µs",
                percentile(&round, 0.5),
                percentile(&round, 0.99),
                percentile(&one_way, 0.5),
                percentile(&one_way, 0.99)
            );
        }
        _ => {
            eprintln!("usage: zenoh_ping pong --listen E | ping --connect E [--count N] [--size B]");
            std::process::exit(2);
        }
    }
}
