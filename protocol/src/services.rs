//! Service names, the builders every side uses (so QoS can never disagree), publishing, and
//! the clock shared by every process of a host.

use crate::{
    AgentState, CommandAck, ControlRequest, ControlResponse, RelayTag, SnapshotHeader, Summary, TargetCommand,
};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

/// CLOCK_MONOTONIC in ns, the clock of `publish_ns` and `send_ns`: one clock for every process
/// of the host, unlike `std::time::Instant`, whose value cannot leave the process.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the valid timespec we pass; CLOCK_MONOTONIC always exists
    // on Linux, so it cannot fail.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Publishes one snapshot without an intermediate copy: loans a sample of `n` agents in shared
/// memory, writes the header, lets `fill` write the agents straight into it, stamps
/// `publish_ns` last, sends, and notifies blocked subscribers. Returns the number of
/// subscribers reached.
///
/// # Safety
///
/// `fill` must initialise every element of the slice it is given (it may do so on several
/// threads); the sample is sent as initialised afterwards.
pub unsafe fn publish_snapshot(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, [AgentState], SnapshotHeader>,
    notifier: &iceoryx2::port::notifier::Notifier<ipc::Service>,
    header: SnapshotHeader,
    n: usize,
    fill: impl FnOnce(&mut [core::mem::MaybeUninit<AgentState>]),
) -> Result<usize, String> {
    let mut sample = publisher.loan_slice_uninit(n).map_err(|e| format!("loan: {e:?}"))?;
    *sample.user_header_mut() = header;
    fill(sample.payload_mut());
    // SAFETY: the caller's contract: `fill` initialised all n elements.
    let mut sample = unsafe { sample.assume_init() };
    sample.user_header_mut().publish_ns = monotonic_ns();
    let reached = sample.send().map_err(|e| format!("send: {e:?}"))?;
    // A missed wake-up only delays a subscriber until its next deadline; it is not an error.
    let _ = notifier.notify();
    Ok(reached)
}

/// Settings of one server instance shared by every process that talks to it.
#[derive(Debug, Clone)]
pub struct Instance {
    /// The instance name (services are `spheretrack/<name>/...`).
    pub name: String,
    /// The iceoryx2 config with the prefix set.
    pub config: Config,
}

/// A service name or prefix that iceoryx2 refuses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadName(pub String);

impl std::fmt::Display for BadName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadName {}

