//! The server's rules as a state machine: events and the time go in, effects come out.
//!
//! [`Machine`] owns the world, the run state, the clients and the command queue, and has one
//! entry point, [`Machine::handle`]: an [`Event`] (a request, a command, a tick, a signal, the
//! prefix's nodes, a file done, a failed journal) at a time `now` the caller reads. It never
//! touches a port, a file or the clock: what must reach the outside (the response to a request,
//! acks, snapshots, journal entries, log notes, a save file to write or read, how long nothing
//! is due) is queued as [`Effect`]s, which the IO loop carries out after every event, in order.
//! A file effect is answered by an [`Event::File`] before any other event, and the request that
//! asked for it is answered then.

mod commands;
mod lockstep;
mod requests;

use super::clients::Clients;
use super::queue::CommandQueue;
use crate::journal::Entry;
use crate::pace::Pace;
use sim_core::{Scenario, World};
use sim_protocol::{
    ControlRequest, ControlResponse, JournalState, LastApplied, Limits, RunInfo, RunState, RunStatus, SnapshotHeader,
    TargetCommand, WhenEmpty, FLAG_EXTERNAL, FLAG_FINISHED, FLAG_PAUSED, MAX_SOURCES,
};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tracing::debug_span;

/// How long an idle wait lasts before the loop looks around again.
pub(super) const IDLE_WAIT: Duration = Duration::from_millis(50);

/// Lockstep behind a gateway: while the server waits for the commands of step k, snapshot k goes
/// out again this long after it last went out, so that a host that missed it (its gateway
/// restarted while it was published, the link dropped it) is not left waiting for a step that
/// waits for it. Clients tell the copy by its (epoch, step) and skip it. Only while a gateway of
/// the instance runs on this host: a local recorder that reads in order keeps K snapshots, and
/// copies would take their slots.
pub(crate) const REPUBLISH_EVERY: Duration = Duration::from_millis(250);

/// The first id handed to a client that registers with id 0; ids below are the clients' own.
pub(crate) const FIRST_ASSIGNED_ID: u64 = 1 << 32;

/// Why the server stops.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Exit {
    /// SIGINT or SIGTERM (the signal number).
    Signal(i32),
    /// A shutdown request.
    Requested,
    /// `--until` with `--exit-at-until`.
    Until,
    /// A lockstep participant with the abort policy missed its deadline.
    Aborted(String),
}

/// What the server is doing: one state instead of separate flags.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Run {
    /// Stepping at the pace.
    Running,
    /// Stepping at the pace until this step, then paused.
    RunningTo(u64),
    /// Not stepping.
    Paused,
    /// Reached the scenario's until step; holds there.
    Finished,
    /// Leaving the loop.
    Stopping(Exit),
}

/// An input to the machine.
#[derive(Debug, Clone)]
pub(crate) enum Event<'a> {
    /// A control request: answered with an [`Effect::Respond`], at once or, for a save or a
    /// restore, once its file is done.
    Request(&'a ControlRequest),
    /// A target command; acknowledged now if refused, at its step if accepted.
    Command(&'a TargetCommand),
    /// The loop's turn: take a step if one is due (at most one), or say how long nothing is
    /// ([`Effect::Wait`]); lockstep deadlines are applied on the way.
    Tick,
    /// SIGINT or SIGTERM arrived (the signal number): the run stops.
    Signal(i32),
    /// The iceoryx2 nodes of the prefix, as the IO side last listed them.
    Nodes(&'a NodeCensus),
    /// What became of the file of the last [`Effect::WriteSave`] or [`Effect::ReadSave`].
    File(FileDone),
    /// Writing the journal failed: it ends here.
    JournalStopped,
}

/// What became of a save file the machine asked for.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum FileDone {
    /// The save file was written, or why not.
    Written(Result<(), FileFault>),
    /// The save file to restore was read (its bytes), or why not.
    Read(Result<Vec<u8>, FileFault>),
}

/// Why a save file was not written or read.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum FileFault {
    /// The path is one the server must not replace (its live journal, the states it keeps).
    Forbidden(String),
    /// The file system refused (the message names the file and the reason).
    Io(String),
}

/// Which iceoryx2 nodes of the prefix are alive, dead, or of unknown state (node id values).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct NodeCensus {
    /// Alive nodes.
    pub(crate) alive: Vec<u128>,
    /// Dead nodes (their process is gone; their resources not yet cleaned up).
    pub(crate) dead: Vec<u128>,
    /// Nodes whose state could not be read (inaccessible, undefined): not judged.
    pub(crate) unknown: Vec<u128>,
    /// Whether a `sim-gateway` of the instance runs on this host.
    pub(crate) gateway: bool,
}

