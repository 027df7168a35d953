//! `sim-monitor`: live metrics of a running server, recorded in the formats of `sim-server run`.
#![allow(clippy::print_stdout, reason = "a command-line program prints its results")]

use anyhow::{Context, Result};
use clap::Parser;
use sim_client::sim_protocol::csv_file::CsvFile;
use sim_client::{lost, model_spec};
use sim_core::{fit_decay_rate, records, Metrics, Prediction};
use sim_tools::viewer::{parse_address, LiveFrames, RecordFrames, Viewer};
use sim_tools::{ConnectArgs, LockstepArgs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-monitor                                     live lines from the default instance
  sim-monitor --lockstep --metrics m.csv          record every step (the server waits for it)
  sim-monitor --record --states s.csv             every step from the server's --snapshot-buffer
  sim-monitor --record --mcap run.mcap            the run for Foxglove: open run.mcap in it
  sim-monitor --foxglove                          live in Foxglove: open ws://127.0.0.1:8765
  sim-monitor --summary                           behind sim-gateway --stream light: every step's metrics
  sim-ctl thin-every 10; sim-monitor --thin --metrics m.csv
                                                  behind sim-gateway --stream light: every 10th step recorded"#;

/// sim-monitor: watch a running `sim-server serve` and record its metrics and states
///
/// Prints d, d_p, the decay rate fitted so far against the theory's, the drift off the sphere
/// and the steps missed; at the end (the server's --until, or --until here) a final fit.
/// Records the CSVs of `sim-server run --metrics/--states`, and the run for Foxglove or
/// Lichtblick: recorded (--mcap) and live (--foxglove), with the layout in
/// clients/foxglove-layout.json.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(flatten)]
    connect: ConnectArgs,
    /// Take part in lockstep so that no step is missed (the server waits for the recorder).
    #[command(flatten)]
    lockstep: LockstepArgs,
    /// This monitor's client id.
    #[arg(long, default_value_t = 100)]
    id: u64,
    /// Record metrics (`step,t,d,d_p,energy,norm_drift,tangent_drift,...`).
    #[arg(long, value_name = "FILE.csv")]
    metrics: Option<PathBuf>,
    /// Record states (`step,t,body,qx,qy,qz,px,py,pz`).
    #[arg(long, value_name = "FILE.csv")]
    states: Option<PathBuf>,
    /// Record a row every DT_OUT of simulated time.
    #[arg(long, default_value_t = 0.1, value_name = "DT_OUT")]
    every: f64,
    /// The decay-fit window `t0,t1`.
    #[arg(long, default_value = "40,150", value_name = "T0,T1")]
    fit_window: String,
    /// Print a live line every this many seconds of wall time.
    #[arg(long, default_value_t = 1.0, value_name = "SECONDS", value_parser = sim_tools::seconds)]
    print_every: f64,
    /// Stop after this simulated time (default: when the server reaches its --until).
    #[arg(long, value_name = "T")]
    until: Option<f64>,
    /// Read every snapshot in order without taking part in lockstep (the server must keep
    /// snapshots for it: `sim-server serve --snapshot-buffer K`); the server then never waits
    /// for this recorder, which misses steps only when more than K behind.
    /// With `--lockstep` too, the server waits for this recorder only when it is the queue's
    /// length behind: every step recorded, hardly any waiting.
    #[arg(long)]
    record: bool,
    /// Read the light stream instead of snapshots: the server's `summary` of every step (its
    /// header and d, d_p, energy, drift), as behind a `sim-gateway --stream light`. No
    /// recordings (they need the agents); the fit and the live line as usual.
    #[arg(long, conflicts_with_all = ["metrics", "states", "record", "mcap", "foxglove", "thin"])]
    summary: bool,
    /// Read `snapshot-thin` instead of snapshots: the whole snapshot every K steps, published
    /// once `sim-ctl thin-every K` was sent. For a host behind `sim-gateway --stream light`,
    /// which carries `summary` and `snapshot-thin` but not the full `snapshot`. The live line,
    /// the fit and the recordings (--metrics, --states, --mcap, --foxglove) come from the thin
    /// snapshots: a row per thin snapshot, so K is the recording interval (no --every). Not
    /// with --lockstep (the server would wait for a reader that sees every K-th step) or
    /// --record (every step is what thinning leaves out).
    #[arg(long, conflicts_with_all = ["record", "lockstep", "every"])]
    thin: bool,
    /// Record the run for Foxglove as MCAP (zstd chunks): `/agents` (a point cloud with the
    /// velocities), `/scene` (the sphere, the target and its trail, the agents' mean),
    /// `/metrics` (with the theory's envelope), `/commands` and `/acks`, and the run's
    /// information as metadata. Closed cleanly at the end, on Ctrl-C and when the server dies.
    #[arg(long, value_name = "FILE.mcap")]
    mcap: Option<PathBuf>,
    /// A frame (`/agents`, `/scene`) in the MCAP file every K steps read (the metrics,
    /// commands and acks of every step read go in).
    #[arg(long, default_value_t = 1, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    mcap_every: u64,
    /// At most M agents per MCAP frame: every ⌈N/M⌉-th (a point is 60 bytes before
    /// compression).
    #[arg(long, default_value_t = 10_000, value_name = "M", value_parser = clap::value_parser!(u64).range(1..))]
    mcap_max_points: u64,
    /// Serve the run live to Foxglove or Lichtblick on HOST:PORT (Foxglove's WebSocket
    /// protocol, the same topics; port 0: any free port, printed). A viewer never slows the
    /// run: one that falls behind loses frames (and this monitor, unless --lockstep or
    /// --record, reads only the newest snapshot).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765",
          value_parser = |s: &str| parse_address(s).map(|_| s.to_string()).map_err(|e| e.to_string()))]
    foxglove: Option<String>,
    /// At most this many live frames per second of wall time.
    #[arg(long, default_value_t = 30.0, value_name = "FPS", value_parser = |s: &str| {
        s.trim().parse::<f64>().ok().filter(|f| f.is_finite() && *f > 0.0).ok_or(format!("`{s}` is not a number of frames per second above 0"))
    })]
    foxglove_fps: f64,
    /// At most M agents per live frame: every ⌈N/M⌉-th.
    #[arg(long, default_value_t = 20_000, value_name = "M", value_parser = clap::value_parser!(u64).range(1..))]
    foxglove_max_points: u64,
}

