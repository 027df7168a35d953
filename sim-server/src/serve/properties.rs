//! The server's machine driven by random sequences of requests, commands, node censuses and
//! times (proptest), with its invariants checked after every event: no panic, the status and
//! the snapshot flags agree with the run state, every command gets exactly one outcome
//! (applied, superseded, refused or lost), a `lost` notice never names a seq that arrived, and
//! the run's journal replays identical (restores included, from the states the journal keeps).
//! Everything a client can send is in the mix; saves go to two files in a folder of the test.

use super::machine::{Effect, Event, Machine, NodeCensus, Run, Settings};
use crate::journal::{Entry, Journal, JournalWriter};
use crate::pace::Pace;
use crate::replay::{replay_journal, Verdict};
use proptest::prelude::*;
use sim_protocol::{
    AckStatus, ControlKind, ControlRequest, ControlResponse, Limits, RunState, TargetCommand, WhenEmpty, FLAG_FINISHED,
    FLAG_PAUSED,
};
use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// Client ids the sequences use (0 asks for an assigned id); each has its own node id.
const CLIENTS: [u64; 3] = [1, 2, 3];

#[derive(Debug, Clone)]
enum Op {
    Request {
        kind: u32,
        client: u64,
        arg: u64,
        policy: u32,
        text: &'static str,
        with_node: bool,
    },
    Command {
        client: u64,
        seq_step: i64,
        ahead: i64,
        kind: u32,
        u: [f64; 3],
    },
    /// The nodes alive now (client i's node when bit i is set), and listed dead (bit i + 3).
    Census(u8),
    /// Time passes; the machine steps while it says so (at most 5 times).
    Wait(u64),
}

fn op() -> impl Strategy<Value = Op> {
    let kind = prop_oneof![
        3 => Just(ControlKind::Status as u32),
        2 => Just(ControlKind::Pause as u32),
        2 => Just(ControlKind::Resume as u32),
        3 => Just(ControlKind::Step as u32),
        2 => Just(ControlKind::RunUntil as u32),
        1 => Just(ControlKind::Reset as u32),
        2 => Just(ControlKind::SaveState as u32),
        2 => Just(ControlKind::RestoreState as u32),
        2 => Just(ControlKind::SetPace as u32),
        1 => Just(ControlKind::Shutdown as u32),
        3 => Just(ControlKind::Register as u32),
        4 => Just(ControlKind::Join as u32),
        2 => Just(ControlKind::Leave as u32),
        1 => Just(ControlKind::ThinEvery as u32),
        1 => (16u32..u32::MAX).boxed(),
        1 => Just(0u32),
    ];
    let client = prop_oneof![Just(0u64), Just(1), Just(2), Just(3), Just(99)];
    let arg = prop_oneof![0u64..40, Just(u64::MAX), Just(1u64 << 40)];
    let text =
        prop_oneof![Just("fast"), Just("lockstep"), Just("realtime:50"), Just("realtime:0"), Just("slow"), Just(""),];
    let request =
        (kind, client, arg, 0u32..6, text, any::<bool>()).prop_map(|(kind, client, arg, policy, text, with_node)| {
            Op::Request { kind, client, arg, policy, text, with_node }
        });
    let u = prop_oneof![
        4 => (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0).prop_map(|(a, b, c)| [a, b, c]),
        1 => Just([f64::NAN, 0.0, 0.0]),
        1 => Just([1e6, 0.0, 0.0]),
    ];
    let command = (prop_oneof![Just(1u64), Just(2), Just(3), Just(7)], -1i64..4, -2i64..6, 0u32..3, u)
        .prop_map(|(client, seq_step, ahead, kind, u)| Op::Command { client, seq_step, ahead, kind, u });
    prop_oneof![
        4 => request,
        6 => command,
        1 => (0u8..64).prop_map(Op::Census),
        4 => (0u64..400).prop_map(Op::Wait),
    ]
}

fn node_of(client: u64) -> u128 {
    1000 + u128::from(client)
}

