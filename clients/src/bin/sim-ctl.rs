//! `sim-ctl`: send one control request to a running `sim-server serve` and print the answer.
#![allow(clippy::print_stdout, reason = "a command-line program prints its results")]

use anyhow::Result;
use clap::{Parser, Subcommand};
use sim_client::sim_protocol::{self, ControlKind, ControlResponse};
use sim_client::Connection;
use std::process::ExitCode;
use std::time::Duration;

/// Control a running spheretrack server.
#[derive(Debug, Parser)]
#[command(version, about)]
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
    /// Save the state to a file (a path the server can write).
    Save { path: String },
    /// Restore the state from a file.
    Restore { path: String },
    /// Set the pace: fast, realtime[:F] or lockstep.
    Pace { pace: String },
    /// Shut the server down.
    Shutdown,
}

fn print_status(r: &ControlResponse) {
    let flags = [
        (sim_protocol::FLAG_PAUSED, "paused"),
        (sim_protocol::FLAG_FINISHED, "finished"),
        (sim_protocol::FLAG_EXTERNAL, "external-target"),
    ]
    .iter()
    .filter(|(f, _)| r.flags & f != 0)
    .map(|(_, n)| *n)
    .collect::<Vec<_>>()
    .join(",");
    let pace = match r.pace {
        sim_protocol::PACE_REALTIME => format!("realtime:{}", r.pace_factor),
        sim_protocol::PACE_LOCKSTEP => "lockstep".into(),
        _ => "fast".into(),
    };
    println!(
        "{}\nstep {} t {} hash {:016x} pace {pace} flags [{flags}] participants {} overruns {} epoch {}",
        r.message(),
        r.step,
        r.t,
        r.state_hash,
        r.participants,
        r.overruns,
        r.epoch
    );
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    let timeout = Duration::from_secs_f64(cli.timeout.max(0.0));
    let mut conn = Connection::connect(&cli.instance, cli.prefix.as_deref(), 0, timeout)?;
    let r = match &cli.request {
        Request::Status => conn.simple(ControlKind::Status, 0)?,
        Request::Info => {
            let r = conn.simple(ControlKind::Info, 0)?;
            let p = r.params;
            println!(
                "scenario {} N {} dt {} sigma {} c_q {} c_p {} psi {} k0 {} schema {} protocol {:016x}",
                r.scenario(),
                r.n,
                r.dt,
                p[0],
                p[1],
                p[2],
                p[3],
                p[4],
                r.schema,
                r.protocol_hash
            );
            r
        }
        Request::Pause => conn.simple(ControlKind::Pause, 0)?,
        Request::Resume => conn.simple(ControlKind::Resume, 0)?,
        Request::Step { n } => conn.simple(ControlKind::Step, *n)?,
        Request::RunUntil { step } => conn.simple(ControlKind::RunUntil, *step)?,
        Request::Reset => conn.simple(ControlKind::Reset, 0)?,
        Request::Save { path } => conn.with_text(ControlKind::SaveState, path)?,
        Request::Restore { path } => conn.with_text(ControlKind::RestoreState, path)?,
        Request::Pace { pace } => conn.with_text(ControlKind::SetPace, pace)?,
        Request::Shutdown => conn.simple(ControlKind::Shutdown, 0)?,
    };
    print_status(&r);
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    sim_client::exit_with("sim-ctl", run())
}
