//! `sim-server serve`: the fixed-step simulation service over iceoryx2.
//!
//! One thread, one loop: answer control requests, take in commands, then either step (apply the
//! commands due at this step, integrate, hash, publish, journal) or wait on the `wake` event until
//! the pace allows the next step. Nothing a client sends can make a step fail: commands and
//! requests are validated before they touch the world, and refusals are answered with reasons.

mod commands;
mod control;
mod ports;

use ports::{cleanup_dead, remove_stale_nodes, Ports};

use crate::config::ScenarioArgs;
use crate::journal::JournalWriter;
use crate::pace::Pace;
use crate::stages::{Stage, StageTimes};
use anyhow::{bail, Result};
use sim_core::{Metrics, Scenario, World};
use sim_protocol::iceoryx2::port::update_connections::UpdateConnections;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::waitset::WaitSetRunResult;
use sim_protocol::{
    AgentState, Instance, LastApplied, SnapshotHeader, TargetCommand, TimeoutPolicy, FLAG_EXTERNAL, FLAG_FINISHED,
    FLAG_PAUSED, MAX_SOURCES,
};
use std::collections::BTreeMap;
use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use tracing::{debug_span, info, warn};

/// Who drives the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetControl {
    /// The scenario's own law (the server runs usefully alone).
    Builtin,
    /// Commands from clients only; `u_γ` is held at 0 until the first.
    External,
}

/// Flags of `sim-server serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// `fast`, `realtime[:FACTOR]` or `lockstep`.
    #[arg(long, default_value = "fast", value_parser = |s: &str| Pace::parse(s).map_err(|e| e.to_string()))]
    pace: Pace,
    /// Who drives the target.
    #[arg(long, value_enum, default_value_t = TargetControl::Builtin)]
    target_control: TargetControl,
    /// The instance name: services are `spheretrack/<NAME>/...`.
    #[arg(long, default_value = "default", value_name = "NAME")]
    instance: String,
    /// The iceoryx2 prefix (isolates groups of processes on one host).
    #[arg(long, value_name = "IOX_PREFIX")]
    prefix: Option<String>,
    /// Record a journal for `sim-server replay`.
    #[arg(long, value_name = "FILE")]
    journal: Option<PathBuf>,
    /// Journal the state hash every K steps.
    #[arg(long, default_value_t = 1, value_name = "K")]
    hash_every: u64,
    /// Write a Chrome/Perfetto trace of the hot loop's stages.
    #[arg(long, value_name = "FILE")]
    trace_chrome: Option<PathBuf>,
    /// Commands with |u| above this are refused.
    #[arg(long, default_value_t = 1e3, value_name = "U")]
    max_u: f64,
    /// Start paused (clients then resume, step or run-until).
    #[arg(long)]
    paused: bool,
    /// Exit when `--until` is reached (default: hold there and keep answering).
    #[arg(long)]
    exit_at_until: bool,
    /// Lockstep: do not take the first step before this many participants have joined, so that
    /// no step runs before a late-starting controller is there (what makes a run reproducible).
    #[arg(long, default_value_t = 1, value_name = "N")]
    min_participants: usize,
}

/// Commands waiting for a future step, at most.
const MAX_PENDING: usize = 4096;
/// How long an idle wait lasts before the loop looks around again.
const IDLE_WAIT: Duration = Duration::from_millis(50);
/// Waits shorter than this are slept, not waited on the wake event.
const PRECISE_SLEEP: Duration = Duration::from_millis(2);
/// How often a fast run looks for SIGINT/SIGTERM and dead nodes.
const HOUSEKEEPING: Duration = Duration::from_millis(20);

struct Participant {
    deadline: Duration,
    policy: TimeoutPolicy,
    /// The highest step this participant has sent a command or "done" for.
    ready_through: Option<u64>,
}

struct Client {
    id: u64,
    last_seq: Option<u64>,
    lockstep: Option<Participant>,
}

