//! `sim-latency`: snapshot publish→receive latency, command send→ack latency, and the closed-loop
//! lockstep step rate, as percentiles (HdrHistogram) on stdout and in JSON.

use anyhow::{bail, Context, Result};
use clap::Parser;
use hdrhistogram::Histogram;
use sim_client::sim_protocol::{self, monotonic_ns, outln};
use sim_client::TimeoutPolicy;
use sim_tools::ConnectArgs;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-server serve --pace lockstep --target-control external &
  sim-latency --steps 5000 --json latency.json"#;

/// sim-latency: measure the latency of a running `sim-server serve --pace lockstep` as its only driver
///
/// Snapshot publish→receive, command send→ack and the closed-loop step rate, as percentiles.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(flatten)]
    connect: ConnectArgs,
    /// This client's id.
    #[arg(long, default_value_t = 50)]
    id: u64,
    /// Steps to measure (after 100 warm-up steps).
    #[arg(long, default_value_t = 5000)]
    steps: u64,
    /// Write the percentiles as JSON here.
    #[arg(long, value_name = "FILE.json")]
    json: Option<PathBuf>,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

const QUANTILES: [(&str, f64); 4] = [("p50", 0.5), ("p90", 0.9), ("p99", 0.99), ("p99.9", 0.999)];

fn summary(name: &str, h: &Histogram<u64>, json: &mut String) -> String {
    let mut line = format!("{name:<22} n {:>7}", h.len());
    let _ = write!(json, "  \"{name}\": {{\"count\": {}", h.len());
    for (label, q) in QUANTILES {
        let v = h.value_at_quantile(q);
        let _ = write!(line, "  {label} {:>9.2} µs", v as f64 / 1e3);
        let _ = write!(json, ", \"{label}_ns\": {v}");
    }
    let _ = write!(line, "  max {:>9.2} µs", h.max() as f64 / 1e3);
    let _ = write!(json, ", \"max_ns\": {}, \"mean_ns\": {:.1}}}", h.max(), h.mean());
    line
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    // Ctrl-C, SIGTERM or a closed terminal end it cleanly; Ctrl-Z and `fg` only pause it.
    sim_client::sim_protocol::signals::install(true);
    let mut conn = cli.connect.connect(cli.id)?;
    let info = *conn.info();
    if conn.status()?.pace != sim_protocol::PaceKind::Lockstep as u32 {
        bail!("the server must run with --pace lockstep (the closed loop is what is measured)");
    }
    let external = conn.external_target();
    let a = info.target_a;
    conn.join(Duration::from_secs(5), TimeoutPolicy::Evict)?;
    let (mut snapshot, mut ack, mut round_trip) = (histogram(), histogram(), histogram());
    let timeout = cli.connect.timeout(&conn);
    let warmup = 100;
    let mut seen = Vec::new();
    let mut previous: Option<u64> = None;
    let mut started: Option<Instant> = None;
    for i in 0..warmup + cli.steps {
        // Read in place (zero-copy), and released before the reply.
        let (h, received_ns) = {
            let snap = conn.next_snapshot_view(timeout).context("waiting for a snapshot")?;
            if snap.finished() {
                bail!("the server reached its --until after {i} steps; give it more steps than --steps + {warmup}");
            }
            (*snap.header(), snap.received_ns())
        };
        if i == warmup {
            started = Some(Instant::now());
        }
        if i >= warmup {
            snapshot.saturating_record(received_ns.saturating_sub(h.publish_ns).max(1));
            if let Some(p) = previous {
                round_trip.saturating_record(received_ns.saturating_sub(p).max(1));
            }
        }
        previous = Some(received_ns);
        let seq = if external {
            conn.send_input(h.step, [a * h.t.cos(), a * h.t.sin(), a])?
        } else {
            conn.send_done(h.step)?
        };
        // As `--wait` says: spinning, as a controller on a core of its own would; blocking, as
        // the default controller of a shared machine does (it was always spinning here).
        let got = conn.wait_ack(seq, timeout, &mut seen).with_context(|| format!("the ack of step {}", h.step))?;
        if i >= warmup {
            ack.saturating_record(monotonic_ns().saturating_sub(got.send_ns).max(1));
        }
    }
    let elapsed = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    let _ = conn.leave();
    let rate = cli.steps as f64 / elapsed;
    let mut json = String::from("{\n");
    let lines = [
        summary("snapshot_publish_to_receive", &snapshot, &mut json),
        {
            json.push_str(",\n");
            summary("command_send_to_ack", &ack, &mut json)
        },
        {
            json.push_str(",\n");
            summary("lockstep_step_round_trip", &round_trip, &mut json)
        },
    ];
    let _ =
        write!(json, ",\n  \"steps\": {},\n  \"steps_per_second\": {rate:.1},\n  \"n\": {}\n}}\n", cli.steps, info.n);
    // The file first: a reader that closes stdout early (`| head -1`) still gets it.
    if let Some(path) = &cli.json {
        std::fs::write(path, json).with_context(|| format!("--json: cannot write {}", path.display()))?;
    }
    for l in &lines {
        outln!("{l}")?;
    }
    outln!("closed loop: {} steps in {elapsed:.3} s = {rate:.0} steps/s (N = {})", cli.steps, info.n)?;
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    sim_tools::exit_with("sim-latency", run())
}