/// What the machine asks the IO loop to do.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Effect {
    /// Answer the request being handled with this.
    Respond(Box<ControlResponse>),
    /// Send this ack.
    Ack(sim_protocol::CommandAck),
    /// Publish the world's current state with this hash.
    Publish {
        /// The state hash of the current state.
        hash: u64,
    },
    /// Journal this entry.
    Journal(Entry),
    /// Log this note (and journal it), at the given step.
    Note {
        /// The step it happened at.
        step: u64,
        /// What happened.
        text: String,
    },
    /// Write these bytes (a save file) to `path` atomically, unless the path is the journal's
    /// or its kept states'; then hand back [`FileDone::Written`].
    WriteSave {
        /// Where.
        path: PathBuf,
        /// The save file.
        bytes: Vec<u8>,
    },
    /// Read the save file at `path`; then hand back [`FileDone::Read`].
    ReadSave {
        /// Where.
        path: PathBuf,
    },
    /// Nothing is due for at most this long (a request or command may come sooner): the answer
    /// of a tick that did not step.
    Wait(Duration),
}

/// What a tick does.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Next {
    /// Take a step now.
    Step,
    /// Nothing to do for at most this long.
    Wait(Duration),
}

/// The settings of `sim-server serve` that the rules use.
#[derive(Debug, Clone)]
pub(crate) struct Settings {
    /// The target is driven by commands.
    pub(crate) external: bool,
    /// Inputs above this norm are refused.
    pub(crate) max_u: f64,
    /// Start paused.
    pub(crate) paused: bool,
    /// Stop at `--until`.
    pub(crate) exit_at_until: bool,
    /// Lockstep's first step waits for this many participants.
    pub(crate) min_participants: usize,
    /// Journal the state hash every K steps.
    pub(crate) hash_every: u64,
    /// Whether a journal is written.
    pub(crate) journal: bool,
    /// What lockstep does once it has no participant.
    pub(crate) when_empty: WhenEmpty,
    /// The services' sizes.
    pub(crate) limits: Limits,
}

/// A request waiting for its file.
#[derive(Debug)]
enum Pending {
    /// `save-state` of step `step` to `path`.
    Save { path: PathBuf, step: u64 },
    /// `restore-state` from `path`.
    Restore { path: PathBuf, now: Instant },
}

/// The server's state and rules.
pub(crate) struct Machine {
    sc: Scenario,
    world: World,
    settings: Settings,
    info: RunInfo,
    run: Run,
    pace: Pace,
    clients: Clients,
    queue: CommandQueue,
    /// Resets and restores so far (snapshots carry it: a client tells a new run by it).
    epoch: u64,
    /// Real-time steps that started more than one period late.
    overruns: u64,
    /// Publish on `snapshot-thin` every this many steps (0: never), set by `thin-every`.
    thin_every: u64,
    last_applied: [LastApplied; MAX_SOURCES],
    /// The journal's state (off, recording or stopped by a write error).
    journal: JournalState,
    /// Commands known lost (gaps in clients' consecutive seqs).
    lost: u64,
    /// The next id `register` or `join` with id 0 hands out.
    next_assigned: u64,
    /// Whether lockstep has had its `min_participants` once (evictions then never stall it).
    lockstep_started: bool,
    /// Real time: step `.1` was due at `.0`.
    anchor: (Instant, u64),
    /// Lockstep: since when the server waits for step `.0`.
    waiting_since: Option<(u64, Instant)>,
    /// Lockstep: snapshot `.0` last went out again at `.1` (see [`REPUBLISH_EVERY`]).
    republished: Option<(u64, Instant)>,
    /// Whether the last census saw a gateway of the instance on this host.
    gateway_here: bool,
    /// The save or restore whose file the IO side is doing.
    pending: Option<Pending>,
    effects: Vec<Effect>,
}

