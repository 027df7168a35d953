//! # sim_client: talk to a running `sim-server serve`
//!
//! A typed layer over the wire protocol of `sim-protocol`: connect to an instance (retrying until
//! the server's services exist, with a timeout), check its run information, receive snapshots
//! with a deadline, send target commands and read their acknowledgements, send control requests,
//! and join or leave lockstep. Every wait has a deadline, so a dead or stalled server is
//! reported in bounded time, never waited on forever.
//!
//! ```no_run
//! use sim_client::{Connection, TimeoutPolicy};
//! use std::time::Duration;
//! # fn main() -> Result<(), sim_client::ClientError> {
//! let mut conn = Connection::connect("default", None, 7, Duration::from_secs(5))?;
//! conn.join(Duration::from_millis(500), TimeoutPolicy::Evict)?;        // drive the server in lockstep
//! for _ in 0..100 {
//!     let snap = conn.next_snapshot_view(Duration::from_secs(2))?; // snapshot k, in place
//!     let step = snap.header().step;
//!     let u = [0.0, 0.0, 0.5 + snap.agents()[0].q[2]];             // your controller here
//!     drop(snap);                                                  // hand the sample back
//!     conn.send_input(step, u)?;                                   // drives step k → k+1
//! }
//! # Ok(()) }
//! ```
//!
//! [`Connection::next_snapshot_view`] reads a snapshot in the server's shared memory without a
//! copy (the view borrows the connection, so it is released before the next call);
//! [`Connection::next_snapshot`] copies it out. `examples/controller.rs` is a whole controller.
//!
//! Behind a `sim-gateway --stream light`, which leaves the full `snapshot` out, the light
//! streams are [`Connection::next_summary`] (every step's header and metrics) and
//! [`Connection::next_thin_snapshot`] (the whole snapshot every K steps after `thin-every K`);
//! a reader of a stream that does not come while the server is there gets
//! [`ClientError::NotCarried`], which names the one to use.

use sim_protocol::iceoryx2::port::client::Client as RrClient;
use sim_protocol::iceoryx2::port::listener::Listener;
use sim_protocol::iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use sim_protocol::iceoryx2::port::notifier::Notifier;
use sim_protocol::iceoryx2::port::notifier::NotifierCreateError;
use sim_protocol::iceoryx2::port::publisher::Publisher;
use sim_protocol::iceoryx2::port::publisher::PublisherCreateError;
use sim_protocol::iceoryx2::port::subscriber::Subscriber;
use sim_protocol::iceoryx2::port::subscriber::SubscriberCreateError;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::sample::Sample;
use sim_protocol::iceoryx2::service::port_factory::client::ClientCreateError;
use sim_protocol::{
    AckStatus, AgentState, CommandAck, CommandKind, ControlKind, ControlRequest, ControlResponse, Instance,
    OpenFailure, RunInfo, RunStatus, Side, SnapshotHeader, Summary, TargetCommand, WaitStrategy,
};
use std::marker::PhantomData;
use std::time::{Duration, Instant};
use thiserror::Error;

mod readiness;

pub use readiness::{resend_interval, RESEND_FLOOR};
pub use sim_protocol;
pub use sim_protocol::TimeoutPolicy;

/// What can go wrong talking to a server.
#[derive(Debug, Error)]
pub enum ClientError {
    /// The server's services did not appear in time.
    #[error("no sim-server serves instance `{instance}` (prefix {prefix}) after {waited:?}: is it running with the same --instance and --prefix?")]
    NotFound {
        /// The instance.
        instance: String,
        /// The prefix.
        prefix: String,
        /// How long we tried.
        waited: Duration,
    },
    /// The server speaks another protocol version.
    #[error("incompatible server: protocol {server:016x} (schema {server_schema}), this client {client:016x} (schema {client_schema}); use matching builds")]
    Incompatible {
        /// The server's protocol hash.
        server: u64,
        /// The client's.
        client: u64,
        /// The server's schema.
        server_schema: u32,
        /// The client's.
        client_schema: u32,
    },
    /// Nothing arrived before the deadline.
    #[error("no {what} from the server within {waited:?}: it is stalled, paused or gone")]
    Timeout {
        /// What was awaited.
        what: &'static str,
        /// How long.
        waited: Duration,
    },
    /// Nothing arrived before the deadline (or no server could be found at connect) from a
    /// server this client reaches through the `sim-gateway` of its host, which says why: itself
    /// gone, the gateway of the server's host (or the link to it) silent, or no server there.
    #[error("no {what} from the server within {waited:?}: {why}")]
    Unreachable {
        /// What was awaited.
        what: &'static str,
        /// How long.
        waited: Duration,
        /// The side that is silent, in the gateway's words.
        why: String,
    },
    /// Whole snapshots of one stream did not come within the deadline, yet the server is
    /// there: a summary newer than the last snapshot read came when asked for
    /// ([`Connection::next_summary`]'s stream), or, with none read yet, it answered `status`.
    /// Either this host does not get the stream (a `sim-gateway --stream light` leaves the
    /// full `snapshot` out) or the server does not publish it (`snapshot-thin` before a
    /// `thin-every`); `fix` says which and what to run.
    #[error("no {what} within {waited:?}, yet the server is there (at step {step}): {fix}")]
    NotCarried {
        /// What was awaited.
        what: &'static str,
        /// How long.
        waited: Duration,
        /// The server's step, from its newest summary or status.
        step: u64,
        /// Why the stream is empty and what to run instead.
        fix: &'static str,
    },
    /// The server refused a control request.
    #[error("the server refused `{request}`: {message}")]
    Refused {
        /// The request.
        request: String,
        /// The server's reason.
        message: String,
    },
    /// The server is running but admits no more clients of this kind.
    #[error(
        "the server is running but already has {limit}: restart it with a larger --max-subscribers (or stop a client)"
    )]
    Full {
        /// The limit that was hit (`its 8 snapshot subscribers`, …).
        limit: String,
    },
    /// The server's run information describes a model this build cannot rebuild.
    #[error("the server's run information is not understood: {0}")]
    BadInfo(String),
    /// An acknowledgement whose status this build does not know (a server of another
    /// protocol, which the connection's compatibility check should have refused).
    #[error("an acknowledgement of seq {seq} has the unknown status {status}")]
    BadAck {
        /// The command's sequence number.
        seq: u64,
        /// The status value.
        status: u32,
    },
    /// An iceoryx2 failure.
    #[error("iceoryx2: {0}")]
    Ipc(String),
    /// The server went away while connected (no snapshot in time, or its ports broke).
    #[error("the server stopped, stalled or died: {0}")]
    ServerLost(String),
    /// The server reached its `--until` and exited (`--exit-at-until`) after this client read
    /// the snapshot (or summary) of that step or a later one, or, reading `snapshot-thin`
    /// (whose steps need not include the until step), after the server's summaries showed the
    /// run finished: a normal end, not a fault.
    #[error("the server finished its run at step {step} and exited")]
    Finished {
        /// The last step this client read on the stream it waited on.
        step: u64,
    },
    /// The server removed this client from lockstep (the evict policy).
    #[error("evicted from lockstep at step {step}: missed the {deadline_ms} ms deadline (policy evict); the server goes on without this client")]
    Evicted {
        /// The step the server waited for.
        step: u64,
        /// This client's deadline.
        deadline_ms: u64,
    },
    /// SIGINT or SIGTERM (or SIGHUP) asked this process to stop.
    #[error("stopped by {}", sim_protocol::signals::name(*.0))]
    Terminated(i32),
    /// A bad argument.
    #[error("{0}")]
    Invalid(String),
}

/// How often a wait that sees nothing asks whether the server's process is still there.
const GONE_CHECK: Duration = Duration::from_millis(200);

/// How long a client behind a gateway waits for the gateway's account of a silence.
const GATEWAY_ASKED: Duration = Duration::from_secs(1);

/// How long a reader whose snapshots did not come waits for a summary, to tell a stream that is
/// not carried from a server that is paused, stalled or gone. The server publishes a summary
/// every step while the service has a subscriber, so a running server answers within a step.
const SUMMARY_ASKED: Duration = Duration::from_secs(1);

