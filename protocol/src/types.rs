//! The `#[repr(C)]` types that cross process boundaries. Every field is a fixed-size integer, an
//! f64 or an array of them, padding is explicit, and the layout is described by
//! [`crate::layout::types`] from these very declarations.

use crate::layout::wire_struct;
use iceoryx2::prelude::ZeroCopySend;

/// Sources tracked in [`SnapshotHeader::last_applied`].
pub const MAX_SOURCES: usize = 8;

/// Length of the fixed text fields of requests and responses.
pub const TEXT_LEN: usize = 192;

/// Length of the scenario name in [`RunInfo`].
pub const NAME_LEN: usize = 64;

wire_struct! {
    "spheretrack::AgentState",
    /// One agent in a snapshot.
    #[derive(Debug, Default)]
    pub struct AgentState {
        /// Position q_i.
        pub q: [f64; 3],
        /// Velocity p_i.
        pub p: [f64; 3],
    }
}

wire_struct! {
    "spheretrack::LastApplied",
    /// The last input applied from one source.
    #[derive(Debug, Default, Eq)]
    pub struct LastApplied {
        /// The client id (0: slot unused).
        pub client_id: u64,
        /// Its sequence number.
        pub seq: u64,
        /// The step it was applied at.
        pub step: u64,
    }
}

wire_struct! {
    "spheretrack::SnapshotHeader",
    /// The header of every snapshot; the agents follow as the slice payload.
    #[derive(Debug, Default)]
    pub struct SnapshotHeader {
        /// [`SCHEMA_VERSION`](crate::SCHEMA_VERSION).
        pub schema: u32,
        /// [`Flag`](crate::Flag) bits.
        pub flags: u32,
        /// The step counter k (the state is at t = k·dt).
        pub step: u64,
        /// t = k·dt.
        pub t: f64,
        /// The fixed step.
        pub dt: f64,
        /// The number of agents (the payload's length).
        pub n: u64,
        /// The state hash (`sim_core::state_hash`; PROTOCOL.md gives the algorithm).
        pub state_hash: u64,
        /// CLOCK_MONOTONIC at publish, in ns (compare with the receiver's on the same host).
        pub publish_ns: u64,
        /// How many times the world was reset or restored (a client sees discontinuities).
        pub epoch: u64,
        /// The target's position.
        pub target_q: [f64; 3],
        /// The target's velocity.
        pub target_p: [f64; 3],
        /// `u_γ`: the input held over the step that led here when the target is external, else
        /// the built-in law's value at `t`.
        pub u: [f64; 3],
        /// The last applied input of each source, in registration order.
        pub last_applied: [LastApplied; 8],
        /// The moving frame S of Section 5.1, columns one after the other (a diagnostic).
        pub frame: [f64; 9],
        /// The target's position in the moving frame, x_γ.
        pub anchor: [f64; 3],
        /// `∫ 2 c_p E_k dt` so far.
        pub dissipated: f64,
    }
}

wire_struct! {
    "spheretrack::TargetCommand",
    /// A target control command.
    #[derive(Debug, Default)]
    pub struct TargetCommand {
        /// The sender (registered with [`ControlKind::Register`](crate::ControlKind::Register)
        /// or [`ControlKind::Join`](crate::ControlKind::Join)).
        pub client_id: u64,
        /// Increasing per client.
        pub seq: u64,
        /// The step whose integration this input drives (held over all four RK4 stages).
        pub apply_at_step: u64,
        /// `u_γ`.
        pub u: [f64; 3],
        /// CLOCK_MONOTONIC at send, in ns.
        pub send_ns: u64,
        /// A [`CommandKind`](crate::CommandKind).
        pub kind: u32,
        /// Explicit padding (0).
        pub _pad: u32,
    }
}

