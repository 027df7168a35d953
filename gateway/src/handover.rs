//! The server's host side of `control-relay/snapshots`: the newest snapshot of the local
//! server, handed over again to a clients' host that says it lacks it.
//!
//! The link relays a snapshot once, as it is published. One published while a clients' host had
//! no gateway (a restart), during a link outage, or dropped on the way (a snapshot of megabytes
//! behind a slow link) never reaches that host, and in lockstep nothing comes after it: the
//! participant there waits for the step, the server for the participant. Every request of a
//! clients' host (its heartbeat among them, every 250 ms) says which snapshot it holds
//! ([`RelayTag::HOLDS`]); when that is not the newest one here, and the newest has been out
//! longer than it takes to cross ([`STALE`]), it is published again on
//! `control-relay/snapshots`, which every clients' host reads and publishes locally if it is
//! newer than what it holds (`History::take_handover`).

use crate::history::{self, HeldSnapshot, Snapshots};
use anyhow::Result;
use sim_protocol::iceoryx2::port::publisher::Publisher;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::{AgentState, Instance, RelayTag, Side, SnapshotHeader};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// How long the newest snapshot must have been out before a clients' host that lacks it counts
/// as having missed it, not as about to receive it (a heartbeat sent before it arrived there).
pub(crate) const STALE: Duration = Duration::from_millis(250);
/// The least time between two hand-overs of the same snapshot (every clients' host gets each).
const AGAIN: Duration = Duration::from_secs(1);

/// The newest snapshot and the hand-overs.
pub(crate) struct Keeper {
    relay: Snapshots,
    /// The publisher on `control-relay/snapshots`, sized for the last snapshot handed over.
    out: Option<Publisher<ipc::Service, [AgentState], SnapshotHeader>>,
    /// The local server's snapshots, while it lives.
    newest: Option<Subscriber<ipc::Service, [AgentState], SnapshotHeader>>,
    held: Option<(HeldSnapshot, Instant)>,
    last_handover: Option<((u64, u64), Instant)>,
    handovers: u64,
    /// The last count of missed snapshots each clients' host reported, by gateway id.
    missed: BTreeMap<u64, u64>,
}

impl Keeper {
    /// Opens `control-relay/snapshots` (the link carries it once a clients' host holds it too).
    pub(crate) fn new(instance: &Instance, node: &Node<ipc::Service>) -> Result<Self> {
        let relay = sim_protocol::relay_snapshot_service(node, instance)
            .map_err(|e| anyhow::anyhow!("control-relay/snapshots: {e}"))?;
        Ok(Keeper {
            relay,
            out: None,
            newest: None,
            held: None,
            last_handover: None,
            handovers: 0,
            missed: BTreeMap::new(),
        })
    }

    /// Follows the local server: a subscriber of its snapshots while it lives (one of the
    /// server's `--max-subscribers`), none after it went.
    pub(crate) fn follow(&mut self, instance: &Instance, node: &Node<ipc::Service>, alive: bool) {
        match (alive, self.newest.is_some()) {
            (true, false) => {
                let subscriber = sim_protocol::snapshot_service(node, instance, Side::Client)
                    .map_err(|e| anyhow::anyhow!("{e}"))
                    .and_then(|s| s.subscriber_builder().buffer_size(1).create().map_err(|e| anyhow::anyhow!("{e:?}")));
                match subscriber {
                    Ok(s) => self.newest = Some(s),
                    Err(e) => tracing::debug!("snapshot subscriber not ready: {e:#}"),
                }
            }
            (false, true) => {
                self.newest = None;
                self.held = None;
            }
            _ => {}
        }
    }

    /// Keeps the newest snapshot (one borrowed sample, let go when a newer one waits).
    pub(crate) fn tick(&mut self, now: Instant) {
        let Some(newest) = &self.newest else { return };
        while newest.has_samples().unwrap_or(false) {
            self.held = None;
            match newest.receive() {
                Ok(sample) => self.held = sample.map(|s| (s, now)),
                Err(e) => {
                    warn!("cannot receive a snapshot: {e:?}");
                    break;
                }
            }
        }
    }

    /// Reads what a clients' host says in a request's tag: the missed snapshots it counts (logged
    /// as they grow), and whether it lacks the newest one, which is then handed over. True if a
    /// snapshot was published.
    pub(crate) fn consider(&mut self, tag: &RelayTag, now: Instant) -> bool {
        let reported = self.missed.entry(tag.gateway).or_insert(0);
        if tag.missed > *reported {
            warn!(
                "the clients' host of gateway {:016x} missed {} snapshots so far ({} since it last said): dropped on the link, or read too slowly there",
                tag.gateway,
                tag.missed,
                tag.missed - *reported
            );
            *reported = tag.missed;
        }
        let Some((held, since)) = &self.held else { return false };
        let key = history::key_of(held.user_header());
        let has_it = tag.flags & RelayTag::HOLDS != 0 && (tag.held_epoch, tag.held_step) == key;
        if tag.flags & RelayTag::FULL == 0 || has_it || now - *since < STALE {
            return false;
        }
        if self.last_handover.is_some_and(|(k, t)| k == key && now - t < AGAIN) {
            return false;
        }
        if let Err(e) = hand_over(&self.relay, &mut self.out, held) {
            warn!("cannot hand over the newest snapshot: {e:#}");
            return false;
        }
        self.last_handover = Some((key, now));
        self.handovers += 1;
        let count = self.handovers;
        let held_text = if tag.flags & RelayTag::HOLDS != 0 {
            format!("step {} of epoch {}", tag.held_step, tag.held_epoch)
        } else {
            "none".to_string()
        };
        info!(
            "handed step {} (epoch {}) over again to the clients' host of gateway {:016x}, which holds {held_text} ({count} hand-overs so far)",
            key.1, key.0, tag.gateway
        );
        true
    }
}

/// Publishes a copy of `held` on `control-relay/snapshots`, from a publisher sized for it.
fn hand_over(
    relay: &Snapshots,
    out: &mut Option<Publisher<ipc::Service, [AgentState], SnapshotHeader>>,
    held: &HeldSnapshot,
) -> Result<()> {
    if out.as_ref().is_none_or(|p| p.initial_max_slice_len() < held.payload().len()) {
        // The service admits one publisher a host: the old one goes first.
        *out = None;
        *out = Some(history::publisher_for(relay, held)?);
    }
    match out {
        Some(publisher) => history::send_copy(publisher, held),
        None => unreachable!("created above"),
    }
}
