//! `sim-server serve`: the fixed-step simulation service over iceoryx2.
//!
//! The rules live in [`machine`] (a state machine that takes events and the time and queues
//! effects); this module is its IO: one thread, one loop that feeds it the control requests and
//! commands that arrived, steps when it says so or waits on the `wake` event as long as it
//! allows, and carries out its effects (acks, snapshots, journal, log). Nothing a client sends
//! can make a step fail: requests and commands are decoded and checked before they touch the
//! world, and refusals are answered with reasons.

mod clients;
mod files;
#[cfg(test)]
mod journal_tests;
mod machine;
mod ports;
#[cfg(test)]
mod properties;
mod queue;
#[cfg(test)]
mod tests;

use machine::{Effect, Event, Exit, Machine, Settings};
use ports::{census, cleanup_dead, remove_stale_nodes, Ports};

use crate::config::ScenarioArgs;
use crate::journal::{Entry, JournalWriter};
use crate::loop_times::{LoopTimes, Phase};
use crate::pace::Pace;
use anyhow::{bail, Context, Result};
use sim_core::Metrics;
use sim_protocol::iceoryx2::port::update_connections::UpdateConnections;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::{AgentState, ControlResponse, Instance, Limits, SnapshotHeader, Summary};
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
    /// Write a Chrome/Perfetto trace of the hot loop's spans (apply, integrate, hash, publish, journal).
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
    /// How the loop waits for commands and requests: block (no CPU while idle), spin (a core
    /// busy, commands seen within a µs: for microsecond lockstep on a machine with a core to
    /// spare) or `hybrid[:US]` (spin that long, then block).
    #[arg(long, default_value = "block", value_parser = sim_protocol::WaitStrategy::parse)]
    wait: sim_protocol::WaitStrategy,
    /// The most snapshot subscribers (monitors, controllers, recorders) at once; each costs
    /// shared memory for two snapshots (`sim-ctl info` shows the total).
    #[arg(long, default_value_t = sim_protocol::DEFAULT_MAX_SUBSCRIBERS, value_name = "N")]
    max_subscribers: usize,
    /// Snapshots a recorder (`sim-monitor --record`) may have queued, so that it reads every
    /// step without being a lockstep participant; costs that many snapshots per subscriber.
    #[arg(long, default_value_t = 1, value_name = "K")]
    snapshot_buffer: usize,
    /// Lockstep, once its last participant is gone (evicted, left or died): wait for one to
    /// join, run on without participants, or pause.
    #[arg(long, default_value = "wait", value_name = "POLICY", value_parser = parse_when_empty)]
    when_empty: sim_protocol::WhenEmpty,
}

fn parse_when_empty(s: &str) -> Result<sim_protocol::WhenEmpty, String> {
    sim_protocol::WhenEmpty::from_name(s).ok_or_else(|| format!("`{s}`: use wait, run or pause"))
}

/// The largest `--snapshot-buffer` (the command and ack queues are of this order too).
const MAX_SNAPSHOT_BUFFER: usize = 4096;
/// Waits shorter than this are slept, not waited on the wake event.
const PRECISE_SLEEP: Duration = Duration::from_millis(2);
/// How often a fast run looks for SIGINT/SIGTERM and dead nodes.
const HOUSEKEEPING: Duration = Duration::from_millis(20);
/// How often the nodes of the prefix are listed to find lockstep participants that died.
const CENSUS: Duration = Duration::from_millis(100);