wire_struct! {
    "spheretrack::CommandAck",
    /// The server's answer to a command.
    #[derive(Debug, Default)]
    pub struct CommandAck {
        /// The command's client.
        pub client_id: u64,
        /// The command's sequence number.
        pub seq: u64,
        /// The command's `apply_at_step`.
        pub apply_at_step: u64,
        /// The step it was applied at (when applied), else the server's step when refused.
        pub step: u64,
        /// The command's `send_ns`, echoed for latency measurement.
        pub send_ns: u64,
        /// An [`AckStatus`](crate::AckStatus).
        pub status: u32,
        /// Explicit padding (0).
        pub _pad: u32,
    }
}

wire_struct! {
    "spheretrack::ControlRequest",
    /// A control request.
    #[derive(Debug)]
    pub struct ControlRequest {
        /// A [`ControlKind`](crate::ControlKind).
        pub kind: u32,
        /// A [`TimeoutPolicy`](crate::TimeoutPolicy) (for `Join`).
        pub policy: u32,
        /// The client asking (for `Register`, `Join`, `Leave`).
        pub client_id: u64,
        /// A count, a step, or a deadline in ms, depending on `kind`.
        pub arg: u64,
        /// A path or a pace: UTF-8, ending at the first NUL or at the field's end.
        pub text: [u8; 192],
        /// The sender's iceoryx2 node id (`register`, `join`), low word first; 0: not given.
        /// The server removes a participant whose node it saw alive and then dead.
        pub node: [u64; 2],
    }
}

impl Default for ControlRequest {
    fn default() -> Self {
        ControlRequest { kind: 0, policy: 0, client_id: 0, arg: 0, text: [0; TEXT_LEN], node: [0; 2] }
    }
}

impl ControlRequest {
    /// A request of `kind` with the other fields zero.
    pub fn new(kind: crate::ControlKind) -> Self {
        ControlRequest { kind: kind as u32, ..Default::default() }
    }

    /// With `arg`.
    pub fn with_arg(mut self, arg: u64) -> Self {
        self.arg = arg;
        self
    }

    /// With `client_id`.
    pub fn with_client(mut self, client_id: u64) -> Self {
        self.client_id = client_id;
        self
    }

    /// With the sender's iceoryx2 node id (`node.id().value()`).
    pub fn with_node(mut self, node: u128) -> Self {
        self.node = [node as u64, (node >> 64) as u64];
        self
    }

    /// The sender's node id (0: not given).
    pub fn node_id(&self) -> u128 {
        u128::from(self.node[0]) | (u128::from(self.node[1]) << 64)
    }

    /// With `text`; fails when it does not fit.
    pub fn with_text(mut self, text: &str) -> Result<Self, crate::TextTooLong> {
        self.text = crate::encode_text(text)?;
        Ok(self)
    }
}

wire_struct! {
    "spheretrack::RunInfo",
    /// What a client needs to know about the run: enough to rebuild the exact model. It changes
    /// only with a restart of the server.
    #[derive(Debug)]
    pub struct RunInfo {
        /// N, the number of agents.
        pub n: u64,
        /// The fixed step dt.
        pub dt: f64,
        /// The step the run started at (non-zero when resumed from a states file).
        pub start_step: u64,
        /// The scenario's until step (the run holds there, `finished`).
        pub until_step: u64,
        /// A [`ModelKind`](crate::ModelKind).
        pub model: u32,
        /// A [`LawKind`](crate::LawKind).
        pub law: u32,
        /// A [`CooperationKind`](crate::CooperationKind).
        pub cooperation: u32,
        /// A [`TargetLawKind`](crate::TargetLawKind).
        pub target_law: u32,
        /// The coupling σ (κ of a kernel).
        pub sigma: f64,
        /// The Cucker–Smale exponent β (0 for other cooperations).
        pub beta: f64,
        /// Bonding to the target, c_q.
        pub c_q: f64,
        /// Velocity alignment with the target, c_p.
        pub c_p: f64,
        /// Flocking strength ψ.
        pub psi: f64,
        /// Radial feedback k0.
        pub k0: f64,
        /// The scenario's amplitude a of the periodic law (given whatever the target law, so a
        /// client driving an external target can apply the same law).
        pub target_a: f64,
        /// The constant target law's u_γ (0 for other laws).
        pub target_u: [f64; 3],
        /// Commands with |u| above this are refused (`above-bound`).
        pub max_u: f64,
        /// The most snapshot subscribers the server admits (`--max-subscribers`).
        pub max_subscribers: u32,
        /// The most snapshots a recorder may have queued (`--snapshot-buffer`; 1: newest only).
        pub snapshot_buffer: u32,
        /// Shared memory the snapshot service preallocates, in bytes.
        pub snapshot_bytes: u64,
        /// The scenario's name: UTF-8, NUL-padded.
        pub scenario: [u8; 64],
    }
}

