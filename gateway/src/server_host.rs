//! The gateway on the server's host: a `control` client of the real server that carries out
//! the requests arriving on `control-relay/requests` and publishes each answer, under the
//! request's tag, on `control-relay/responses`.

use crate::handover::Keeper;
use crate::relay::{self, ServerRelay};
use crate::role::{Busy, Timing};
use anyhow::Result;
use sim_protocol::iceoryx2::pending_response::PendingResponse;
use sim_protocol::iceoryx2::port::client::Client;
use sim_protocol::iceoryx2::port::notifier::Notifier;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::{ControlRequest, ControlResponse, Instance, RelayTag, Side, TargetCommand};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// How often the gateway looks whether the server's node is alive.
const LIVENESS_CHECK: Duration = Duration::from_millis(250);
/// Requests one control client may have open at once (iceoryx2's default).
const MAX_IN_FLIGHT: usize = 4;

/// The ports to the real server, while it lives.
struct LocalServer {
    control: Client<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    /// Wakes a waiting server after a request, and after commands from the other host arrived
    /// (the link does not carry `wake`: this is the server's only wake-up for them).
    wake: Notifier<ipc::Service>,
    /// Sees the commands the link ingests (and local ones, which wake the server themselves).
    commands: Subscriber<ipc::Service, TargetCommand, ()>,
}

/// A request sent to the server and not answered yet.
struct InFlight {
    tag: RelayTag,
    request: ControlRequest,
    pending: PendingResponse<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    since: Instant,
}

/// The server role's state.
pub(crate) struct ServerHost {
    relay: ServerRelay,
    local: Option<LocalServer>,
    last_check: Option<Instant>,
    /// Requests that arrived while [`MAX_IN_FLIGHT`] were open.
    queue: VecDeque<(RelayTag, ControlRequest, Instant)>,
    in_flight: Vec<InFlight>,
    timing: Timing,
    /// The newest snapshot, for clients' hosts that missed it.
    keeper: Keeper,
    /// Liveness checks in a row that did not see the server's node.
    unseen: u32,
}

impl ServerHost {
    /// Opens the relay topics; the server's own ports are opened once its node is alive.
    pub(crate) fn new(instance: &Instance, node: &Node<ipc::Service>, timing: Timing) -> Result<Self> {
        Ok(ServerHost {
            relay: relay::server_relay(node, instance)?,
            local: None,
            last_check: None,
            queue: VecDeque::new(),
            in_flight: Vec::new(),
            timing,
            keeper: Keeper::new(instance, node)?,
            unseen: 0,
        })
    }

    /// One turn: follow the server's liveness, take the relayed requests, collect answers.
    pub(crate) fn tick(
        &mut self,
        instance: &Instance,
        node: &Node<ipc::Service>,
        link_node: &Node<ipc::Service>,
        now: Instant,
    ) -> Busy {
        let mut busy = Busy::default();
        if self.last_check.is_none_or(|t| now - t >= LIVENESS_CHECK) {
            self.last_check = Some(now);
            self.follow_server(instance, node, link_node);
        }
        self.keeper.tick(now);
        loop {
            match self.relay.receive() {
                Ok(Some((tag, request))) => {
                    busy.sent |= self.keeper.consider(&tag, now);
                    self.queue.push_back((tag, request, now));
                }
                Ok(None) => break,
                Err(e) => {
                    warn!("{e:#}");
                    break;
                }
            }
        }
        self.after_ingest();
        busy.sent |= self.dispatch(instance);
        busy.sent |= self.collect(now);
        busy.waiting = !self.in_flight.is_empty();
        busy
    }

    /// Wakes the server when commands arrived: a command from the other host may come after
    /// the relayed `wake` notification that was meant for it, which then woke the server early.
    pub(crate) fn after_ingest(&self) {
        let Some(local) = &self.local else { return };
        let mut arrived = false;
        while let Ok(Some(_)) = local.commands.receive() {
            arrived = true;
        }
        if arrived {
            let _ = local.wake.notify();
        }
    }