/// Runs `sim-server serve` until a signal, a shutdown request, or `--until` with
/// `--exit-at-until`.
pub fn run(args: &ServeArgs) -> Result<ExitCode> {
    let _trace = init_tracing(args.trace_chrome.as_deref())?;
    sim_protocol::signals::install(false);
    if !(args.max_u.is_finite() && args.max_u > 0.0) {
        bail!("--max-u must be a number > 0, got {}", args.max_u);
    }
    if args.hash_every == 0 {
        bail!("--hash-every must be ≥ 1");
    }
    if args.max_subscribers == 0 {
        bail!("--max-subscribers must be ≥ 1");
    }
    let external = args.target_control == TargetControl::External;
    let extra: Vec<String> = if external { vec!["target_law=\"external\"".into()] } else { vec![] };
    let (sc, init_bytes) = args.scenario.load_with_init(&extra)?;
    args.pace.check(sc.step_config().dt).context("--pace")?;
    if !(1..=MAX_SNAPSHOT_BUFFER).contains(&args.snapshot_buffer) {
        bail!("--snapshot-buffer must be 1 to {MAX_SNAPSHOT_BUFFER}, got {}", args.snapshot_buffer);
    }
    let limits = Limits { max_subscribers: args.max_subscribers, snapshot_buffer: args.snapshot_buffer };
    let n = sc.model().n();
    crate::memory::check_shared(limits.snapshot_bytes(n), n, limits.snapshot_samples())?;
    let instance = Instance::new(&args.instance, args.prefix.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let stale = remove_stale_nodes(&instance.config)?;
    if stale > 0 {
        info!("removed the resources of {stale} dead node(s) in this prefix");
    }
    let world = machine::fresh_world(&sc)?;
    let ports = Ports::open(&instance, world.model().n(), limits)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the wait set: {e:?}"))?;
    let _wake_guard = waitset
        .attach_notification(&ports.wake)
        .map_err(|e| anyhow::anyhow!("cannot wait on the wake event: {e:?}"))?;

    let mut journal = match &args.journal {
        Some(path) => Some(JournalWriter::create(path, sc.toml(), args.hash_every)?),
        None => None,
    };
    if let Some(j) = journal.as_mut() {
        let step = world.step_index();
        let start = match init_bytes {
            // The CSV the world was built from is kept beside the journal: the journal replays
            // whatever later happens to the file.
            Some(bytes) => {
                let file = crate::journal::Restored::new(crate::savefile::fnv1a64(&bytes), bytes);
                Entry::InitFile { step, file, hash: world.state_hash() }
            }
            None => Entry::Init { step },
        };
        j.entry(&start)?;
        j.line(format_args!("{}", Entry::Hash { step, hash: world.state_hash() }))?;
    }

    let settings = Settings {
        external,
        max_u: args.max_u,
        paused: args.paused,
        exit_at_until: args.exit_at_until,
        min_participants: args.min_participants,
        hash_every: args.hash_every,
        journal: journal.is_some(),
        when_empty: args.when_empty,
        limits,
    };
    let mut io = Io {
        ports: &ports,
        journal_path: journal.as_ref().map(|j| j.path().to_path_buf()),
        journal,
        journal_failed: false,
        publish_errors: 0,
        effects: Vec::with_capacity(64),
        response: None,
        last_census: Instant::now(),
        census_due: false,
        times: LoopTimes::default(),
    };
    let mut m = Machine::new(sc, world, settings, args.pace, Instant::now());
    io.carry_out(&mut m);
    info!(
        instance = %args.instance,
        scenario = %m.scenario().name(),
        n = m.world().model().n(),
        pace = %args.pace,
        max_subscribers = limits.max_subscribers,
        wait = %args.wait,
        snapshot_mib = limits.snapshot_bytes(m.world().model().n()) as f64 / (1 << 20) as f64,
        "serving"
    );
    serve_loop(&mut io, &mut m, &waitset, args.wait);
    Ok(io.exit(&m))
}

/// The loop: each turn looks for a termination signal, hands the machine what arrived, then a
/// tick, carries out what it asks, waits as long as it allows (the `--wait` strategy), and
/// does the housekeeping when it is due. Until the machine stops.
fn serve_loop(io: &mut Io<'_>, m: &mut Machine, waitset: &WaitSet<ipc::Service>, strategy: sim_protocol::WaitStrategy) {
    let mut housekeeping = Instant::now();
    // Since when the loop has had nothing to do (for the spin of `--wait hybrid`).
    let mut idle_since: Option<Instant> = None;
    let mut spin_turns = 0u32;
    while m.exit().is_none() {
        // Only SIGINT and SIGTERM end the server; any other signal merely interrupted a wait.
        if let Some(signal) = sim_protocol::signals::termination() {
            m.handle(Event::Signal(signal), Instant::now());
            break;
        }
        io.take_events(m);
        match io.tick(m) {
            None => idle_since = None,
            Some(timeout) => {
                let idle = *idle_since.get_or_insert_with(Instant::now);
                if strategy.spins_after(idle.elapsed()) {
                    // Poll again at once: the next command is seen within a µs, not a wake-up.
                    sim_protocol::wait::spin_turn(&mut spin_turns);
                } else {
                    io.wait(m, waitset, timeout);
                }
            }
        }
        if housekeeping.elapsed() >= HOUSEKEEPING {
            housekeeping = Instant::now();
            io.housekeeping(m);
        }
    }
}

/// The IO half of the server: the ports, the journal, the files and the clock.
struct Io<'a> {
    ports: &'a Ports,
    journal: Option<JournalWriter>,
    /// The journal's canonical path, if one is written (a save there is refused), kept after a
    /// write error ended the journal.
    journal_path: Option<PathBuf>,
    /// A write of the journal failed and the machine is yet to be told.
    journal_failed: bool,
    publish_errors: u64,
    /// The machine's effects are swapped into this buffer (no allocation per step).
    effects: Vec<Effect>,
    /// The response to the request being handled, once the machine gave it.
    response: Option<ControlResponse>,
    /// When the nodes of the prefix were last listed.
    last_census: Instant,
    /// List them at the next housekeeping, whenever it was last done.
    census_due: bool,
    times: LoopTimes,
}