impl Default for RunInfo {
    fn default() -> Self {
        RunInfo {
            n: 0,
            dt: 0.0,
            start_step: 0,
            until_step: 0,
            model: 0,
            law: 0,
            cooperation: 0,
            target_law: 0,
            sigma: 0.0,
            beta: 0.0,
            c_q: 0.0,
            c_p: 0.0,
            psi: 0.0,
            k0: 0.0,
            target_a: 0.0,
            target_u: [0.0; 3],
            max_u: 0.0,
            max_subscribers: 0,
            snapshot_buffer: 0,
            snapshot_bytes: 0,
            scenario: [0; NAME_LEN],
        }
    }
}

impl RunInfo {
    /// The time of step `step`: `t = step · dt`, the product the server's world computes
    /// (never a sum of dt's), so that a client's law at this t gives the server's inputs.
    pub fn time_of(&self, step: u64) -> f64 {
        step as f64 * self.dt
    }

    /// The scenario name as text.
    pub fn scenario(&self) -> String {
        crate::decode_text_lossy(&self.scenario)
    }
}

wire_struct! {
    "spheretrack::RunStatus",
    /// What the server is doing, after the request it answers.
    #[derive(Debug, Default)]
    pub struct RunStatus {
        /// The step counter.
        pub step: u64,
        /// t = step·dt.
        pub t: f64,
        /// The state hash at `step`.
        pub state_hash: u64,
        /// Resets and restores so far.
        pub epoch: u64,
        /// [`Flag`](crate::Flag) bits, as in snapshots.
        pub flags: u32,
        /// A [`RunState`](crate::RunState).
        pub run_state: u32,
        /// The step a `running-to` run pauses at (0 otherwise).
        pub stop_at: u64,
        /// A [`PaceKind`](crate::PaceKind).
        pub pace: u32,
        /// Explicit padding (0).
        pub _pad: u32,
        /// The real-time factor (1 for other paces).
        pub pace_factor: f64,
        /// Real-time steps that started more than one period late, so far.
        pub overruns: u64,
        /// Registered clients.
        pub clients: u64,
        /// Lockstep participants.
        pub participants: u64,
        /// Participants not yet done with the current step (lockstep).
        pub waiting_for: u64,
        /// A [`JournalState`](crate::JournalState).
        pub journal: u32,
        /// A [`WhenEmpty`](crate::WhenEmpty): what lockstep does without participants.
        pub when_empty: u32,
        /// Commands known lost so far (gaps in clients' seqs; each reported with a `lost` ack).
        pub lost: u64,
    }
}