impl Machine {
    /// A machine at the scenario's start, which publishes its initial state first.
    pub(crate) fn new(sc: Scenario, world: World, settings: Settings, pace: Pace, now: Instant) -> Self {
        let info = run_info(&sc, &world, &settings);
        let run = if world.step_index() >= sc.until_step() {
            Run::Finished
        } else if settings.paused {
            Run::Paused
        } else {
            Run::Running
        };
        let journal = if settings.journal { JournalState::Recording } else { JournalState::Off };
        let mut m = Machine {
            sc,
            world,
            settings,
            info,
            run,
            pace,
            clients: Clients::default(),
            queue: CommandQueue::default(),
            epoch: 0,
            overruns: 0,
            thin_every: 0,
            last_applied: [LastApplied::default(); MAX_SOURCES],
            journal,
            lost: 0,
            next_assigned: FIRST_ASSIGNED_ID,
            lockstep_started: false,
            anchor: (now, 0),
            waiting_since: None,
            republished: None,
            gateway_here: false,
            pending: None,
            effects: Vec::with_capacity(64),
        };
        m.reanchor(now);
        m.publish_now();
        m
    }

    /// Handles one event at `now`; what it asks for is queued as effects.
    pub(crate) fn handle(&mut self, event: Event<'_>, now: Instant) {
        match event {
            Event::Request(req) => self.request(req, now),
            Event::Command(cmd) => self.command(cmd),
            Event::Tick => self.tick(now),
            Event::Signal(signal) => self.stop(Exit::Signal(signal)),
            Event::Nodes(census) => self.census(census),
            Event::File(done) => self.file_done(done),
            Event::JournalStopped => {
                if self.journal == JournalState::Recording {
                    self.journal = JournalState::Stopped;
                }
            }
        }
    }

    /// Hands over the effects queued since the last call, in order, swapping in `empty` (an
    /// empty buffer) so that neither side allocates per step.
    pub(crate) fn swap_effects(&mut self, empty: &mut Vec<Effect>) {
        debug_assert!(empty.is_empty());
        std::mem::swap(&mut self.effects, empty);
    }

    /// The world.
    pub(crate) fn world(&self) -> &World {
        &self.world
    }

    /// The scenario.
    pub(crate) fn scenario(&self) -> &Scenario {
        &self.sc
    }

    /// The run state.
    #[cfg(test)]
    pub(crate) fn run(&self) -> &Run {
        &self.run
    }

    /// Why the loop must end, once it must.
    pub(crate) fn exit(&self) -> Option<&Exit> {
        match &self.run {
            Run::Stopping(exit) => Some(exit),
            _ => None,
        }
    }

    /// Publish on `snapshot-thin` every this many steps (0: never).
    pub(crate) fn thin_every(&self) -> u64 {
        self.thin_every
    }

    /// Real-time steps that started more than one period late.
    pub(crate) fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Whether the pace is lockstep (its waits end at deadlines, not at due times).
    pub(crate) fn pace_is_lockstep(&self) -> bool {
        self.pace == Pace::Lockstep
    }

    /// Ends the run; later events are still answered until the loop stops.
    fn stop(&mut self, exit: Exit) {
        if self.exit().is_none() {
            self.run = Run::Stopping(exit);
        }
    }

    fn note(&mut self, text: String) {
        self.effects.push(Effect::Note { step: self.world.step_index(), text });
    }

    fn journal(&mut self, entry: Entry) {
        self.effects.push(Effect::Journal(entry));
    }

    fn reanchor(&mut self, now: Instant) {
        self.anchor = (now, self.world.step_index());
        self.waiting_since = None;
    }

    fn publish_now(&mut self) {
        self.effects.push(Effect::Publish { hash: self.world.state_hash() });
    }

    /// A step if one is due, or how long nothing is; nothing at all once the run stops (the
    /// loop ends).
    fn tick(&mut self, now: Instant) {
        if self.exit().is_some() {
            return;
        }
        match self.next(now) {
            Next::Step => self.step(),
            Next::Wait(timeout) => self.effects.push(Effect::Wait(timeout)),
        }
    }

    /// Takes one step: applies the commands due, integrates, hashes, and queues the snapshot and
    /// the journal entries; reaching a run-until target pauses, reaching `--until` finishes, both
    /// within the step, so its snapshot already carries the flag. (The spans profile the step
    /// in a trace; its time is the IO side's to take.)
    fn step(&mut self) {
        {
            let _s = debug_span!("apply").entered();
            self.apply_due();
        }
        {
            let _s = debug_span!("integrate").entered();
            self.world.step();
        }
        let hash = {
            let _s = debug_span!("hash").entered();
            self.world.state_hash()
        };
        let k = self.world.step_index();
        match self.run {
            Run::RunningTo(target) if k >= target => {
                self.run = Run::Paused;
                self.note("paused after the requested steps".into());
            }
            Run::Running if k >= self.sc.until_step() => {
                self.run = Run::Finished;
                self.note(format!("reached --until (t = {})", self.world.time()));
            }
            _ => {}
        }
        self.effects.push(Effect::Publish { hash });
        if k.is_multiple_of(self.settings.hash_every) {
            self.journal(Entry::Hash { step: k, hash });
        }
        self.waiting_since = None;
        if self.run == Run::Finished && self.settings.exit_at_until {
            self.stop(Exit::Until);
        }
    }

