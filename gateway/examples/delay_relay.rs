//! A TCP relay that holds every byte for a fixed time in each direction: the latency of a long
//! link, between two gateways, on a kernel without netem (tests/machines.rs; also by hand).
//! Each connection accepted on `--listen` is joined to a new one to `--to`; what arrives on
//! either side is written to the other `--delay-ms` after it arrived, in order, with no limit
//! on the rate. A side that closes is closed on the other side once its bytes are out.
//!
//! ```text
//! cargo build --examples
//! target/debug/examples/delay_relay --listen 127.0.0.1:7448 --to 10.0.0.1:7447 --delay-ms 50 &
//! sim-gateway --role client … --connect tcp/127.0.0.1:7448
//! ```

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned()
}

fn usage(why: &str) -> ! {
    eprintln!("delay_relay: {why}\nusage: delay_relay --listen ADDR:PORT --to ADDR:PORT --delay-ms MS");
    std::process::exit(2);
}

/// Carries `from` to `to`, each read `delay` after it arrived: one thread reads and stamps,
/// one writes when due, so that reading never waits for the delay.
fn pipe(mut from: TcpStream, mut to: TcpStream, delay: Duration) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match from.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if tx.send((Instant::now() + delay, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }
        }
        // Dropping `tx` tells the writer that this side closed.
    });
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            if to.write_all(&bytes).is_err() {
                return;
            }
        }
        let _ = to.shutdown(Shutdown::Write);
    });
}

fn main() {
    let listen = arg("--listen").unwrap_or_else(|| usage("--listen is missing"));
    let to = arg("--to").unwrap_or_else(|| usage("--to is missing"));
    let delay_ms: u64 = arg("--delay-ms")
        .unwrap_or_else(|| usage("--delay-ms is missing"))
        .parse()
        .unwrap_or_else(|_| usage("--delay-ms takes whole milliseconds"));
    let delay = Duration::from_millis(delay_ms);
    let listener = TcpListener::bind(&listen).unwrap_or_else(|e| usage(&format!("cannot listen on {listen}: {e}")));
    eprintln!("delay_relay: {listen} → {to}, {delay_ms} ms each way");
    for client in listener.incoming() {
        let Ok(client) = client else { continue };
        let server = match TcpStream::connect(&to) {
            Ok(s) => s,
            Err(e) => {
                // The far side is not up yet: the connecting side retries, as it would without us.
                eprintln!("delay_relay: cannot reach {to}: {e}");
                continue;
            }
        };
        for s in [&client, &server] {
            let _ = s.set_nodelay(true);
        }
        let (c2, s2) = match (client.try_clone(), server.try_clone()) {
            (Ok(c), Ok(s)) => (c, s),
            _ => continue,
        };
        pipe(client, server, delay);
        pipe(s2, c2, delay);
    }
}
