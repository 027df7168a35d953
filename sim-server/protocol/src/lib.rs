//! # The spheretrack wire protocol
//!
//! One definition of everything that crosses a process boundary, shared by `sim-server`, the
//! clients and the tests. All types are `#[repr(C)]` [`ZeroCopySend`] with explicit type names and
//! explicit padding, so other languages can mirror them.
//!
//! Services of an instance `I` (every name starts with `spheretrack/I/`):
//!
//! | name | pattern | payload | who writes |
//! |---|---|---|---|
//! | `snapshot` | publish-subscribe, history 1 | `[AgentState]` + [`SnapshotHeader`] | the server, every step |
//! | `snapshot` | event | — | the server, after each snapshot |
//! | `commands` | publish-subscribe | [`TargetCommand`] | any client |
//! | `acks` | publish-subscribe | [`CommandAck`] | the server, one per command |
//! | `control` | request-response | [`ControlRequest`] → [`ControlResponse`] | clients ask, the server answers |
//! | `wake` | event | — | clients, after a command or request, so a waiting server wakes |
//!
//! The builders in this crate are used on both sides, so the QoS requirements can never
//! disagree.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

pub use iceoryx2;

/// Bumped on every incompatible change of a type below.
pub const SCHEMA_VERSION: u32 = 1;

/// Sources tracked in [`SnapshotHeader::last_applied`].
pub const MAX_SOURCES: usize = 8;

/// Length of the fixed text fields.
pub const TEXT_LEN: usize = 192;

/// One agent in a snapshot.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::AgentState")]
#[repr(C)]
pub struct AgentState {
    /// Position q_i.
    pub q: [f64; 3],
    /// Velocity p_i.
    pub p: [f64; 3],
}

/// The last command applied from one source.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("spheretrack::LastApplied")]
#[repr(C)]
pub struct LastApplied {
    /// The client id (0: slot unused).
    pub client_id: u64,
    /// Its sequence number.
    pub seq: u64,
    /// The step it was applied at.
    pub step: u64,
}

/// Snapshot flag: the server is paused.
pub const FLAG_PAUSED: u32 = 1;
/// Snapshot flag: the server reached `--until` and holds.
pub const FLAG_FINISHED: u32 = 2;
/// Snapshot flag: the target is driven by external commands.
pub const FLAG_EXTERNAL: u32 = 4;

/// The header of every snapshot; the agents follow as the slice payload.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::SnapshotHeader")]
#[repr(C)]
pub struct SnapshotHeader {
    /// [`SCHEMA_VERSION`].
    pub schema: u32,
    /// [`FLAG_PAUSED`] | [`FLAG_FINISHED`] | [`FLAG_EXTERNAL`].
    pub flags: u32,
    /// The step counter k (the state is at t = k·dt).
    pub step: u64,
    /// t = k·dt.
    pub t: f64,
    /// The fixed step.
    pub dt: f64,
    /// The number of agents (the payload's length).
    pub n: u64,
    /// FNV-1a of the state's bits (`sim_core::diagnostics::state_hash`).
    pub state_hash: u64,
    /// CLOCK_MONOTONIC at publish, in ns (compare with the receiver's on the same host).
    pub publish_ns: u64,
    /// How many times the world was reset or restored (a client sees discontinuities).
    pub epoch: u64,
    /// The target's position.
    pub target_q: [f64; 3],
    /// The target's velocity.
    pub target_p: [f64; 3],
    /// The `u_γ` held over the step that led here.
    pub u: [f64; 3],
    /// The last applied command of each source, in registration order.
    pub last_applied: [LastApplied; MAX_SOURCES],
    /// The moving frame S of Section 5.1, columns one after the other (a diagnostic).
    pub frame: [f64; 9],
    /// The target's position in the moving frame, x_γ.
    pub anchor: [f64; 3],
    /// `∫ 2 c_p E_k dt` so far.
    pub dissipated: f64,
}