/// Why the loop ended.
#[derive(Debug, Clone, PartialEq)]
enum Exit {
    Signal,
    Requested,
    Until,
    Aborted(String),
}

struct Session {
    sc: Scenario,
    world: World,
    external: bool,
    max_u: f64,
    pace: Pace,
    paused: bool,
    finished: bool,
    stop_at: Option<u64>,
    exit_at_until: bool,
    /// Lockstep waits for this many participants before its first step.
    min_participants: usize,
    /// Whether lockstep has had its `min_participants` once (evictions then never stall it).
    lockstep_started: bool,
    clients: Vec<Client>,
    pending: BTreeMap<u64, Vec<TargetCommand>>,
    pending_len: usize,
    epoch: u64,
    overruns: u64,
    last_applied: [LastApplied; MAX_SOURCES],
    journal: Option<JournalWriter>,
    hash_every: u64,
    exit: Option<Exit>,
    /// Real-time schedule: step `anchor_step` was due at `anchor`.
    anchor: (Instant, u64),
    /// Lockstep: since when the server waits for step k.
    waiting_since: Option<(u64, Instant)>,
    times: StageTimes,
    publish_errors: u64,
}

enum Action {
    Step,
    Wait(Duration),
}

impl Session {
    fn note(&mut self, text: std::fmt::Arguments<'_>) {
        let step = self.world.step_index();
        info!(step, "{text}");
        self.journal_line(format_args!("note {step} {text}"));
    }

    fn journal_line(&mut self, line: std::fmt::Arguments<'_>) {
        if let Some(j) = self.journal.as_mut() {
            if let Err(e) = j.line(line) {
                // A full disk must not stop the simulation; it is reported once and recording stops.
                warn!("{e:#}; the journal stops here");
                self.journal = None;
            }
        }
    }

    fn flags(&self) -> u32 {
        let mut f = 0;
        if self.paused {
            f |= FLAG_PAUSED;
        }
        if self.finished {
            f |= FLAG_FINISHED;
        }
        if self.external {
            f |= FLAG_EXTERNAL;
        }
        f
    }

    fn participants(&self) -> impl Iterator<Item = &Participant> {
        self.clients.iter().filter_map(|c| c.lockstep.as_ref())
    }

    fn client_mut(&mut self, id: u64) -> Option<&mut Client> {
        self.clients.iter_mut().find(|c| c.id == id)
    }

    fn reanchor(&mut self) {
        self.anchor = (Instant::now(), self.world.step_index());
        self.waiting_since = None;
    }

    /// What to do next, applying lockstep timeout policies on the way.
    fn next_action(&mut self) -> Action {
        if self.paused || self.finished || self.exit.is_some() {
            return Action::Wait(IDLE_WAIT);
        }
        let k = self.world.step_index();
        if self.stop_at.is_some_and(|s| k >= s) {
            self.stop_at = None;
            self.paused = true;
            self.note(format_args!("paused after the requested steps"));
            return Action::Wait(IDLE_WAIT);
        }
        match self.pace {
            Pace::Fast => Action::Step,
            Pace::Realtime(factor) => {
                let (t0, s0) = self.anchor;
                let period = Duration::from_secs_f64(self.world.dt() / factor);
                let due = t0 + period.mul_f64((k + 1 - s0) as f64);
                let now = Instant::now();
                if now >= due {
                    if now > due + period {
                        self.overruns += 1;
                    }
                    Action::Step
                } else {
                    Action::Wait(due - now)
                }
            }
            Pace::Lockstep => self.lockstep_action(k),
        }
    }