impl Instance {
    /// An instance named `name` under the iceoryx2 prefix `prefix` (default `iox2_`).
    pub fn new(name: &str, prefix: Option<&str>) -> Result<Self, BadName> {
        if name.is_empty() || name.contains('/') {
            return Err(BadName(format!("--instance `{name}`: must be non-empty and contain no `/`")));
        }
        let mut config = Config::default();
        if let Some(prefix) = prefix {
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| BadName(format!("--prefix `{prefix}`: not a valid file name ({e:?})")))?;
        }
        Ok(Instance { name: name.to_string(), config })
    }

    /// `spheretrack/<instance>/<leaf>`.
    pub fn service_name(&self, leaf: &str) -> Result<ServiceName, BadName> {
        let s = format!("spheretrack/{}/{leaf}", self.name);
        ServiceName::new(&s).map_err(|e| BadName(format!("service name `{s}`: {e:?}")))
    }

    /// Whether this instance's server can be reached from this prefix: a live node named
    /// `sim-server-<instance>` (the server, on this host) or `sim-server-<instance>/via-gateway`
    /// (a `sim-gateway` whose server on another host answers). A killed server's services stay
    /// in shared memory until the next server cleans them, and a client that opened those would
    /// wait for an answer that never comes.
    pub fn server_alive(&self) -> bool {
        self.node_alive(&[&self.server_node(), &self.gateway_presence_node()])
    }

    /// Whether the server itself runs on this host (a live `sim-server-<instance>` node).
    pub fn local_server_alive(&self) -> bool {
        self.node_alive(&[&self.server_node()])
    }

    fn node_alive(&self, names: &[&str]) -> bool {
        use iceoryx2::node::NodeView;
        let mut alive = false;
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(view) = state {
                if view.details().as_ref().is_some_and(|d| names.contains(&d.name().as_str())) {
                    alive = true;
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// The node name of this instance's server (clients look for it, see
    /// [`Instance::server_alive`]).
    pub fn server_node(&self) -> String {
        format!("sim-server-{}", self.name)
    }

    /// The node a gateway on a clients' host holds while the server across it answers, so that
    /// clients there find the server alive, and find it gone when it stops answering (an
    /// instance name has no `/`, so no server's node can have this name).
    pub fn gateway_presence_node(&self) -> String {
        format!("sim-server-{}/via-gateway", self.name)
    }

    /// The node of this instance's `sim-gateway` on this host (either role): clients behind a
    /// gateway look for it when the server stops answering, to tell a dead gateway from a
    /// silent far side.
    pub fn gateway_node(&self) -> String {
        format!("sim-gateway/{}", self.name)
    }

    /// Whether this instance's `sim-gateway` runs on this host (a live [`Instance::gateway_node`]).
    pub fn gateway_alive(&self) -> bool {
        self.node_alive(&[&self.gateway_node()])
    }

    /// A node of this instance's config.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, Box<dyn std::error::Error + Send + Sync>> {
        let node_name = NodeName::new(name).map_err(|e| BadName(format!("node name `{name}`: {e:?}")))?;
        // Signals are handled by `crate::signals`, not by iceoryx2 (see there why).
        Ok(NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()?)
    }
}

/// How many clients a server admits; the server sizes every service from it, clients require
/// nothing (they open whatever the server created).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Snapshot subscribers (`--max-subscribers`); shared memory is preallocated for each.
    pub max_subscribers: usize,
    /// The most snapshots a subscriber may have queued (`--snapshot-buffer`): 1 keeps only the
    /// newest; a recorder asks for up to this many, to read every step in order.
    pub snapshot_buffer: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_subscribers: DEFAULT_MAX_SUBSCRIBERS, snapshot_buffer: 1 }
    }
}

impl Limits {
    /// Clients of the per-client services (control, commands, acks, events): every snapshot
    /// subscriber may also command, plus room for tools such as `sim-ctl` beside them.
    pub fn clients(&self) -> usize {
        self.max_subscribers + 8
    }

    /// Nodes per service: every client, the server, and one spare.
    pub fn nodes(&self) -> usize {
        self.clients() + 2
    }

    /// The snapshots the service preallocates: `max_subscribers × (snapshot_buffer + borrowed
    /// 1) + history 1 + loaned 1`.
    pub fn snapshot_samples(&self) -> u64 {
        self.max_subscribers as u64 * (self.snapshot_buffer as u64 + 1) + 2
    }

    /// The shared memory the snapshot service preallocates for `n` agents, in bytes:
    /// [`Limits::snapshot_samples`] of the header and `n` agents each (the 64 bytes of
    /// iceoryx2's own header included).
    pub fn snapshot_bytes(&self, n: usize) -> u64 {
        let samples = self.snapshot_samples();
        let sample =
            64 + core::mem::size_of::<SnapshotHeader>() as u64 + n as u64 * core::mem::size_of::<AgentState>() as u64;
        samples.saturating_mul(sample)
    }
}

/// The default of `--max-subscribers`.
pub const DEFAULT_MAX_SUBSCRIBERS: usize = 8;

/// Whether a builder creates the service (the server, with its limits) or only opens it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// `open_or_create`, sized by the limits.
    Server(Limits),
    /// `open`: fails while the server has not created the service yet.
    Client,
}

/// Any error of the service builders (iceoryx2's errors differ per pattern).
pub type ServiceError = Box<dyn std::error::Error + Send + Sync>;

/// Why a client could not open a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenFailure {
    /// It does not exist (yet), or is being created or removed: no server there now; retry.
    Absent,
    /// It has as many nodes as the server admits.
    TooManyNodes,
    /// It exists but cannot be opened (another protocol build, permissions, corruption).
    Unusable,
}

