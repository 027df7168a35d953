//! `sim-demo`: the main job in one command. Starts a lockstep server on `paper-complete-exact`, a
//! `sim-drive` and a `sim-monitor` as separate processes, runs to t = 200, prints the measured
//! decay rate against the theory's, writes the figures, and shuts everything down.
#![allow(clippy::print_stdout, reason = "a command-line program prints its results")]

use anyhow::{bail, Context, Result};
use clap::Parser;
use sim_client::sim_protocol::ControlKind;
use sim_client::Connection;
use sim_core::{fit_decay_rate, scenario, Metrics, Prediction, Scenario};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

/// Run the paper's complete-rendezvous experiment as four cooperating processes.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// Where the recordings, the journal, the logs and the figures go.
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// The end time.
    #[arg(long, default_value_t = 200.0)]
    until: f64,
    /// The scenario (any built-in name or file; it is run with an external target controller).
    #[arg(long, default_value = "paper-complete-exact")]
    scenario: String,
    /// Steps the controller sends its open-loop law ahead (`sim-drive --ahead`); 0: one input
    /// per step, the controller is waited for every step.
    #[arg(long, default_value_t = 32, value_name = "B")]
    ahead: u64,
    /// Snapshots kept for the recorder (`sim-server --snapshot-buffer`); 1: the recorder takes
    /// part in lockstep step by step and is waited for every step.
    #[arg(long, default_value_t = 256, value_name = "K")]
    snapshot_buffer: u64,
}

/// A child that is killed and reaped unless it exited by itself.
struct Guard(Child, &'static str);

impl Drop for Guard {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find this program's path")?;
    let path = exe.with_file_name(name);
    if !path.exists() {
        bail!("{} is missing; build all binaries (cargo build --release --workspace --bins)", path.display());
    }
    Ok(path)
}

fn spawn(name: &'static str, args: &[&str], log: Option<&Path>) -> Result<Guard> {
    let mut cmd = Command::new(sibling(name)?);
    cmd.args(args);
    if let Some(log) = log {
        cmd.stderr(std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?);
        cmd.stdout(Stdio::null());
    }
    Ok(Guard(cmd.spawn().with_context(|| format!("cannot start {name}"))?, name))
}

fn wait(guard: &mut Guard, limit: Duration) -> Result<()> {
    let start = Instant::now();
    loop {
        if let Some(status) = guard.0.try_wait()? {
            if status.success() {
                return Ok(());
            }
            bail!("{} failed ({status})", guard.1);
        }
        if start.elapsed() > limit {
            bail!("{} did not finish within {limit:?}", guard.1);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    std::fs::create_dir_all(&cli.out).with_context(|| format!("--out: cannot create {}", cli.out.display()))?;
    let text = match scenario::builtin(&cli.scenario) {
        Some(t) => t.to_string(),
        None => std::fs::read_to_string(&cli.scenario).with_context(|| format!("--scenario {}", cli.scenario))?,
    };
    let sc = Scenario::parse(&text, &[format!("until={:?}", cli.until)], None)?;
    let prediction = Prediction::new(sc.model.spec(), Metrics::of(sc.model.spec(), &sc.initial).energy);
    let [t0, t1] = sc.fit_window;

    let prefix = format!("demo_{}_", std::process::id());
    let path = |name: &str| cli.out.join(name).to_string_lossy().into_owned();
    let (journal, metrics, states) = (path("journal.txt"), path("metrics.csv"), path("states.csv"));
    let until = format!("{}", cli.until);
    let window = format!("{t0},{t1}");
    let (ahead, snapshot_buffer) = (cli.ahead.to_string(), cli.snapshot_buffer.to_string());
    let record: &[&str] = if cli.snapshot_buffer > 1 { &["--record"] } else { &[] };
    let common = ["--instance", "demo", "--prefix", &prefix];
    println!("sim-demo: {} with a lockstep server, sim-drive and sim-monitor (prefix {prefix})", sc.file.name);

    let server_args = [
        &["serve", "--scenario", &cli.scenario, "--until", &until, "--pace", "lockstep"][..],
        &["--min-participants", "2", "--target-control", "external", "--journal", &journal],
        &["--snapshot-buffer", &snapshot_buffer],
        &common,
    ]
    .concat();
    let mut server = spawn("sim-server", &server_args, Some(&cli.out.join("server.log")))?;
    let mut monitor = spawn(
        "sim-monitor",
        &[
            &common[..],
            &["--lockstep", "--metrics", &metrics, "--states", &states, "--fit-window", &window, "--print-every", "2"],
            record,
        ]
        .concat(),
        None,
    )?;
    // Fewer wake-ups per step: the controller sends its open-loop law 32 steps ahead, and the
    // recorder reads every step from its own queue (--snapshot-buffer) and is ready as far
    // ahead as that queue reaches, so the server takes dozens of steps per wake-up of either.
    let drive_args = [&common[..], &["--lockstep", "--ahead", &ahead]].concat();
    let mut drive = spawn("sim-drive", &drive_args, Some(&cli.out.join("drive.log")))?;
    let limit = Duration::from_secs(600);

    wait(&mut drive, limit)?;
    wait(&mut monitor, limit)?;
    let mut ctl = Connection::connect("demo", Some(&prefix), 0, Duration::from_secs(5))?;
    ctl.simple(ControlKind::Shutdown, 0)?;
    drop(ctl);
    wait(&mut server, Duration::from_secs(30))?;

    let replay = Command::new(sibling("sim-server")?).args(["replay", "--journal", &journal, "--verify"]).output()?;
    let replay_text = String::from_utf8_lossy(&replay.stdout).trim().to_string();

    let rows = std::fs::read_to_string(&metrics)?;
    let samples = rows.lines().skip(1).filter_map(|l| {
        let mut f = l.split(',').skip(1);
        Some((f.next()?.parse::<f64>().ok()?, f.next()?.parse::<f64>().ok()?))
    });
    let fit = fit_decay_rate(samples, t0, t1).context("too few samples in the fit window")?;
    println!();
    println!("measured decay rate of d  {:.6} (least squares of log d on t in [{t0}, {t1}])", fit.rate);
    println!(
        "theory's prediction μ/2   {:.6} (ratio {:.4})",
        prediction.distance_rate,
        fit.rate / prediction.distance_rate
    );
    println!("journal replay            {replay_text}");

    let plot = sibling("sim-plot")?;
    let predicted = format!("{}", prediction.distance_rate);
    for args in [
        vec!["decay", "--metrics", &metrics, "--window", &window, "--predicted", &predicted, "--out", &path("decay")],
        vec!["sphere", "--states", &states, "--out", &path("sphere")],
    ] {
        let status = Command::new(&plot).args(&args).stdout(Stdio::null()).status()?;
        if !status.success() {
            bail!("sim-plot {} failed", args[0]);
        }
    }
    println!("figures                   {0}/decay.png, {0}/sphere.png (and .svg)", cli.out.display());
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    sim_client::exit_with("sim-demo", run())
}