/// The fix when the full `snapshot` stream is empty while the server runs.
const FULL_NOT_CARRIED: &str = "this host does not get the full `snapshot` stream (a `sim-gateway --stream light` carries only `summary` and `snapshot-thin`): read the summaries (`sim-monitor --summary`, `Connection::next_summary`) or the thin snapshots (`sim-ctl thin-every K`, then `sim-monitor --thin`, `Connection::next_thin_snapshot`)";

/// The fix when `snapshot-thin` never had a snapshot.
const THIN_OFF: &str =
    "the server publishes no `snapshot-thin`: run `sim-ctl thin-every K` (the whole snapshot every K steps)";

/// The fix when `snapshot-thin` stopped while the server steps on.
const THIN_STOPPED: &str = "no `snapshot-thin` came while the server stepped on: `thin-every` was turned off (run `sim-ctl thin-every K` again) or K steps take longer than the deadline (a smaller K, or a longer --timeout)";

/// A stream of whole snapshots: `snapshot`, every step, or `snapshot-thin`, every K steps after
/// a `thin-every K` (both the same payload, read by the same wait).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Full,
    Thin,
}

impl Stream {
    fn what(self) -> &'static str {
        match self {
            Stream::Full => "snapshot",
            Stream::Thin => "thin snapshot (snapshot-thin)",
        }
    }
}

/// What a summary says of the server's progress: its (epoch, step) and flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Progress {
    epoch: u64,
    step: u64,
    flags: u32,
}

impl Progress {
    fn of(h: &SnapshotHeader) -> Self {
        Progress { epoch: h.epoch, step: h.step, flags: h.flags }
    }
}

/// Why a reader of `stream` that has read `last` (epoch, step) saw no snapshot within its
/// deadline, given the newest summary it could get: the fix when the summary shows the stream
/// empty while the server is there, `None` when a plain timeout says as much (no summary: the
/// server is gone or stalled; one no newer than `last`: it is paused or stalled, and no stream
/// would have more). A summary newer than `last` whose flags say paused or finished is a
/// timeout too once something was read (the server stopped after it); with nothing read at all,
/// the stream is empty whatever the run state, since history 1 hands a new subscriber the
/// newest snapshot at once.
fn not_carried(stream: Stream, last: Option<(u64, u64)>, summary: Option<Progress>) -> Option<&'static str> {
    let s = summary?;
    let newer = last.is_none_or(|(epoch, step)| s.epoch != epoch || s.step > step);
    let stopped = s.flags & (sim_protocol::FLAG_PAUSED | sim_protocol::FLAG_FINISHED) != 0;
    if !newer || (stopped && last.is_some()) {
        return None;
    }
    Some(match (stream, last) {
        (Stream::Full, _) => FULL_NOT_CARRIED,
        (Stream::Thin, None) => THIN_OFF,
        (Stream::Thin, Some(_)) => THIN_STOPPED,
    })
}

fn ipc<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> ClientError {
    move |e| ClientError::Ipc(format!("{what}: {e:?}"))
}

/// One received snapshot, copied out of shared memory ([`Connection::next_snapshot`]; the sample
/// is returned at once, so a slow reader never holds the server's memory).
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// The header.
    pub header: SnapshotHeader,
    /// The agents.
    pub agents: Vec<AgentState>,
    /// CLOCK_MONOTONIC at receipt, in ns.
    pub received_ns: u64,
}

/// One received snapshot, read in place in the server's shared memory
/// ([`Connection::next_snapshot_view`]): nothing is copied. It borrows the connection, so it is
/// released (the sample handed back to the server) before the next receive, or any other call
/// on the connection; a reader that keeps it long holds one of the server's samples
/// (`--snapshot-buffer`).
pub struct SnapshotView<'c> {
    sample: Sample<ipc::Service, [AgentState], SnapshotHeader>,
    received_ns: u64,
    connection: PhantomData<&'c mut Connection>,
}

impl SnapshotView<'_> {
    /// The header.
    pub fn header(&self) -> &SnapshotHeader {
        self.sample.user_header()
    }

    /// The agents, in the server's memory.
    pub fn agents(&self) -> &[AgentState] {
        self.sample.payload()
    }

    /// CLOCK_MONOTONIC at receipt, in ns.
    pub fn received_ns(&self) -> u64 {
        self.received_ns
    }

    /// Whether the server reached its `--until`.
    pub fn finished(&self) -> bool {
        self.header().flags & sim_protocol::FLAG_FINISHED != 0
    }

    /// The snapshot as a sim-core [`State`](sim_core::State), as [`Snapshot::to_state`].
    pub fn to_state(&self) -> Result<sim_core::State, sim_core::StateError> {
        state_of(self.header(), self.agents())
    }

    /// A copy that outlives the sample.
    pub fn to_snapshot(&self) -> Snapshot {
        Snapshot { header: *self.header(), agents: self.agents().to_vec(), received_ns: self.received_ns }
    }
}

// A view that is dropped, not merely unused, ends the connection's borrow: without this the
// borrow would end at the view's last use, and the connection could receive again while the
// sample is still lent (the service lends one at a time).
impl Drop for SnapshotView<'_> {
    fn drop(&mut self) {}
}

impl std::fmt::Debug for SnapshotView<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let h = self.header();
        f.debug_struct("SnapshotView")
            .field("epoch", &h.epoch)
            .field("step", &h.step)
            .field("agents", &self.agents().len())
            .finish()
    }
}

/// A snapshot taken from the queue: copied out (the sample let go at once), or the sample lent,
/// with the time it was received.
#[allow(
    clippy::large_enum_variant,
    reason = "one lives on the stack for the length of a call, and is returned by value"
)]
enum Taken {
    Copy(Snapshot),
    Lent(Sample<ipc::Service, [AgentState], SnapshotHeader>, u64),
}

impl Taken {
    /// (epoch, step).
    fn key(&self) -> (u64, u64) {
        let h = match self {
            Taken::Copy(s) => &s.header,
            Taken::Lent(sample, _) => sample.user_header(),
        };
        (h.epoch, h.step)
    }
}

/// A taken snapshot as a copy (a lent sample is copied out and let go).
fn copied(taken: Taken) -> Snapshot {
    match taken {
        Taken::Copy(snapshot) => snapshot,
        Taken::Lent(sample, received_ns) => {
            Snapshot { header: *sample.user_header(), agents: sample.payload().to_vec(), received_ns }
        }
    }
}

/// A taken snapshot as a view, for a wait that was asked to lend.
fn lent<'c>(taken: Taken) -> SnapshotView<'c> {
    match taken {
        Taken::Lent(sample, received_ns) => SnapshotView { sample, received_ns, connection: PhantomData },
        Taken::Copy(_) => unreachable!("a copy only when one was asked for"),
    }
}

/// A command's acknowledgement, its status decoded (the wire's [`CommandAck`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    /// The command's client.
    pub client_id: u64,
    /// The command's sequence number (of a `lost` notice: the first it covers).
    pub seq: u64,
    /// The command's `apply_at_step` (of a `lost` notice: the last seq it covers).
    pub apply_at_step: u64,
    /// The step it was applied at (when applied), else the server's step when refused.
    pub step: u64,
    /// The command's `send_ns`, echoed for latency measurement.
    pub send_ns: u64,
    /// What became of the command.
    pub status: AckStatus,
}

impl Ack {
    /// The wire's ack, decoded; a status this build does not know is refused.
    pub fn decode(wire: &CommandAck) -> Result<Ack, ClientError> {
        let status =
            AckStatus::try_from(wire.status).map_err(|_| ClientError::BadAck { seq: wire.seq, status: wire.status })?;
        let CommandAck { client_id, seq, apply_at_step, step, send_ns, .. } = *wire;
        Ok(Ack { client_id, seq, apply_at_step, step, send_ns, status })
    }

    /// Whether it answers the command `seq`: its own ack, or a `lost` notice whose range
    /// (`seq..=apply_at_step`) covers it.
    pub fn answers(&self, seq: u64) -> bool {
        self.seq == seq || (self.status == AckStatus::Lost && (self.seq..=self.apply_at_step).contains(&seq))
    }
}

