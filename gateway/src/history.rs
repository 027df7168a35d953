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

type Snapshots = PortFactory<ipc::Service, [AgentState], SnapshotHeader>;

/// The stand-in for the history of the link's publisher on one snapshot service.
pub(crate) struct History {
    newest: Subscriber<ipc::Service, [AgentState], SnapshotHeader>,
    held: Option<Sample<ipc::Service, [AgentState], SnapshotHeader>>,
    /// Subscribers of the service at the last look.
    subscribers: usize,
    /// The last replay's publisher; replaced at each replay, so that its own history (an older
    /// snapshot) never reaches a later subscriber.
    replay: Option<Publisher<ipc::Service, [AgentState], SnapshotHeader>>,
}

impl History {
    /// A subscriber of its own on `service` (one of the service's subscribers).
    pub(crate) fn new(service: &Snapshots) -> Result<Self> {
        let newest = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| anyhow::anyhow!("the gateway's snapshot subscriber: {e:?}"))?;
        Ok(History { newest, held: None, subscribers: 0, replay: None })
    }

    /// Keeps the newest snapshot, and publishes it again when a subscriber appeared, from a
    /// port of the link's node: the link relays nothing its own node publishes, so the copy
    /// stays on this host (relayed back, it would reach the server's host as a stale step).
    pub(crate) fn tick(&mut self, service: &Snapshots, instance: &Instance, link_node: &Node<ipc::Service>) {
        // One sample may be borrowed: the held one is let go only when a newer one waits.
        while self.newest.has_samples().unwrap_or(false) {
            self.held = None;
            match self.newest.receive() {
                Ok(sample) => self.held = sample,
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
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(held.payload().len().max(1))
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow::anyhow!("replay publisher: {e:?}"))?;
    let mut sample = publisher.loan_slice_uninit(held.payload().len()).map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    *sample.user_header_mut() = *held.user_header();
    sample.write_from_slice(held.payload()).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(publisher)
}