/// What a [`TargetCommand`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Hold `u` from `apply_at_step` on.
    Input = 0,
    /// No new input; in lockstep: "done with step `apply_at_step`".
    Done = 1,
}

/// A target control command.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::TargetCommand")]
#[repr(C)]
pub struct TargetCommand {
    /// The sender (registered with [`ControlKind::Register`] or [`ControlKind::Join`]).
    pub client_id: u64,
    /// Increasing per client.
    pub seq: u64,
    /// The step whose integration this input drives (held over all four RK4 stages).
    pub apply_at_step: u64,
    /// `u_γ`.
    pub u: [f64; 3],
    /// CLOCK_MONOTONIC at send, in ns.
    pub send_ns: u64,
    /// A [`CommandKind`] as u32.
    pub kind: u32,
    /// Explicit padding.
    pub _pad: u32,
}

/// The outcome of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum AckStatus {
    /// Applied at `step`.
    Applied = 0,
    /// Its step had already run when it arrived.
    Late = 1,
    /// `u` has a NaN or infinite component.
    NonFinite = 2,
    /// `|u|` is above the server's `--max-u`.
    AboveBound = 3,
    /// The client id is not registered.
    UnknownClient = 4,
    /// The server drives the target by the scenario's law (`--target-control builtin`).
    BuiltinControl = 5,
    /// Another command for the same step won (the highest (client id, seq) wins), or a reset
    /// or restore dropped it.
    Superseded = 6,
    /// Too many commands are waiting for future steps.
    QueueFull = 7,
    /// `kind` is not a [`CommandKind`].
    BadKind = 8,
    /// The sequence number is not above the client's previous one.
    StaleSeq = 9,
}

impl AckStatus {
    /// From the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        use AckStatus::*;
        [Applied, Late, NonFinite, AboveBound, UnknownClient, BuiltinControl, Superseded, QueueFull, BadKind, StaleSeq]
            .into_iter()
            .find(|s| *s as u32 == v)
    }

    /// A short explanation for people.
    pub fn reason(self) -> &'static str {
        match self {
            AckStatus::Applied => "applied",
            AckStatus::Late => "late: its step had already run",
            AckStatus::NonFinite => "u is not finite",
            AckStatus::AboveBound => "|u| is above the server's --max-u",
            AckStatus::UnknownClient => "unknown client id: register first",
            AckStatus::BuiltinControl => "the server drives the target itself (--target-control builtin)",
            AckStatus::Superseded => "superseded by another command for the same step, or by a reset/restore",
            AckStatus::QueueFull => "too many commands waiting for future steps",
            AckStatus::BadKind => "unknown command kind",
            AckStatus::StaleSeq => "sequence number not above the previous one",
        }
    }
}

/// The server's answer to a command.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::CommandAck")]
#[repr(C)]
pub struct CommandAck {
    /// The command's client.
    pub client_id: u64,
    /// The command's sequence number.
    pub seq: u64,
    /// The command's `apply_at_step`.
    pub apply_at_step: u64,
    /// The step it was applied at (valid when applied), else the server's step when refused.
    pub step: u64,
    /// The command's `send_ns`, echoed for latency measurement.
    pub send_ns: u64,
    /// An [`AckStatus`] as u32.
    pub status: u32,
    /// Explicit padding.
    pub _pad: u32,
}

/// What a control request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// The current status.
    Status = 1,
    /// Static run information (scenario, N, dt, parameters, schema).
    Info = 2,
    /// Stop stepping.
    Pause = 3,
    /// Resume stepping.
    Resume = 4,
    /// Run `arg` more steps, then pause.
    Step = 5,
    /// Run until step `arg`, then pause.
    RunUntil = 6,
    /// Back to the scenario's initial state.
    Reset = 7,
    /// Save the state to the file `text`.
    SaveState = 8,
    /// Restore the state from the file `text`.
    RestoreState = 9,
    /// Set the pace to `text` (`fast`, `realtime[:F]`, `lockstep`).
    SetPace = 10,
    /// Shut the server down cleanly.
    Shutdown = 11,
    /// Register `client_id` as a command source.
    Register = 12,
    /// Register `client_id` as a lockstep participant (`arg` = deadline in ms, `policy`).
    Join = 13,
    /// Leave lockstep (the client stays registered).
    Leave = 14,
}

