//! `sim-gateway`: carries one spheretrack instance's services to other hosts over iceoryx2's
//! Zenoh link, so that `sim-ctl`, `sim-monitor`, `sim-drive` and the Python package run
//! unchanged on a host without the server.
//!
//! One gateway runs on every host: `--role server` beside the server, `--role client` on each
//! host of clients. Both embed the link ([`link`]), which relays the instance's
//! publish-subscribe and event services as bytes. The link does not relay request-response, so
//! the two roles carry `control` themselves as a request/response pair of publish-subscribe
//! topics ([`relay`]): [`client_host`] serves `control` to the local clients and forwards each
//! request; [`server_host`] asks the real server and publishes the answer back. The client
//! role also stands in for the server's node while the server across the link answers, so
//! clients there find it alive, and find it gone when it stops answering. One loop turns
//! either role ([`main_loop`]); what the two share, their settings and the report of a turn,
//! is [`role`]'s. This file is the command line.
//!
//! PROTOCOL.md, section 3.6, is the contract; README.md, "Across hosts", shows how to run it.

mod client_host;
mod handover;
mod history;
mod link;
mod logging;
mod main_loop;
mod relay;
mod role;
mod server_host;
mod wake;

use anyhow::Result;
use clap::Parser;
use link::Stream;
use role::{Role, Timing};
use sim_protocol::wait::WaitStrategy;
use sim_protocol::Instance;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  on the server's machine, beside `sim-server serve --instance lab`:
    sim-gateway --role server --instance lab --zenoh-config gateway/zenoh-listen.json5 --listen tcp/192.0.2.10:7447
  on each clients' machine (then sim-ctl, sim-monitor, ... --instance lab as usual):
    sim-gateway --role client --instance lab --zenoh-config gateway/zenoh-connect.json5 --connect tcp/192.0.2.10:7447
  both on one machine, each in a prefix of its own (README, "Across hosts"):
    sim-gateway --role server --instance lab --prefix hosta_ --zenoh-config gateway/zenoh-listen.json5 --listen tcp/127.0.0.1:7447"#;

/// sim-gateway: carry one spheretrack instance to other hosts over iceoryx2's Zenoh link
///
/// One gateway per host: `--role server` beside the server, `--role client` on each host of
/// clients, where every client binary, `sim-ctl` and the Python package then work unchanged.
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    /// The server's instance.
    #[arg(long, default_value = "default", value_name = "NAME")]
    instance: String,
    /// The iceoryx2 prefix of this host's processes.
    #[arg(long, value_name = "IOX_PREFIX")]
    prefix: Option<String>,
    /// The Zenoh configuration (JSON5): endpoints to listen on or connect to, scouting. See
    /// `gateway/zenoh-*.json5`.
    #[arg(long, value_name = "FILE.json5")]
    zenoh_config: PathBuf,
    /// Listen on this Zenoh endpoint instead of the config's `listen` endpoints (repeatable),
    /// say `tcp/127.0.0.1:7447`: the shipped configs then need no edit.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Connect to this Zenoh endpoint instead of the config's `connect` endpoints (repeatable):
    /// the other gateway's `--listen`.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// `server` on the server's host, `client` on a host of clients.
    #[arg(long, value_enum)]
    role: Role,
    /// `full` carries every snapshot; `light` (on a clients' host) leaves `snapshot` out, and
    /// readers there use `summary` and `snapshot-thin` (`sim-ctl thin-every K`).
    #[arg(long, value_enum, default_value_t = Stream::Full)]
    stream: Stream,
    /// A control request whose answer does not come back within this is answered by the gateway
    /// with an error (the clients' own timeout is 5 s).
    #[arg(long, default_value_t = 3000, value_name = "MS")]
    request_timeout_ms: u64,
    /// Client role: the server counts as gone when it has not answered for this long.
    #[arg(long, default_value_t = 1500, value_name = "MS")]
    liveness_ms: u64,
    /// The longest the gateway sleeps between two looks at the link when nothing woke it.
    #[arg(long, default_value_t = 10, value_name = "MS")]
    poll_ms: u64,
    /// How the loop waits for the next message: block (sleep until woken: no CPU while idle, a
    /// wake-up of tens of µs per message on each side), spin (poll all the time: a core busy)
    /// or hybrid[:US] (poll that long after the last message, then block). BENCHMARKS.md,
    /// "Across hosts", has what each costs.
    // `[:US]` is help text for clap (an optional part), not a rustdoc link.
    #[allow(rustdoc::broken_intra_doc_links)]
    #[arg(long, default_value = "block", value_parser = WaitStrategy::parse)]
    wait: WaitStrategy,
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    logging::init();
    sim_protocol::signals::install(false);
    let instance = Instance::new(&cli.instance, cli.prefix.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut zenoh = link::zenoh_config(&cli.zenoh_config, &cli.listen, &cli.connect)?;
    link::prioritise_control(&mut zenoh, &instance)?;
    let timing = Timing {
        request_timeout: Duration::from_millis(cli.request_timeout_ms),
        liveness: Duration::from_millis(cli.liveness_ms),
    };
    main_loop::run(&instance, zenoh, cli.role, cli.stream, timing, Duration::from_millis(cli.poll_ms.max(1)), cli.wait)
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("sim-gateway: error: {err:#}");
            ExitCode::from(2)
        }
    }
}