/// What the test knows about the commands it sent.
#[derive(Default)]
struct Ledger {
    /// Sends of each (client, seq).
    sent: BTreeMap<(u64, u64), usize>,
    /// Outcomes (acks that answer a command) of each (client, seq).
    outcomes: BTreeMap<(u64, u64), usize>,
    /// Seqs each client sent since its last registration (a sequence starts there).
    since_register: BTreeMap<u64, BTreeSet<u64>>,
    /// The clients the server registered.
    registered: BTreeSet<u64>,
    /// Seqs each client's `lost` notices covered since its last registration.
    lost: BTreeMap<u64, BTreeSet<u64>>,
    /// Seqs all `lost` notices covered.
    lost_total: u64,
    /// Ids the server assigned.
    assigned: BTreeSet<u64>,
    /// The last seq each client used.
    seq: BTreeMap<u64, u64>,
}

struct Driver {
    m: Machine,
    /// The folder of the save files (and of the journal written at the end).
    dir: std::path::PathBuf,
    t0: Instant,
    now_ms: u64,
    journal: Vec<Entry>,
    ledger: Ledger,
}

impl Driver {
    fn new(pace: Pace, when_empty: WhenEmpty) -> Self {
        let text = sim_core::scenario::builtin("paper-complete-exact").expect("built in");
        let overrides = ["until=0.3".to_string(), "target_law=\"external\"".to_string()];
        let sc = sim_core::Scenario::parse(text, &overrides, None).expect("valid scenario");
        let world = super::machine::fresh_world(&sc).expect("a world");
        let settings = Settings {
            external: true,
            max_u: 10.0,
            paused: false,
            exit_at_until: false,
            min_participants: 1,
            hash_every: 1,
            journal: true,
            when_empty,
            limits: Limits::default(),
        };
        let t0 = Instant::now();
        let (step, hash) = (world.step_index(), world.state_hash());
        let journal = vec![Entry::Init { step }, Entry::Hash { step, hash }];
        let m = Machine::new(sc, world, settings, pace, t0);
        let dir = std::env::temp_dir().join(format!(
            "sim-server-properties-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let mut d = Driver { m, dir, t0, now_ms: 0, journal, ledger: Ledger::default() };
        d.effects();
        d
    }

    fn now(&self) -> Instant {
        self.t0 + Duration::from_millis(self.now_ms)
    }

    /// Takes the machine's effects into the journal and the ledger, checking each ack, and
    /// carries out the file effects as the IO side does (what became of the file goes back as an
    /// event) until there are none; returns the response to a request, if one was handled.
    fn effects(&mut self) -> Option<ControlResponse> {
        let mut response = None;
        let mut effects = Vec::new();
        loop {
            self.m.swap_effects(&mut effects);
            if effects.is_empty() {
                return response;
            }
            for e in effects.drain(..) {
                if let Some(done) = super::files::carry_out(&e, None) {
                    self.m.handle(Event::File(done), self.now());
                    continue;
                }
                self.effect(e, &mut response);
            }
        }
    }

    fn effect(&mut self, e: Effect, response: &mut Option<ControlResponse>) {
        match e {
            Effect::Respond(r) => {
                assert!(response.is_none(), "two responses to one request");
                *response = Some(*r);
            }
            Effect::Journal(entry) => self.journal.push(entry),
            Effect::Ack(ack) => match AckStatus::try_from(ack.status).expect("a valid status") {
                AckStatus::Evicted => {}
                AckStatus::Lost => {
                    let sent = self.ledger.since_register.get(&ack.client_id);
                    let arrived = sent.map(|s| s.range(ack.seq..=ack.apply_at_step).next().copied());
                    assert_eq!(arrived.flatten(), None, "a lost notice names a seq that arrived: {ack:?}");
                    assert!(1 <= ack.seq && ack.seq <= ack.apply_at_step, "an empty lost range: {ack:?}");
                    self.ledger.lost.entry(ack.client_id).or_default().extend(ack.seq..=ack.apply_at_step);
                    self.ledger.lost_total += ack.apply_at_step - ack.seq + 1;
                }
                _ => {
                    let key = (ack.client_id, ack.seq);
                    let n = self.ledger.outcomes.entry(key).or_default();
                    *n += 1;
                    let sent = self.ledger.sent.get(&key).copied().unwrap_or(0);
                    assert!(*n <= sent, "{key:?}: {n} outcomes for {sent} sends ({ack:?})");
                }
            },
            Effect::Publish { .. } | Effect::Note { .. } | Effect::Wait(_) => {}
            Effect::WriteSave { .. } | Effect::ReadSave { .. } => unreachable!("carried out"),
        }
    }

    /// Handles a request and returns its response, its file effects carried out.
    fn request(&mut self, req: &ControlRequest) -> ControlResponse {
        self.m.handle(Event::Request(req), self.now());
        self.effects().expect("a request is answered")
    }

    fn apply(&mut self, op: &Op) {
        match *op {
            Op::Request { kind, client, arg, policy, text, with_node } => {
                let mut req = ControlRequest { kind, client_id: client, arg, policy, ..Default::default() };
                // Files only in the test's folder: a save or restore names one of two files there
                // (whatever text was drawn), and nothing else is a path.
                let file = kind == ControlKind::SaveState as u32 || kind == ControlKind::RestoreState as u32;
                let text = match (file, text) {
                    (true, "") => String::new(),
                    (true, t) => {
                        self.dir.join(if t.len() % 2 == 0 { "a.save" } else { "b.save" }).display().to_string()
                    }
                    (false, t) => t.to_string(),
                };
                req.text = sim_protocol::encode_text(&text).expect("short");
                if with_node && client != 0 {
                    req = req.with_node(node_of(client));
                }
                let r = self.request(&req);
                assert_eq!(r.ok == 1, r.code == 0, "ok and code agree: {}", r.message());
                let registers = kind == ControlKind::Register as u32 || kind == ControlKind::Join as u32;
                if r.ok == 1 && registers {
                    if client == 0 {
                        let fresh = self.ledger.assigned.insert(r.client_id);
                        assert!(fresh && r.client_id >= super::machine::FIRST_ASSIGNED_ID, "assigned {}", r.client_id);
                    }
                    let new = self.ledger.registered.insert(r.client_id);
                    if kind == ControlKind::Register as u32 || new {
                        self.ledger.since_register.remove(&r.client_id);
                        self.ledger.lost.remove(&r.client_id);
                    }
                }
            }
            Op::Command { client, seq_step, ahead, kind, u } => {
                let last = self.ledger.seq.get(&client).copied().unwrap_or(0);
                let seq = last.saturating_add_signed(seq_step);
                self.ledger.seq.insert(client, seq.max(last));
                let k = self.m.world().step_index();
                let cmd = TargetCommand {
                    client_id: client,
                    seq,
                    apply_at_step: k.saturating_add_signed(ahead),
                    u,
                    kind,
                    ..Default::default()
                };
                *self.ledger.sent.entry((client, seq)).or_default() += 1;
                if self.ledger.registered.contains(&client) {
                    self.ledger.since_register.entry(client).or_default().insert(seq);
                }
                self.m.handle(Event::Command(&cmd), self.now());
                assert!(self.effects().is_none(), "a command gets no response");
            }
            Op::Census(bits) => {
                let alive = CLIENTS.iter().enumerate().filter(|(i, _)| bits & (1 << i) != 0).map(|(_, c)| node_of(*c));
                let dead = CLIENTS.iter().enumerate().filter(|(i, _)| bits & (8 << i) != 0).map(|(_, c)| node_of(*c));
                let census = NodeCensus { alive: alive.collect(), dead: dead.collect(), ..NodeCensus::default() };
                self.m.handle(Event::Nodes(&census), self.now());
            }
            Op::Wait(ms) => {
                self.now_ms += ms;
                for _ in 0..5 {
                    let before = self.m.world().step_index();
                    self.m.handle(Event::Tick, self.now());
                    self.effects();
                    if self.m.world().step_index() == before {
                        break;
                    }
                }
            }
        }
        self.effects();
        self.check_status();
    }

    fn check_status(&mut self) {
        let r = self.request(&ControlRequest::new(ControlKind::Status));
        let st = r.status;
        let expected = match self.m.run() {
            Run::Running => RunState::Running,
            Run::RunningTo(_) => RunState::RunningTo,
            Run::Paused => RunState::Paused,
            Run::Finished => RunState::Finished,
            Run::Stopping(_) => RunState::Stopping,
        };
        assert_eq!(st.run_state, expected as u32, "the status tells the run state");
        assert_eq!(st.flags & FLAG_PAUSED != 0, expected == RunState::Paused, "the paused flag");
        assert_eq!(st.flags & FLAG_FINISHED != 0, expected == RunState::Finished, "the finished flag");
        assert_eq!(st.step, self.m.world().step_index());
        assert_eq!(st.lost, self.ledger.lost_total, "the status counts every seq the notices covered");
        // Every seq from 1 to the highest a registered client sent reached the server or is
        // covered by a lost notice: none disappears unknown.
        for (client, sent) in &self.ledger.since_register {
            let lost = self.ledger.lost.get(client);
            for seq in 1..=sent.last().copied().unwrap_or(0) {
                let covered = sent.contains(&seq) || lost.is_some_and(|l| l.contains(&seq));
                assert!(covered, "client {client}: seq {seq} neither arrived nor was reported lost");
            }
        }
        if let Run::RunningTo(target) = self.m.run() {
            assert_eq!(st.stop_at, *target);
        }
    }

    /// Ends the sequence: a reset supersedes what still waits, so every command sent has had
    /// its one outcome; then the journal replays identical.
    fn finish(mut self) {
        let reset = ControlRequest::new(ControlKind::Reset);
        let r = self.request(&reset);
        if r.ok == 1 {
            for (key, sent) in &self.ledger.sent {
                let got = self.ledger.outcomes.get(key).copied().unwrap_or(0);
                assert_eq!(got, *sent, "{key:?}: sent {sent} times, {got} outcomes");
            }
        } else {
            assert!(self.m.exit().is_some(), "only a stopping server refuses a reset: {}", r.message());
        }
        let path = self.dir.join("journal");
        {
            let mut w = JournalWriter::create(&path, self.m.scenario().toml(), 1).expect("a journal");
            for entry in &self.journal {
                w.entry(entry).expect("written");
            }
            w.flush().expect("flushed");
        }
        let text = std::fs::read_to_string(&path).expect("read back");
        let journal = Journal::parse(&text).expect("the journal parses");
        // The save files may change or go afterwards: the journal replays from what it kept.
        let _ = std::fs::remove_file(self.dir.join("a.save"));
        let _ = std::fs::remove_file(self.dir.join("b.save"));
        let verdict = replay_journal(&journal, &crate::journal::states_dir(&path), None);
        let _ = std::fs::remove_dir_all(&self.dir);
        match verdict.expect("the journal replays") {
            Verdict::Identical { final_step, .. } => assert_eq!(final_step, self.m.world().step_index()),
            other => panic!("the journal does not replay identical: {other:?}"),
        }
    }
}

fn pace() -> impl Strategy<Value = Pace> {
    prop_oneof![Just(Pace::Fast), Just(Pace::Lockstep), Just(Pace::Realtime(20.0))]
}

fn when_empty() -> impl Strategy<Value = WhenEmpty> {
    prop_oneof![Just(WhenEmpty::Wait), Just(WhenEmpty::Run), Just(WhenEmpty::Pause)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_sessions_keep_every_invariant(
        pace in pace(),
        when_empty in when_empty(),
        ops in proptest::collection::vec(op(), 1..60),
    ) {
        let mut d = Driver::new(pace, when_empty);
        for op in &ops {
            d.apply(op);
        }
        d.finish();
    }
}
