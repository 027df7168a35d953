//! The server's iceoryx2 ports, and the cleanup of what dead nodes left behind.

use anyhow::Result;
use sim_protocol::iceoryx2::port::listener::Listener;
use sim_protocol::iceoryx2::port::notifier::Notifier;
use sim_protocol::iceoryx2::port::publisher::Publisher;
use sim_protocol::iceoryx2::port::server::Server as RrServer;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::{
    AgentState, CommandAck, ControlRequest, ControlResponse, Instance, Limits, Side, SnapshotHeader, TargetCommand,
};
use tracing::warn;

/// The iceoryx2 ports of a server.
pub(super) struct Ports {
    pub(super) node: Node<ipc::Service>,
    pub(super) snapshots: Publisher<ipc::Service, [AgentState], SnapshotHeader>,
    pub(super) snapshot_event: Notifier<ipc::Service>,
    pub(super) commands: Subscriber<ipc::Service, TargetCommand, ()>,
    pub(super) acks: Publisher<ipc::Service, CommandAck, ()>,
    pub(super) control: RrServer<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    pub(super) wake: Listener<ipc::Service>,
}

fn ipc_err(what: &str) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync>) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("{what}: {e}")
}

impl Ports {
    pub(super) fn open(instance: &Instance, n: usize, limits: Limits) -> Result<Self> {
        let side = Side::Server(limits);
        let node = instance.node(&instance.server_node()).map_err(ipc_err("cannot create the iceoryx2 node"))?;
        let busy = |e: String| {
            anyhow::anyhow!(
                "{e}; is another sim-server serving --instance {} in this --prefix? Stop it or pick another instance",
                instance.name
            )
        };
        let snapshots = sim_protocol::snapshot_service(&node, instance, side)
            .map_err(ipc_err("snapshot service"))?
            .publisher_builder()
            .initial_max_slice_len(n)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| busy(format!("snapshot publisher: {e:?}")))?;
        let snapshot_event = sim_protocol::event_service(&node, instance, "snapshot", side)
            .map_err(ipc_err("snapshot event service"))?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("snapshot notifier: {e:?}"))?;
        let commands = sim_protocol::command_service(&node, instance, side)
            .map_err(ipc_err("command service"))?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("command subscriber: {e:?}"))?;
        let acks = sim_protocol::ack_service(&node, instance, side)
            .map_err(ipc_err("ack service"))?
            .publisher_builder()
            .create()
            .map_err(|e| busy(format!("ack publisher: {e:?}")))?;
        let control = sim_protocol::control_service(&node, instance, side)
            .map_err(ipc_err("control service"))?
            .server_builder()
            .create()
            .map_err(|e| busy(format!("control server: {e:?}")))?;
        let wake = sim_protocol::event_service(&node, instance, "wake", side)
            .map_err(ipc_err("wake event service"))?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("wake listener: {e:?}"))?;
        Ok(Ports { node, snapshots, snapshot_event, commands, acks, control, wake })
    }
}

/// Removes what dead nodes of this prefix left behind (a server killed with SIGKILL, say), so a
/// new server can start in the same prefix at once.
pub(super) fn remove_stale_nodes(config: &Config) -> Result<u64> {
    let mut removed = 0;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                removed += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list the iceoryx2 nodes of the prefix: {e:?}"))?;
    Ok(removed)
}

/// Removes dead client nodes and says so: a client process died.
pub(super) fn cleanup_dead(ports: &Ports) {
    let state = ports.node.try_cleanup_dead_nodes();
    if state.cleanups > 0 {
        warn!("a client process died: removed {} dead node(s)", state.cleanups);
    }
}
