//! The gateway's one loop, for both roles: it opens the link and the role on this host, then
//! turns until SIGINT or SIGTERM. Each turn lets the link discover services (every
//! [`DISCOVERY`]) and carry samples, gives the role its turn, and sleeps on the link's wake-up
//! for at most `--poll-ms` (less while the role waits for an answer that comes unannounced);
//! with `--wait spin` or `hybrid`, it polls instead while there was activity within the budget,
//! which saves a wake-up on each side of each message.

use crate::client_host::ClientHost;
use crate::link::{self, Stream};
use crate::role::{Role, Timing};
use crate::server_host::ServerHost;
use crate::wake;
use anyhow::Result;
use sim_protocol::wait::WaitStrategy;
use sim_protocol::Instance;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// How often the link looks for services that appeared or went, on either side.
const DISCOVERY: Duration = Duration::from_millis(100);

/// The gateway's role on its host, with its state (one value per process: its size does not matter).
#[allow(clippy::large_enum_variant)]
enum Host {
    Server(ServerHost),
    Client(ClientHost),
}

/// Runs the gateway of `instance` in `role` over the Zenoh session `zenoh` until a termination
/// signal; `poll` is the longest sleep between two looks at the link.
pub(crate) fn run(
    instance: &Instance,
    zenoh: zenoh::Config,
    role: Role,
    stream: Stream,
    timing: Timing,
    poll: Duration,
    strategy: WaitStrategy,
) -> Result<()> {
    let far = link::far_side(&zenoh);
    let mut link = link::open(instance, zenoh, stream)?;
    let link_wake = link.listener().map_err(|e| anyhow::anyhow!("cannot listen on the link's wake: {e}"))?;
    let node = instance.node(&instance.gateway_node()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut host = match role {
        Role::Server => Host::Server(ServerHost::new(instance, &node, timing)?),
        Role::Client => Host::Client(ClientHost::new(instance, &node, timing, far, stream)?),
    };
    // Local events (a snapshot on the server's host, a command or request on a clients' host)
    // wake the loop at once instead of at the next poll.
    let local_event = match role {
        Role::Server => "snapshot",
        Role::Client => "wake",
    };
    let _forwarder = wake::forward(instance, local_event, link.node().id());
    info!(instance = %instance.name, ?role, ?stream, "gateway running");

    let (mut last_activity, mut turns) = (Instant::now(), 0u32);
    let mut last_discovery: Option<Instant> = None;
    let mut discovery_errors = 0u64;
    let mut propagate_errors = 0u64;
    loop {
        if let Some(signal) = sim_protocol::signals::termination() {
            info!("stopped by {}", sim_protocol::signals::name(signal));
            return Ok(());
        }
        if last_discovery.is_none_or(|t| t.elapsed() >= DISCOVERY) {
            last_discovery = Some(Instant::now());
            if let Err(e) = link.discover() {
                discovery_errors += 1;
                if discovery_errors.is_power_of_two() {
                    warn!("link discovery failed: {e} ({discovery_errors} times so far)");
                }
            }
        }
        if let Err(e) = link.propagate() {
            propagate_errors += 1;
            if propagate_errors.is_power_of_two() {
                warn!("link propagation failed: {e} ({propagate_errors} times so far)");
            }
        }
        let now = Instant::now();
        let busy = match &mut host {
            Host::Server(s) => s.tick(instance, &node, link.node(), now),
            Host::Client(c) => c.tick(instance, &node, link.node(), now),
        };
        // What the relay just published leaves at once, not at the next wake-up.
        if busy.sent {
            let _ = link.propagate();
        }
        let mut woke = false;
        if strategy.spins_after(last_activity.elapsed()) {
            // Polling: the next look at the link comes at once, without a wake-up's latency.
            if let Err(e) = link_wake.try_wait(|_| woke = true) {
                tracing::debug!("link wake: {e:?}");
            }
            sim_protocol::wait::spin_turn(&mut turns);
        } else {
            let wait = if busy.waiting { poll.min(Duration::from_micros(200)) } else { poll };
            match link_wake.timed_wait(|_| woke = true, wait) {
                Ok(_) => {}
                // An interrupted wait is simply over; the loop looks for a termination request.
                Err(e) => tracing::debug!("link wait: {e:?}"),
            }
        }
        if woke || busy.sent {
            last_activity = Instant::now();
        }
        if woke {
            // The link wakes on data from the other host: after it is ingested, wake the local
            // readers again, since the relayed notification may have come before the sample.
            let _ = link.propagate();
            match &host {
                Host::Server(s) => s.after_ingest(),
                Host::Client(c) => c.after_ingest(),
            }
        }
    }
}