/// The Foxglove outputs asked for (`--mcap`, `--foxglove`), or `None`.
fn viewer(cli: &Cli, info: &sim_client::sim_protocol::RunInfo) -> Result<Option<Viewer>> {
    if cli.mcap.is_none() && cli.foxglove.is_none() {
        return Ok(None);
    }
    let points = |m: u64| usize::try_from(m).unwrap_or(usize::MAX);
    let mut v = Viewer::new("sim-monitor", info)?;
    if let Some(path) = &cli.mcap {
        v.record(path, RecordFrames { every: cli.mcap_every, max_points: points(cli.mcap_max_points) })?;
    }
    if let Some(addr) = &cli.foxglove {
        let frames = LiveFrames { fps: cli.foxglove_fps, max_points: points(cli.foxglove_max_points) };
        let bound = v.serve(addr, frames)?;
        println!("sim-monitor: live view on ws://{bound} (Foxglove or Lichtblick: open a Foxglove WebSocket connection to it)");
    }
    Ok(Some(v))
}

/// Closes the Foxglove outputs, saying how the run ended (`end`), and prints what they wrote.
fn finish_viewer(viewer: Option<Viewer>, end: &str) -> Result<Option<String>> {
    let Some(v) = viewer else { return Ok(None) };
    let report = v.finish(end)?;
    let (seen, busy) = report.observed;
    let per = if seen > 0 { busy / seen as f64 * 1e6 } else { 0.0 };
    if let Some((frames, viewers)) = report.live {
        println!("foxglove: {frames} live frames sent, {viewers} viewers connected at the end");
    }
    Ok(report.recording.map(|(path, frames, steps, bytes)| {
        println!(
            "mcap: {frames} frames and {steps} steps of metrics in {} ({:.1} MB); {per:.0} µs per step read",
            path.display(),
            bytes as f64 / 1e6
        );
        path.display().to_string()
    }))
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    // Ctrl-C, SIGTERM or a closed terminal end it cleanly; Ctrl-Z and `fg` only pause it.
    sim_client::sim_protocol::signals::install(true);
    let (t0, t1) = cli
        .fit_window
        .split_once(',')
        .and_then(|(a, b)| Some((a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?)))
        .filter(|(a, b)| a < b)
        .context("--fit-window must be t0,t1 with t0 < t1")?;
    let mut conn = cli.connect.connect(if cli.lockstep.lockstep || cli.record { cli.id } else { 0 })?;
    let info = *conn.info();
    let spec = model_spec(&info)?;
    if cli.summary {
        return summaries(&cli, conn, &spec, (t0, t1));
    }
    if cli.thin {
        // Subscribed before the first wait, so that the server's summaries (which tell a run
        // without thin snapshots, and its end, apart) are there from the start.
        conn.open_thin()?;
    }
    let every = ((cli.every / info.dt).round() as u64).max(1);
    let csv = |path: &Option<PathBuf>, header: &str| path.as_ref().map(|p| CsvFile::create(p, header)).transpose();
    let mut metrics = csv(&cli.metrics, &records::metrics_header())?;
    let mut states = csv(&cli.states, records::STATES_HEADER)?;
    let mut viewer = viewer(&cli, &info)?;
    if viewer.is_some() {
        conn.observe_acks();
    }
    let mut acks = Vec::new();
    // The recorder is in place before this client joins, so a server that waits for it
    // (`--min-participants`) loses no step.
    let credit = if cli.record {
        conn.record()?;
        conn.info().snapshot_buffer as u64
    } else {
        0
    };
    cli.lockstep.join_if_asked(&mut conn)?;
    // Recording in lockstep: ready through as many steps as the queue holds beyond the last
    // one read, renewed at half; the server waits for this recorder only when it is that far
    // behind, and no snapshot is ever overwritten unread.
    let mut ready_through: Option<u64> = None;

    let mut samples: Vec<(f64, f64)> = Vec::new();
    let mut predicted: Option<Prediction> = None;
    let mut last_print = Instant::now();
    let mut epoch = None;
    let mut newest: Option<(u64, f64, Metrics)> = None;
    let (step, t, m) = loop {
        let next = if cli.thin {
            conn.next_thin_snapshot(cli.connect.timeout(&conn))
        } else {
            conn.next_snapshot(cli.connect.timeout(&conn))
        };
        let snap = match next {
            Ok(s) => s,
            // `--exit-at-until`: the server left after the last step this monitor read.
            Err(sim_client::ClientError::Finished { .. }) if newest.is_some() => {
                break newest.expect("checked above");
            }
            Err(e) => {
                let e = lost(e);
                let mut saved = Vec::new();
                for r in [metrics.as_mut(), states.as_mut()].into_iter().flatten() {
                    r.flush()?;
                    saved.push(r.path().display().to_string());
                }
                let closed = finish_viewer(viewer.take(), &e.to_string());
                let mut err = anyhow::Error::new(e);
                match closed {
                    Ok(path) => saved.extend(path),
                    Err(why) => err = err.context(format!("the Foxglove outputs did not close: {why:#}")),
                }
                return Err(match saved.is_empty() {
                    true => err,
                    false => err.context(format!("sim-monitor saved what it recorded to {}", saved.join(" and "))),
                });
            }
        };
        let h = snap.header;
        if epoch.is_some_and(|e| e != h.epoch) {
            println!("sim-monitor: the server was reset or restored at step {} (epoch {})", h.step, h.epoch);
            samples.clear();
        }
        epoch = Some(h.epoch);
        let state = snap.to_state().with_context(|| format!("the snapshot of step {}", h.step))?;
        let m = Metrics::of(&spec, &state);
        let p = predicted.get_or_insert_with(|| Prediction::new(&spec, m.energy));
        samples.push((h.t, m.d));
        newest = Some((h.step, h.t, m));
        // Thin snapshots are already the steps asked for (every K-th).
        if cli.thin || h.step % every == 0 || snap.finished() {
            if let Some(r) = metrics.as_mut() {
                r.append(|rows| records::write_metrics_row(rows, h.step, h.t, &m))?;
            }
            if let Some(r) = states.as_mut() {
                r.append(|rows| records::write_state_rows(rows, h.step, h.t, &state))?;
            }
        }
        if cli.lockstep.lockstep && !snap.finished() {
            if credit >= 4 {
                if ready_through.is_none_or(|r| h.step + credit / 2 >= r) {
                    // Snapshot k read: the queue can take the snapshots k+1 ..= k+credit−1.
                    let through = h.step + credit - 2;
                    conn.send_done(through).map_err(lost)?;
                    ready_through = Some(through);
                }
            } else {
                conn.send_done(h.step).map_err(lost)?;
            }
        }
        // After the lockstep answer: the server steps on while the frame is encoded.
        if let Some(v) = viewer.as_mut() {
            conn.take_observed_acks(&mut acks).map_err(lost)?;
            v.observe(&snap, &m, &acks).with_context(|| format!("the Foxglove view of step {}", h.step))?;
            acks.clear();
        }
        if last_print.elapsed() >= Duration::from_secs_f64(cli.print_every.max(0.01)) {
            last_print = Instant::now();
            let drift = m.norm_drift.max(m.target_norm_drift);
            let seen = Seen { t: h.t, d: m.d, d_p: m.d_p, drift, missed: conn.missed_steps() };
            println!("{}", live_line(&samples, (t0, t1), seen, Theory::of(&spec, p)));
        }
        if snap.finished() || cli.until.is_some_and(|t| h.t >= t) {
            break (h.step, h.t, m);
        }
    };
    for r in [metrics.as_mut(), states.as_mut()].into_iter().flatten() {
        r.flush()?;
    }
    conn.leave_at_end();
    finish_viewer(viewer.take(), if cli.until.is_some_and(|u| t >= u) { "until" } else { "finished" })?;
    let p = predicted.expect("at least one snapshot");
    println!("final step {step} t {t}: d {:.6e} d_p {:.6e}", m.d, m.d_p);
    let in_window = samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, d)| *d);
    let seen = format!("{} snapshots seen", samples.len());
    if spec.law != sim_core::ControlLaw::None {
        // Complete rendezvous (Theorem 1): d decays at μ/2.
        match fit_decay_rate(samples.iter().copied(), t0, t1) {
            Some(f) => println!(
                "decay rate {:.6} fitted on t in [{t0}, {}] ({} samples, {}); predicted μ/2 {:.6}; ratio {:.4}",
                f.rate,
                t1.min(t),
                f.samples,
                if cli.thin { "the thin snapshots read" } else { "every step read" },
                p.distance_rate,
                f.rate / p.distance_rate
            ),
            None => println!("decay rate: too few samples in t in [{t0}, {t1}] ({seen}); change --fit-window"),
        }
    } else {
        // Practical rendezvous (Theorem 2): no decay, d stays below a bound.
        match in_window.reduce(f64::max) {
            Some(sup) => println!(
                "sup d on t in [{t0}, {t1}] {sup:.6e}; practical bound 2/sqrt(c_p) {:.6} (no decay predicted)",
                p.practical_bound
            ),
            None => println!("sup d: no samples in t in [{t0}, {t1}] ({seen}); change --fit-window"),
        }
    }
    if cli.thin {
        // Thinning leaves steps out by design: what was read says more than a count of gaps.
        println!("thin snapshots read {}", samples.len());
    } else {
        println!("missed steps {}", conn.missed_steps());
    }
    Ok(ExitCode::SUCCESS)
}