/// The snapshot ports of a connection (a control-only connection has none).
struct SnapshotPorts {
    snapshots: Subscriber<ipc::Service, [AgentState], SnapshotHeader>,
    snapshot_event: Listener<ipc::Service>,
}

/// The `snapshot-thin` reader of a connection ([`Connection::open_thin`]).
struct ThinReader {
    /// Newest only (the service keeps one per subscriber).
    snapshots: Subscriber<ipc::Service, [AgentState], SnapshotHeader>,
    /// The server's summaries, newest only: between two thin snapshots they show a server that
    /// steps without publishing any (`thin-every` off) apart from one that stalled, and the end
    /// of a run whose until step is no multiple of K, which no thin snapshot carries. The server
    /// computes them (a pass over the agents a step) only while someone subscribes; a gateway's
    /// link, which carries `snapshot-thin` to other hosts, subscribes anyway.
    progress: Subscriber<ipc::Service, Summary, ()>,
    /// (epoch, step) of the last thin snapshot returned.
    last: Option<(u64, u64)>,
    /// The newest summary seen.
    seen: Option<Progress>,
}

/// The ports of one connection.
struct Ports {
    /// `None` for a control-only connection: it takes none of the server's snapshot slots.
    snap: Option<SnapshotPorts>,
    commands: Publisher<ipc::Service, TargetCommand, ()>,
    acks: Subscriber<ipc::Service, CommandAck, ()>,
    control: RrClient<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    wake: Notifier<ipc::Service>,
}

/// Why the ports could not be opened.
enum OpenError {
    /// A service does not exist (yet): the server is not there.
    Absent,
    /// Any other failure, final.
    Final(ClientError),
}

impl From<ClientError> for OpenError {
    fn from(e: ClientError) -> Self {
        OpenError::Final(e)
    }
}

fn full(what: &'static str, max: usize) -> ClientError {
    ClientError::Full { limit: format!("its {max} {what}") }
}

impl Ports {
    /// Opens every service (the snapshot ones only if `snapshots`); [`OpenError::Absent`]
    /// while the server has not created them.
    fn open(node: &Node<ipc::Service>, inst: &Instance, snapshots: bool) -> Result<Self, OpenError> {
        if !inst.server_alive() {
            return Err(OpenError::Absent);
        }
        let control = sim_protocol::control_service(node, inst, Side::Client).map_err(failed("control"))?;
        let snap = if snapshots { Some(SnapshotPorts::open(node, inst)?) } else { None };
        let commands = sim_protocol::command_service(node, inst, Side::Client).map_err(failed("command"))?;
        let acks = sim_protocol::ack_service(node, inst, Side::Client).map_err(failed("ack"))?;
        let wake = sim_protocol::event_service(node, inst, "wake", Side::Client).map_err(failed("wake event"))?;
        // A full service is not a missing server: say which limit was hit.
        Ok(Ports {
            snap,
            commands: commands.publisher_builder().create().map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    full("command publishers", commands.static_config().max_publishers())
                }
                e => ipc("command publisher")(e),
            })?,
            acks: acks.subscriber_builder().create().map_err(|e| match e {
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    full("ack subscribers", acks.static_config().max_subscribers())
                }
                e => ipc("ack subscriber")(e),
            })?,
            control: control.client_builder().create().map_err(|e| match e {
                ClientCreateError::ExceedsMaxSupportedClients => {
                    full("control clients", control.static_config().max_clients())
                }
                e => ipc("control client")(e),
            })?,
            wake: wake.notifier_builder().create().map_err(|e| match e {
                NotifierCreateError::ExceedsMaxSupportedNotifiers => {
                    full("wake notifiers", wake.static_config().max_notifiers())
                }
                e => ipc("wake notifier")(e),
            })?,
        })
    }
}

