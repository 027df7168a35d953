//! The gateway's one loop, for both roles: it opens the link and the role on this host, then
//! turns until SIGINT or SIGTERM. Each turn carries what is pending on the link, gives the role
//! its turn, lets the link discover services (every [`DISCOVERY`]), and sleeps until the link's
//! wake or the local event fires ([`Waiter`]), for at most `--poll-ms` (less while the role
//! waits for an answer that comes unannounced); with `--wait spin` or `hybrid`, it polls instead
//! while there was activity within the budget, which saves a wake-up on each side of each message.

use crate::client_host::ClientHost;
use crate::link::{self, Stream};
use crate::role::{Role, Timing};
use crate::server_host::ServerHost;
use crate::wake::{Waiter, Woken};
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
    // wake the loop as the link's own wake does.
    let mut waiter = Waiter::new(
        link_wake,
        match role {
            Role::Server => "snapshot",
            Role::Client => "wake",
        },
    );
    info!(instance = %instance.name, ?role, ?stream, "gateway running");

    let (mut last_activity, mut turns) = (Instant::now(), 0u32);
    let mut last_discovery: Option<Instant> = None;
    let mut woken = Woken::default();
    let mut errors = Errors::default();
    loop {
        if let Some(signal) = sim_protocol::signals::termination() {
            info!("stopped by {}", sim_protocol::signals::name(signal));
            return Ok(());
        }
        // What woke the loop leaves first, before the role's turn and the discovery.
        errors.propagate(link.propagate());
        if woken.link {
            // Data from the other host was ingested: wake the local readers again, since the
            // relayed notification may have come before the sample.
            match &host {
                Host::Server(s) => s.after_ingest(),
                Host::Client(c) => c.after_ingest(),
            }
        }
        let now = Instant::now();
        let busy = match &mut host {
            Host::Server(s) => s.tick(instance, &node, link.node(), now),
            Host::Client(c) => c.tick(instance, &node, link.node(), now),
        };
        // What the relay just published leaves at once, not at the next wake-up.
        if busy.sent {
            errors.propagate(link.propagate());
        }
        if last_discovery.is_none_or(|t| t.elapsed() >= DISCOVERY) {
            last_discovery = Some(Instant::now());
            errors.discover(link.discover());
            waiter.follow(instance, &node, Instant::now());
        }
        woken = if strategy.spins_after(last_activity.elapsed()) {
            // Polling: the next look at the link comes at once, without a wake-up's latency.
            sim_protocol::wait::spin_turn(&mut turns);
            waiter.wait(Duration::ZERO)
        } else {
            let wait = if busy.waiting { poll.min(Duration::from_micros(200)) } else { poll };
            waiter.wait(wait)
        }
        .unwrap_or_else(|e| {
            errors.wait(&e);
            Woken::default()
        });
        if woken.any() || busy.sent {
            last_activity = Instant::now();
        }
    }
}

/// The link's and the waiter's failures, logged at their first, second, fourth, … occurrence.
#[derive(Default)]
struct Errors {
    discovery: u64,
    propagation: u64,
    wait: u64,
}

impl Errors {
    fn discover<E: std::fmt::Display>(&mut self, r: Result<(), E>) {
        if let Err(e) = r {
            self.discovery += 1;
            if self.discovery.is_power_of_two() {
                warn!("link discovery failed: {e} ({} times so far)", self.discovery);
            }
        }
    }

    fn propagate<E: std::fmt::Display>(&mut self, r: Result<(), E>) {
        if let Err(e) = r {
            self.propagation += 1;
            if self.propagation.is_power_of_two() {
                warn!("link propagation failed: {e} ({} times so far)", self.propagation);
            }
        }
    }

    fn wait(&mut self, e: &anyhow::Error) {
        self.wait += 1;
        if self.wait.is_power_of_two() {
            warn!("{e:#} ({} times so far)", self.wait);
        }
        // A wait that fails at once must not turn the loop into a busy one.
        std::thread::sleep(Duration::from_millis(1));
    }
}