impl ControlKind {
    /// From the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        use ControlKind::*;
        [
            Status,
            Info,
            Pause,
            Resume,
            Step,
            RunUntil,
            Reset,
            SaveState,
            RestoreState,
            SetPace,
            Shutdown,
            Register,
            Join,
            Leave,
        ]
        .into_iter()
        .find(|k| *k as u32 == v)
    }
}

/// What the server does when a lockstep participant misses its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TimeoutPolicy {
    /// Step anyway, holding the last input.
    Hold = 0,
    /// Pause the server.
    Pause = 1,
    /// Remove the participant and go on.
    Evict = 2,
    /// Shut the server down with an error.
    Abort = 3,
}

impl TimeoutPolicy {
    /// From the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        use TimeoutPolicy::*;
        [Hold, Pause, Evict, Abort].into_iter().find(|p| *p as u32 == v)
    }

    /// The name used in journals and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            TimeoutPolicy::Hold => "hold",
            TimeoutPolicy::Pause => "pause",
            TimeoutPolicy::Evict => "evict",
            TimeoutPolicy::Abort => "abort",
        }
    }

    /// From its name.
    pub fn from_name(s: &str) -> Option<Self> {
        [TimeoutPolicy::Hold, TimeoutPolicy::Pause, TimeoutPolicy::Evict, TimeoutPolicy::Abort]
            .into_iter()
            .find(|p| p.name() == s)
    }
}

/// A control request.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::ControlRequest")]
#[repr(C)]
pub struct ControlRequest {
    /// A [`ControlKind`] as u32.
    pub kind: u32,
    /// A [`TimeoutPolicy`] as u32 (for `Join`).
    pub policy: u32,
    /// The client asking (for `Register`, `Join`, `Leave`).
    pub client_id: u64,
    /// A count, a step, or a deadline in ms, depending on `kind`.
    pub arg: u64,
    /// A path or a pace, NUL-padded UTF-8.
    pub text: [u8; TEXT_LEN],
}

impl Default for ControlRequest {
    fn default() -> Self {
        ControlRequest { kind: 0, policy: 0, client_id: 0, arg: 0, text: [0; TEXT_LEN] }
    }
}

impl ControlRequest {
    /// A request of `kind` with the other fields zero.
    pub fn new(kind: ControlKind) -> Self {
        ControlRequest { kind: kind as u32, ..Default::default() }
    }

    /// With `arg`.
    pub fn with_arg(mut self, arg: u64) -> Self {
        self.arg = arg;
        self
    }

    /// With `text`; fails when it does not fit.
    pub fn with_text(mut self, text: &str) -> Result<Self, TextTooLong> {
        self.text = encode_text(text)?;
        Ok(self)
    }
}

/// The pace the server runs at, on the wire.
pub const PACE_FAST: u32 = 0;
/// Real time (times `pace_factor`).
pub const PACE_REALTIME: u32 = 1;
/// Lockstep with the participants.
pub const PACE_LOCKSTEP: u32 = 2;

/// The model on the unit sphere.
pub const MODEL_SPHERE: u32 = 0;
/// The flat comparison model.
pub const MODEL_FLAT: u32 = 1;
/// Agents' law `none`.
pub const LAW_NONE: u32 = 0;
/// Agents' law `paper` (U1 as printed).
pub const LAW_PAPER: u32 = 1;
/// Agents' law `exact` (U1 corrected).
pub const LAW_EXACT: u32 = 2;
/// Flat agents' law `target` (u_i = u_γ).
pub const LAW_TARGET: u32 = 3;