/// `--summary`: the live line and the fit from the server's summaries, one per step, in order.
fn summaries(
    cli: &Cli,
    mut conn: sim_client::Connection,
    spec: &sim_core::ModelSpec,
    (t0, t1): (f64, f64),
) -> Result<ExitCode> {
    // Subscribed before joining (or registering), which publishes the current step again: the
    // first summary then comes even from a server that waits or is paused.
    conn.open_summaries()?;
    if cli.lockstep.lockstep {
        cli.lockstep.join_if_asked(&mut conn)?;
    } else {
        conn.register(cli.id)?;
    }
    let first = conn.next_summary(cli.connect.timeout(&conn)).map_err(lost)?;
    let mut samples: Vec<(f64, f64)> = Vec::new();
    let mut last_print = Instant::now();
    let (mut last, mut missed) = (None::<(u64, u64)>, 0u64);
    let mut s = first;
    let p = Prediction::new(spec, s.energy);
    loop {
        let h = s.header;
        let key = (h.epoch, h.step);
        if last != Some(key) {
            if let Some((epoch, step)) = last {
                if epoch == h.epoch && h.step > step + 1 {
                    missed += h.step - step - 1;
                }
            }
            last = Some(key);
            samples.push((h.t, s.d));
            if cli.lockstep.lockstep {
                conn.send_done(h.step).map_err(lost)?;
            }
            if last_print.elapsed() >= Duration::from_secs_f64(cli.print_every.max(0.01)) {
                last_print = Instant::now();
                let seen = Seen { t: h.t, d: s.d, d_p: s.d_p, drift: s.norm_drift, missed };
                println!("{}", live_line(&samples, (t0, t1), seen, Theory::of(spec, &p)));
            }
            if h.flags & sim_client::sim_protocol::FLAG_FINISHED != 0 || cli.until.is_some_and(|t| h.t >= t) {
                break;
            }
        }
        s = match conn.next_summary(cli.connect.timeout(&conn)) {
            Ok(next) => next,
            // `--exit-at-until`: the server left after the summary of its until step (whose
            // flag ends the loop above, unless it came after the server's exit was seen).
            Err(sim_client::ClientError::Finished { .. }) => break,
            Err(e) => return Err(lost(e).into()),
        };
    }
    conn.leave_at_end();
    println!(
        "final step {} t {}: d {:.6e} d_p {:.6e} hash {:016x}",
        s.header.step, s.header.t, s.d, s.d_p, s.header.state_hash
    );
    match Theory::of(spec, &p) {
        Theory::Rate(predicted) => match fit_decay_rate(samples.iter().copied(), t0, t1) {
            Some(f) => println!(
                "decay rate {:.6} fitted on t in [{t0}, {t1}] ({} samples); predicted {predicted:.6}",
                f.rate, f.samples
            ),
            None => println!("decay rate: too few samples in t in [{t0}, {t1}]; change --fit-window"),
        },
        Theory::Bound(bound) => {
            match samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, d)| *d).reduce(f64::max) {
                Some(sup) => println!(
                    "sup d on t in [{t0}, {t1}] {sup:.6e}; practical bound 2/sqrt(c_p) {bound:.6} (no decay predicted)"
                ),
                None => println!("sup d: no samples in t in [{t0}, {t1}]; change --fit-window"),
            }
        }
    }
    println!("missed steps {missed}");
    Ok(ExitCode::SUCCESS)
}