/// What this host's `sim-gateway` of `inst` says when asked for the server's status: its
/// refusal names the side that is silent (it answers `control` itself then, PROTOCOL.md
/// section 3.6); `None` if it has no `control` service yet or does not refuse.
fn gateway_account(node: &Node<ipc::Service>, inst: &Instance) -> Option<String> {
    let control = sim_protocol::control_service(node, inst, Side::Client).ok()?.client_builder().create().ok()?;
    let pending = control.send_copy(ControlRequest::new(ControlKind::Status)).ok()?;
    let start = Instant::now();
    while start.elapsed() < GATEWAY_ASKED {
        if let Some(resp) = pending.receive().ok()? {
            let resp = *resp.payload();
            return (resp.ok != 1).then(|| format!("the sim-gateway on this host says: {}", resp.message()));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

/// Why a service could not be opened, as the connection reports it.
fn failed(what: &'static str) -> impl Fn(sim_protocol::ServiceError) -> OpenError {
    move |e| match sim_protocol::open_failure(&e) {
        OpenFailure::Absent => OpenError::Absent,
        OpenFailure::TooManyNodes => {
            OpenError::Final(ClientError::Full { limit: format!("as many processes as its {what} service admits") })
        }
        OpenFailure::Unusable => OpenError::Final(ClientError::Ipc(format!(
            "the {what} service exists but cannot be opened ({e}); is the server a build of another protocol version?"
        ))),
    }
}

impl SnapshotPorts {
    fn open(node: &Node<ipc::Service>, inst: &Instance) -> Result<Self, OpenError> {
        let snapshots = sim_protocol::snapshot_service(node, inst, Side::Client).map_err(failed("snapshot"))?;
        let snapshot_event =
            sim_protocol::event_service(node, inst, "snapshot", Side::Client).map_err(failed("snapshot event"))?;
        Ok(SnapshotPorts {
            snapshots: snapshots.subscriber_builder().buffer_size(1).create().map_err(|e| match e {
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    full("snapshot subscribers", snapshots.static_config().max_subscribers())
                }
                e => ipc("snapshot subscriber")(e),
            })?,
            snapshot_event: snapshot_event.listener_builder().create().map_err(|e| match e {
                ListenerCreateError::ExceedsMaxSupportedListeners => {
                    full("snapshot listeners", snapshot_event.static_config().max_listeners())
                }
                e => ipc("snapshot listener")(e),
            })?,
        })
    }
}

/// A connection to one server instance.
pub struct Connection {
    ports: Ports,
    // Dropped after the ports (fields drop in order), as iceoryx2 wants.
    node: Node<ipc::Service>,
    client_id: u64,
    seq: u64,
    info: RunInfo,
    /// (epoch, step) of the last snapshot returned.
    last: Option<(u64, u64)>,
    missed: u64,
    /// The lockstep deadline while joined.
    lockstep: Option<Duration>,
    /// Acks for this client received while looking for an eviction notice.
    acks: Vec<Ack>,
    /// The step at which the server evicted this client from lockstep.
    evicted_at: Option<u64>,
    /// How `next_snapshot` waits.
    wait: WaitStrategy,
    /// Whether `next_snapshot` returns every snapshot in order (see [`Connection::record`]).
    recording: bool,
    /// The instance, to open a recording subscriber.
    instance: Instance,
    /// The `summary` subscriber, opened by the first [`Connection::next_summary`].
    summaries: Option<Subscriber<ipc::Service, Summary, ()>>,
    /// The (epoch, step) of the last summary returned: a copy the server sends again while
    /// lockstep waits (PROTOCOL.md §9, rule 7) is skipped.
    last_summary: Option<(u64, u64)>,
    /// Every client's acks, kept for [`Connection::take_observed_acks`] once
    /// [`Connection::observe_acks`] was called.
    observed: Option<Vec<Ack>>,
    /// Whether the server was reached through this host's `sim-gateway` (no server of the
    /// instance on this host at connect).
    via_gateway: bool,
    /// The `snapshot-thin` reader, opened by [`Connection::open_thin`].
    thin: Option<ThinReader>,
    /// The last lockstep readiness command, sent again while its step does not come, and the
    /// answers of those sent again ([`readiness`]).
    readiness: readiness::Readiness,
}

impl Connection {
    /// Connects as `client_id` to `instance` under `prefix`, retrying until `timeout`, and refuses
    /// a server of another protocol. A `client_id` ≠ 0 is registered as a command source; 0
    /// connects as a pure observer ([`Connection::register`] with 0 later gets an id from the
    /// server).
    pub fn connect(
        instance: &str,
        prefix: Option<&str>,
        client_id: u64,
        timeout: Duration,
    ) -> Result<Self, ClientError> {
        Self::open(instance, prefix, client_id, timeout, true)
    }

    /// Connects for control requests (and commands) only: no snapshot subscriber, so it takes
    /// none of the server's `--max-subscribers` slots and works when every slot is taken
    /// (`sim-ctl` connects so). [`Connection::next_snapshot`] then refuses.
    pub fn connect_control(instance: &str, prefix: Option<&str>, timeout: Duration) -> Result<Self, ClientError> {
        Self::open(instance, prefix, 0, timeout, false)
    }

    fn open(
        instance: &str,
        prefix: Option<&str>,
        client_id: u64,
        timeout: Duration,
        snapshots: bool,
    ) -> Result<Self, ClientError> {
        let inst = Instance::new(instance, prefix).map_err(|e| ClientError::Invalid(e.to_string()))?;
        let node = inst.node(&format!("sim-client-{client_id}")).map_err(|e| ClientError::Ipc(e.to_string()))?;
        let start = Instant::now();
        let ports = loop {
            match Ports::open(&node, &inst, snapshots) {
                Ok(ports) => break ports,
                Err(OpenError::Final(e)) => return Err(e),
                Err(OpenError::Absent) if start.elapsed() < timeout => {
                    terminated()?;
                    std::thread::sleep(Duration::from_millis(20))
                }
                // A gateway of the instance on this host stands for no server now: say why.
                Err(OpenError::Absent) if inst.gateway_alive() => {
                    let why = gateway_account(&node, &inst).unwrap_or_else(|| {
                        "a sim-gateway of this instance runs on this host but stands for no server yet; its log says what it hears from the server's host"
                            .to_string()
                    });
                    return Err(ClientError::Unreachable { what: "answer", waited: timeout, why });
                }
                Err(OpenError::Absent) => {
                    return Err(ClientError::NotFound {
                        instance: instance.to_string(),
                        prefix: prefix.unwrap_or("iox2_").to_string(),
                        waited: timeout,
                    })
                }
            }
        };
        let mut c = Connection {
            ports,
            node,
            client_id,
            seq: 0,
            info: RunInfo::default(),
            last: None,
            missed: 0,
            lockstep: None,
            acks: Vec::new(),
            evicted_at: None,
            wait: WaitStrategy::Block,
            recording: false,
            via_gateway: !inst.local_server_alive() && inst.gateway_alive(),
            instance: inst,
            summaries: None,
            last_summary: None,
            observed: None,
            thin: None,
            readiness: readiness::Readiness::default(),
        };
        let left = timeout.saturating_sub(start.elapsed()).max(Duration::from_secs(1));
        let info = c.request(ControlRequest::new(ControlKind::Info), left)?;
        // A server always answers `info`; a refusal comes from a gateway whose server across
        // the link did not answer (PROTOCOL.md, section 3.6).
        if info.ok != 1 {
            return Err(ClientError::Refused { request: "info".into(), message: info.message() });
        }
        if info.protocol_hash != sim_protocol::protocol_hash() || info.schema != sim_protocol::SCHEMA_VERSION {
            return Err(ClientError::Incompatible {
                server: info.protocol_hash,
                client: sim_protocol::protocol_hash(),
                server_schema: info.schema,
                client_schema: sim_protocol::SCHEMA_VERSION,
            });
        }
        c.info = info.info;
        if client_id != 0 {
            c.register(client_id)?;
        }
        Ok(c)
    }

    /// This process's iceoryx2 node id, sent with `register` and `join` so that the server can
    /// tell when this process dies.
    fn node_id(&self) -> u128 {
        self.node.id().value()
    }

    fn snap(&self) -> Result<&SnapshotPorts, ClientError> {
        self.ports.snap.as_ref().ok_or_else(|| {
            ClientError::Invalid("this connection is for control only (connect_control): it reads no snapshots".into())
        })
    }

    /// The server's run information (it changes only with a restart of the server).
    pub fn info(&self) -> &RunInfo {
        &self.info
    }

    /// Registers as `client_id` with the server, as `connect` does for a non-zero id; with 0 the
    /// server assigns an id, never one in use. Returns the id this connection now has (for a
    /// client that first sets itself up, say [`Connection::record`], and then registers).
    pub fn register(&mut self, client_id: u64) -> Result<u64, ClientError> {
        let req = ControlRequest::new(ControlKind::Register).with_client(client_id).with_node(self.node_id());
        let resp = self.control_ok(req, "register")?;
        self.client_id = if resp.client_id != 0 { resp.client_id } else { client_id };
        self.seq = 0;
        self.readiness.clear();
        Ok(self.client_id)
    }

    /// From now on, [`Connection::next_snapshot`] returns every snapshot in order instead of the
    /// newest, without taking part in lockstep: the server keeps up to its `--snapshot-buffer`
    /// snapshots for this client, so a recorder that wakes up late still reads every step (a
    /// recorder more than that many steps behind misses the oldest, counted in
    /// [`Connection::missed_steps`]).
    pub fn record(&mut self) -> Result<(), ClientError> {
        let k = self.info.snapshot_buffer as usize;
        if k < 2 {
            return Err(ClientError::Invalid(
                "the server keeps only the newest snapshot per subscriber: start it with --snapshot-buffer K (say 256) to record every step without lockstep".into(),
            ));
        }
        let service = sim_protocol::snapshot_service(&self.node, &self.instance, Side::Client)
            .map_err(|e| ClientError::Ipc(format!("snapshot service: {e}")))?;
        let recorder = service.subscriber_builder().buffer_size(k).create().map_err(|e| match e {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                full("snapshot subscribers", service.static_config().max_subscribers())
            }
            e => ipc("recording subscriber")(e),
        })?;
        match self.ports.snap.as_mut() {
            Some(snap) => snap.snapshots = recorder,
            None => return Err(ClientError::Invalid("a control-only connection cannot record".into())),
        }
        self.recording = true;
        Ok(())
    }

    /// How [`Connection::next_snapshot`] waits: block (the default), spin or hybrid.
    pub fn set_wait(&mut self, wait: WaitStrategy) {
        self.wait = wait;
    }

    /// The server's status now.
    pub fn status(&mut self) -> Result<RunStatus, ClientError> {
        Ok(self.control_ok(ControlRequest::new(ControlKind::Status), "status")?.status)
    }

    /// Whether the target is driven by commands (`--target-control external`).
    pub fn external_target(&self) -> bool {
        self.info.target_law == sim_protocol::TargetLawKind::External as u32
    }

    /// This client's id.
    pub fn client_id(&self) -> u64 {
        self.client_id
    }

    /// Snapshots skipped between two received ones, so far (the server never waits for readers).
    pub fn missed_steps(&self) -> u64 {
        self.missed
    }

    /// The iceoryx2 node (for users who add their own ports).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Sends a control request and waits for its answer. A request that reached no server
    /// (one that is still starting up: its services exist before its control port does) is
    /// sent again until one receives it or `timeout` passes; one that a server received is
    /// never sent twice.
    pub fn request(&mut self, req: ControlRequest, timeout: Duration) -> Result<ControlResponse, ClientError> {
        let start = Instant::now();
        let send = |ports: &Ports| {
            let pending = ports.control.send_copy(req).map_err(ipc("send control request"))?;
            let _ = ports.wake.notify();
            Ok::<_, ClientError>(pending)
        };
        let mut pending = send(&self.ports)?;
        let mut looked = start;
        loop {
            if pending.number_of_server_connections() == 0 {
                if start.elapsed() > timeout {
                    return Err(ClientError::Timeout { what: "control response", waited: timeout });
                }
                // No server port and no server process: nobody will ever answer.
                if looked.elapsed() >= GONE_CHECK {
                    looked = Instant::now();
                    if !self.instance.server_alive() {
                        return Err(ClientError::ServerLost("its process has exited".into()));
                    }
                }
                terminated()?;
                std::thread::sleep(Duration::from_millis(5));
                pending = send(&self.ports)?;
                continue;
            }
            if let Some(resp) = pending.receive().map_err(ipc("receive control response"))? {
                return Ok(*resp.payload());
            }
            if start.elapsed() > timeout {
                return Err(ClientError::Timeout { what: "control response", waited: timeout });
            }
            terminated()?;
            std::thread::sleep(Duration::from_micros(50));
        }
    }

    /// Sends a request and turns a refusal into [`ClientError::Refused`].
    pub fn control_ok(&mut self, req: ControlRequest, name: &str) -> Result<ControlResponse, ClientError> {
        let resp = self.request(req, Duration::from_secs(5))?;
        if resp.ok == 1 {
            Ok(resp)
        } else {
            Err(ClientError::Refused { request: name.to_string(), message: resp.message() })
        }
    }

    /// A control request by kind with an argument.
    pub fn simple(&mut self, kind: ControlKind, arg: u64) -> Result<ControlResponse, ClientError> {
        self.control_ok(ControlRequest::new(kind).with_arg(arg), kind.name())
    }

    /// A control request by kind with a text argument (a path or a pace).
    pub fn with_text(&mut self, kind: ControlKind, text: &str) -> Result<ControlResponse, ClientError> {
        let req = ControlRequest::new(kind).with_text(text).map_err(|e| ClientError::Invalid(e.to_string()))?;
        self.control_ok(req, &format!("{kind} {text}"))
    }

    /// Joins lockstep: the server then waits for this client's command (or "done") every step.
    /// A connection without an id gets one from the server (see [`Connection::client_id`]).
    pub fn join(&mut self, deadline: Duration, policy: TimeoutPolicy) -> Result<ControlResponse, ClientError> {
        let deadline_ms = deadline.as_millis().max(1) as u64;
        let mut req = ControlRequest::new(ControlKind::Join)
            .with_arg(deadline_ms)
            .with_client(self.client_id)
            .with_node(self.node_id());
        req.policy = policy as u32;
        let resp = self.control_ok(req, "join")?;
        if self.client_id == 0 {
            self.client_id = resp.client_id;
            self.seq = 0;
            self.readiness.clear();
        }
        self.lockstep = Some(Duration::from_millis(deadline_ms));
        self.evicted_at = None;
        Ok(resp)
    }

    /// Leaves lockstep.
    pub fn leave(&mut self) -> Result<ControlResponse, ClientError> {
        let resp = self.control_ok(ControlRequest::new(ControlKind::Leave).with_client(self.client_id), "leave")?;
        self.lockstep = None;
        Ok(resp)
    }

    /// The newest snapshot, waiting up to `timeout` for one newer than the last returned, copied
    /// out of shared memory ([`Connection::next_snapshot_view`] reads it in place).
    ///
    /// When none comes in time while the server's summaries show it there, the error is
    /// [`ClientError::NotCarried`]: this host does not get the full stream (behind a
    /// `sim-gateway --stream light`, read [`Connection::next_summary`] or
    /// [`Connection::next_thin_snapshot`] instead).
    pub fn next_snapshot(&mut self, timeout: Duration) -> Result<Snapshot, ClientError> {
        Ok(copied(self.wait_snapshot(Stream::Full, timeout, false)?))
    }

    /// The newest snapshot, waiting up to `timeout` for one newer than the last returned, read in
    /// place: zero-copy, released when the view is dropped (before the next call on the
    /// connection, which the borrow enforces). Fails as [`Connection::next_snapshot`].
    pub fn next_snapshot_view(&mut self, timeout: Duration) -> Result<SnapshotView<'_>, ClientError> {
        Ok(lent(self.wait_snapshot(Stream::Full, timeout, true)?))
    }

    /// Subscribes to `snapshot-thin` now (the first [`Connection::next_thin_snapshot`] does it
    /// otherwise), and to the summaries that tell its silences apart (see
    /// [`Connection::next_thin_snapshot`]).
    pub fn open_thin(&mut self) -> Result<(), ClientError> {
        if self.thin.is_some() {
            return Ok(());
        }
        let service = sim_protocol::thin_snapshot_service(&self.node, &self.instance, Side::Client)
            .map_err(|e| ClientError::Ipc(format!("snapshot-thin service: {e}")))?;
        let snapshots = service.subscriber_builder().buffer_size(1).create().map_err(|e| match e {
            // A fixed number, not --max-subscribers: each reserves two whole snapshots.
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => ClientError::Full {
                limit: format!("its {} snapshot-thin readers", service.static_config().max_subscribers()),
            },
            e => ipc("snapshot-thin subscriber")(e),
        })?;
        let summaries = sim_protocol::summary_service(&self.node, &self.instance, Side::Client)
            .map_err(|e| ClientError::Ipc(format!("summary service: {e}")))?;
        let progress = summaries.subscriber_builder().buffer_size(1).create().map_err(|e| match e {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                full("summary subscribers", summaries.static_config().max_subscribers())
            }
            e => ipc("summary subscriber")(e),
        })?;
        self.thin = Some(ThinReader { snapshots, progress, last: None, seen: None });
        Ok(())
    }

    /// The newest snapshot of `snapshot-thin` (the whole snapshot, every K steps once
    /// `sim-ctl thin-every K` was sent: the stream that a `sim-gateway --stream light` carries
    /// with the summaries), waiting up to `timeout` for one newer than the last returned,
    /// copied out; subscribes first if [`Connection::open_thin`] was not called. Steps between
    /// two thin snapshots are not counted in [`Connection::missed_steps`].
    ///
    /// [`ClientError::NotCarried`] when none comes in time while the server's summaries show it
    /// there (no `thin-every` yet, or turned off); [`ClientError::Finished`] once the server
    /// exited at its `--until` (`--exit-at-until`) after its summaries showed the run finished,
    /// even when the until step is no multiple of K.
    pub fn next_thin_snapshot(&mut self, timeout: Duration) -> Result<Snapshot, ClientError> {
        self.open_thin()?;
        Ok(copied(self.wait_snapshot(Stream::Thin, timeout, false)?))
    }

    /// [`Connection::next_thin_snapshot`], read in place as [`Connection::next_snapshot_view`]
    /// reads `snapshot`.
    pub fn next_thin_snapshot_view(&mut self, timeout: Duration) -> Result<SnapshotView<'_>, ClientError> {
        self.open_thin()?;
        Ok(lent(self.wait_snapshot(Stream::Thin, timeout, true)?))
    }

    /// The subscriber of `stream`.
    fn subscriber(
        &self,
        stream: Stream,
    ) -> Result<&Subscriber<ipc::Service, [AgentState], SnapshotHeader>, ClientError> {
        match stream {
            Stream::Full => Ok(&self.snap()?.snapshots),
            Stream::Thin => Ok(&self.thin.as_ref().expect("opened before any wait on it").snapshots),
        }
    }

    /// (epoch, step) of the last snapshot of `stream` returned.
    fn last_of(&self, stream: Stream) -> Option<(u64, u64)> {
        match stream {
            Stream::Full => self.last,
            Stream::Thin => self.thin.as_ref().and_then(|t| t.last),
        }
    }

    /// The newest snapshot of `stream` in its queue (recording: the oldest unread), lent or
    /// copied.
    fn take_newest(&mut self, stream: Stream, lend: bool) -> Result<Option<Taken>, ClientError> {
        let recording = self.recording && stream == Stream::Full;
        let mut newest = None;
        while let Some(sample) = self.subscriber(stream)?.receive().map_err(ipc("receive snapshot"))? {
            if lend {
                // The service lends one sample at a time: one is let go before the next is
                // taken, and kept when it is the newest.
                if recording || !self.subscriber(stream)?.has_samples().map_err(ipc("look for snapshots"))? {
                    newest = Some(Taken::Lent(sample, sim_protocol::monotonic_ns()));
                    break;
                }
            } else {
                // Copied as it comes and let go at once; the last copy is the newest.
                let (header, agents) = (*sample.user_header(), sample.payload().to_vec());
                newest = Some(Taken::Copy(Snapshot { header, agents, received_ns: sim_protocol::monotonic_ns() }));
                if recording {
                    break;
                }
            }
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a snapshot of `stream` newer than the last returned
    /// ([`Connection::take_newest`]).
    fn wait_snapshot(&mut self, stream: Stream, timeout: Duration, lend: bool) -> Result<Taken, ClientError> {
        let (start, mut turns) = (Instant::now(), 0u32);
        let mut looked = start;
        let seen_before = self.thin.as_ref().and_then(|t| t.seen);
        loop {
            if let Some(taken) = self.take_newest(stream, lend)? {
                let key = taken.key();
                let last = self.last_of(stream);
                if self.recording && stream == Stream::Full && last == Some(key) {
                    continue; // the history copy of one already read
                }
                if last != Some(key) {
                    match stream {
                        Stream::Full => {
                            if let Some((epoch, step)) = last {
                                if epoch == key.0 && key.1 > step + 1 {
                                    self.missed += key.1 - step - 1;
                                }
                            }
                            self.last = Some(key);
                        }
                        Stream::Thin => self.thin.as_mut().expect("opened before any wait on it").last = Some(key),
                    }
                    return Ok(taken);
                }
            }
            self.watch_progress()?;
            self.check_evicted()?;
            self.resend_readiness(self.last_of(stream))?;
            if looked.elapsed() >= GONE_CHECK {
                looked = Instant::now();
                self.check_finished(stream)?;
            }
            let Some(left) = timeout.checked_sub(start.elapsed()) else {
                return Err(self.silence(stream, timeout, seen_before));
            };
            terminated()?;
            if self.wait.spins_after(start.elapsed()) {
                sim_protocol::wait::spin_turn(&mut turns);
                continue;
            }
            match self.snap()?.snapshot_event.timed_wait(|_| {}, left.min(Duration::from_millis(100))) {
                // A signal interrupted the wait (SIGCONT after Ctrl-Z, SIGWINCH, …): not a
                // reason to stop; the loop looks for a termination request and waits on.
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc("wait for snapshot")(e)),
            }
        }
    }

    /// Keeps the newest summary of a `snapshot-thin` reader's progress subscriber.
    fn watch_progress(&mut self) -> Result<(), ClientError> {
        let Some(thin) = self.thin.as_mut() else { return Ok(()) };
        while let Some(sample) = thin.progress.receive().map_err(ipc("receive summary"))? {
            thin.seen = Some(Progress::of(&sample.payload().header));
        }
        Ok(())
    }

    /// [`ClientError::Finished`] once the server has exited after this client read the
    /// snapshot of its until step (or a later one) on `stream`, or, on `snapshot-thin`, after
    /// its summaries showed the run finished: `--exit-at-until` ends so. A server that exits
    /// before (killed, or failed) is not finished: the wait goes on to its timeout.
    fn check_finished(&self, stream: Stream) -> Result<(), ClientError> {
        let until = self.info.until_step;
        let read = self.last_of(stream).map(|(_, step)| step);
        let ended = match stream {
            Stream::Full => false,
            Stream::Thin => self
                .thin
                .as_ref()
                .and_then(|t| t.seen)
                .is_some_and(|p| p.flags & sim_protocol::FLAG_FINISHED != 0 || p.step >= until),
        };
        match read {
            Some(step) if (step >= until || ended) && !self.instance.server_alive() => {
                Err(ClientError::Finished { step })
            }
            _ => Ok(()),
        }
    }

    /// Nothing on `stream` for `waited` (`seen_before`: a thin reader's newest summary when the
    /// wait began): [`ClientError::NotCarried`] when a summary (or, with
    /// nothing read yet, an answer to `status`) shows the server there all the same
    /// ([`not_carried`]), else [`Connection::timed_out`].
    fn silence(&mut self, stream: Stream, waited: Duration, seen_before: Option<Progress>) -> ClientError {
        let last = self.last_of(stream);
        let mut summary = match stream {
            Stream::Full => self.ask_summary(last),
            // Only a summary that came during this wait shows the server stepping now: the one
            // seen before may be the last of a server that has stalled or exited since.
            Stream::Thin => {
                let _ = self.watch_progress();
                let seen = self.thin.as_ref().and_then(|t| t.seen);
                seen.filter(|s| Some(*s) != seen_before && self.instance.server_alive())
            }
        };
        // Nothing read at all: a paused server publishes no summary (and has no history of
        // them when nobody subscribed before), but its answer to `status` shows it there just
        // as well, and a stream that ever had a snapshot would have handed it over (history 1).
        if summary.is_none() && last.is_none() && self.instance.server_alive() {
            if let Ok(resp) = self.request(ControlRequest::new(ControlKind::Status), GATEWAY_ASKED) {
                if resp.ok == 1 {
                    let st = resp.status;
                    summary = Some(Progress { epoch: st.epoch, step: st.step, flags: st.flags });
                }
            }
        }
        match not_carried(stream, last, summary) {
            Some(fix) => {
                ClientError::NotCarried { what: stream.what(), waited, step: summary.map_or(0, |s| s.step), fix }
            }
            None => self.timed_out(stream.what(), waited),
        }
    }

    /// The newest summary that comes within [`SUMMARY_ASKED`] to a subscriber opened for the
    /// question (and dropped after, so that the server stops computing them), returned early
    /// once one is newer than `last`; `None` when the server is gone or sends none.
    fn ask_summary(&self, last: Option<(u64, u64)>) -> Option<Progress> {
        if !self.instance.server_alive() {
            return None;
        }
        let service = sim_protocol::summary_service(&self.node, &self.instance, Side::Client).ok()?;
        let sub = service.subscriber_builder().buffer_size(1).create().ok()?;
        let (start, mut newest) = (Instant::now(), None);
        while start.elapsed() < SUMMARY_ASKED && terminated().is_ok() {
            while let Ok(Some(sample)) = sub.receive() {
                newest = Some(Progress::of(&sample.payload().header));
            }
            if newest.is_some_and(|p: Progress| last.is_none_or(|(epoch, step)| p.epoch != epoch || p.step > step)) {
                break;
            }
            // The server notifies the snapshot event after each summary.
            let snap = self.snap().ok()?;
            let _ = snap.snapshot_event.timed_wait(|_| {}, Duration::from_millis(50));
        }
        newest
    }

    /// Nothing for `waited`: [`ClientError::Timeout`], or for a server reached through this
    /// host's gateway [`ClientError::Unreachable`] with the gateway's account of the silence (it
    /// answers control itself while the far side is silent, PROTOCOL.md section 3.6).
    fn timed_out(&mut self, what: &'static str, waited: Duration) -> ClientError {
        let timeout = ClientError::Timeout { what, waited };
        if !self.via_gateway {
            return timeout;
        }
        let why = if !self.instance.gateway_alive() {
            "the sim-gateway on this host, through which the server was reached, has exited".to_string()
        } else {
            match self.request(ControlRequest::new(ControlKind::Status), GATEWAY_ASKED) {
                // The server answers across the link: it is paused or stalled, as without one.
                Ok(resp) if resp.ok == 1 => return timeout,
                Ok(resp) => format!("the sim-gateway on this host says: {}", resp.message()),
                Err(_) => "the sim-gateway on this host does not answer either".to_string(),
            }
        };
        ClientError::Unreachable { what, waited, why }
    }

    /// Whether the server was reached through this host's `sim-gateway` (no server of the
    /// instance on this host at connect).
    pub fn via_gateway(&self) -> bool {
        self.via_gateway
    }

    /// Whether the server's process (or a gateway standing for it) is still there.
    pub fn server_alive(&self) -> bool {
        self.instance.server_alive()
    }

    /// Leaves lockstep if the server is still there to hear it (at the end of a run, whose
    /// server may have exited with `--exit-at-until`); errors are ignored, the run is over.
    pub fn leave_at_end(&mut self) {
        if self.lockstep.is_some() && self.instance.server_alive() {
            let _ = self.leave();
        }
    }

    /// Subscribes to the `summary` service now (the first [`Connection::next_summary`] does it
    /// otherwise): before a join, so that the summary the server publishes for the joining
    /// client is not missed.
    pub fn open_summaries(&mut self) -> Result<(), ClientError> {
        if self.summaries.is_some() {
            return Ok(());
        }
        let service = sim_protocol::summary_service(&self.node, &self.instance, Side::Client)
            .map_err(|e| ClientError::Ipc(format!("summary service: {e}")))?;
        let sub =
            service.subscriber_builder().buffer_size(sim_protocol::COMMAND_QUEUE).create().map_err(|e| match e {
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                    full("summary subscribers", service.static_config().max_subscribers())
                }
                e => ipc("summary subscriber")(e),
            })?;
        self.summaries = Some(sub);
        Ok(())
    }

    /// The next [`Summary`] (header and metrics of one step, no agents: the light stream for a
    /// reader behind a gateway), in order (up to 256 queued), waiting up to `timeout`; subscribes
    /// first if [`Connection::open_summaries`] was not called.
    pub fn next_summary(&mut self, timeout: Duration) -> Result<Summary, ClientError> {
        self.open_summaries()?;
        let start = Instant::now();
        let mut looked = start;
        loop {
            let sub = self.summaries.as_ref().expect("subscribed above");
            if let Some(sample) = sub.receive().map_err(ipc("receive summary"))? {
                let key = (sample.header.epoch, sample.header.step);
                if self.last_summary == Some(key) {
                    continue; // sent again while lockstep waits: already returned
                }
                self.last_summary = Some(key);
                return Ok(*sample.payload());
            }
            self.check_evicted()?;
            self.resend_readiness(self.last_summary)?;
            // `--exit-at-until` after the summary of the until step was read: the end of the run.
            if looked.elapsed() >= GONE_CHECK {
                looked = Instant::now();
                if let Some((_, step)) = self.last_summary {
                    if step >= self.info.until_step && !self.instance.server_alive() {
                        return Err(ClientError::Finished { step });
                    }
                }
            }
            let Some(left) = timeout.checked_sub(start.elapsed()) else {
                return Err(self.timed_out("summary", timeout));
            };
            terminated()?;
            // The server notifies the snapshot event after each summary too.
            match self.snap()?.snapshot_event.timed_wait(|_| {}, left.min(Duration::from_millis(100))) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc("wait for summary")(e)),
            }
        }
    }

    /// Sends `u` to drive step `apply_at_step`; returns the command's sequence number.
    pub fn send_input(&mut self, apply_at_step: u64, u: [f64; 3]) -> Result<u64, ClientError> {
        self.send(CommandKind::Input as u32, apply_at_step, u)
    }

    /// Tells a lockstep server this client is done with step `step` (no new input).
    pub fn send_done(&mut self, step: u64) -> Result<u64, ClientError> {
        self.send(CommandKind::Done as u32, step, [0.0; 3])
    }

    /// Sends a raw command (any kind value, for tests of the server's validation).
    ///
    /// While joined, an input or done is this participant's readiness: a snapshot wait that sees
    /// neither its step come nor any answer of it for [`resend_interval`] sends it again, with
    /// the next seq, until the deadline (PROTOCOL.md §9, "A readiness command lost on the way";
    /// logged at warn). The answers of all its sendings reach [`Connection::acks`] as one, under
    /// the seq returned here.
    pub fn send(&mut self, kind: u32, apply_at_step: u64, u: [f64; 3]) -> Result<u64, ClientError> {
        let seq = self.transmit(kind, apply_at_step, u)?;
        let readiness = [CommandKind::Input as u32, CommandKind::Done as u32].contains(&kind);
        if self.lockstep.is_some() && readiness {
            let epoch = self.last.or(self.thin.as_ref().and_then(|t| t.last)).or(self.last_summary).map(|(e, _)| e);
            self.readiness.sent(kind, apply_at_step, u, seq, epoch, Instant::now());
        }
        Ok(seq)
    }

    /// Sends a command with the next seq and wakes the server.
    fn transmit(&mut self, kind: u32, apply_at_step: u64, u: [f64; 3]) -> Result<u64, ClientError> {
        self.seq += 1;
        let cmd = TargetCommand {
            client_id: self.client_id,
            seq: self.seq,
            apply_at_step,
            u,
            send_ns: sim_protocol::monotonic_ns(),
            kind,
            _pad: 0,
        };
        self.ports.commands.send_copy(cmd).map_err(ipc("send command"))?;
        let _ = self.ports.wake.notify();
        tracing::debug!(client = self.client_id, seq = self.seq, kind, apply_at_step, "command sent");
        Ok(self.seq)
    }

    /// Sends the last readiness command again when it is due ([`readiness::Readiness::due`]):
    /// `last` is the newest snapshot (or summary) of the stream waited on.
    fn resend_readiness(&mut self, last: Option<(u64, u64)>) -> Result<(), ClientError> {
        let Some(deadline) = self.lockstep else { return Ok(()) };
        let now = Instant::now();
        let Some(due) = self.readiness.due(now, deadline, self.seq, last) else { return Ok(()) };
        let seq = self.transmit(due.kind, due.apply_at_step, due.u)?;
        self.readiness.resent(seq, now);
        let kind = if due.kind == CommandKind::Input as u32 { "input" } else { "done" };
        tracing::warn!(
            client = self.client_id,
            step = due.apply_at_step,
            seq = due.first,
            resent_as = seq,
            "lockstep: no step after {kind} for step {} (seq {}) within {:?}, and no answer: sent it again as seq {seq}",
            due.apply_at_step,
            due.first,
            due.interval,
        );
        Ok(())
    }

    /// Acknowledgements of this client's commands that have arrived (an eviction notice is kept
    /// apart: see [`ClientError::Evicted`]).
    pub fn acks(&mut self) -> Result<Vec<Ack>, ClientError> {
        self.poll_acks()?;
        Ok(std::mem::take(&mut self.acks))
    }

    /// From now on, keeps every ack the server publishes, of every client, for
    /// [`Connection::take_observed_acks`] (a monitor that logs them; this client's own acks
    /// still reach [`Connection::acks`] too).
    pub fn observe_acks(&mut self) {
        self.observed.get_or_insert_with(Vec::new);
    }

    /// Appends to `out` every ack (of any client) that arrived since the last call, in the
    /// order the server sent them; nothing unless [`Connection::observe_acks`] was called. The
    /// server's ack queue holds 512 per subscriber: a caller that reads them once per snapshot
    /// keeps up.
    pub fn take_observed_acks(&mut self, out: &mut Vec<Ack>) -> Result<(), ClientError> {
        self.poll_acks()?;
        if let Some(seen) = self.observed.as_mut() {
            out.append(seen);
        }
        Ok(())
    }

    /// Moves the acks that arrived for this client into `self.acks`, noting an eviction (and
    /// every ack into `self.observed` while observing).
    fn poll_acks(&mut self) -> Result<(), ClientError> {
        while let Some(sample) = self.ports.acks.receive().map_err(ipc("receive ack"))? {
            let wire = *sample.payload();
            let own = wire.client_id == self.client_id && self.client_id != 0;
            // Another client's ack of a status this build does not know is not this client's
            // fault: an observer skips it, as everyone else does.
            let ack = match Ack::decode(&wire) {
                Ok(ack) => ack,
                Err(e) if own => return Err(e),
                Err(_) => continue,
            };
            if let Some(seen) = self.observed.as_mut() {
                seen.push(ack);
            }
            if !own {
                continue;
            }
            if ack.status == AckStatus::Evicted {
                self.evicted_at = Some(ack.step);
            } else {
                self.readiness.answer(ack, &mut self.acks);
            }
        }
        Ok(())
    }

    /// [`ClientError::Evicted`] once the server has evicted this lockstep participant.
    fn check_evicted(&mut self) -> Result<(), ClientError> {
        let Some(deadline) = self.lockstep else { return Ok(()) };
        self.poll_acks()?;
        match self.evicted_at {
            Some(step) => {
                self.lockstep = None;
                Err(ClientError::Evicted { step, deadline_ms: deadline.as_millis() as u64 })
            }
            None => Ok(()),
        }
    }

    /// Waits for the ack of `seq`, keeping the others that arrive meanwhile in `seen`, the way
    /// [`Connection::set_wait`] says: spinning while the strategy spins; else, a lockstep
    /// participant sleeps on the `snapshot` event (the server publishes the acks of step k just
    /// before the snapshot of k + 1, PROTOCOL.md §7) and any other client polls every 50 µs.
    pub fn wait_ack(&mut self, seq: u64, timeout: Duration, seen: &mut Vec<Ack>) -> Result<Ack, ClientError> {
        let (start, mut turns) = (Instant::now(), 0u32);
        loop {
            let fresh = self.acks()?;
            seen.extend(fresh);
            if let Some(i) = seen.iter().position(|a| a.answers(seq)) {
                // A notice answers every seq of its range: it stays for the others, until its last.
                let covers_more = seen[i].status == AckStatus::Lost && seq < seen[i].apply_at_step;
                return Ok(if covers_more { seen[i] } else { seen.remove(i) });
            }
            let Some(left) = timeout.checked_sub(start.elapsed()) else {
                return Err(self.timed_out("command ack", timeout));
            };
            terminated()?;
            // Its answer may wait on a readiness command lost on the way, as a snapshot may.
            self.resend_readiness(self.last)?;
            match (self.wait.spins_after(start.elapsed()), &self.ports.snap) {
                (true, _) => sim_protocol::wait::spin_turn(&mut turns),
                // A refusal comes with no snapshot after it: look again within a millisecond.
                (false, Some(snap)) if self.lockstep.is_some() => {
                    let _ = snap.snapshot_event.timed_wait(|_| {}, left.min(Duration::from_millis(1)));
                }
                _ => std::thread::sleep(Duration::from_micros(50)),
            }
        }
    }
}

