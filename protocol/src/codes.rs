//! Every enum that travels as a u32, each declared once with its values, names and meanings.

use crate::layout::wire_enum;

wire_enum! {
    /// What a [`TargetCommand`](crate::TargetCommand) carries.
    pub enum CommandKind ("command kind") {
        /// Hold `u` from `apply_at_step` on.
        Input = 0 => "input", "hold u over step apply_at_step and after",
        /// No new input; in lockstep: "done with step `apply_at_step`".
        Done = 1 => "done", "no new input; in lockstep, done with step apply_at_step",
    }
}

wire_enum! {
    /// The outcome of a command, in its [`CommandAck`](crate::CommandAck).
    pub enum AckStatus ("ack status") {
        /// Applied at `step`.
        Applied = 0 => "applied", "applied",
        /// Its step had already run when it arrived.
        Late = 1 => "late", "late: its step had already run",
        /// `u` has a NaN or infinite component.
        NonFinite = 2 => "non-finite", "u is not finite",
        /// `|u|` is above the server's `--max-u`.
        AboveBound = 3 => "above-bound", "|u| is above the server's --max-u",
        /// The client id is not registered.
        UnknownClient = 4 => "unknown-client", "unknown client id: register first",
        /// The server drives the target by the scenario's law (`--target-control builtin`).
        BuiltinControl = 5 => "builtin-control", "the server drives the target itself (--target-control builtin)",
        /// Another input for the same step won (the highest (client id, seq)), or a reset or
        /// restore dropped it.
        Superseded = 6 => "superseded", "superseded by another input for the same step, or by a reset/restore",
        /// Too many commands are waiting for future steps.
        QueueFull = 7 => "queue-full", "too many commands waiting for future steps",
        /// `kind` is not a [`CommandKind`].
        BadKind = 8 => "bad-kind", "unknown command kind",
        /// The sequence number is not above the client's last accepted one.
        StaleSeq = 9 => "stale-seq", "sequence number not above the last accepted one",
        /// Not the answer to a command: a notice that the server removed this client from
        /// lockstep (evict policy) at `step`; `seq` is 0.
        Evicted = 10 => "evicted", "evicted from lockstep: it missed its deadline (policy evict); join again to go on",
        /// Not the answer to a command: a notice that the commands of this client with seqs
        /// `seq` through `apply_at_step` (a range, both ends included) never reached the server,
        /// seen from the gap in its consecutive seqs (the `commands` buffer overflowed).
        Lost = 11 => "lost", "never reached the server: seqs seq..=apply_at_step were lost from the commands buffer",
    }
}

impl AckStatus {
    /// A short explanation for people (the same as [`AckStatus::text`]).
    pub fn reason(self) -> &'static str {
        self.text()
    }
}

wire_enum! {
    /// What a [`ControlRequest`](crate::ControlRequest) asks for.
    pub enum ControlKind ("control request kind") {
        /// The current status.
        Status = 1 => "status", "the current status",
        /// The run information (the same answer as status; clients read `info`).
        Info = 2 => "info", "the run information",
        /// Stop stepping.
        Pause = 3 => "pause", "stop stepping",
        /// Resume stepping (refused once the run reached its until step).
        Resume = 4 => "resume", "resume stepping",
        /// Run `arg` more steps, then pause.
        Step = 5 => "step", "run arg more steps, then pause",
        /// Run until step `arg`, then pause.
        RunUntil = 6 => "run-until", "run until step arg, then pause",
        /// Back to the scenario's initial state (the run state is kept).
        Reset = 7 => "reset", "back to the scenario's initial state",
        /// Save the state to the file `text`.
        SaveState = 8 => "save-state", "save the state to the file text",
        /// Restore the state from the file `text`.
        RestoreState = 9 => "restore-state", "restore the state from the file text",
        /// Set the pace to `text` (`fast`, `realtime[:F]`, `lockstep`).
        SetPace = 10 => "set-pace", "set the pace to text",
        /// Shut the server down cleanly.
        Shutdown = 11 => "shutdown", "shut the server down cleanly",
        /// Register `client_id` as a command source.
        Register = 12 => "register", "register client_id as a command source",
        /// Register `client_id` as a lockstep participant (`arg` = deadline in ms, `policy`).
        Join = 13 => "join", "join lockstep: deadline arg ms, timeout policy",
        /// Leave lockstep (the client stays registered).
        Leave = 14 => "leave", "leave lockstep",
        /// Publish the whole snapshot on `snapshot-thin` every `arg` steps (0: stop), for
        /// readers across a gateway.
        ThinEvery = 15 => "thin-every", "publish a snapshot on snapshot-thin every arg steps (0: stop)",
    }
}

wire_enum! {
    /// Why a control request was refused, for programs (`ControlResponse.code`); the message
    /// says it for people. After MAVLink's `MAV_RESULT`: what kind of failure, not which one.
    pub enum RefusalCode ("refusal code") {
        /// Not refused: the request was carried out.
        Accepted = 0 => "accepted", "carried out",
        /// The request could not be decoded (kind, policy, text or arg); fix the sender.
        Malformed = 1 => "malformed", "the request could not be decoded: fix the sender",
        /// A value the request carries is out of range (a pace, a step, a path).
        InvalidValue = 2 => "invalid-value", "a value the request carries is not acceptable",
        /// Not possible in the current run state (finished, shutting down).
        WrongState = 3 => "wrong-state", "not possible in the current run state",
        /// The client id is not registered, or not a lockstep participant.
        UnknownClient = 4 => "unknown-client", "the client is not registered or not a participant",
        /// A file could not be read or written on the server's host.
        FileError = 5 => "file-error", "a file could not be read or written on the server's host",
        /// A file was read but refused: not a save file, damaged, or of another model.
        BadFile = 6 => "bad-file", "the file was read but refused: not a save file, damaged, or of another model",
        /// A limit of the server was reached (no client id left, say).
        Limit = 7 => "limit", "a limit of the server was reached",
        /// No answer: a gateway's far side did not answer in time (PROTOCOL.md, section 3.6).
        Unavailable = 8 => "unavailable", "no answer from the server in time (across a gateway)",
    }
}