/// The answer to a control request: the outcome, the status, and the static run information.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("spheretrack::ControlResponse")]
#[repr(C)]
pub struct ControlResponse {
    /// 1 when the request was carried out.
    pub ok: u32,
    /// [`SCHEMA_VERSION`] of the server.
    pub schema: u32,
    /// The step counter after the request.
    pub step: u64,
    /// t = step·dt.
    pub t: f64,
    /// The state hash after the request.
    pub state_hash: u64,
    /// Snapshot flags ([`FLAG_PAUSED`], ...).
    pub flags: u32,
    /// [`PACE_FAST`], [`PACE_REALTIME`] or [`PACE_LOCKSTEP`].
    pub pace: u32,
    /// The real-time factor.
    pub pace_factor: f64,
    /// Real-time deadlines missed so far.
    pub overruns: u64,
    /// Lockstep participants.
    pub participants: u64,
    /// Resets and restores so far.
    pub epoch: u64,
    /// N.
    pub n: u64,
    /// dt.
    pub dt: f64,
    /// σ, c_q, c_p, ψ, k0, a (the periodic target law's amplitude) of the scenario.
    pub params: [f64; 6],
    /// [`MODEL_SPHERE`] or [`MODEL_FLAT`].
    pub model: u32,
    /// [`LAW_NONE`], [`LAW_PAPER`], [`LAW_EXACT`] or [`LAW_TARGET`].
    pub law: u32,
    /// [`protocol_hash`] of the server's build.
    pub protocol_hash: u64,
    /// The scenario's name (NUL-padded).
    pub scenario: [u8; 64],
    /// On failure the reason, naming what to fix; else a short confirmation (NUL-padded).
    pub message: [u8; TEXT_LEN],
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            ok: 0,
            schema: SCHEMA_VERSION,
            step: 0,
            t: 0.0,
            state_hash: 0,
            flags: 0,
            pace: 0,
            pace_factor: 1.0,
            overruns: 0,
            participants: 0,
            epoch: 0,
            n: 0,
            dt: 0.0,
            params: [0.0; 6],
            model: 0,
            law: 0,
            protocol_hash: 0,
            scenario: [0; 64],
            message: [0; TEXT_LEN],
        }
    }
}

impl ControlResponse {
    /// The message as text.
    pub fn message(&self) -> String {
        decode_text(&self.message)
    }

    /// The scenario name as text.
    pub fn scenario(&self) -> String {
        decode_text(&self.scenario)
    }
}

/// A text that does not fit a fixed field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TextTooLong {
    /// Its length in bytes.
    pub len: usize,
    /// The field's capacity.
    pub max: usize,
}

impl std::fmt::Display for TextTooLong {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "text of {} bytes does not fit the field of {} bytes", self.len, self.max)
    }
}

impl std::error::Error for TextTooLong {}

/// NUL-pads `s` into a fixed field.
pub fn encode_text<const N: usize>(s: &str) -> Result<[u8; N], TextTooLong> {
    let bytes = s.as_bytes();
    if bytes.len() > N {
        return Err(TextTooLong { len: bytes.len(), max: N });
    }
    let mut out = [0u8; N];
    out[..bytes.len()].copy_from_slice(bytes);
    Ok(out)
}

/// NUL-padded text to a String, cutting at a character boundary if a sender truncated it.
pub fn encode_text_lossy<const N: usize>(s: &str) -> [u8; N] {
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    encode_text(&s[..end]).expect("cut to fit")
}

/// A NUL-padded field as text (invalid UTF-8 is replaced, never trusted).
pub fn decode_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// A fingerprint of the wire layout: clients refuse a server whose hash differs.
pub fn protocol_hash() -> u64 {
    use core::mem::size_of;
    let layout = format!(
        "v{SCHEMA_VERSION};{}:{};{}:{};{}:{};{}:{};{}:{};{}:{}",
        "AgentState",
        size_of::<AgentState>(),
        "SnapshotHeader",
        size_of::<SnapshotHeader>(),
        "TargetCommand",
        size_of::<TargetCommand>(),
        "CommandAck",
        size_of::<CommandAck>(),
        "ControlRequest",
        size_of::<ControlRequest>(),
        "ControlResponse",
        size_of::<ControlResponse>(),
    );
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in layout.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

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

    /// A node of this instance's config.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, Box<dyn std::error::Error + Send + Sync>> {
        let node_name = NodeName::new(name).map_err(|e| BadName(format!("node name `{name}`: {e:?}")))?;
        Ok(NodeBuilder::new().name(&node_name).config(&self.config).create::<ipc::Service>()?)
    }
}

