//! # sim_tools: what the client programs share
//!
//! The command-line flags every client binary takes ([`ConnectArgs`], [`LockstepArgs`],
//! [`seconds`]), the end of every `main` ([`exit_with`]) and the Foxglove views ([`viewer`]).
//! The library a program of your own links is `sim_client` (the `sim-client` crate), which
//! depends on none of these programs' crates (clap, anyhow, plotters, hdrhistogram, foxglove).

pub mod viewer;

use sim_client::sim_protocol::{self, WaitStrategy};
use sim_client::{ClientError, Connection, TimeoutPolicy};
use std::time::Duration;

/// The end of every client binary's `main`: the exit code of `result`, or the error printed
/// with its causes (`{:#}`) after the program's name, and exit code 2.
pub fn exit_with(program: &str, result: anyhow::Result<std::process::ExitCode>) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        // `sim-ctl status | head -1`: the reader has what it wanted, end quietly.
        Err(err) if sim_protocol::stdout::closed_by_reader(err.as_ref()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            // A termination request is a clean stop (the ports are released by now): say so and
            // exit as shells report a signal, 128 + its number.
            if let Some(ClientError::Terminated(signal)) = err.chain().find_map(|e| e.downcast_ref::<ClientError>()) {
                eprintln!("{program}: {err:#}");
                return std::process::ExitCode::from(128 + *signal as u8);
            }
            eprintln!("{program}: error: {err:#}");
            std::process::ExitCode::from(2)
        }
    }
}

/// The flags every client binary takes to find its server.
#[derive(Debug, Clone, clap::Args)]
pub struct ConnectArgs {
    /// The server's instance.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// The server's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds to wait for the server at start.
    #[arg(long, default_value = "10", value_name = "SECONDS", value_parser = seconds)]
    pub connect_timeout: f64,
    /// Seconds to wait for each snapshot once connected: a dead or stalled server is reported
    /// after this long. Default 5, or 15 when the server is reached through this host's
    /// `sim-gateway` (to ride through a link outage or a gateway restart).
    #[arg(long, value_name = "SECONDS", value_parser = seconds)]
    pub timeout: Option<f64>,
    /// How to wait for snapshots: block (no CPU while waiting), spin (a core busy, a snapshot
    /// seen within a µs) or hybrid[:US] (spin that long, then block).
    // `[:US]` is help text for clap (an optional part), not a rustdoc link.
    #[allow(rustdoc::broken_intra_doc_links)]
    #[arg(long, default_value = "block", value_parser = WaitStrategy::parse)]
    pub wait: WaitStrategy,
}

/// The snapshot timeout and the lockstep deadline when not given, on one host and across a
/// gateway (README, "Across hosts"): across, they cover an outage or a gateway restart of some
/// seconds, which the server's host hands the missed snapshot over after.
pub const DEFAULT_TIMEOUT_S: (f64, f64) = (5.0, 15.0);
/// See [`DEFAULT_TIMEOUT_S`].
pub const DEFAULT_DEADLINE_MS: (u64, u64) = (2000, 10_000);

/// The default of a pair ([`DEFAULT_TIMEOUT_S`], [`DEFAULT_DEADLINE_MS`]) for `conn`.
fn by_link<T: Copy>(conn: &Connection, (local, across): (T, T)) -> T {
    if conn.via_gateway() {
        across
    } else {
        local
    }
}

impl ConnectArgs {
    /// The snapshot timeout as a duration: `--timeout`, or the default for how `conn` reached
    /// the server ([`DEFAULT_TIMEOUT_S`]).
    pub fn timeout(&self, conn: &Connection) -> Duration {
        let seconds = self.timeout.unwrap_or_else(|| by_link(conn, DEFAULT_TIMEOUT_S));
        Duration::from_secs_f64(seconds.clamp(0.001, 86_400.0))
    }

    /// Connects as `client_id`, with the program's log on stderr ([`log_to_stderr`]).
    pub fn connect(&self, client_id: u64) -> Result<Connection, ClientError> {
        log_to_stderr();
        let patience = Duration::from_secs_f64(self.connect_timeout.clamp(0.001, 86_400.0));
        let mut conn = Connection::connect(&self.instance, self.prefix.as_deref(), client_id, patience)?;
        conn.set_wait(self.wait);
        Ok(conn)
    }
}

/// Installs the programs' log on stderr (the first call; later ones do nothing): `RUST_LOG`
/// filters it, and without it only the client library's notes at info and above show (a
/// lockstep readiness command sent again, say), none of iceoryx2's, whose log goes through
/// `tracing` too and is cut at warn before that, as the server cuts it.
pub fn log_to_stderr() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("sim_client=info"));
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    if installed.is_ok() {
        sim_protocol::iceoryx2::prelude::set_log_level_from_env_or(sim_protocol::iceoryx2::prelude::LogLevel::Warn);
    }
}

/// A flag in seconds: a finite number ≥ 0 (a NaN or an infinity would panic when made a
/// `Duration`; clap reports this message with the flag's name).
pub fn seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a number of seconds ≥ 0 (for example 2.5)")),
    }
}

/// A lockstep deadline and what the server does when it passes.
#[derive(Debug, Clone, clap::Args)]
pub struct LockstepArgs {
    /// Join the server's lockstep: it waits for this client every step.
    #[arg(long)]
    pub lockstep: bool,
    /// How long the server waits for this client each step. Default 2000, or 10000 when the
    /// server is reached through this host's `sim-gateway`.
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<u64>,
    /// What the server does when the deadline passes: hold, pause, evict or abort.
    #[arg(long, default_value = "evict", value_parser = |s: &str| TimeoutPolicy::from_name(s).ok_or(format!("policy `{s}`: use hold, pause, evict or abort")))]
    pub policy: TimeoutPolicy,
}

impl LockstepArgs {
    /// Joins if `--lockstep` was given.
    pub fn join_if_asked(&self, conn: &mut Connection) -> Result<(), ClientError> {
        if self.lockstep {
            let ms = self.deadline_ms.unwrap_or_else(|| by_link(conn, DEFAULT_DEADLINE_MS));
            conn.join(Duration::from_millis(ms.max(1)), self.policy)?;
        }
        Ok(())
    }
}