/// Classifies an error of a [`Side::Client`] builder.
pub fn open_failure(e: &ServiceError) -> OpenFailure {
    use iceoryx2::service::builder::event::EventOpenError as E;
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as P;
    use iceoryx2::service::builder::request_response::RequestResponseOpenError as R;
    if let Some(e) = e.downcast_ref::<P>() {
        return match e {
            P::DoesNotExist | P::HangsInCreation | P::IsMarkedForDestruction => OpenFailure::Absent,
            P::ExceedsMaxNumberOfNodes => OpenFailure::TooManyNodes,
            _ => OpenFailure::Unusable,
        };
    }
    if let Some(e) = e.downcast_ref::<E>() {
        return match e {
            E::DoesNotExist | E::HangsInCreation => OpenFailure::Absent,
            E::ExceedsMaxNumberOfNodes => OpenFailure::TooManyNodes,
            _ => OpenFailure::Unusable,
        };
    }
    if let Some(e) = e.downcast_ref::<R>() {
        return match e {
            R::DoesNotExist | R::HangsInCreation | R::IsMarkedForDestruction => OpenFailure::Absent,
            R::ExceedsMaxNumberOfNodes => OpenFailure::TooManyNodes,
            _ => OpenFailure::Unusable,
        };
    }
    OpenFailure::Unusable
}

/// The snapshot service: history 1 so a late joiner gets the newest snapshot at once, safe
/// overflow so a slow subscriber never slows the server. A subscriber keeps 1 snapshot (it sees
/// the newest) or, as a recorder, up to [`Limits::snapshot_buffer`] (it reads every step in order
/// as long as it keeps within that many).
pub fn snapshot_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>, ServiceError> {
    let server = |limits: Limits| (limits.max_subscribers, limits.snapshot_buffer.max(1));
    agent_snapshots(node, instance, "snapshot", side, server)
}

/// A service of whole snapshots (`snapshot`, `snapshot-thin`): history 1, one borrowed sample per
/// subscriber, safe overflow; the server side sets `(max subscribers, buffer per subscriber)`.
fn agent_snapshots(
    node: &Node<ipc::Service>,
    instance: &Instance,
    name: &str,
    side: Side,
    server: impl FnOnce(Limits) -> (usize, usize),
) -> Result<publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name(name)?)
        .publish_subscribe::<[AgentState]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(WRITERS)
        .history_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server(limits) => {
            let (subscribers, buffer) = server(limits);
            builder
                .max_subscribers(subscribers)
                .subscriber_max_buffer_size(buffer)
                .max_nodes(limits.nodes())
                .open_or_create()?
        }
        Side::Client => builder.open()?,
    })
}

/// Publishers of a service the server writes: the server and a gateway's link, which holds a
/// publisher on every service it bridges (it publishes only what it receives from the other
/// host, which never happens for these on the server's host).
pub const WRITERS: usize = 2;

/// Subscribers of `commands`: the server, a gateway's link, and the gateway itself, which wakes
/// the server when commands from another host arrive.
pub const COMMAND_READERS: usize = 3;

/// The queue depth of commands per subscriber (and of the other queued services).
pub const COMMAND_QUEUE: usize = 256;

/// The queue depth of acks per subscriber: twice the commands', so that a client that reads its
/// acks once per command it sends never loses one. Between two such reads the server can
/// answer every command its full `commands` buffer held, and a `lost` notice besides.
pub const ACK_QUEUE: usize = 2 * COMMAND_QUEUE;

/// The command service: many publishers, one subscriber (the server).
pub fn command_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, TargetCommand, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("commands")?)
        .publish_subscribe::<TargetCommand>()
        .max_subscribers(COMMAND_READERS)
        .history_size(0)
        .subscriber_max_buffer_size(COMMAND_QUEUE)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server(limits) => builder.max_publishers(limits.clients()).max_nodes(limits.nodes()).open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// The summary service (the light stream for remote readers): a [`Summary`] of every step,
/// published while the service has a subscriber. History 1 (a late reader gets the newest at
/// once) and a queue of [`COMMAND_QUEUE`], so a recorder across a gateway reads every step.
pub fn summary_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, Summary, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("summary")?)
        .publish_subscribe::<Summary>()
        .max_publishers(WRITERS)
        .history_size(1)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server(limits) => builder
            .max_subscribers(limits.clients())
            .subscriber_max_buffer_size(COMMAND_QUEUE)
            .max_nodes(limits.nodes())
            .open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// Subscribers of `snapshot-thin`: a gateway's link on each host and a reader or two. Few, since