/// Whether a builder creates the service (the server) or only opens it (clients).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// `open_or_create`.
    Server,
    /// `open`: fails while the server has not created the service yet.
    Client,
}

/// Any error of the service builders, as text (iceoryx2's errors differ per pattern).
pub type ServiceError = Box<dyn std::error::Error + Send + Sync>;

/// The largest number of snapshot subscribers; memory is preallocated for each.
pub const MAX_SNAPSHOT_SUBSCRIBERS: usize = 8;

/// The snapshot service: history 1 so a late joiner gets the newest snapshot at once, buffer 1
/// with safe overflow so a slow subscriber never slows the server (it sees the newest).
pub fn snapshot_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [AgentState], SnapshotHeader>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("snapshot")?)
        .publish_subscribe::<[AgentState]>()
        .user_header::<SnapshotHeader>()
        .max_publishers(1)
        .max_subscribers(MAX_SNAPSHOT_SUBSCRIBERS)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server => builder.open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// The queue depth of commands and acks per subscriber.
pub const COMMAND_QUEUE: usize = 256;

/// The command service: many publishers, one subscriber (the server).
pub fn command_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, TargetCommand, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("commands")?)
        .publish_subscribe::<TargetCommand>()
        .max_publishers(16)
        .max_subscribers(2)
        .history_size(0)
        .subscriber_max_buffer_size(COMMAND_QUEUE)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server => builder.open_or_create()?,
        Side::Client => builder.open()?,
    })
}

/// The acknowledgement service: the server publishes, clients filter by their id.
pub fn ack_service(
    node: &Node<ipc::Service>,
    instance: &Instance,
    side: Side,
) -> Result<publish_subscribe::PortFactory<ipc::Service, CommandAck, ()>, ServiceError> {
    let builder = node
        .service_builder(&instance.service_name("acks")?)
        .publish_subscribe::<CommandAck>()
        .max_publishers(1)
        .max_subscribers(16)
        .history_size(0)
        .subscriber_max_buffer_size(COMMAND_QUEUE)
        .enable_safe_overflow(true);
    Ok(match side {
        Side::Server => builder.open_or_create()?,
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
        .max_clients(16)
        .max_servers(1);
    Ok(match side {
        Side::Server => builder.open_or_create()?,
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
    let builder = node.service_builder(&instance.service_name(leaf)?).event().max_notifiers(32).max_listeners(16);
    Ok(match side {
        Side::Server => builder.open_or_create()?,
        Side::Client => builder.open()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_fields_round_trip_and_refuse_overflow() {
        let t: [u8; 8] = encode_text("abc").unwrap();
        assert_eq!(decode_text(&t), "abc");
        assert!(encode_text::<2>("abc").is_err());
        assert_eq!(decode_text(&encode_text_lossy::<4>("héllo")), "hél");
        assert_eq!(decode_text(&encode_text_lossy::<2>("héllo")), "h");
    }

    #[test]
    fn wire_values_round_trip() {
        for v in 0..20 {
            if let Some(k) = ControlKind::from_u32(v) {
                assert_eq!(k as u32, v);
            }
            if let Some(s) = AckStatus::from_u32(v) {
                assert_eq!(s as u32, v);
            }
        }
        assert_eq!(ControlKind::from_u32(999), None);
        assert_eq!(TimeoutPolicy::from_name("evict"), Some(TimeoutPolicy::Evict));
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(a > 0 && b >= a);
    }
}