    fn lockstep_action(&mut self, k: u64) -> Action {
        if !self.lockstep_started {
            if self.participants().count() < self.min_participants.max(1) {
                return Action::Wait(IDLE_WAIT);
            }
            self.lockstep_started = true;
            self.note(format_args!("lockstep starts with {} participants", self.participants().count()));
        }
        if self.participants().next().is_none() {
            return Action::Wait(IDLE_WAIT);
        }
        let ready = |p: &Participant| p.ready_through.is_some_and(|r| r >= k);
        if self.participants().all(ready) {
            return Action::Step;
        }
        let since = match self.waiting_since {
            Some((step, since)) if step == k => since,
            _ => {
                let now = Instant::now();
                self.waiting_since = Some((k, now));
                now
            }
        };
        let now = Instant::now();
        let mut next_deadline = IDLE_WAIT;
        let mut expired = Vec::new();
        for c in &self.clients {
            if let Some(p) = c.lockstep.as_ref().filter(|p| !ready(p)) {
                let due = since + p.deadline;
                if now >= due {
                    expired.push((c.id, p.policy));
                } else {
                    next_deadline = next_deadline.min(due - now);
                }
            }
        }
        for (id, policy) in expired {
            self.note(format_args!("lockstep client {id} missed its deadline for step {k}: policy {}", policy.name()));
            match policy {
                TimeoutPolicy::Hold => {
                    if let Some(p) = self.client_mut(id).and_then(|c| c.lockstep.as_mut()) {
                        p.ready_through = Some(k);
                    }
                }
                TimeoutPolicy::Pause => {
                    self.paused = true;
                    self.waiting_since = None;
                }
                TimeoutPolicy::Evict => {
                    if let Some(c) = self.client_mut(id) {
                        c.lockstep = None;
                    }
                    self.note(format_args!("evicted lockstep client {id}"));
                }
                TimeoutPolicy::Abort => {
                    self.exit = Some(Exit::Aborted(format!("lockstep client {id} missed its deadline for step {k}")));
                }
            }
        }
        if self.paused || self.exit.is_some() {
            return Action::Wait(IDLE_WAIT);
        }
        if self.participants().next().is_none() {
            return Action::Wait(IDLE_WAIT);
        }
        if self.participants().all(ready) {
            Action::Step
        } else {
            Action::Wait(next_deadline)
        }
    }