/// What the live line shows of the newest step (`drift`: the largest `||q| − 1|`, agents and
/// target).
struct Seen {
    t: f64,
    d: f64,
    d_p: f64,
    drift: f64,
    missed: u64,
}

/// What the theory predicts of d, for the live line: a decay rate (complete rendezvous,
/// Theorem 1) or a bound and no decay (practical rendezvous, Theorem 2).
#[derive(Debug, Clone, Copy)]
enum Theory {
    /// μ/2.
    Rate(f64),
    /// 2/sqrt(c_p).
    Bound(f64),
}

impl Theory {
    fn of(spec: &sim_core::ModelSpec, p: &Prediction) -> Self {
        match spec.law {
            sim_core::ControlLaw::None => Theory::Bound(p.practical_bound),
            _ => Theory::Rate(p.distance_rate),
        }
    }
}

/// The live line, from snapshots or summaries alike: the step's figures and, on the window so
/// far (up to `t`), the decay rate fitted beside the predicted one, or sup d beside the bound.
fn live_line(samples: &[(f64, f64)], (t0, t1): (f64, f64), s: Seen, theory: Theory) -> String {
    let figure = |x: Option<f64>| x.map_or("   -   ".to_string(), |x| format!("{x:.5}"));
    let versus = match theory {
        Theory::Rate(predicted) => {
            let rate = fit_decay_rate(samples.iter().copied(), t0, s.t.min(t1)).map(|f| f.rate);
            format!("rate {}  predicted {predicted:.5}", figure(rate))
        }
        Theory::Bound(bound) => {
            let sup = samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, d)| *d).reduce(f64::max);
            format!("sup d {}  bound {bound:.5}", figure(sup))
        }
    };
    format!("t {:9.3}  d {:.4e}  d_p {:.4e}  {versus}  drift {:.2e}  missed {}", s.t, s.d, s.d_p, s.drift, s.missed)
}

fn main() -> ExitCode {
    sim_tools::exit_with("sim-monitor", run())
}