/// each reserves memory for two whole snapshots.
pub const THIN_SUBSCRIBERS: usize = 4;

/// The thinned snapshot service: the whole snapshot (header and agents, as on `snapshot`), every
/// K steps after a `thin-every K` request, for readers across a gateway that cannot take 48 MB a
/// step. History 1, newest only.
pub fn thin_snapshot_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>, ServiceError> {
    agent_snapshots(node, instance, "snapshot-thin", side, |_| (THIN_SUBSCRIBERS, 1))
}

/// The two relay services of the control bridge: control requests from the gateway of a
/// clients' host (`control-relay/requests`) and the answers of the server's host
/// (`control-relay/responses`), each tagged with a [`RelayTag`]. Both gateways create them
/// alike (there is no server side): one publisher a host, the links' own ports beside.
pub fn relay_request_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
) -> Result<publish_subscribe::PortFactory<ipc::Service, ControlRequest, RelayTag>, ServiceError> {
    relay_service(node, instance, "control-relay/requests")
}

/// See [`relay_request_service`].
pub fn relay_response_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
) -> Result<publish_subscribe::PortFactory<ipc::Service, ControlResponse, RelayTag>, ServiceError> {
    relay_service(node, instance, "control-relay/responses")
}

/// The third relay service, `control-relay/snapshots`: the gateway of the server's host hands a
/// clients' host the newest snapshot again when that host's requests say it missed it (a
/// gateway restarted there, a link outage, a snapshot dropped on the way), so that a lockstep
/// participant there gets the step it waits for. Both gateways create it alike, one publisher
/// a host; no history, and a subscriber keeps only the newest.
pub fn relay_snapshot_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>, ServiceError> {
    Ok(node
        .service_builder(&instance.service_name("control-relay/snapshots")?)
        .publish_subscribe::<[AgentState]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(RELAY_PORTS)
        .max_subscribers(RELAY_PORTS)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .open_or_create()?)
}

/// A relay service of `T` tagged with a [`RelayTag`]: no history, a command queue's depth.
fn relay_service<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    instance: &Instance,
    leaf: &str,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, RelayTag>, ServiceError> {
    Ok(node
        .service_builder(&instance.service_name(leaf)?)
        .publish_subscribe::<T>()
        .user_header::<RelayTag>()
        .max_publishers(RELAY_PORTS)
        .max_subscribers(RELAY_PORTS)
        .history_size(0)
        .subscriber_max_buffer_size(COMMAND_QUEUE)
        .enable_safe_overflow(true)
        .open_or_create()?)
}

/// Publishers and subscribers of a relay service on one host: its gateway and its gateway's
/// link (with a spare).
const RELAY_PORTS: usize = 3;

/// The acknowledgement service: the server publishes, clients filter by their id.
pub fn ack_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, CommandAck, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("acks")?)
        .publish_subscribe::<CommandAck>()
        .max_publishers(WRITERS)
        .history_size(0)
        .subscriber_max_buffer_size(ACK_QUEUE)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server(limits) => builder.max_subscribers(limits.clients()).max_nodes(limits.nodes()).open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// The control service.
pub fn control_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<request_response::PortFactory<ipc::Service, ControlRequest, (), ControlResponse, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("control")?)
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(1);
    Ok(match side {
        Side::Server(limits) => builder.max_clients(limits.clients()).max_nodes(limits.nodes()).open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// An event service of this instance (`snapshot` wakes subscribers, `wake` wakes the server).
pub fn event_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    leaf: &str,
    side: Side,
) -> Result<event::PortFactory<ipc::Service>, ServiceError> {
    let builder = node.service_builder(&instance.service_name(leaf)?).event();
    Ok(match side {
        Side::Server(limits) => {
            let ports = limits.clients() + 1;
            builder.max_notifiers(ports).max_listeners(ports).max_nodes(limits.nodes()).open_or_create()?
        }
        Side::Client => builder.open()?,
    })
}