    fn advance(&mut self, ports: &Ports) {
        let timed = |times: &mut StageTimes, stage: Stage, start: Instant| {
            times.record(stage, start.elapsed().as_nanos() as u64);
        };
        let t = Instant::now();
        {
            let _s = debug_span!("apply").entered();
            self.apply_due(ports);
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
        if self.sc.until_step <= k && self.stop_at.is_none() {
            self.finished = true;
        }
        let t = Instant::now();
        {
            let _s = debug_span!("publish").entered();
            self.publish(ports, hash);
        }
        timed(&mut self.times, Stage::Publish, t);
        let t = Instant::now();
        {
            let _s = debug_span!("journal").entered();
            if k % self.hash_every == 0 {
                self.journal_line(format_args!("hash {k} {hash:016x}"));
            }
        }
        timed(&mut self.times, Stage::Journal, t);
        self.waiting_since = None;
        if self.finished {
            self.note(format_args!("reached --until (t = {})", self.world.time()));
            if self.exit_at_until {
                self.exit = Some(Exit::Until);
            }
        }
    }

    fn publish(&mut self, ports: &Ports, hash: u64) {
        let st = self.world.state();
        let u = self.world.held_input();
        let u = if self.external { u } else { self.sc.model.spec().target_law.input(self.world.time(), &u) };
        let header = SnapshotHeader {
            schema: sim_protocol::SCHEMA_VERSION,
            flags: self.flags(),
            step: self.world.step_index(),
            t: self.world.time(),
            dt: self.world.dt(),
            n: st.n() as u64,
            state_hash: hash,
            publish_ns: 0,
            epoch: self.epoch,
            target_q: st.target.q.into(),
            target_p: st.target.p.into(),
            u: u.into(),
            last_applied: self.last_applied,
            frame: [
                st.frame[0].x,
                st.frame[0].y,
                st.frame[0].z,
                st.frame[1].x,
                st.frame[1].y,
                st.frame[1].z,
                st.frame[2].x,
                st.frame[2].y,
                st.frame[2].z,
            ],
            anchor: st.anchor.into(),
            dissipated: st.dissipated,
        };
        let world = &self.world;
        // SAFETY: `export_agents` writes every one of the n slots (it asserts the length).
        let result = unsafe {
            sim_protocol::publish_snapshot(&ports.snapshots, &ports.snapshot_event, header, st.n(), |slots| {
                world.export_agents(slots, |_, q, p| MaybeUninit::new(AgentState { q: (*q).into(), p: (*p).into() }))
            })
        };
        if let Err(e) = result {
            self.publish_errors += 1;
            if self.publish_errors.is_power_of_two() {
                warn!("cannot publish snapshot {}: {e} ({} failures so far)", header.step, self.publish_errors);
            }
        }
    }

    fn publish_now(&mut self, ports: &Ports) {
        let hash = self.world.state_hash();
        self.publish(ports, hash);
    }
}

/// Installs the tracing subscriber: `RUST_LOG` filters the log on stderr; a Chrome trace, if
/// asked for, records the hot loop's stage spans (debug level) whatever `RUST_LOG` says.
fn init_tracing(chrome: Option<&Path>) -> Option<tracing_chrome::FlushGuard> {
    use tracing_subscriber::filter::LevelFilter;
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_filter(filter);
    let (chrome_layer, guard) = match chrome {
        Some(path) => {
            let (layer, guard) = tracing_chrome::ChromeLayerBuilder::new().file(path).include_args(true).build();
            (Some(layer.with_filter(LevelFilter::DEBUG)), Some(guard))
        }
        None => (None, None),
    };
    let _ = tracing_subscriber::registry().with(fmt).with(chrome_layer).try_init();
    // iceoryx2 filters before forwarding to tracing; warnings and errors are worth seeing.
    set_log_level_from_env_or(LogLevel::Warn);
    guard
}

/// Runs `sim-server serve` until a signal, a shutdown request, or `--until` with
/// `--exit-at-until`.
pub fn run(args: &ServeArgs) -> Result<ExitCode> {
    let _trace = init_tracing(args.trace_chrome.as_deref());
    if !(args.max_u.is_finite() && args.max_u > 0.0) {
        bail!("--max-u must be a number > 0, got {}", args.max_u);
    }
    if args.hash_every == 0 {
        bail!("--hash-every must be ≥ 1");
    }
    let external = args.target_control == TargetControl::External;
    let extra: Vec<String> = if external { vec!["target_law=\"external\"".into()] } else { vec![] };
    let sc = args.scenario.load(&extra)?;
    let instance = Instance::new(&args.instance, args.prefix.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let stale = remove_stale_nodes(&instance.config)?;
    if stale > 0 {
        info!("removed the resources of {stale} dead node(s) in this prefix");
    }
    let world = served_world(&sc)?;
    let ports = Ports::open(&instance, world.model().n())?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the wait set: {e:?}"))?;
    let _wake_guard = waitset
        .attach_notification(&ports.wake)
        .map_err(|e| anyhow::anyhow!("cannot wait on the wake event: {e:?}"))?;

    let mut journal = match &args.journal {
        Some(path) => Some(JournalWriter::create(path, &sc.toml, args.hash_every)?),
        None => None,
    };
    if let Some(j) = journal.as_mut() {
        match &args.scenario.init {
            Some(path) => {
                let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.clone());
                j.line(format_args!("init-file {} {} {:016x}", world.step_index(), path.display(), world.state_hash()))?
            }
            None => j.line(format_args!("init {}", world.step_index()))?,
        }
        j.line(format_args!("hash {} {:016x}", world.step_index(), world.state_hash()))?;
    }

    let mut s = Session {
        world,
        external,
        max_u: args.max_u,
        pace: args.pace,
        paused: args.paused,
        finished: false,
        stop_at: None,
        exit_at_until: args.exit_at_until,
        min_participants: args.min_participants,
        lockstep_started: false,
        clients: Vec::new(),
        pending: BTreeMap::new(),
        pending_len: 0,
        epoch: 0,
        overruns: 0,
        last_applied: [LastApplied::default(); MAX_SOURCES],
        journal,
        hash_every: args.hash_every,
        exit: None,
        anchor: (Instant::now(), 0),
        waiting_since: None,
        times: StageTimes::default(),
        publish_errors: 0,
        sc,
    };
    s.finished = s.world.step_index() >= s.sc.until_step;
    s.reanchor();
    s.publish_now(&ports);
    info!(
        instance = %args.instance,
        scenario = %s.sc.file.name,
        n = s.world.model().n(),
        pace = %s.pace,
        "serving"
    );

    let mut housekeeping = Instant::now();
    while s.exit.is_none() {
        s.answer_requests(&ports);
        s.take_commands(&ports);
        if s.exit.is_some() {
            break;
        }
        match s.next_action() {
            Action::Step => {
                s.advance(&ports);
                if housekeeping.elapsed() >= HOUSEKEEPING {
                    housekeeping = Instant::now();
                    if ports.node.wait(Duration::ZERO).is_err() {
                        s.exit = Some(Exit::Signal);
                    }
                    cleanup_dead(&ports);
                }
            }
            Action::Wait(timeout) if timeout < PRECISE_SLEEP => {
                // The wait set's timeout has millisecond granularity; a real-time deadline this
                // close is met by a plain (nanosecond) sleep instead.
                std::thread::sleep(timeout);
            }
            Action::Wait(timeout) => {
                // A subscriber that connected while nothing was sent gets the history now.
                ports.snapshots.update_connections().ok();
                if let Some(j) = s.journal.as_mut() {
                    let _ = j.flush();
                }
                let timeout = if s.pace == Pace::Lockstep { timeout } else { timeout - PRECISE_SLEEP / 2 };
                let result = waitset.wait_and_process_once_with_timeout(
                    |_| {
                        // Consume the notifications, or the wait set fires again at once.
                        let _ = ports.wake.try_wait(|_| {});
                        CallbackProgression::Continue
                    },
                    timeout,
                );
                match result {
                    Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt) => {
                        s.exit = Some(Exit::Signal)
                    }
                    Ok(_) => {}
                    Err(e) => warn!("wait failed: {e:?}"),
                }
                if housekeeping.elapsed() >= IDLE_WAIT * 20 {
                    housekeeping = Instant::now();
                    cleanup_dead(&ports);
                }
            }
        }
    }