    /// The snapshot flags of the run state.
    fn flags(&self) -> u32 {
        let mut f = match self.run {
            Run::Paused => FLAG_PAUSED,
            // `--exit-at-until` stops in the step that finishes the run: its snapshot, published
            // after, still says finished, so that clients end as at a finished run.
            Run::Finished | Run::Stopping(Exit::Until) => FLAG_FINISHED,
            _ => 0,
        };
        if self.settings.external {
            f |= FLAG_EXTERNAL;
        }
        f
    }

    /// The header of the snapshot of the current state.
    pub(crate) fn snapshot_header(&self, hash: u64) -> SnapshotHeader {
        let st = self.world.state();
        let u = self.world.held_input();
        let u = if self.settings.external { u } else { self.sc.model().spec().target_law.input(self.world.time(), &u) };
        let col = |i: usize| -> [f64; 3] { st.frame()[i].into() };
        let (c0, c1, c2) = (col(0), col(1), col(2));
        SnapshotHeader {
            schema: sim_protocol::SCHEMA_VERSION,
            flags: self.flags(),
            step: self.world.step_index(),
            t: self.world.time(),
            dt: self.world.dt(),
            n: st.n() as u64,
            state_hash: hash,
            publish_ns: 0,
            epoch: self.epoch,
            target_q: st.target().q.into(),
            target_p: st.target().p.into(),
            u: u.into(),
            last_applied: self.last_applied,
            frame: [c0[0], c0[1], c0[2], c1[0], c1[1], c1[2], c2[0], c2[1], c2[2]],
            anchor: st.anchor().into(),
            dissipated: st.dissipated(),
        }
    }

    /// The status now.
    fn status(&self) -> RunStatus {
        let (pace, pace_factor) = self.pace.wire();
        let k = self.world.step_index();
        let (run_state, stop_at) = match self.run {
            Run::Running => (RunState::Running, 0),
            Run::RunningTo(s) => (RunState::RunningTo, s),
            Run::Paused => (RunState::Paused, 0),
            Run::Finished => (RunState::Finished, 0),
            Run::Stopping(_) => (RunState::Stopping, 0),
        };
        RunStatus {
            step: k,
            t: self.world.time(),
            state_hash: self.world.state_hash(),
            epoch: self.epoch,
            flags: self.flags(),
            run_state: run_state as u32,
            stop_at,
            pace: pace as u32,
            _pad: 0,
            pace_factor,
            overruns: self.overruns,
            clients: self.clients.len() as u64,
            participants: self.clients.participants().count() as u64,
            waiting_for: self.clients.waiting_for(k) as u64,
            journal: self.journal as u32,
            when_empty: self.settings.when_empty as u32,
            lost: self.lost,
        }
    }
}

/// The scenario's world at its start, hashing inside every step: the server hashes every state
/// it publishes.
pub(crate) fn fresh_world(sc: &Scenario) -> anyhow::Result<World> {
    let mut world = sc.world()?;
    world.hash_every_step(true);
    Ok(world)
}

/// The run information of a served scenario.
fn run_info(sc: &Scenario, world: &World, settings: &Settings) -> RunInfo {
    let spec = sc.model().spec();
    let mut info = RunInfo {
        dt: world.dt(),
        start_step: sc.start_step(),
        until_step: sc.until_step(),
        max_u: settings.max_u,
        max_subscribers: settings.limits.max_subscribers as u32,
        snapshot_buffer: settings.limits.snapshot_buffer as u32,
        snapshot_bytes: settings.limits.snapshot_bytes(spec.n),
        scenario: sim_protocol::encode_text_lossy(sc.name()),
        ..RunInfo::default()
    };
    // The scenario's amplitude even when the target is external: a client can drive that law.
    sim_protocol::model::set_model(&mut info, spec, sc.target_amplitude());
    info
}