wire_enum! {
    /// The state of the server's journal (`RunStatus.journal`).
    pub enum JournalState ("journal state") {
        /// The server was started without `--journal`.
        Off = 0 => "off", "no journal (started without --journal)",
        /// Every line so far was written.
        Recording = 1 => "recording", "recording: every line so far was written",
        /// A write failed (a full disk, say): the journal ends there and replays only up to it.
        Stopped = 2 => "stopped", "a write failed (a full disk?): the journal ends there",
    }
}

wire_enum! {
    /// What a lockstep server does once its last participant is gone (`--when-empty`).
    pub enum WhenEmpty ("when-empty policy") {
        /// Hold the step until a participant joins.
        Wait = 0 => "wait", "hold until a participant joins",
        /// Step on at the pace of fast until a participant joins.
        Run = 1 => "run", "step on without participants until one joins",
        /// Pause the run (resume, step or run-until go on).
        Pause = 2 => "pause", "pause the run",
    }
}

wire_enum! {
    /// What the server does when a lockstep participant misses its deadline.
    pub enum TimeoutPolicy ("timeout policy") {
        /// Step anyway, holding the last input.
        Hold = 0 => "hold", "step anyway, holding the last input",
        /// Pause the server.
        Pause = 1 => "pause", "pause the server",
        /// Remove the participant and go on.
        Evict = 2 => "evict", "remove the participant from lockstep and go on",
        /// Shut the server down with an error.
        Abort = 3 => "abort", "shut the server down with an error (exit code 3)",
    }
}

wire_enum! {
    /// The pace the server steps at.
    pub enum PaceKind ("pace") {
        /// As fast as possible.
        Fast = 0 => "fast", "as fast as possible",
        /// Absolute deadlines at `pace_factor` times wall-clock speed.
        Realtime = 1 => "realtime", "pace_factor times wall-clock speed",
        /// Step k runs once every participant sent its command or done for step k.
        Lockstep = 2 => "lockstep", "step k once every participant is done with step k",
    }
}

wire_enum! {
    /// What the server is doing.
    pub enum RunState ("run state") {
        /// Stepping at its pace.
        Running = 0 => "running", "stepping at its pace",
        /// Stepping at its pace until `stop_at`, then paused.
        RunningTo = 1 => "running-to", "stepping until step stop_at, then paused",
        /// Not stepping; answering requests.
        Paused = 2 => "paused", "not stepping",
        /// Reached the scenario's until step and holds there (step or run-until go on).
        Finished = 3 => "finished", "holding at the until step",
        /// Shutting down.
        Stopping = 4 => "stopping", "shutting down",
    }
}

wire_enum! {
    /// The model's geometry.
    pub enum ModelKind ("model") {
        /// The unit sphere S².
        Sphere = 0 => "sphere", "the unit sphere",
        /// The flat R³ comparison model.
        Flat = 1 => "flat", "the flat R³ comparison model",
    }
}

wire_enum! {
    /// The agents' extra control law.
    pub enum LawKind ("control law") {
        /// `U_i = 0`.
        None = 0 => "none", "no extra control (practical rendezvous)",
        /// U1 as printed.
        Paper = 1 => "paper", "U1 as printed in the paper",
        /// U1 corrected (erratum E1).
        Exact = 2 => "exact", "U1 corrected by erratum E1",
        /// Flat model: `u_i = u_γ`.
        Target = 3 => "target", "flat model: u_i = u_γ",
    }
}

wire_enum! {
    /// How the agents cooperate.
    pub enum CooperationKind ("cooperation") {
        /// Constant σ through the mean position (O(N)).
        MeanField = 0 => "mean-field", "constant σ through the mean position",
        /// The constant kernel summed over pairs (O(N²)).
        Constant = 1 => "constant", "constant kernel σ over all pairs",
        /// The Cucker–Smale kernel `σ / (1 + r²)^β` over pairs (O(N²)).
        CuckerSmale = 2 => "cucker-smale", "σ / (1 + r²)^β over all pairs",
    }
}

wire_enum! {
    /// The target's input `u_γ(t)`.
    pub enum TargetLawKind ("target law") {
        /// `a (cos t, sin t, 1)`.
        Periodic = 0 => "periodic", "u_γ = target_a (cos t, sin t, 1)",
        /// A constant `target_u`.
        Constant = 1 => "constant", "u_γ = target_u",
        /// From commands, held over each step.
        External = 2 => "external", "from commands, held over each step",
    }
}

wire_enum! {
    /// The bits of the `flags` fields.
    pub enum Flag ("flag") {
        /// The server is paused.
        Paused = 1 => "paused", "not stepping (run state paused)",
        /// The server reached the scenario's until step and holds.
        Finished = 2 => "finished", "holding at the until step (run state finished)",
        /// The target is driven by external commands.
        External = 4 => "external", "the target is driven by commands",
    }
}

/// Snapshot flag: the server is paused.
pub const FLAG_PAUSED: u32 = Flag::Paused as u32;
/// Snapshot flag: the server reached `--until` and holds.
pub const FLAG_FINISHED: u32 = Flag::Finished as u32;
/// Snapshot flag: the target is driven by external commands.
pub const FLAG_EXTERNAL: u32 = Flag::External as u32;
