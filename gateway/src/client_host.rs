//! The gateway on a host of clients: it creates the instance's services there with the
//! server's sizes, serves `control` by forwarding each request over `control-relay/requests`,
//! and holds the node `sim-server-<instance>/via-gateway` while the server across the link
//! answers, so that clients find the server alive exactly when it can answer them.

use crate::history::History;
use crate::link::Stream;
use crate::relay::{self, ClientRelay};
use crate::role::{Busy, Timing};
use anyhow::Result;
use sim_protocol::iceoryx2::active_request::ActiveRequest;
use sim_protocol::iceoryx2::port::notifier::Notifier;
use sim_protocol::iceoryx2::port::server::Server;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::service::port_factory::server::ServerCreateError;
use sim_protocol::iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use sim_protocol::{
    AgentState, CommandAck, ControlKind, ControlRequest, ControlResponse, Instance, Limits, RelayTag, Side,
    SnapshotHeader, Summary, TargetCommand,
};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// How often the gateway asks the server across the link for `info`, its heartbeat.
const PROBE: Duration = Duration::from_millis(250);
/// How long after creating the services the gateway waits before clients may find the server:
/// the link bridges them at its next discovery (every 100 ms) and the other host learns of the
/// bridge a network round trip later. A client that connected sooner would miss what is
/// published meanwhile (the link relays no history).
const SETTLE: Duration = Duration::from_millis(500);

/// The instance's services on this host, created with the server's sizes. The link carries
/// them because another node than its own (this gateway's) holds them.
struct Services {
    snapshot: publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>,
    _thin: publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>,
    _summary: publish_subscribe::PortFactory<ipc::Service, Summary, ()>,
    _commands: publish_subscribe::PortFactory<ipc::Service, TargetCommand, ()>,
    _acks: publish_subscribe::PortFactory<ipc::Service, CommandAck, ()>,
    _wake: event::PortFactory<ipc::Service>,
    _snapshot_events: event::PortFactory<ipc::Service>,
    _control: request_response::PortFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>,
}

/// What the gateway serves once it knows the server's sizes.
struct Served {
    limits: Limits,
    /// When the services were created (see [`SETTLE`]).
    since: Instant,
    /// `control` for this host's clients.
    control: Server<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    /// Wakes this host's readers after a snapshot from the other host was ingested, through
    /// [`wake_readers`]. A port of the link's node, so that it can pass the link's own listener
    /// by.
    snapshot_event: Notifier<ipc::Service>,
    /// The newest snapshot for subscribers that connect while none comes.
    history: History,
    services: Services,
}

/// A local client's request, forwarded and not answered yet.
struct Forwarded {
    id: u64,
    active: ActiveRequest<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    since: Instant,
}

/// How long the far side may stay silent after the start before the gateway says so once (a
/// wrong address or a gateway not started there shows up as silence).
const FIRST_ANSWER: Duration = Duration::from_secs(5);

/// The client role's state.
pub(crate) struct ClientHost {
    gateway: u64,
    /// The gateway of the server's host, as this one names it (see `far_side` in main).
    far: String,
    started: Instant,
    /// When the gateway of the server's host last answered anything (the server's answer, or
    /// its own refusal when the server is not there).
    last_far_answer: Option<Instant>,
    /// Its refusal of the last heartbeat, while it answers but its server does not.
    far_refusal: Option<String>,
    /// Whether the silence since the start was logged.
    told_silent: bool,
    next_id: u64,
    relay: ClientRelay,
    timing: Timing,
    served: Option<Served>,
    /// The node `sim-server-<instance>/via-gateway`, held while the server answers.
    presence: Option<Node<ipc::Service>>,
    /// The heartbeat in flight: its id and when it left.
    probe: Option<(u64, Instant)>,
    last_probe: Option<Instant>,
    /// When the server last answered (any request, carried out or refused by the server).
    last_answer: Option<Instant>,
    /// The server's sizes from its last `info`.
    limits: Option<Limits>,
    forwarded: Vec<Forwarded>,
    /// The last set-up failure, logged once.
    setup_error: Option<String>,
    /// On a full stream, `control-relay/snapshots`: the newest snapshot again, from the
    /// server's host, when this host's requests said it lacks it (`handover`).
    handovers: Option<Subscriber<ipc::Service, [AgentState], SnapshotHeader>>,
}