/// [`ClientError::Terminated`] once SIGINT or SIGTERM (see [`sim_protocol::signals`]) arrived.
pub fn terminated() -> Result<(), ClientError> {
    match sim_protocol::signals::termination() {
        Some(signal) => Err(ClientError::Terminated(signal)),
        None => Ok(()),
    }
}

/// Turns an error met while running against a connected server into [`ClientError::ServerLost`]
/// (a timeout or a broken port then means the server is gone), keeping the others
/// ([`ClientError::Unreachable`] already says which side went silent).
pub fn lost(err: ClientError) -> ClientError {
    match err {
        ClientError::Timeout { what, waited } => ClientError::ServerLost(format!("no {what} for {waited:?}")),
        ClientError::Ipc(e) => ClientError::ServerLost(e),
        other => other,
    }
}

/// Removes the files that iceoryx2 left for `prefix` in `/dev/shm` and under `/tmp/iceoryx2`
/// (call it once no process of that prefix is alive: `sim-demo` does for its own prefix after
/// stopping its children); returns how many it removed. Only names that start with `prefix`
/// are touched, so pass a prefix no one else uses (an empty one removes nothing).
pub fn remove_prefix_files(prefix: &str) -> usize {
    fn walk(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let path = e.path();
            match e.file_type() {
                Ok(t) if t.is_dir() => walk(&path, prefix, removed),
                Ok(_) if e.file_name().to_string_lossy().starts_with(prefix) && std::fs::remove_file(&path).is_ok() => {
                    *removed += 1
                }
                _ => {}
            }
        }
    }
    let mut removed = 0;
    if !prefix.is_empty() {
        walk(std::path::Path::new("/dev/shm"), prefix, &mut removed);
        walk(std::path::Path::new("/tmp/iceoryx2"), prefix, &mut removed);
    }
    removed
}

