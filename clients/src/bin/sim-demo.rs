//! `sim-demo`: the main job in one command. Starts a lockstep server on `paper-complete-exact`, a
//! `sim-drive` and a `sim-monitor` as separate processes, runs to t = 200, prints the measured
//! decay rate against the theory's, writes the figures, and shuts everything down.
#![allow(clippy::print_stdout, reason = "a command-line program prints its results")]

use anyhow::{bail, Context, Result};
use clap::Parser;
use sim_client::sim_protocol::ControlKind;
use sim_client::{ClientError, Connection};
use sim_core::{fit_decay_rate, scenario, Metrics, Prediction, Scenario};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-demo                            t = 0..200, everything into ./demo-out
  sim-demo --until 60 --out /tmp/d    a shorter run elsewhere
  sim-demo --mcap                     also demo-out/run.mcap, to open in Foxglove"#;

/// sim-demo: run the paper's complete-rendezvous experiment as four cooperating processes
///
/// Starts a lockstep `sim-server serve`, a `sim-drive` (the target's controller) and a
/// `sim-monitor` (the recorder) in a prefix of its own, runs to --until, prints the measured
/// decay rate against the theory's, replays the journal and writes the figures to --out.
/// Ctrl-C, at any point, stops every process and removes the run's shared-memory files.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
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
    /// Also record the run for Foxglove: `run.mcap` beside the figures (`sim-monitor --mcap`).
    #[arg(long)]
    mcap: bool,
}