impl ClientHost {
    /// Opens the relay topics; the instance's services follow once the server answers.
    pub(crate) fn new(
        instance: &Instance,
        node: &Node<ipc::Service>,
        timing: Timing,
        far: String,
        stream: Stream,
    ) -> Result<Self> {
        // A port of this gateway's node, not the link's: the link carries the service here
        // because a node of this host other than its own holds it.
        let handovers = match stream {
            Stream::Full => Some(
                sim_protocol::relay_snapshot_service(node, instance)
                    .map_err(|e| anyhow::anyhow!("control-relay/snapshots: {e}"))?
                    .subscriber_builder()
                    .buffer_size(1)
                    .create()
                    .map_err(|e| anyhow::anyhow!("control-relay/snapshots subscriber: {e:?}"))?,
            ),
            Stream::Light => None,
        };
        Ok(ClientHost {
            handovers,
            gateway: relay::gateway_id(),
            far,
            started: Instant::now(),
            last_far_answer: None,
            far_refusal: None,
            told_silent: false,
            next_id: 1,
            relay: relay::client_relay(node, instance)?,
            timing,
            served: None,
            presence: None,
            probe: None,
            last_probe: None,
            last_answer: None,
            limits: None,
            forwarded: Vec::new(),
            setup_error: None,
        })
    }

    /// One turn: heartbeat, answers from the other host, this host's requests, timeouts.
    pub(crate) fn tick(
        &mut self,
        instance: &Instance,
        node: &Node<ipc::Service>,
        link_node: &Node<ipc::Service>,
        now: Instant,
    ) -> Busy {
        let mut busy = Busy::default();
        self.take_answers(now);
        if self.probe.is_some_and(|(_, sent)| now - sent > self.timing.request_timeout) {
            self.probe = None;
        }
        if self.probe.is_none() && self.last_probe.is_none_or(|t| now - t >= PROBE) {
            self.last_probe = Some(now);
            let id = self.take_id();
            if self.forward(id, ControlRequest::new(ControlKind::Info)) {
                self.probe = Some((id, now));
                busy.sent = true;
            }
        }
        if self.last_far_answer.is_none() && !self.told_silent && now - self.started >= FIRST_ANSWER {
            self.told_silent = true;
            warn!("{}", self.unreachable(instance, now));
        }
        self.follow_server(instance, node, link_node, now);
        busy.sent |= self.take_requests(instance, now);
        self.expire(now);
        if let Some(s) = &mut self.served {
            s.history.tick(&s.services.snapshot, instance, link_node);
        }
        self.take_handover(instance, link_node);
        busy
    }