impl Snapshot {
    /// The snapshot as a sim-core [`State`](sim_core::State), moving frame included, so the
    /// diagnostics of `sim-server run` can be computed from it. The data are taken raw (as the
    /// server integrated them, off the sphere included); a snapshot with no agents or a
    /// non-finite value is refused.
    pub fn to_state(&self) -> Result<sim_core::State, sim_core::StateError> {
        state_of(&self.header, &self.agents)
    }

    /// Whether the server reached its `--until`.
    pub fn finished(&self) -> bool {
        self.header.flags & sim_protocol::FLAG_FINISHED != 0
    }
}

/// A snapshot's header and agents as a sim-core [`State`](sim_core::State) (see
/// [`Snapshot::to_state`]).
fn state_of(h: &SnapshotHeader, agents: &[AgentState]) -> Result<sim_core::State, sim_core::StateError> {
    let v = |a: [f64; 3]| sim_core::Vec3::new(a[0], a[1], a[2]);
    let f = h.frame;
    let parts = sim_core::StateParts {
        target: sim_core::Body { q: v(h.target_q), p: v(h.target_p) },
        q: agents.iter().map(|a| v(a.q)).collect(),
        p: agents.iter().map(|a| v(a.p)).collect(),
        frame: [v([f[0], f[1], f[2]]), v([f[3], f[4], f[5]]), v([f[6], f[7], f[8]])],
        dissipated: h.dissipated,
        anchor: v(h.anchor),
    };
    sim_core::State::from_parts(parts, sim_core::InitialMode::Raw)
}

