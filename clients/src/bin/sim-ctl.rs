//! `sim-ctl`: send one control request to a running `sim-server serve` and print the answer.

use anyhow::Result;
use clap::{Parser, Subcommand};
use sim_client::sim_protocol::stdout::StdoutError;
use sim_client::sim_protocol::{self, outln, ControlKind, ControlResponse};
use sim_client::{ClientError, Connection};
use std::process::ExitCode;
use std::time::Duration;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-ctl status                      the step, time, pace and clients of the default instance
  sim-ctl --instance demo pause       stop stepping (resume goes on)
  sim-ctl step 100                    run 100 steps, then pause
  sim-ctl save run.save               save the exact state to ./run.save"#;

/// sim-ctl: send one control request to a running `sim-server serve` and print its status
///
/// The request (pause, step, save, …) goes to the server of --instance under --prefix; the
/// answer is the server's status after it. Relative paths of save and restore are made
/// absolute against this shell's working directory before they are sent.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    /// The server's instance.
    #[arg(long, default_value = "default")]
    instance: String,
    /// The server's iceoryx2 prefix.
    #[arg(long)]
    prefix: Option<String>,
    /// How long to look for the server.
    #[arg(long, default_value = "5", value_name = "SECONDS")]
    timeout: f64,
    #[command(subcommand)]
    request: Request,
}

#[derive(Debug, Subcommand)]
enum Request {
    /// Step, time, pace and flags.
    Status,
    /// Scenario, N, dt, parameters, protocol.
    Info,
    /// Stop stepping.
    Pause,
    /// Resume stepping.
    Resume,
    /// Run N steps, then pause.
    Step { n: u64 },
    /// Run until step S, then pause.
    RunUntil { step: u64 },
    /// Back to the scenario's start.
    Reset,
    /// Save the exact state to a file (a relative path is taken from this shell's directory).
    Save { path: String },
    /// Restore the state from a file that save wrote (a relative path as for save).
    Restore { path: String },
    /// Set the pace: fast, realtime[:F] or lockstep.
    // `[:F]` is help text for clap (an optional part), not a rustdoc link.
    #[allow(rustdoc::broken_intra_doc_links)]
    Pace { pace: String },
    /// Shut the server down.
    Shutdown,
    /// Publish the whole snapshot on `snapshot-thin` every K steps (0: stop), for readers
    /// behind a gateway with `--stream light`.
    ThinEvery { k: u64 },
}

fn print_status(r: &ControlResponse) -> Result<(), StdoutError> {
    let st = &r.status;
    let flags = sim_protocol::Flag::ALL
        .iter()
        .filter(|f| st.flags & (**f as u32) != 0)
        .map(|f| f.name())
        .collect::<Vec<_>>()
        .join(",");
    let pace = match sim_protocol::PaceKind::try_from(st.pace) {
        Ok(sim_protocol::PaceKind::Realtime) => format!("realtime:{}", st.pace_factor),
        Ok(p) => p.name().to_string(),
        Err(e) => e.to_string(),
    };
    let run = sim_protocol::RunState::try_from(st.run_state).map_or_else(|e| e.to_string(), |r| r.name().to_string());
    let run = if st.stop_at > 0 { format!("{run} {}", st.stop_at) } else { run };
    let journal = sim_protocol::JournalState::try_from(st.journal).map_or("?", |j| j.name());
    let when_empty = sim_protocol::WhenEmpty::try_from(st.when_empty).map_or("?", |w| w.name());
    outln!(
        "{}\nstep {} t {} hash {:016x} {run} pace {pace} flags [{flags}] clients {} participants {} (waiting for {}, when empty {when_empty}) overruns {} (real-time steps started a period or more late) epoch {} journal {journal} lost commands {}",
        r.message(),
        st.step,
        st.t,
        st.state_hash,
        st.clients,
        st.participants,
        st.waiting_for,
        st.overruns,
        st.epoch,
        st.lost
    )
}