    /// Opens the server's ports when its node appears, drops them when it goes (the next server
    /// creates new services).
    fn follow_server(&mut self, instance: &Instance, node: &Node<ipc::Service>, link_node: &Node<ipc::Service>) {
        // Gone only when missing from two listings in a row: a lone miss of a live server was
        // seen once in the tests on a loaded machine (requests refused as if it had died).
        let seen = instance.local_server_alive();
        self.unseen = if seen { 0 } else { self.unseen.saturating_add(1) };
        let alive = seen || (self.local.is_some() && self.unseen < 2);
        self.keeper.follow(instance, node, alive);
        match (&self.local, alive) {
            (None, true) => match open_local(instance, node, link_node) {
                Ok(local) => {
                    info!("the server of instance `{}` is up", instance.name);
                    self.local = Some(local);
                }
                // Its services may still be in creation: the next check tries again.
                Err(e) => tracing::debug!("server ports not ready: {e:#}"),
            },
            (Some(_), false) => {
                warn!("the server of instance `{}` is gone", instance.name);
                self.local = None;
                for f in std::mem::take(&mut self.in_flight) {
                    self.answer(f.tag, relay::refusal(&gone(instance)));
                }
            }
            _ => {}
        }
    }

    /// Sends queued requests to the server while fewer than [`MAX_IN_FLIGHT`] are open;
    /// without a server, refuses them at once.
    fn dispatch(&mut self, instance: &Instance) -> bool {
        let mut sent = false;
        while let Some(&(tag, request, arrived)) = self.queue.front() {
            let Some(local) = &self.local else {
                self.queue.pop_front();
                self.answer(tag, relay::refusal(&gone(instance)));
                sent = true;
                continue;
            };
            if self.in_flight.len() >= MAX_IN_FLIGHT {
                break;
            }
            self.queue.pop_front();
            match local.control.send_copy(request) {
                Ok(pending) => {
                    let _ = local.wake.notify();
                    self.in_flight.push(InFlight { tag, request, pending, since: arrived });
                }
                Err(e) => {
                    self.answer(tag, relay::refusal(&format!("sim-gateway on the server's host: cannot send: {e:?}")));
                    sent = true;
                }
            }
        }
        sent
    }

    /// Publishes the answers that came; re-sends a request that reached no server (one still
    /// creating its ports) and refuses one past the timeout.
    fn collect(&mut self, now: Instant) -> bool {
        let mut sent = false;
        let mut i = 0;
        while i < self.in_flight.len() {
            let f = &mut self.in_flight[i];
            match f.pending.receive() {
                Ok(Some(resp)) => {
                    let (tag, resp) = (f.tag, *resp.payload());
                    self.in_flight.swap_remove(i);
                    self.answer(tag, resp);
                    sent = true;
                    continue;
                }
                Ok(None) => {}
                Err(e) => warn!("cannot receive a control response: {e:?}"),
            }
            if now - f.since > self.timing.request_timeout {
                let tag = f.tag;
                self.in_flight.swap_remove(i);
                let ms = self.timing.request_timeout.as_millis();
                self.answer(
                    tag,
                    relay::refusal(&format!(
                        "the server did not answer within {ms} ms (sim-gateway on the server's host)"
                    )),
                );
                sent = true;
                continue;
            }
            if f.pending.number_of_server_connections() == 0 {
                if let Some(local) = &self.local {
                    if let Ok(pending) = local.control.send_copy(f.request) {
                        let _ = local.wake.notify();
                        f.pending = pending;
                    }
                }
            }
            i += 1;
        }
        sent
    }

    fn answer(&self, tag: RelayTag, resp: ControlResponse) {
        if let Err(e) = self.relay.send(tag, resp) {
            warn!("cannot relay a control response: {e:#}");
        }
    }
}

fn gone(instance: &Instance) -> String {
    format!("no sim-server serves instance `{}` on the server's host (sim-gateway there)", instance.name)
}

fn open_local(instance: &Instance, node: &Node<ipc::Service>, link_node: &Node<ipc::Service>) -> Result<LocalServer> {
    let control = sim_protocol::control_service(node, instance, Side::Client)
        .map_err(|e| anyhow::anyhow!("control service: {e}"))?
        .client_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("control client: {e:?}"))?;
    let wake = sim_protocol::event_service(link_node, instance, "wake", Side::Client)
        .map_err(|e| anyhow::anyhow!("wake service: {e}"))?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("wake notifier: {e:?}"))?;
    let commands = sim_protocol::command_service(node, instance, Side::Client)
        .map_err(|e| anyhow::anyhow!("command service: {e}"))?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("command subscriber: {e:?}"))?;
    Ok(LocalServer { control, wake, commands })
}