    let exit = s.exit.clone().unwrap_or(Exit::Signal);
    let reason = match &exit {
        Exit::Signal => "signal".to_string(),
        Exit::Requested => "shutdown request".to_string(),
        Exit::Until => "--until reached".to_string(),
        Exit::Aborted(why) => format!("abort: {why}"),
    };
    s.note(format_args!("exit: {reason}"));
    if let Some(mut j) = s.journal.take() {
        j.flush()?;
    }
    let m = Metrics::of(s.world.model().spec(), s.world.state());
    println!(
        "stopped ({reason}) at step {} (t = {}), d = {:.6e}, d_p = {:.6e}, hash {:016x}, realtime overruns {}",
        s.world.step_index(),
        s.world.time(),
        m.d,
        m.d_p,
        s.world.state_hash(),
        s.overruns
    );
    print!("{}", s.times.summary());
    // The ports (and with them every iceoryx2 file of this node) go when this function returns.
    Ok(match exit {
        Exit::Aborted(_) => ExitCode::from(3),
        _ => ExitCode::SUCCESS,
    })
}

/// The scenario's world, hashing inside every step: the server hashes every state it publishes.
fn served_world(sc: &sim_core::Scenario) -> anyhow::Result<sim_core::World> {
    let mut world = sc.world()?;
    world.hash_every_step(true);
    Ok(world)
}