/// The server's model, rebuilt exactly from its run information (for diagnostics and the
/// theory's predictions).
pub fn model_spec(info: &RunInfo) -> Result<sim_core::ModelSpec, ClientError> {
    sim_protocol::model::model_spec(info).map_err(|e| ClientError::BadInfo(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_protocol::{FLAG_FINISHED, FLAG_PAUSED};

    fn at(epoch: u64, step: u64, flags: u32) -> Option<Progress> {
        Some(Progress { epoch, step, flags })
    }

    /// Behind a `sim-gateway --stream light`: no snapshot ever, the summaries step on (or show a
    /// paused server, which history 1 would have handed a snapshot of all the same).
    #[test]
    fn an_empty_full_stream_beside_summaries_names_the_light_readers() {
        for flags in [0, FLAG_PAUSED] {
            let fix = not_carried(Stream::Full, None, at(0, 120, flags)).expect("the stream is not carried");
            assert!(fix.contains("--stream light") && fix.contains("--summary") && fix.contains("--thin"), "{fix}");
            assert!(fix.contains("thin-every K"), "{fix}");
        }
        // Snapshots came, then stopped while the summaries went on.
        assert_eq!(not_carried(Stream::Full, Some((0, 100)), at(0, 150, 0)), Some(FULL_NOT_CARRIED));
        // A reset: the summary's epoch is newer though its step is not.
        assert_eq!(not_carried(Stream::Full, Some((0, 100)), at(1, 0, 0)), Some(FULL_NOT_CARRIED));
    }

    #[test]
    fn thin_snapshots_never_published_or_stopped_name_thin_every() {
        assert_eq!(not_carried(Stream::Thin, None, at(0, 7, 0)), Some(THIN_OFF));
        assert_eq!(not_carried(Stream::Thin, None, at(0, 7, FLAG_PAUSED)), Some(THIN_OFF));
        assert_eq!(not_carried(Stream::Thin, Some((0, 50)), at(0, 900, 0)), Some(THIN_STOPPED));
        for fix in [THIN_OFF, THIN_STOPPED] {
            assert!(fix.contains("sim-ctl thin-every K"), "{fix}");
        }
    }

    /// What a timeout already says: no summary (the server is gone or stalled), none newer than
    /// the last snapshot read (paused or stalled, every stream alike), or a newer one that says
    /// the run stopped after it.
    #[test]
    fn a_paused_stalled_or_gone_server_is_a_plain_timeout() {
        for stream in [Stream::Full, Stream::Thin] {
            assert_eq!(not_carried(stream, None, None), None);
            assert_eq!(not_carried(stream, Some((0, 100)), None), None);
            assert_eq!(not_carried(stream, Some((0, 100)), at(0, 100, FLAG_PAUSED)), None);
            assert_eq!(not_carried(stream, Some((0, 100)), at(0, 90, 0)), None, "a stale history sample");
            assert_eq!(not_carried(stream, Some((0, 100)), at(0, 105, FLAG_PAUSED)), None);
            assert_eq!(not_carried(stream, Some((0, 100)), at(0, 105, FLAG_FINISHED)), None);
        }
    }

    #[test]
    fn not_carried_says_what_was_awaited_the_step_and_the_fix() {
        let e = ClientError::NotCarried { what: "snapshot", waited: Duration::from_secs(2), step: 42, fix: THIN_OFF };
        let text = e.to_string();
        assert!(text.starts_with("no snapshot within 2s, yet the server is there (at step 42): "), "{text}");
        assert!(text.ends_with(THIN_OFF), "{text}");
        assert!(!lost(e).to_string().contains("stopped, stalled or died"), "lost() keeps it");
    }
}