wire_struct! {
    "spheretrack::ControlResponse",
    /// The answer to a control request: the outcome, the status and the run information.
    #[derive(Debug)]
    pub struct ControlResponse {
        /// 1 when the request was carried out, 0 when refused (`message` says why).
        pub ok: u32,
        /// [`SCHEMA_VERSION`](crate::SCHEMA_VERSION) of the server.
        pub schema: u32,
        /// [`protocol_hash`](crate::protocol_hash) of the server's build.
        pub protocol_hash: u64,
        /// The status after the request.
        pub status: RunStatus,
        /// The run information.
        pub info: RunInfo,
        /// On refusal the reason, naming what to fix; else a short confirmation (UTF-8,
        /// NUL-padded).
        pub message: [u8; 192],
        /// A [`RefusalCode`](crate::RefusalCode): `accepted` when `ok` is 1.
        pub code: u32,
        /// Explicit padding (0).
        pub _pad: u32,
        /// `register` and `join`: the client's id (the one assigned when the request asked with
        /// 0); 0 for other requests.
        pub client_id: u64,
    }
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            ok: 0,
            schema: crate::SCHEMA_VERSION,
            protocol_hash: 0,
            status: RunStatus::default(),
            info: RunInfo::default(),
            message: [0; TEXT_LEN],
            code: 0,
            _pad: 0,
            client_id: 0,
        }
    }
}

impl ControlResponse {
    /// The message as text.
    pub fn message(&self) -> String {
        crate::decode_text_lossy(&self.message)
    }

    /// The refusal code (`None` for a value this build does not know).
    pub fn refusal(&self) -> Option<crate::RefusalCode> {
        crate::RefusalCode::try_from(self.code).ok()
    }
}

wire_struct! {
    "spheretrack::Summary",
    /// The light stream for remote readers (service `summary`): a snapshot's header and the
    /// metrics of its state, without the agents (PROTOCOL.md, section 3.6).
    #[derive(Debug, Default)]
    pub struct Summary {
        /// The header of the snapshot of this step (`n` agents, not sent).
        pub header: SnapshotHeader,
        /// `d = max_i |q_i - q_γ|`.
        pub d: f64,
        /// `d_p = max_i |p_i - p_γ|`.
        pub d_p: f64,
        /// The energy E of Section 5.1.
        pub energy: f64,
        /// `max_i ||q_i| - 1|`, agents and target.
        pub norm_drift: f64,
        /// `max_i |<q_i, p_i>|`, agents and target.
        pub tangent_drift: f64,
    }
}

wire_struct! {
    "spheretrack::RelayTag",
    /// The user header of a control request or response that two gateways carry between hosts
    /// (services `control-relay/requests` and `control-relay/responses`): which gateway asked,
    /// and its number for the request, echoed in the response. A clients' host's requests also
    /// say which snapshot it holds, so that the server's host can hand over one it missed
    /// (`control-relay/snapshots`).
    #[derive(Debug, Default, Eq)]
    pub struct RelayTag {
        /// The asking gateway (random per process, ≠ 0); each reads only its own responses.
        pub gateway: u64,
        /// The gateway's number for the request.
        pub id: u64,
        /// Requests from a clients' host with [`RelayTag::HOLDS`]: the epoch of the newest
        /// snapshot its gateway holds.
        pub held_epoch: u64,
        /// With [`RelayTag::HOLDS`]: that snapshot's step.
        pub held_step: u64,
        /// Requests from a clients' host: the snapshots that did not reach its gateway so far
        /// (gaps in the steps of one epoch).
        pub missed: u64,
        /// [`RelayTag::HOLDS`] and [`RelayTag::FULL`]; other bits 0. Responses: 0.
        pub flags: u32,
        /// 0.
        pub _pad: u32,
    }
}

impl RelayTag {
    /// Flag: `held_epoch` and `held_step` name a snapshot the clients' host holds.
    pub const HOLDS: u32 = 1;
    /// Flag: the clients' host carries the full `snapshot` stream (not `--stream light`), so it
    /// takes the newest snapshot again on `control-relay/snapshots` when it missed it.
    pub const FULL: u32 = 2;
}

const _: () = {
    // The literal array lengths above are the constants (literals keep the layout table legible).
    assert!(TEXT_LEN == 192 && NAME_LEN == 64 && MAX_SOURCES == 8);
};
