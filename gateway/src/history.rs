//! The newest snapshot for clients that connect on a clients' host while no new one comes.
//!
//! iceoryx2 hands a publisher's history (the newest snapshot, history 1) to a new subscriber
//! only when that publisher next sends or updates its connections. On the server's host the
//! server does so while idle; on a clients' host the publisher is the link's, which acts only
//! when a sample arrives. A client connecting there while the server waits (lockstep before its
//! first step, a pause) would wait for a snapshot that never comes. The gateway therefore holds
//! the newest snapshot (one borrowed sample, no copy) and, when a subscriber appears, publishes it
//! once more from a publisher of its own. Readers that had it already see the same (epoch, step)
//! again, which clients skip (PROTOCOL.md, section 6).

use anyhow::Result;
use sim_protocol::iceoryx2::port::publisher::Publisher;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::sample::Sample;
use sim_protocol::iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use sim_protocol::iceoryx2::service::port_factory::PortFactory as _;
use sim_protocol::{AgentState, Instance, Side, SnapshotHeader};
use tracing::warn;

pub(crate) type Snapshots = PortFactory<ipc::Service, [AgentState], SnapshotHeader>;

/// A snapshot as the gateways hold it: a borrowed sample, no copy.
pub(crate) type HeldSnapshot = Sample<ipc::Service, [AgentState], SnapshotHeader>;

/// Which snapshot a header is: (epoch, step).
pub(crate) fn key_of(header: &SnapshotHeader) -> (u64, u64) {
    (header.epoch, header.step)
}

/// The stand-in for the history of the link's publisher on one snapshot service.
pub(crate) struct History {
    newest: Subscriber<ipc::Service, [AgentState], SnapshotHeader>,
    held: Option<HeldSnapshot>,
    /// The key of the last snapshot seen, for [`History::missed`].
    last_seen: Option<(u64, u64)>,
    /// Snapshots that never reached this gateway: gaps in the steps of one epoch.
    missed: u64,
    /// Subscribers of the service at the last look.
    subscribers: usize,
    /// The last replay's publisher; replaced at each replay, so that its own history (an older
    /// snapshot) never reaches a later subscriber.
    replay: Option<Publisher<ipc::Service, [AgentState], SnapshotHeader>>,
}

impl History {
    /// A subscriber of its own on `service` (one of the service's subscribers), with the
    /// deepest queue the service allows (`--snapshot-buffer` of the server), so that a gap it
    /// sees is one of the link's, not only its own slowness.
    pub(crate) fn new(service: &Snapshots) -> Result<Self> {
        let depth = service.static_config().subscriber_max_buffer_size().max(1);
        let newest = service
            .subscriber_builder()
            .buffer_size(depth)
            .create()
            .map_err(|e| anyhow::anyhow!("the gateway's snapshot subscriber: {e:?}"))?;
        Ok(History { newest, held: None, last_seen: None, missed: 0, subscribers: 0, replay: None })
    }

    /// The (epoch, step) of the newest snapshot held.
    pub(crate) fn held_key(&self) -> Option<(u64, u64)> {
        self.held.as_ref().map(|s| key_of(s.user_header()))
    }

    /// Snapshots that never reached this gateway so far (see [`History::tick`]).
    pub(crate) fn missed(&self) -> u64 {
        self.missed
    }

    /// Publishes `handed` (the newest snapshot, handed over by the server's host because this
    /// host said it lacks it) here, if it is newer than the one held: a lockstep participant
    /// waiting for that step gets it. Publishing makes it the held one at the next tick.
    pub(crate) fn take_handover(
        &mut self,
        handed: &HeldSnapshot,
        instance: &Instance,
        link_node: &Node<ipc::Service>,
    ) -> bool {
        let key = key_of(handed.user_header());
        // Another epoch counts as newer: a reset or restore, or a new server, whose epochs start
        // at 0 again. The server's host hands over only a snapshot that has been its newest for
        // 250 ms, so an older epoch does not come after a newer one.
        let newer = match self.held_key() {
            None => true,
            Some((epoch, step)) => epoch != key.0 || step < key.1,
        };
        if !newer {
            return false;
        }
        self.replay = None;
        match publish_again(instance, link_node, handed) {
            Ok(p) => {
                self.replay = Some(p);
                true
            }
            Err(e) => {
                warn!("cannot publish the snapshot handed over: {e:#}");
                false
            }
        }
    }

    /// Keeps the newest snapshot, and publishes it again when a subscriber appeared, from a
    /// port of the link's node: the link relays nothing its own node publishes, so the copy
    /// stays on this host (relayed back, it would reach the server's host as a stale step).
    pub(crate) fn tick(&mut self, service: &Snapshots, instance: &Instance, link_node: &Node<ipc::Service>) {
        // One sample may be borrowed: the held one is let go only when a newer one waits.
        while self.newest.has_samples().unwrap_or(false) {
            self.held = None;
            match self.newest.receive() {
                Ok(sample) => {
                    if let Some(s) = &sample {
                        let key = key_of(s.user_header());
                        if let Some((epoch, step)) = self.last_seen {
                            if epoch == key.0 && key.1 > step + 1 {
                                self.missed += key.1 - step - 1;
                            }
                        }
                        self.last_seen = Some(key);
                    }
                    self.held = sample;
                }
                Err(e) => {
                    warn!("cannot receive a snapshot: {e:?}");
                    break;
                }
            }
        }
        let subscribers = service.dynamic_config().number_of_subscribers();
        let appeared = subscribers > self.subscribers;
        self.subscribers = subscribers;
        if let (true, Some(held)) = (appeared, &self.held) {
            // The service admits the link's publisher and one more: the old replay goes first.
            self.replay = None;
            match publish_again(instance, link_node, held) {
                Ok(p) => self.replay = Some(p),
                Err(e) => warn!("cannot hand the newest snapshot to a new subscriber: {e:#}"),
            }
        }
    }
}

/// Publishes `held` once more from a new publisher, returned so that it outlives its sample's
/// delivery.
fn publish_again(
    instance: &Instance,
    link_node: &Node<ipc::Service>,
    held: &Sample<ipc::Service, [AgentState], SnapshotHeader>,
) -> Result<Publisher<ipc::Service, [AgentState], SnapshotHeader>> {
    let service = sim_protocol::snapshot_service(link_node, instance, Side::Client)
        .map_err(|e| anyhow::anyhow!("snapshot service: {e}"))?;
    let publisher = publisher_for(&service, held)?;
    send_copy(&publisher, held)?;
    Ok(publisher)
}

/// A publisher on `service` whose samples hold `snapshot`'s agents.
pub(crate) fn publisher_for(
    service: &Snapshots,
    snapshot: &HeldSnapshot,
) -> Result<Publisher<ipc::Service, [AgentState], SnapshotHeader>> {
    service
        .publisher_builder()
        .initial_max_slice_len(snapshot.payload().len().max(1))
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow::anyhow!("snapshot publisher: {e:?}"))
}

/// Publishes a copy of `snapshot` (header and agents) from `publisher`.
pub(crate) fn send_copy(
    publisher: &Publisher<ipc::Service, [AgentState], SnapshotHeader>,
    snapshot: &HeldSnapshot,
) -> Result<()> {
    let mut sample =
        publisher.loan_slice_uninit(snapshot.payload().len()).map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    *sample.user_header_mut() = *snapshot.user_header();
    sample.write_from_slice(snapshot.payload()).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(())
}
