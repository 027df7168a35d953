//! `sim-drive`: an external target controller. Reads snapshot k, sends `u_γ(t_k)` for step k.

use anyhow::{bail, Context, Result};
use clap::Parser;
use sim_client::lost;
use sim_client::sim_protocol::{self, outln, AckStatus};
use sim_tools::{ConnectArgs, LockstepArgs};
use std::path::PathBuf;
use std::process::ExitCode;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-drive --lockstep                            the paper's law, the server waits for each input
  sim-drive --law constant --u 0,0,0.5
  sim-drive --law schedule --schedule u.csv       header t,ux,uy,uz"#;

/// sim-drive: drive the target of a `sim-server serve --target-control external`
///
/// Reads snapshot k and sends the target's input u_γ(t_k) for step k, by a law (the paper's
/// periodic one, a constant or a schedule from a CSV), until the server's --until.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(flatten)]
    connect: ConnectArgs,
    #[command(flatten)]
    lockstep: LockstepArgs,
    /// This controller's client id.
    #[arg(long, default_value_t = 1)]
    id: u64,
    /// `paper` (a (cos t, sin t, 1), the scenarios' own law), `constant` or `schedule`.
    #[arg(long, default_value = "paper")]
    law: String,
    /// The amplitude of `paper` (default: the server's scenario's a).
    #[arg(long)]
    a: Option<f64>,
    /// The input of `constant`, as `ux,uy,uz`.
    #[arg(long, value_name = "UX,UY,UZ")]
    u: Option<String>,
    /// The CSV of `schedule`: header `t,ux,uy,uz`, the input held from each row's t on.
    #[arg(long, value_name = "FILE.csv")]
    schedule: Option<PathBuf>,
    /// Stop after this simulated time (default: when the server reaches its --until).
    #[arg(long, value_name = "T")]
    until: Option<f64>,
    /// Send the inputs of the next B steps at once (at most 128): the laws depend on t alone,
    /// so the inputs, and the run's bits, are those of B = 0, but a lockstep server then takes
    /// B + 1 steps per wake-up of this process instead of one.
    #[arg(long, default_value_t = 0, value_name = "B")]
    ahead: u64,
}

/// The largest `--ahead`: half the server's command queue, so a batch is never dropped.
const MAX_AHEAD: u64 = (sim_protocol::COMMAND_QUEUE / 2) as u64;

enum Law {
    /// One of the model's own target laws (periodic or constant): the server's code, so the
    /// same inputs on every CPU (the pure-Rust libm).
    Target(sim_core::TargetLaw),
    Schedule(Vec<(f64, [f64; 3])>),
}

impl Law {
    fn at(&self, t: f64) -> [f64; 3] {
        match self {
            Law::Target(law) => law.input(t, &sim_core::Vec3::zeros()).into(),
            Law::Schedule(rows) => {
                let i = rows.partition_point(|(t0, _)| *t0 <= t);
                rows[i.saturating_sub(1)].1
            }
        }
    }
}

fn triple(s: &str, what: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what}: `{s}` is not three numbers"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|x| x.is_finite()) => Ok([*x, *y, *z]),
        _ => bail!("{what}: `{s}` must be three finite numbers ux,uy,uz"),
    }
}

fn read_schedule(path: &PathBuf) -> Result<Vec<(f64, [f64; 3])>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--schedule: cannot read {}", path.display()))?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == "t,ux,uy,uz" => {}
        _ => bail!("--schedule {}: the header must be `t,ux,uy,uz`", path.display()),
    }
    let mut rows: Vec<(f64, [f64; 3])> = Vec::new();
    for (i, line) in lines.filter(|(_, l)| !l.trim().is_empty()) {
        let (t, u) = line.split_once(',').with_context(|| format!("--schedule line {}: expected t,ux,uy,uz", i + 1))?;
        let t: f64 = t.trim().parse().with_context(|| format!("--schedule line {}: `{t}` is not a time", i + 1))?;
        if rows.last().is_some_and(|(t0, _)| t <= *t0) || !t.is_finite() {
            bail!("--schedule line {}: times must be finite and increasing", i + 1);
        }
        rows.push((t, triple(u, &format!("--schedule line {}", i + 1))?));
    }
    if rows.is_empty() {
        bail!("--schedule {}: no rows", path.display());
    }
    Ok(rows)
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    // Ctrl-C, SIGTERM or a closed terminal end it cleanly; Ctrl-Z and `fg` only pause it.
    sim_client::sim_protocol::signals::install(true);
    let mut conn = cli.connect.connect(cli.id)?;
    let law = match cli.law.as_str() {
        "paper" => Law::Target(sim_core::TargetLaw::Periodic { a: cli.a.unwrap_or(conn.info().target_a) }),
        "constant" => {
            let u = triple(cli.u.as_deref().context("--law constant needs --u ux,uy,uz")?, "--u")?;
            Law::Target(sim_core::TargetLaw::Constant(u.into()))
        }
        "schedule" => {
            Law::Schedule(read_schedule(cli.schedule.as_ref().context("--law schedule needs --schedule FILE")?)?)
        }
        other => bail!("--law `{other}`: use paper, constant or schedule"),
    };
    if !conn.external_target() {
        bail!("the server drives the target itself; start it with --target-control external");
    }
    cli.lockstep.join_if_asked(&mut conn)?;
    let (mut sent, mut refused) = (0u64, 0u64);
    let mut last_refusal: Option<AckStatus> = None;
    if cli.ahead > MAX_AHEAD {
        bail!("--ahead {}: at most {MAX_AHEAD} (the server's command queue holds {})", cli.ahead, 2 * MAX_AHEAD);
    }
    let info = *conn.info();
    let mut epoch = None;
    // The last step an input was sent for (in this epoch).
    let mut sent_through: Option<u64> = None;
    loop {
        let (h, finished) = match conn.next_snapshot(cli.connect.timeout(&conn)) {
            Ok(snap) => (snap.header, snap.finished()),
            // `--exit-at-until`: the server left after the last step this controller read.
            Err(sim_client::ClientError::Finished { .. }) => break,
            Err(e) => return Err(lost(e).into()),
        };
        if epoch.is_some_and(|e| e != h.epoch) {
            outln!("sim-drive: the server was reset or restored; driving on from step {} (epoch {})", h.step, h.epoch)?;
            sent_through = None;
        }
        epoch = Some(h.epoch);
        if finished || cli.until.is_some_and(|t| h.t >= t) {
            break;
        }
        // t of a step exactly as the server computes it, so every input is that of B = 0.
        let from = sent_through.map_or(h.step, |s| (s + 1).max(h.step));
        for step in from..=h.step + cli.ahead {
            conn.send_input(step, law.at(info.time_of(step))).map_err(lost)?;
            sent += 1;
        }
        sent_through = Some(h.step + cli.ahead);
        for ack in conn.acks().map_err(lost)? {
            if ack.status == AckStatus::UnknownClient {
                bail!(
                    "the server no longer knows client {}: it was restarted after this client registered; start sim-drive again",
                    conn.client_id()
                );
            }
            if ack.status != AckStatus::Applied {
                refused += 1;
                last_refusal = Some(ack.status);
            }
        }
    }
    conn.leave_at_end();
    outln!("sim-drive: sent {sent} inputs, {refused} refused")?;
    if let Some(s) = last_refusal {
        outln!("sim-drive: last refusal: {}", s.reason())?;
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    sim_tools::exit_with("sim-drive", run())
}
