//! The server's rules as a state machine: events and the time go in, effects come out.
//!
//! [`Machine`] owns the world, the run state, the clients and the command queue. It never
//! touches a port or reads the clock for a decision: [`Machine::handle`] takes a request or a
//! command with `now`, [`Machine::next`] says whether to step or how long to wait (applying
//! lockstep deadline policies at `now`), [`Machine::step`] takes one step. What must reach the
//! outside (acks, snapshots, journal entries, log notes) is queued as [`Effect`]s, which the
//! IO loop carries out after every call, in order.

use super::clients::{Clients, Participant};
use super::queue::{winner, CommandQueue};
use crate::journal::Entry;
use crate::pace::Pace;
use crate::stages::{Stage, StageTimes};
use sim_core::{Scenario, Vec3, World};
use sim_protocol::{
    AckStatus, Action, Command, CommandKind, ControlRequest, ControlResponse, JournalState, LastApplied, Limits,
    RunInfo, RunState, RunStatus, SnapshotHeader, TargetCommand, TimeoutPolicy, WhenEmpty, FLAG_EXTERNAL,
    FLAG_FINISHED, FLAG_PAUSED, MAX_SOURCES,
};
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
#[derive(Debug, Clone, Copy)]
pub(crate) enum Event<'a> {
    /// A control request; answered at once.
    Request(&'a ControlRequest),
    /// A target command; acknowledged now if refused, at its step if accepted.
    Command(&'a TargetCommand),
    /// The iceoryx2 nodes of the prefix, as the IO side last listed them.
    Nodes(&'a NodeCensus),
    /// Writing the journal failed: it ends here.
    JournalStopped,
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
}

/// What to do next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Next {
    /// Take a step now.
    Step,
    /// Nothing to do for at most this long (a request or command may come sooner).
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
    /// The journal's canonical path, if one is written (a save there is refused).
    pub(crate) journal_path: Option<std::path::PathBuf>,
}

/// The server's state and rules.
pub(crate) struct Machine {
    pub(super) sc: Scenario,
    pub(super) world: World,
    pub(super) settings: Settings,
    pub(super) info: RunInfo,
    pub(super) run: Run,
    pub(super) pace: Pace,
    pub(super) clients: Clients,
    pub(super) queue: CommandQueue,
    pub(super) epoch: u64,
    pub(super) overruns: u64,
    /// Publish on `snapshot-thin` every this many steps (0: never), set by `thin-every`.
    pub(super) thin_every: u64,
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
    effects: Vec<Effect>,
    pub(super) times: StageTimes,
}

impl Machine {
    /// A machine at the scenario's start, which publishes its initial state first.
    pub(crate) fn new(sc: Scenario, world: World, settings: Settings, pace: Pace, now: Instant) -> Self {
        let info = run_info(&sc, &world, &settings);
        let settings_journal = settings.journal;
        let run = if world.step_index() >= sc.until_step {
            Run::Finished
        } else if settings.paused {
            Run::Paused
        } else {
            Run::Running
        };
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
            journal: if settings_journal { JournalState::Recording } else { JournalState::Off },
            lost: 0,
            next_assigned: FIRST_ASSIGNED_ID,
            lockstep_started: false,
            anchor: (now, 0),
            waiting_since: None,
            republished: None,
            gateway_here: false,
            effects: Vec::with_capacity(64),
            times: StageTimes::default(),
        };
        m.reanchor(now);
        m.publish_now();
        m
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

    /// Ends the run (a signal); later events are still answered until the loop stops.
    pub(crate) fn stop(&mut self, exit: Exit) {
        if self.exit().is_none() {
            self.run = Run::Stopping(exit);
        }
    }

    /// Hands over the effects queued since the last call, in order, swapping in `empty` (an
    /// empty buffer) so that neither side allocates per step.
    pub(crate) fn swap_effects(&mut self, empty: &mut Vec<Effect>) {
        debug_assert!(empty.is_empty());
        std::mem::swap(&mut self.effects, empty);
    }

    /// Whether the pace is lockstep (its waits end at deadlines, not at due times).
    pub(crate) fn pace_is_lockstep(&self) -> bool {
        self.pace == Pace::Lockstep
    }

    pub(super) fn note(&mut self, text: String) {
        self.effects.push(Effect::Note { step: self.world.step_index(), text });
    }

    pub(super) fn journal(&mut self, entry: Entry) {
        self.effects.push(Effect::Journal(entry));
    }

    pub(super) fn reanchor(&mut self, now: Instant) {
        self.anchor = (now, self.world.step_index());
        self.waiting_since = None;
    }

    pub(super) fn publish_now(&mut self) {
        self.effects.push(Effect::Publish { hash: self.world.state_hash() });
    }

    /// Handles one event at `now`; a request gets its response.
    pub(crate) fn handle(&mut self, event: Event<'_>, now: Instant) -> Option<ControlResponse> {
        match event {
            Event::Request(req) => return Some(self.request(req, now)),
            Event::Command(cmd) => self.command(cmd),
            Event::Nodes(census) => self.census(census),
            Event::JournalStopped => {
                if self.journal == JournalState::Recording {
                    self.journal = JournalState::Stopped;
                }
            }
        }
        None
    }

    /// A new id for a client that asked with 0: never one that is registered, never twice.
    pub(super) fn assign_id(&mut self) -> Option<u64> {
        while self.clients.get(self.next_assigned).is_some() {
            self.next_assigned = self.next_assigned.checked_add(1)?;
        }
        let id = self.next_assigned;
        self.next_assigned = id.checked_add(1)?;
        Some(id)
    }

    /// Removes from lockstep every participant whose process is gone: its node is listed dead,
    /// or was seen alive before and is no longer listed (another process cleaned it up). A node
    /// never listed (a client across a gateway, whose node lives on another host) is never
    /// judged.
    fn census(&mut self, census: &NodeCensus) {
        self.gateway_here = census.gateway;
        let mut gone = Vec::new();
        for c in self.clients.iter_mut() {
            if c.node == 0 {
                continue;
            }
            if census.alive.contains(&c.node) {
                c.node_seen_alive = true;
            } else if census.dead.contains(&c.node) || (c.node_seen_alive && !census.unknown.contains(&c.node)) {
                c.node_seen_alive = false;
                if c.lockstep.take().is_some() {
                    gone.push(c.id);
                }
            }
        }
        for id in &gone {
            self.note(format!("lockstep client {id} removed: its process is gone (its iceoryx2 node died)"));
        }
        if !gone.is_empty() {
            self.announce_if_empty();
        }
    }

    /// Says what happens next when the last participant is gone.
    pub(super) fn announce_if_empty(&mut self) {
        if self.lockstep_started && self.clients.participants().next().is_none() {
            let what = match self.settings.when_empty {
                WhenEmpty::Wait => "the server holds until one joins",
                WhenEmpty::Run => "the server steps on without participants until one joins",
                WhenEmpty::Pause => "the run pauses",
            };
            self.note(format!("no lockstep participant left: {what} (--when-empty {})", self.settings.when_empty));
        }
    }

    /// Takes in a command: refused at once with its reason, or queued for its step.
    fn command(&mut self, raw: &TargetCommand) {
        let k = self.world.step_index();
        self.notice_gap(raw, k);
        let cmd = match self.check(raw) {
            Ok(cmd) => cmd,
            Err(status) => {
                self.effects.push(Effect::Ack(raw.ack(status, k)));
                return;
            }
        };
        let client = self.clients.get_mut(cmd.client_id).expect("checked: registered");
        client.last_seq = Some(cmd.seq);
        if let Some(p) = client.lockstep.as_mut() {
            p.ready_through = Some(p.ready_through.map_or(cmd.apply_at_step, |r| r.max(cmd.apply_at_step)));
        }
        self.queue.push(cmd);
    }

    /// Commands of a registered client carry consecutive seqs from 1: a seq beyond the next one
    /// means the ones between never arrived (the `commands` buffer overflowed), the first ones
    /// included. The sender is told with one `lost` notice per gap, so that no command
    /// disappears unknown.
    fn notice_gap(&mut self, raw: &TargetCommand, k: u64) {
        let Some(client) = self.clients.get_mut(raw.client_id) else { return };
        let expected = client.last_seen.map_or(1, |s| s.saturating_add(1));
        if client.last_seen.is_none_or(|s| raw.seq > s) {
            client.last_seen = Some(raw.seq);
        }
        if raw.seq > expected {
            let (first, last) = (expected, raw.seq - 1);
            self.lost = self.lost.saturating_add(last - first + 1);
            self.effects.push(Effect::Ack(sim_protocol::CommandAck::new(
                raw.client_id,
                first,
                last,
                0,
                AckStatus::Lost,
                k,
            )));
        }
    }

    /// Decodes and checks a command, in the order PROTOCOL.md gives: kind, client, seq, builtin
    /// control, finiteness, bound, lateness, queue room.
    fn check(&self, raw: &TargetCommand) -> Result<Command, AckStatus> {
        let kind = CommandKind::try_from(raw.kind).map_err(|_| AckStatus::BadKind)?;
        let client = self.clients.get(raw.client_id).ok_or(AckStatus::UnknownClient)?;
        if client.last_seq.is_some_and(|s| raw.seq <= s) {
            return Err(AckStatus::StaleSeq);
        }
        if kind == CommandKind::Input && !self.settings.external {
            return Err(AckStatus::BuiltinControl);
        }
        let cmd = raw.decode()?;
        if let Action::Input(u) = cmd.action {
            if u.iter().map(|x| x * x).sum::<f64>().sqrt() > self.settings.max_u {
                return Err(AckStatus::AboveBound);
            }
        }
        if cmd.apply_at_step < self.world.step_index() {
            return Err(AckStatus::Late);
        }
        if self.queue.is_full() {
            return Err(AckStatus::QueueFull);
        }
        Ok(cmd)
    }

    /// Drops every queued command (acked `superseded` at step `k`, the step before the reset or
    /// restore) and every participant's readiness.
    pub(super) fn drop_pending(&mut self, k: u64) {
        for c in self.queue.take_all() {
            self.effects.push(Effect::Ack(c.ack(AckStatus::Superseded, k)));
        }
        self.clients.clear_readiness();
    }

    /// What to do next at `now`; applies lockstep deadline policies on the way.
    pub(crate) fn next(&mut self, now: Instant) -> Next {
        if !matches!(self.run, Run::Running | Run::RunningTo(_)) {
            return Next::Wait(IDLE_WAIT);
        }
        let k = self.world.step_index();
        if let Run::RunningTo(target) = self.run {
            // A restore can land at or past the target: stop there, do not step once more.
            if k >= target {
                self.run = Run::Paused;
                self.note("paused after the requested steps".into());
                return Next::Wait(IDLE_WAIT);
            }
        }
        match self.pace {
            Pace::Fast => Next::Step,
            Pace::Realtime(_) => {
                let (t0, s0) = self.anchor;
                let period = self.pace.step_period(self.world.dt());
                let due = t0 + period.mul_f64((k + 1 - s0) as f64);
                if now >= due {
                    if now > due + period {
                        self.overruns += 1;
                    }
                    Next::Step
                } else {
                    Next::Wait(due - now)
                }
            }
            Pace::Lockstep => self.lockstep(k, now),
        }
    }

    fn lockstep(&mut self, k: u64, now: Instant) -> Next {
        if !self.lockstep_started {
            let joined = self.clients.participants().count();
            if joined < self.settings.min_participants.max(1) {
                return Next::Wait(IDLE_WAIT);
            }
            self.lockstep_started = true;
            self.note(format!("lockstep starts with {joined} participants"));
        }
        if self.clients.participants().next().is_none() {
            return self.empty();
        }
        if self.clients.waiting_for(k) == 0 {
            return Next::Step;
        }
        let since = match self.waiting_since {
            Some((step, since)) if step == k => since,
            _ => {
                self.waiting_since = Some((k, now));
                now
            }
        };
        let last_out = self.republished.filter(|(step, _)| *step == k).map_or(since, |(_, at)| at.max(since));
        let mut next_deadline = IDLE_WAIT;
        if self.gateway_here {
            if now >= last_out + REPUBLISH_EVERY {
                self.publish_now();
                self.republished = Some((k, now));
                next_deadline = next_deadline.min(REPUBLISH_EVERY);
            } else {
                next_deadline = next_deadline.min(last_out + REPUBLISH_EVERY - now);
            }
        }
        let mut expired = Vec::new();
        for c in self.clients.iter() {
            if let Some(p) = c.lockstep.as_ref().filter(|p| !p.ready_for(k)) {
                // From the wait's start or the join, whichever is later: a server idle for longer
                // than a joiner's deadline must not evict it at once.
                let due = since.max(p.joined_at) + p.deadline;
                if now >= due {
                    expired.push((c.id, p.policy, p.deadline));
                } else {
                    next_deadline = next_deadline.min(due - now);
                }
            }
        }
        for (id, policy, deadline) in expired {
            self.missed_deadline(id, policy, deadline, k);
        }
        if !matches!(self.run, Run::Running | Run::RunningTo(_)) {
            return Next::Wait(IDLE_WAIT);
        }
        if self.clients.participants().next().is_none() {
            return self.empty();
        }
        if self.clients.waiting_for(k) == 0 {
            Next::Step
        } else {
            Next::Wait(next_deadline)
        }
    }

    /// Lockstep without participants (once it has started): `--when-empty`.
    fn empty(&mut self) -> Next {
        match self.settings.when_empty {
            WhenEmpty::Wait => Next::Wait(IDLE_WAIT),
            WhenEmpty::Run => Next::Step,
            WhenEmpty::Pause => {
                self.run = Run::Paused;
                self.waiting_since = None;
                self.note("paused: no lockstep participant (--when-empty pause)".into());
                Next::Wait(IDLE_WAIT)
            }
        }
    }

    fn missed_deadline(&mut self, id: u64, policy: TimeoutPolicy, deadline: Duration, k: u64) {
        let ms = deadline.as_millis();
        self.note(format!("lockstep client {id} missed its {ms} ms deadline for step {k}: policy {policy}"));
        match policy {
            TimeoutPolicy::Hold => {
                if let Some(p) = self.clients.get_mut(id).and_then(|c| c.lockstep.as_mut()) {
                    p.ready_through = Some(k);
                }
            }
            TimeoutPolicy::Pause => {
                self.run = Run::Paused;
                self.waiting_since = None;
            }
            TimeoutPolicy::Evict => {
                if let Some(c) = self.clients.get_mut(id) {
                    c.lockstep = None;
                }
                // Tell the client, so that it reports its eviction rather than a silent server.
                let notice = sim_protocol::CommandAck::new(id, 0, k, 0, AckStatus::Evicted, k);
                self.effects.push(Effect::Ack(notice));
                self.note(format!("evicted lockstep client {id}"));
                self.announce_if_empty();
            }
            TimeoutPolicy::Abort => {
                let why = format!("lockstep client {id} missed its {ms} ms deadline for step {k}");
                self.stop(Exit::Aborted(why));
            }
        }
    }

    /// Takes one step: applies the commands due, integrates, hashes, and queues the snapshot and
    /// the journal entries; reaching a run-until target pauses, reaching `--until` finishes, both
    /// within the step, so its snapshot already carries the flag.
    pub(crate) fn step(&mut self) {
        let timed = |times: &mut StageTimes, stage: Stage, start: Instant| {
            times.record(stage, start.elapsed().as_nanos() as u64);
        };
        let t = Instant::now();
        {
            let _s = debug_span!("apply").entered();
            self.apply_due();
        }
        timed(&mut self.times, Stage::Apply, t);
        let t = Instant::now();
        {
            let _s = debug_span!("integrate").entered();
            self.world.step();
        }
        timed(&mut self.times, Stage::Integrate, t);
        let t = Instant::now();
        let hash = {
            let _s = debug_span!("hash").entered();
            self.world.state_hash()
        };
        timed(&mut self.times, Stage::Hash, t);
        let k = self.world.step_index();
        match self.run {
            Run::RunningTo(target) if k >= target => {
                self.run = Run::Paused;
                self.note("paused after the requested steps".into());
            }
            Run::Running if k >= self.sc.until_step => {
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

    /// Applies the commands due at the current step: the winning input is held, every command
    /// is acked.
    fn apply_due(&mut self) {
        let k = self.world.step_index();
        let due = self.queue.take_due(k);
        if due.is_empty() {
            return;
        }
        let won = winner(due).copied();
        for c in due {
            let applied =
                matches!(c.action, Action::Done) || won.is_some_and(|w| (w.client_id, w.seq) == (c.client_id, c.seq));
            let status = if applied { AckStatus::Applied } else { AckStatus::Superseded };
            self.effects.push(Effect::Ack(c.ack(status, k)));
        }
        if let Some(w) = won {
            let Action::Input(u) = w.action else { unreachable!("the winner is an input") };
            // Decoding refused every non-finite input: a command that got here is finite.
            self.world.hold_input(Vec3::new(u[0], u[1], u[2])).expect("a decoded input is finite");
            self.journal(Entry::Input { step: k, client: w.client_id, seq: w.seq, u });
            if let Some(slot) = self.clients.slot(w.client_id).filter(|s| *s < MAX_SOURCES) {
                self.last_applied[slot] = LastApplied { client_id: w.client_id, seq: w.seq, step: k };
            }
        }
    }

    /// The snapshot flags of the run state.
    pub(super) fn flags(&self) -> u32 {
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
        let u = if self.settings.external { u } else { self.sc.model.spec().target_law.input(self.world.time(), &u) };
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
    pub(super) fn status(&self) -> RunStatus {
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

    /// Joins `id` (of iceoryx2 node `node`, 0: unknown) to lockstep at `now`.
    pub(super) fn join(&mut self, id: u64, node: u128, deadline_ms: u64, policy: TimeoutPolicy, now: Instant) {
        self.clients.register(id, node);
        let client = self.clients.get_mut(id).expect("just registered");
        client.lockstep = Some(Participant {
            deadline: Duration::from_millis(deadline_ms),
            policy,
            ready_through: None,
            joined_at: now,
        });
    }
}

/// The run information of a served scenario.
fn run_info(sc: &Scenario, world: &World, settings: &Settings) -> RunInfo {
    let spec = sc.model.spec();
    let mut info = RunInfo {
        dt: world.dt(),
        start_step: sc.start_step,
        until_step: sc.until_step,
        max_u: settings.max_u,
        max_subscribers: settings.limits.max_subscribers as u32,
        snapshot_buffer: settings.limits.snapshot_buffer as u32,
        snapshot_bytes: settings.limits.snapshot_bytes(spec.n),
        scenario: sim_protocol::encode_text_lossy(&sc.file.name),
        ..RunInfo::default()
    };
    // The scenario's amplitude even when the target is external: a client can drive that law.
    sim_protocol::model::set_model(&mut info, spec, sc.file.a);
    info
}