    /// Publishes here the snapshot the server's host handed over, if it is newer than the one
    /// held (another clients' host may have asked for it).
    fn take_handover(&mut self, instance: &Instance, link_node: &Node<ipc::Service>) {
        let Some(handovers) = &self.handovers else { return };
        let mut newest = None;
        loop {
            match handovers.receive() {
                Ok(Some(sample)) => newest = Some(sample),
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive a snapshot handed over: {e:?}");
                    break;
                }
            }
        }
        if let (Some(sample), Some(served)) = (newest, &mut self.served) {
            if served.history.take_handover(&sample, instance, link_node) {
                wake_readers(&served.snapshot_event);
                info!("published step {} handed over by the server's host", sample.user_header().step);
            }
        }
    }

    /// The tag of this host's request `id`: which gateway asks, and which snapshot it holds
    /// (see `handover`). It asks for missed snapshots only once its services are bridged and
    /// its clients may find the server (a hand-over sooner would reach no one here).
    fn tag(&self, id: u64) -> RelayTag {
        let mut tag = RelayTag { gateway: self.gateway, id, ..RelayTag::default() };
        if let Some(served) = &self.served {
            tag.missed = served.history.missed();
            if let Some((epoch, step)) = served.history.held_key() {
                (tag.held_epoch, tag.held_step) = (epoch, step);
                tag.flags |= RelayTag::HOLDS;
            }
            if self.handovers.is_some() && self.presence.is_some() {
                tag.flags |= RelayTag::FULL;
            }
        }
        tag
    }

    /// Wakes this host's readers again once data from the other host was ingested: the
    /// relayed `snapshot` notification may have come before the snapshot.
    pub(crate) fn after_ingest(&self) {
        if let Some(s) = &self.served {
            wake_readers(&s.snapshot_event);
        }
    }

    fn alive(&self, now: Instant) -> bool {
        self.last_answer.is_some_and(|t| now - t < self.timing.liveness)
    }

    /// Why the server of `instance` cannot be reached from here, naming the side that is
    /// silent: the gateway of the server's host (or the link to it), or the server behind it.
    /// Short: it is also the refusal's message, which the wire holds to 192 bytes.
    fn unreachable(&self, instance: &Instance, now: Instant) -> String {
        let ms = self.timing.liveness.as_millis();
        match (self.last_far_answer, &self.far_refusal) {
            (None, _) => format!(
                "{} has not answered yet: is it running with --instance `{}`, and does --connect here meet its --listen?",
                self.far, instance.name
            ),
            (Some(t), Some(refusal)) if now - t < self.timing.liveness => {
                format!("{} answers: {refusal}", self.far)
            }
            (Some(_), _) if self.last_answer.is_some_and(|t| now - t < self.timing.liveness) => {
                format!("the server of instance `{}` answers across the link", instance.name)
            }
            (Some(t), _) if now - t < self.timing.liveness => {
                format!("{} answers, but not its server for {ms} ms", self.far)
            }
            (Some(t), _) => format!(
                "{} has not answered for {:.1} s: it stopped, or the link to it is down",
                self.far,
                (now - t).as_secs_f64()
            ),
        }
    }

    fn take_id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    /// Publishes a request for the server's host; false if it could not be sent.
    fn forward(&self, id: u64, request: ControlRequest) -> bool {
        match self.relay.send(self.tag(id), request) {
            Ok(()) => true,
            Err(e) => {
                warn!("cannot relay a control request: {e:#}");
                false
            }
        }
    }

    /// Hands each answer to its client; the heartbeat's updates liveness and the sizes.
    fn take_answers(&mut self, now: Instant) {
        loop {
            let (tag, resp) = match self.relay.receive() {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(e) => {
                    warn!("{e:#}");
                    break;
                }
            };
            if tag.gateway != self.gateway {
                continue; // another clients' host's answer
            }
            // A refusal by the gateway over there (no server) has ok = 0 and no run info.
            let from_server = resp.ok == 1 || resp.info.dt > 0.0;
            self.last_far_answer = Some(now);
            if from_server {
                self.last_answer = Some(now);
            }
            if self.probe.is_some_and(|(id, _)| id == tag.id) {
                self.probe = None;
                if from_server {
                    self.far_refusal = None;
                    self.limits = Some(Limits {
                        max_subscribers: resp.info.max_subscribers as usize,
                        snapshot_buffer: resp.info.snapshot_buffer as usize,
                    });
                } else {
                    let refusal = resp.message();
                    // Said once while no client here is told otherwise (a server not started
                    // there yet); a server that dies is told by the presence's end.
                    if self.presence.is_none() && self.far_refusal.as_ref() != Some(&refusal) {
                        warn!("{} answers: {refusal}", self.far);
                    }
                    self.far_refusal = Some(refusal);
                    self.last_answer = None;
                }
                continue;
            }
            if let Some(i) = self.forwarded.iter().position(|f| f.id == tag.id) {
                let f = self.forwarded.swap_remove(i);
                if let Err(e) = f.active.send_copy(resp) {
                    warn!("cannot answer a client (gone?): {e:?}");
                }
            }
        }
    }

    /// Sets up the services once the server's sizes are known (again if they changed: a new
    /// server), and holds the presence node exactly while the server answers.
    fn follow_server(
        &mut self,
        instance: &Instance,
        node: &Node<ipc::Service>,
        link_node: &Node<ipc::Service>,
        now: Instant,
    ) {
        let alive = self.alive(now);
        if alive {
            if let Some(limits) = self.limits {
                if self.served.as_ref().is_none_or(|s| s.limits != limits) {
                    // A server of other sizes: services of the old sizes that a client or the
                    // link still holds refuse to open with the new ones; retried until released.
                    self.served = None;
                    self.presence = None;
                    match serve(instance, node, link_node, limits) {
                        Ok(s) => {
                            self.served = Some(s);
                            self.setup_error = None;
                        }
                        Err(e) => {
                            let e = format!("{e:#}");
                            if self.setup_error.as_ref() != Some(&e) {
                                warn!(
                                    "cannot set up the services of instance `{}` here (retrying): {e}",
                                    instance.name
                                );
                                self.setup_error = Some(e);
                            }
                        }
                    }
                }
            }
            if self.served.as_ref().is_some_and(|s| now - s.since >= SETTLE) && self.presence.is_none() {
                match instance.node(&instance.gateway_presence_node()) {
                    Ok(n) => {
                        info!("the server of instance `{}` answers across the link", instance.name);
                        self.presence = Some(n);
                    }
                    Err(e) => warn!("cannot create the presence node: {e}"),
                }
            }
        } else if self.presence.take().is_some() {
            warn!(
                "clients here now find the server of instance `{}` gone: {}",
                instance.name,
                self.unreachable(instance, now)
            );
        }
    }

    /// Forwards this host's requests, or refuses them at once while the server does not answer.
    fn take_requests(&mut self, instance: &Instance, now: Instant) -> bool {
        let alive = self.alive(now);
        let mut sent = false;
        loop {
            let Some(served) = &self.served else { return sent };
            let active = match served.control.receive() {
                Ok(Some(a)) => a,
                Ok(None) => return sent,
                Err(e) => {
                    warn!("cannot receive control requests: {e:?}");
                    return sent;
                }
            };
            if !alive {
                let why = self.unreachable(instance, now);
                let _ = active.send_copy(relay::refusal(&why));
                continue;
            }
            let id = self.take_id();
            if self.forward(id, *active.payload()) {
                self.forwarded.push(Forwarded { id, active, since: now });
                sent = true;
            } else {
                let _ = active.send_copy(relay::refusal("sim-gateway on this host cannot relay the request"));
            }
        }
    }

    /// Refuses the requests whose answer did not come in time: the client hears why, never
    /// waits on.
    fn expire(&mut self, now: Instant) {
        let timeout = self.timing.request_timeout;
        let mut i = 0;
        while i < self.forwarded.len() {
            if now - self.forwarded[i].since > timeout {
                let f = self.forwarded.swap_remove(i);
                // The gateway over there answers within its own timeout (the server's silence
                // included), so silence here is that gateway's or the link's.
                let ms = timeout.as_millis();
                let why = match self.last_far_answer {
                    Some(t) if t > f.since => format!("{} answers, but not its server within {ms} ms", self.far),
                    _ => format!("{} did not answer within {ms} ms: it stopped, or the link to it is down", self.far),
                };
                let _ = f.active.send_copy(relay::refusal(&why));
            } else {
                i += 1;
            }
        }
    }
}