fn print_info(r: &ControlResponse) -> Result<(), StdoutError> {
    let i = &r.info;
    let name = |v: Result<&'static str, sim_protocol::UnknownValue>| v.unwrap_or("?");
    use sim_protocol::{CooperationKind, LawKind, ModelKind, TargetLawKind};
    outln!(
        "scenario {} model {} law {} cooperation {} beta {} target {} a {} u {:?}\n\
         N {} dt {} start step {} until step {} sigma {} c_q {} c_p {} psi {} k0 {} max |u| {}\n\
         max subscribers {} (snapshot memory {}) schema {} protocol {:016x}",
        i.scenario(),
        name(ModelKind::try_from(i.model).map(ModelKind::name)),
        name(LawKind::try_from(i.law).map(LawKind::name)),
        name(CooperationKind::try_from(i.cooperation).map(CooperationKind::name)),
        i.beta,
        name(TargetLawKind::try_from(i.target_law).map(TargetLawKind::name)),
        i.target_a,
        i.target_u,
        i.n,
        i.dt,
        i.start_step,
        i.until_step,
        i.sigma,
        i.c_q,
        i.c_p,
        i.psi,
        i.k0,
        i.max_u,
        i.max_subscribers,
        bytes(i.snapshot_bytes),
        r.schema,
        r.protocol_hash
    )
}

/// A size in the unit that shows it best: bytes, KiB or MiB.
fn bytes(n: u64) -> String {
    match n {
        0..1024 => format!("{n} bytes"),
        1024..0x10_0000 => format!("{:.1} KiB", n as f64 / 1024.0),
        _ => format!("{:.1} MiB", n as f64 / (1u64 << 20) as f64),
    }
}

/// A path as the server must read it: the server runs in its own working directory, so a
/// relative path is made absolute against this process's (the two share the host).
fn absolute(path: &str) -> Result<String, ClientError> {
    let abs = std::path::absolute(path)
        .map_err(|e| ClientError::Invalid(format!("cannot make `{path}` an absolute path: {e}")))?;
    abs.to_str()
        .map(str::to_string)
        .ok_or_else(|| ClientError::Invalid(format!("the path {} is not UTF-8", abs.display())))
}

/// The sim-ctl subcommand that sends the wire request `kind` (PROTOCOL.md names requests by
/// their wire names; a user of sim-ctl typed these).
fn cli_name(kind: ControlKind) -> &'static str {
    match kind {
        ControlKind::SaveState => "save",
        ControlKind::RestoreState => "restore",
        ControlKind::SetPace => "pace",
        kind => kind.name(),
    }
}

/// A refusal in the words of this program: its subcommands' names for the wire requests, and
/// its arguments for the request's fields.
fn in_cli_words(err: ClientError) -> anyhow::Error {
    let ClientError::Refused { request, message } = err else { return err.into() };
    let words = |text: &str| {
        let mut text = text.replace(" in `arg`", "").replace(" in `text`", "");
        for kind in [ControlKind::SaveState, ControlKind::RestoreState, ControlKind::SetPace] {
            text = text.replace(kind.name(), cli_name(kind));
        }
        text
    };
    let request = words(&request);
    let message = words(&message);
    anyhow::anyhow!("the server refused `{request}`: {message}")
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    let timeout = Duration::try_from_secs_f64(cli.timeout.max(0.0))
        .map_err(|_| anyhow::anyhow!("--timeout must be a number of seconds, got {}", cli.timeout))?;
    // Control only: no snapshot slot is taken, so a server whose every slot is in use can still
    // be paused, saved or shut down.
    let mut conn = Connection::connect_control(&cli.instance, cli.prefix.as_deref(), timeout)?;
    let r = request(&mut conn, &cli.request).map_err(in_cli_words)?;
    if matches!(cli.request, Request::Info) {
        print_info(&r)?;
    }
    print_status(&r)?;
    Ok(ExitCode::SUCCESS)
}

/// Sends the request and waits for its answer.
fn request(conn: &mut Connection, request: &Request) -> Result<ControlResponse, ClientError> {
    Ok(match request {
        Request::Status => conn.simple(ControlKind::Status, 0)?,
        Request::Info => conn.simple(ControlKind::Info, 0)?,
        Request::Pause => conn.simple(ControlKind::Pause, 0)?,
        Request::Resume => conn.simple(ControlKind::Resume, 0)?,
        Request::Step { n } => conn.simple(ControlKind::Step, *n)?,
        Request::RunUntil { step } => conn.simple(ControlKind::RunUntil, *step)?,
        Request::Reset => conn.simple(ControlKind::Reset, 0)?,
        Request::Save { path } => conn.with_text(ControlKind::SaveState, &absolute(path)?)?,
        Request::Restore { path } => conn.with_text(ControlKind::RestoreState, &absolute(path)?)?,
        Request::Pace { pace } => conn.with_text(ControlKind::SetPace, pace)?,
        Request::Shutdown => conn.simple(ControlKind::Shutdown, 0)?,
        Request::ThinEvery { k } => conn.simple(ControlKind::ThinEvery, *k)?,
    })
}

fn main() -> ExitCode {
    sim_tools::exit_with("sim-ctl", run())
}
