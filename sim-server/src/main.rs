//! `sim-server`: headless runs of the paper's scenarios, the simulation service, and journal replay.
#![allow(clippy::print_stdout, reason = "a command-line program prints its results")]

mod journal;
mod loop_times;
mod pace;
mod replay;
mod savefile;
mod serve;

// The headless run and the flags that build a scenario are the library's (sim-mpi runs them too).
use sim_server::{config, headless, memory, output, progress, sweep};

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  sim-server list                                          the built-in scenarios
  sim-server run --scenario paper-complete-exact           integrate to --until, print the fit
  sim-server sweep --scenario large-random --grid c_p=1,2,4 --grid random.seed=0..10 --out sweep.csv
  sim-server serve --scenario paper-complete --pace realtime
  sim-server replay --journal run.journal --verify"#;

/// sim-server: run the paper's scenarios headless, serve one as a live simulation, or replay a journal
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// sim-server run: integrate a scenario headless (no IPC) and print the measured and predicted decay
    #[command(
        after_help = "Examples:\n  sim-server run --scenario paper-complete-exact --metrics m.csv\n  sim-server run --scenario paper-practical --set c_p=8 --until 100"
    )]
    Run(headless::RunArgs),
    /// sim-server sweep: run the cartesian product of --grid lists as independent headless runs in parallel, one CSV row each
    #[command(
        after_help = "Columns: run, each --grid key, theorem (1: complete rendezvous, 2: practical), theorem1_condition,\n\
          predicted_rate (mu/2, theorem 1), fit_rate (d fitted on the fit window; empty without samples there),\n\
          practical_bound (2/sqrt(c_p), theorem 2), theorem2_d, sup_d, final_t, final_d, final_d_p, finite, hash,\n\
          seconds (the only one that differs between two sweeps of the same flags).\n\n\
          Examples:\n  \
          sim-server sweep --scenario paper-complete-exact --grid c_p=0.1,0.2,0.4 --until 100\n  \
          sim-server sweep --scenario large-random --grid c_p=1,2,4 --grid random.seed=0..100 --jobs 4 --out sweep.csv\n  \
          sim-server sweep --scenario paper-practical --grid 'u=[0,0,1],[0,1,0]' --grid c_p=1..=8 --set target_law=constant"
    )]
    Sweep(sweep::SweepArgs),
    /// sim-server serve: publish a scenario's snapshots over iceoryx2, take target commands and control requests
    #[command(
        after_help = "Examples:\n  sim-server serve --scenario paper-complete --pace realtime\n  sim-server serve --pace lockstep --target-control external --journal run.journal\n  sim-server serve --until 200 --exit-at-until      exit once t = 200 is reached"
    )]
    Serve(serve::ServeArgs),
    /// sim-server replay: re-run a journal without a clock and check its state hashes
    #[command(after_help = "Examples:\n  sim-server replay --journal run.journal --verify")]
    Replay(replay::ReplayArgs),
    /// List the built-in scenarios.
    List,
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Run(args) => headless::run(&args)?,
        Command::Sweep(args) => sweep::run(&args)?,
        Command::Serve(args) => return serve::run(&args),
        Command::Replay(args) => return replay::run(&args),
        Command::List => {
            for (name, text) in sim_core::scenario::BUILTIN {
                let description = sim_core::Scenario::parse(text, &[], None)
                    .map(|s| s.description().to_string())
                    .unwrap_or_else(|e| format!("(invalid: {e})"));
                sim_protocol::outln!("{name:30} {description}")?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        // `sim-server run | head -1`: the reader has what it wanted.
        Err(err) if sim_protocol::stdout::closed_by_reader(err.as_ref()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