/// A child that is stopped and reaped unless it exited by itself: SIGINT, then SIGTERM, then
/// SIGKILL, each given a bounded time, so that it releases its ports and files first. (The
/// end-to-end tests' `ChildGuard` kills at once instead: a failed test must not wait seconds per
/// child, and the cleanup of a dead process's resources is among what they test.)
struct GracefulChild(Child, &'static str);

/// How long a child is given to end after each of SIGINT and SIGTERM.
const GRACE: Duration = Duration::from_secs(3);

impl GracefulChild {
    /// Whether the child ended within `limit`.
    fn ended_within(&mut self, limit: Duration) -> bool {
        let start = Instant::now();
        loop {
            match self.0.try_wait() {
                Ok(None) if start.elapsed() < limit => std::thread::sleep(Duration::from_millis(10)),
                Ok(None) => return false,
                _ => return true,
            }
        }
    }

    fn stop(&mut self) {
        for signal in [libc::SIGINT, libc::SIGTERM] {
            if matches!(self.0.try_wait(), Ok(Some(_))) {
                return;
            }
            let Ok(pid) = libc::pid_t::try_from(self.0.id()) else { break };
            // SAFETY: `kill` only sends a signal; `pid` is a child not yet reaped (its
            // `try_wait` said running), so the id names no other process.
            unsafe { libc::kill(pid, signal) };
            if self.ended_within(GRACE) {
                return;
            }
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for GracefulChild {
    fn drop(&mut self) {
        self.stop();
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

/// Starts `cmd` as the child `name`, stopped and reaped when it is dropped.
fn start(name: &'static str, cmd: &mut Command) -> Result<GracefulChild> {
    Ok(GracefulChild(cmd.spawn().with_context(|| format!("cannot start {name}"))?, name))
}

/// Starts `name`, its stderr into `log` (its stdout too unless `show` is set).
fn spawn(name: &'static str, args: &[&str], log: &Path, show: bool) -> Result<GracefulChild> {
    let mut cmd = Command::new(sibling(name)?);
    cmd.args(args);
    cmd.stderr(std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?);
    if !show {
        cmd.stdout(Stdio::null());
    }
    start(name, &mut cmd)
}

/// Where a child's messages went, for an error that names it.
fn log_note(log: Option<&Path>) -> String {
    log.map(|l| format!("; its log is {}", l.display())).unwrap_or_default()
}

/// Waits for the child to exit by itself and returns its status; a Ctrl-C (of this process or
/// of the terminal's whole process group, which reaches the child too) is
/// [`ClientError::Terminated`].
fn wait_status(guard: &mut GracefulChild, limit: Duration, log: Option<&Path>) -> Result<ExitStatus> {
    use std::os::unix::process::ExitStatusExt;
    let start = Instant::now();
    loop {
        sim_client::terminated()?;
        if let Some(status) = guard.0.try_wait()? {
            // A child stopped by SIGINT or SIGTERM (exit 128 + n, or the signal itself) was
            // interrupted with this process.
            let signal = status.signal().or(status.code().map(|c| c - 128));
            if let Some(signal) = signal.filter(|s| !status.success() && [libc::SIGINT, libc::SIGTERM].contains(s)) {
                return Err(ClientError::Terminated(signal).into());
            }
            return Ok(status);
        }
        if start.elapsed() > limit {
            bail!("{} did not finish within {limit:?}{}", guard.1, log_note(log));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// [`wait_status`] for a child that must succeed.
fn wait(guard: &mut GracefulChild, limit: Duration, log: Option<&Path>) -> Result<()> {
    let status = wait_status(guard, limit, log)?;
    if !status.success() {
        bail!("{} failed ({status}){}", guard.1, log_note(log));
    }
    Ok(())
}

/// Whether `err` is a Ctrl-C (or SIGTERM) that stopped the demo.
fn interrupted(err: &anyhow::Error) -> bool {
    matches!(err.downcast_ref::<ClientError>(), Some(ClientError::Terminated(_)))
}

fn run(cli: &Cli, prefix: &str) -> Result<ExitCode> {
    std::fs::create_dir_all(&cli.out).with_context(|| format!("--out: cannot create {}", cli.out.display()))?;
    let text = match scenario::builtin(&cli.scenario) {
        Some(t) => t.to_string(),
        None => std::fs::read_to_string(&cli.scenario).with_context(|| format!("--scenario {}", cli.scenario))?,
    };
    let sc = Scenario::parse(&text, &[format!("until={:?}", cli.until)], None)?;
    let prediction = Prediction::new(sc.model().spec(), Metrics::of(sc.model().spec(), sc.initial()).energy);
    let [t0, t1] = sc.fit_window();
    if cli.until <= t0 {
        bail!(
            "--until {}: the run would end before {}'s fit window t in [{t0}, {t1}], with no decay to measure; use an --until above {t0}",
            cli.until,
            sc.name()
        );
    }

    let path = |name: &str| cli.out.join(name).to_string_lossy().into_owned();
    let (journal, metrics, states) = (path("journal.txt"), path("metrics.csv"), path("states.csv"));
    let until = format!("{}", cli.until);
    let window = format!("{t0},{t1}");
    let (ahead, snapshot_buffer) = (cli.ahead.to_string(), cli.snapshot_buffer.to_string());
    let record: &[&str] = if cli.snapshot_buffer > 1 { &["--record"] } else { &[] };
    let mcap_path = path("run.mcap");
    let mcap: &[&str] = if cli.mcap { &["--mcap", &mcap_path] } else { &[] };
    let common = ["--instance", "demo", "--prefix", prefix];
    println!("sim-demo: {} with a lockstep server, sim-drive and sim-monitor (prefix {prefix})", sc.name());

    let server_args = [
        &["serve", "--scenario", &cli.scenario, "--until", &until, "--pace", "lockstep"][..],
        &["--min-participants", "2", "--target-control", "external", "--journal", &journal],
        &["--snapshot-buffer", &snapshot_buffer],
        &common,
    ]
    .concat();
    let logs = ["server", "monitor", "drive"].map(|name| cli.out.join(format!("{name}.log")));
    let mut server = spawn("sim-server", &server_args, &logs[0], false)?;
    let mut monitor = spawn(
        "sim-monitor",
        &[
            &common[..],
            &["--lockstep", "--metrics", &metrics, "--states", &states, "--fit-window", &window, "--print-every", "2"],
            record,
            mcap,
        ]
        .concat(),
        &logs[1],
        true,
    )?;
    // Fewer wake-ups per step: the controller sends its open-loop law 32 steps ahead, and the
    // recorder reads every step from its own queue (--snapshot-buffer) and is ready as far
    // ahead as that queue reaches, so the server takes dozens of steps per wake-up of either.
    let drive_args = [&common[..], &["--lockstep", "--ahead", &ahead]].concat();
    let mut drive = spawn("sim-drive", &drive_args, &logs[2], false)?;
    let limit = Duration::from_secs(600);

    wait(&mut drive, limit, Some(&logs[2]))?;
    wait(&mut monitor, limit, Some(&logs[1]))?;
    let mut ctl = Connection::connect("demo", Some(prefix), 0, Duration::from_secs(5))?;
    ctl.simple(ControlKind::Shutdown, 0)?;
    drop(ctl);
    wait(&mut server, Duration::from_secs(30), Some(&logs[0]))?;

    // The replay and the figures are children as the run's processes are: a Ctrl-C meanwhile
    // stops them (their guards) and ends the demo as it would mid-run.
    sim_client::terminated()?;
    let replay_log = cli.out.join("replay.log");
    let log = std::fs::File::create(&replay_log).with_context(|| format!("cannot create {}", replay_log.display()))?;
    let mut replay = start(
        "sim-server replay",
        Command::new(sibling("sim-server")?)
            .args(["replay", "--journal", &journal, "--verify"])
            .stdout(log.try_clone()?)
            .stderr(log),
    )?;
    // A replay that differs exits 1: its verdict is printed below, as an identical one is.
    wait_status(&mut replay, limit, Some(&replay_log))?;
    drop(replay);
    let replay_text = std::fs::read_to_string(&replay_log)?.trim().to_string();

    let rows = std::fs::read_to_string(&metrics)?;
    let samples = rows.lines().skip(1).filter_map(|l| {
        let mut f = l.split(',').skip(1);
        Some((f.next()?.parse::<f64>().ok()?, f.next()?.parse::<f64>().ok()?))
    });
    let fit = fit_decay_rate(samples, t0, t1).context("too few samples in the fit window")?;
    println!();
    // sim-monitor's own fit above read every step; this one reads the rows of metrics.csv (one
    // per 0.1 of t), as anyone who refits the recording will: the two differ in the fifth digit.
    println!(
        "measured decay rate of d  {:.6} (least squares of log d on t in [{t0}, {}], the {} rows of metrics.csv)",
        fit.rate,
        t1.min(cli.until),
        fit.samples
    );
    println!(
        "theory's prediction μ/2   {:.6} (ratio {:.4})",
        prediction.distance_rate,
        fit.rate / prediction.distance_rate
    );
    println!("journal replay            {replay_text}");

    let plot = sibling("sim-plot")?;
    let predicted = format!("{}", prediction.distance_rate);
    // The sphere's panels: sim-plot's default times that the run reached, and its end.
    let mut panels: Vec<f64> =
        [0.0, 5.0, 25.0, 40.0, 55.0, 70.0, 100.0].into_iter().filter(|t| *t < cli.until).collect();
    panels.push(cli.until);
    let times = panels.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    let spec = sc.model().spec();
    let title = format!(
        "{}: N = {}, σ = {}, c_q = {}, c_p = {}, law {}",
        sc.name(),
        spec.n,
        spec.sigma,
        spec.c_q,
        spec.c_p,
        spec.law.name()
    );
    for (figure, args) in [
        (
            "decay",
            vec![
                "decay",
                "--metrics",
                &metrics,
                "--window",
                &window,
                "--predicted",
                &predicted,
                "--title",
                &title,
                "--out",
                &path("decay"),
            ],
        ),
        ("sphere", vec!["sphere", "--states", &states, "--times", &times, "--out", &path("sphere")]),
    ] {
        sim_client::terminated()?;
        // The guard stops and reaps sim-plot at the end of this block, whatever the end.
        let drawn = start("sim-plot", Command::new(&plot).args(&args).stdout(Stdio::null()))
            .and_then(|mut child| wait(&mut child, limit, None));
        if let Err(err) = drawn {
            if interrupted(&err) {
                // A figure cut short is no figure: none is left half written.
                for ext in ["png", "svg"] {
                    let _ = std::fs::remove_file(cli.out.join(format!("{figure}.{ext}")));
                }
                return Err(err);
            }
            return Err(err.context(format!("drawing {figure}.png and {figure}.svg")));
        }
    }
    println!("figures                   {0}/decay.png, {0}/sphere.png (and .svg)", cli.out.display());
    if cli.mcap {
        println!("for Foxglove              {mcap_path} (layout: clients/foxglove-layout.json)");
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Ctrl-C, SIGTERM or a closed terminal: stop the children, remove this run's files.
    sim_client::sim_protocol::signals::install(true);
    // A prefix of this process alone: its files are removed at the end, whatever the end.
    let prefix = format!("demo_{}_", std::process::id());
    // The children are stopped and reaped when `run` returns (their guards drop).
    let result = run(&cli, &prefix);
    sim_client::remove_prefix_files(&prefix);
    if let Some(ClientError::Terminated(signal)) = result.as_ref().err().and_then(|e| e.downcast_ref()) {
        eprintln!("sim-demo: interrupted");
        return ExitCode::from(128 + *signal as u8);
    }
    sim_tools::exit_with("sim-demo", result)
}