/// Creates the instance's services on this host as the server creates them on its own, and the
/// `control` server that forwards.
fn serve(
    instance: &Instance,
    node: &Node<ipc::Service>,
    link_node: &Node<ipc::Service>,
    limits: Limits,
) -> Result<Served> {
    let side = Side::Server(limits);
    let e = |what: &'static str| move |e: sim_protocol::ServiceError| anyhow::anyhow!("{what}: {e}");
    let services = Services {
        snapshot: sim_protocol::snapshot_service(node, instance, side).map_err(e("snapshot"))?,
        _thin: sim_protocol::thin_snapshot_service(node, instance, side).map_err(e("snapshot-thin"))?,
        _summary: sim_protocol::summary_service(node, instance, side).map_err(e("summary"))?,
        _commands: sim_protocol::command_service(node, instance, side).map_err(e("commands"))?,
        _acks: sim_protocol::ack_service(node, instance, side).map_err(e("acks"))?,
        _wake: sim_protocol::event_service(node, instance, "wake", side).map_err(e("wake"))?,
        _snapshot_events: sim_protocol::event_service(node, instance, "snapshot", side).map_err(e("snapshot event"))?,
        _control: sim_protocol::control_service(node, instance, side).map_err(e("control"))?,
    };
    let control = services._control.server_builder().create().map_err(|e| match e {
        ServerCreateError::ExceedsMaxSupportedServers => anyhow::anyhow!(
            "another process serves `control` of instance `{}` on this host (a sim-server, or a second sim-gateway --role client): a clients' host has none of its own",
            instance.name
        ),
        e => anyhow::anyhow!("cannot serve `control` on this host: {e:?}"),
    })?;
    let snapshot_event = sim_protocol::event_service(link_node, instance, "snapshot", Side::Client)
        .map_err(e("snapshot event"))?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("snapshot notifier: {e:?}"))?;
    let history = History::new(&services.snapshot)?;
    Ok(Served { limits, since: Instant::now(), control, snapshot_event, history, services })
}

/// Notifies this host's `snapshot` listeners but the link's own: a plain `notify` reaches that
/// one too (iceoryx2 skips a node's own listeners only when asked, as the link asks for what it
/// relays), and the link carried each such wake-up back to the server's host, one Zenoh message
/// and one wake-up there for every arrival here.
fn wake_readers(notifier: &Notifier<ipc::Service>) {
    let _ = notifier.__internal_notify(EventId::new(0), true);
}