impl Io<'_> {
    /// Feeds the machine what arrived, carrying out its effects after each event (so a snapshot
    /// it asks for shows the state of that moment). Commands are taken in before each request:
    /// a command sent before a request (a `reset`, say) is in the queue when the request is
    /// received, so it is handled first, as it was sent (PROTOCOL.md, section 8).
    fn take_events(&mut self, m: &mut Machine) {
        loop {
            self.take_commands(m);
            let active = match self.ports.control.receive() {
                Ok(Some(active)) => active,
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive control requests: {e:?}");
                    break;
                }
            };
            m.handle(Event::Request(active.payload()), Instant::now());
            self.carry_out(m);
            let resp = self.response.take().expect("the machine answers every request");
            if let Err(e) = active.send_copy(resp) {
                warn!("cannot answer a control request (client gone?): {e:?}");
            }
            if resp.client_id != 0 {
                // A client registered or joined: list the nodes now, so that its node is seen
                // alive before it can die unseen.
                self.census_due = true;
                self.housekeeping(m);
            }
        }
    }

    fn take_commands(&mut self, m: &mut Machine) {
        loop {
            let cmd = match self.ports.commands.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive commands: {e:?}");
                    break;
                }
            };
            m.handle(Event::Command(&cmd), Instant::now());
            self.carry_out(m);
        }
    }

    /// The machine's tick, timed when it stepped; how long it may wait, when it did not.
    fn tick(&mut self, m: &mut Machine) -> Option<Duration> {
        let stopping = m.exit().is_some();
        let start = Instant::now();
        m.handle(Event::Tick, start);
        let took = start.elapsed();
        let wait = self.carry_out(m);
        if wait.is_none() && !stopping {
            self.times.record(Phase::Step, took);
        }
        wait
    }

    /// Waits up to `timeout` for a request or a command (the wake event), or sleeps a deadline
    /// that the wait set's millisecond timeout cannot meet.
    fn wait(&mut self, m: &mut Machine, waitset: &WaitSet<ipc::Service>, timeout: Duration) {
        if timeout < PRECISE_SLEEP {
            std::thread::sleep(timeout);
            return;
        }
        // A subscriber that connected while nothing was sent gets the history now, and what
        // the journal holds is on disk before an idle stretch.
        self.ports.snapshots.update_connections().ok();
        self.flush_journal(m);
        let timeout = if m.pace_is_lockstep() { timeout } else { timeout - PRECISE_SLEEP / 2 };
        // What is pending already first, and the wait only once a look took nothing: a listener's
        // socket is written by the first notification after it was emptied only, so one that
        // came while it was being emptied can leave it marked notified with nothing to read,
        // and the wait set would sleep through every later one until its timeout. A look that
        // takes nothing clears that mark (the notifier sets its flag before it writes).
        if self.ports.wake.try_wait(|_| {}).is_ok_and(|n| n > 0) {
            return;
        }
        let result = waitset.wait_and_process_once_with_timeout(
            |_| {
                // Consume the notifications, or the wait set fires again at once.
                let _ = self.ports.wake.try_wait(|_| {});
                CallbackProgression::Continue
            },
            timeout,
        );
        // An interrupted wait (SIGCONT after Ctrl-Z, SIGUSR1, …) is simply over; the loop looks
        // for a termination request first thing.
        if let Err(e) = result {
            warn!("wait failed: {e:?}");
        }
    }

    /// What the loop does now and then, whatever it is doing: the wake event's notifications
    /// consumed (a spinning loop never waits on them), history for new subscribers, the journal
    /// flushed, the prefix's nodes listed (lockstep participants among the dead are removed:
    /// the machine decides) and the dead ones' resources cleaned up.
    fn housekeeping(&mut self, m: &mut Machine) {
        let _ = self.ports.wake.try_wait(|_| {});
        self.ports.snapshots.update_connections().ok();
        self.flush_journal(m);
        if self.census_due || self.last_census.elapsed() >= CENSUS {
            self.census_due = false;
            self.last_census = Instant::now();
            match census(self.ports) {
                Ok(nodes) => {
                    m.handle(Event::Nodes(&nodes), Instant::now());
                    self.carry_out(m);
                }
                Err(e) => warn!("{e:#}"),
            }
        }
        cleanup_dead(self.ports);
    }

    fn flush_journal(&mut self, m: &mut Machine) {
        if let Some(Err(e)) = self.journal.as_mut().map(|j| j.flush()) {
            self.journal_failed(&e);
        }
        self.tell_journal_stopped(m);
    }

    /// A full disk must not stop the simulation: the failure is reported once and recording
    /// stops; the machine is told next (its status says so from then on).
    fn journal_failed(&mut self, e: &anyhow::Error) {
        warn!("{e:#}; the journal stops here (replay reaches only this far)");
        self.journal = None;
        self.journal_failed = true;
    }

    fn tell_journal_stopped(&mut self, m: &mut Machine) {
        if std::mem::take(&mut self.journal_failed) {
            m.handle(Event::JournalStopped, Instant::now());
        }
    }

    /// Carries out the machine's effects, in order, until it has none left (a file done is an
    /// event that brings more); returns the wait a tick asked for.
    fn carry_out(&mut self, m: &mut Machine) -> Option<Duration> {
        let mut wait = None;
        let mut effects = std::mem::take(&mut self.effects);
        loop {
            m.swap_effects(&mut effects);
            if effects.is_empty() {
                break;
            }
            for effect in effects.drain(..) {
                match effect {
                    Effect::Respond(resp) => self.response = Some(*resp),
                    Effect::Ack(ack) => {
                        if let Err(e) = self.ports.acks.send_copy(ack) {
                            warn!("cannot send an ack: {e:?}");
                        }
                    }
                    Effect::Publish { hash } => {
                        let t = Instant::now();
                        {
                            let _s = debug_span!("publish").entered();
                            self.publish(m, hash);
                        }
                        self.times.record(Phase::Publish, t.elapsed());
                    }
                    Effect::Journal(entry) => {
                        let t = Instant::now();
                        {
                            let _s = debug_span!("journal").entered();
                            self.journal_with(|j| j.entry(&entry));
                        }
                        self.times.record(Phase::Journal, t.elapsed());
                    }
                    Effect::Note { step, text } => self.note(step, &text),
                    Effect::WriteSave { .. } | Effect::ReadSave { .. } => {
                        let done = files::carry_out(&effect, self.journal_path.as_deref());
                        m.handle(Event::File(done.expect("a file effect")), Instant::now());
                    }
                    Effect::Wait(timeout) => wait = Some(timeout),
                }
            }
            self.tell_journal_stopped(m);
        }
        self.effects = effects;
        wait
    }

    /// Logs and journals a note, and flushes the journal: notes are rare (a request, a
    /// participant come or gone), and whoever reads the journal during the run (`tail -f`, a
    /// test that saw the status change) finds the event there once the server has acted on it.
    fn note(&mut self, step: u64, text: &str) {
        info!(step, "{text}");
        self.journal_line(format_args!("note {step} {text}"));
        self.journal_with(|j| j.flush());
    }

    fn journal_line(&mut self, line: std::fmt::Arguments<'_>) {
        self.journal_with(|j| j.line(line));
    }

    fn journal_with(&mut self, write: impl FnOnce(&mut JournalWriter) -> Result<()>) {
        if let Some(j) = self.journal.as_mut() {
            if let Err(e) = write(j) {
                self.journal_failed(&e);
            }
        }
    }

    fn publish(&mut self, m: &Machine, hash: u64) {
        let header = m.snapshot_header(hash);
        let world = m.world();
        let n = world.state().n();
        // SAFETY: `export_agents` writes every one of the n slots (it asserts the length).
        let result = unsafe {
            sim_protocol::publish_snapshot(&self.ports.snapshots, &self.ports.snapshot_event, header, n, |slots| {
                world.export_agents(slots, |_, q, p| MaybeUninit::new(AgentState { q: (*q).into(), p: (*p).into() }))
            })
        };
        if let Err(e) = result {
            self.publish_error(header.step, &e);
        }
        let thin_every = m.thin_every();
        if thin_every > 0 && header.step.is_multiple_of(thin_every) {
            let result = self.ports.thin(n).map_err(|e| format!("{e:#}")).and_then(|thin| {
                // SAFETY: as above, `export_agents` writes every slot.
                unsafe {
                    sim_protocol::publish_snapshot(thin, &self.ports.snapshot_event, header, n, |slots| {
                        world.export_agents(slots, |_, q, p| {
                            MaybeUninit::new(AgentState { q: (*q).into(), p: (*p).into() })
                        })
                    })
                }
            });
            if let Err(e) = result {
                self.publish_error(header.step, &e);
            }
        }
        // The metrics cost a pass over the agents: only while someone reads them (a gateway's
        // link, on the server's host, as soon as it bridges the service).
        if self.ports.summary_service.dynamic_config().number_of_subscribers() > 0 {
            let metrics = Metrics::of(world.model().spec(), world.state());
            let summary = Summary {
                header: SnapshotHeader { publish_ns: sim_protocol::monotonic_ns(), ..header },
                d: metrics.d,
                d_p: metrics.d_p,
                energy: metrics.energy,
                norm_drift: metrics.norm_drift.max(metrics.target_norm_drift),
                tangent_drift: metrics.tangent_drift.max(metrics.target_tangent_drift),
            };
            match self.ports.summary.send_copy(summary) {
                // Readers of the summary wait on the snapshot event too: wake them again, now
                // that the summary is there (the first notification came with the snapshot).
                Ok(_) => {
                    let _ = self.ports.snapshot_event.notify();
                }
                Err(e) => self.publish_error(header.step, &format!("summary: {e:?}")),
            }
        }
    }

    fn publish_error(&mut self, step: u64, e: &str) {
        self.publish_errors += 1;
        if self.publish_errors.is_power_of_two() {
            warn!("cannot publish snapshot {step}: {e} ({} failures so far)", self.publish_errors);
        }
    }

    /// The exit: noted and journaled (its end line), the summary on stdout, the exit code.
    fn exit(&mut self, m: &Machine) -> ExitCode {
        let exit = m.exit().cloned().expect("the loop ends only when the machine stops");
        let reason = match &exit {
            Exit::Signal(s) => format!("signal {}", sim_protocol::signals::name(*s)),
            Exit::Requested => "shutdown request".to_string(),
            Exit::Until => "--until reached".to_string(),
            Exit::Aborted(why) => format!("abort: {why}"),
        };
        let world = m.world();
        self.note(world.step_index(), &format!("exit: {reason}"));
        if let Some(j) = self.journal.take() {
            if let Err(e) = j.finish(world.step_index(), world.state_hash(), &reason) {
                warn!("{e:#}; the journal has no end line");
            }
        }
        let metrics = Metrics::of(world.model().spec(), world.state());
        // The summary is for whoever reads stdout; a reader that went away is no reason to fail
        // the exit (the journal and the ports are already closed properly).
        let summary = sim_protocol::outln!(
            "stopped ({reason}) at step {} (t = {}), d = {:.6e}, d_p = {:.6e}, hash {:016x}, realtime overruns {}",
            world.step_index(),
            world.time(),
            metrics.d,
            metrics.d_p,
            world.state_hash(),
            m.overruns()
        )
        .and_then(|()| sim_protocol::out!("{}", self.times.summary()));
        if let Err(e) = summary {
            if !sim_protocol::stdout::closed_by_reader(&e) {
                warn!("{e}");
            }
        }
        // The ports (and with them every iceoryx2 file of this node) go when `run` returns.
        match exit {
            Exit::Aborted(_) => ExitCode::from(3),
            _ => ExitCode::SUCCESS,
        }
    }
}

/// Installs the tracing subscriber: `RUST_LOG` filters the log on stderr; a Chrome trace, if
/// asked for, records the hot loop's spans (debug level) whatever `RUST_LOG` says.
fn init_tracing(chrome: Option<&Path>) -> Result<Option<tracing_chrome::FlushGuard>> {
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
            // The builder's own `file` panics on a path it cannot create: create it here.
            let file = crate::output::create_file("--trace-chrome", path)?;
            let (layer, guard) = tracing_chrome::ChromeLayerBuilder::new().writer(file).include_args(true).build();
            (Some(layer.with_filter(LevelFilter::DEBUG)), Some(guard))
        }
        None => (None, None),
    };
    let _ = tracing_subscriber::registry().with(fmt).with(chrome_layer).try_init();
    // iceoryx2 filters before forwarding to tracing; warnings and errors are worth seeing.
    set_log_level_from_env_or(LogLevel::Warn);
    Ok(guard)
}
