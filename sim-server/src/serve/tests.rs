//! The server's rules, one test each, on the state machine with scripted times: no ports, no
//! processes, no sleeps.

use super::machine::{
    Effect, Event, Exit, FileDone, FileFault, Machine, NodeCensus, Run, Settings, FIRST_ASSIGNED_ID, REPUBLISH_EVERY,
};
use super::queue::MAX_PENDING;
use crate::journal::Entry;
use crate::pace::Pace;
use sim_protocol::{
    AckStatus, CommandAck, CommandKind, ControlKind, ControlRequest, ControlResponse, JournalState, Limits,
    RefusalCode, RunState, TargetCommand, TimeoutPolicy, WhenEmpty, FLAG_FINISHED, FLAG_PAUSED,
};
use std::time::{Duration, Instant};

/// A served `paper-complete-exact` (N = 6, dt = 0.01) until step `until`.
struct Sut {
    m: Machine,
    t0: Instant,
    effects: Vec<Effect>,
}

/// What a tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Ticked {
    /// It took a step.
    Stepped,
    /// Nothing is due for at most this long.
    Wait(Duration),
    /// Nothing: the run stops.
    Stopped,
}

fn settings(external: bool) -> Settings {
    Settings {
        external,
        max_u: 10.0,
        paused: false,
        exit_at_until: false,
        min_participants: 1,
        hash_every: 1,
        journal: false,
        when_empty: WhenEmpty::Wait,
        limits: Limits::default(),
    }
}

fn sut(external: bool, pace: Pace, until: u64) -> Sut {
    sut_with(settings(external), pace, until)
}

fn scenario(external: bool, until: u64) -> sim_core::Scenario {
    let text = sim_core::scenario::builtin("paper-complete-exact").expect("built in");
    let mut overrides = vec![format!("until={}", until as f64 * 0.01)];
    if external {
        overrides.push("target_law=\"external\"".into());
    }
    let sc = sim_core::Scenario::parse(text, &overrides, None).expect("valid scenario");
    assert_eq!(sc.until_step(), until);
    sc
}

fn sut_with(settings: Settings, pace: Pace, until: u64) -> Sut {
    let sc = scenario(settings.external, until);
    let world = super::machine::fresh_world(&sc).expect("a world");
    let t0 = Instant::now();
    let mut s = Sut { m: Machine::new(sc, world, settings, pace, t0), t0, effects: Vec::new() };
    s.drain();
    s
}

impl Sut {
    fn at(&self, ms: u64) -> Instant {
        self.t0 + Duration::from_millis(ms)
    }

    fn drain(&mut self) -> Vec<Effect> {
        let mut out = Vec::new();
        self.m.swap_effects(&mut out);
        self.effects.extend(out.iter().cloned());
        out
    }

    /// Handles `event` at `ms` and returns the effects it queued.
    fn handle(&mut self, event: Event<'_>, ms: u64) -> Vec<Effect> {
        self.m.handle(event, self.at(ms));
        self.drain()
    }

    /// A request at `ms`, answered as the IO side answers it: a save file it asks for is written
    /// or read for real (the journal is not kept here), and the response is the one it gives.
    fn request(&mut self, req: ControlRequest, ms: u64) -> ControlResponse {
        let mut effects = self.handle(Event::Request(&req), ms);
        loop {
            let done = effects.iter().find_map(|e| super::files::carry_out(e, None));
            if let Some(Effect::Respond(r)) = effects.iter().find(|e| matches!(e, Effect::Respond(_))) {
                assert!(done.is_none(), "a response and a file effect at once");
                return **r;
            }
            effects = self.handle(Event::File(done.expect("a request is answered or asks for its file")), ms);
        }
    }

    fn ok(&mut self, req: ControlRequest) -> ControlResponse {
        let r = self.request(req, 0);
        assert_eq!(r.ok, 1, "refused: {}", r.message());
        r
    }

    fn refused(&mut self, req: ControlRequest) -> String {
        let r = self.request(req, 0);
        assert_eq!(r.ok, 0, "carried out: {}", r.message());
        r.message()
    }

    fn register(&mut self, id: u64) {
        self.ok(ControlRequest::new(ControlKind::Register).with_client(id));
    }

    fn join(&mut self, id: u64, deadline_ms: u64, policy: TimeoutPolicy) {
        let mut req = ControlRequest::new(ControlKind::Join).with_client(id).with_arg(deadline_ms);
        req.policy = policy as u32;
        self.ok(req);
    }

    fn send(&mut self, client_id: u64, seq: u64, step: u64, kind: CommandKind, u: [f64; 3]) -> Vec<CommandAck> {
        let c = TargetCommand { client_id, seq, apply_at_step: step, u, kind: kind as u32, ..Default::default() };
        let effects = self.handle(Event::Command(&c), 0);
        assert!(!effects.iter().any(|e| matches!(e, Effect::Respond(_) | Effect::Wait(_))), "{effects:?}");
        acks(&effects)
    }

    /// The loop's turn at `ms`, and the effects it queued.
    fn tick_effects(&mut self, ms: u64) -> (Ticked, Vec<Effect>) {
        let before = self.m.world().step_index();
        let effects = self.handle(Event::Tick, ms);
        let wait = effects.iter().find_map(|e| if let Effect::Wait(w) = e { Some(*w) } else { None });
        let ticked = match wait {
            Some(w) => Ticked::Wait(w),
            None if self.m.world().step_index() > before => Ticked::Stepped,
            None => Ticked::Stopped,
        };
        (ticked, effects)
    }

    fn tick(&mut self, ms: u64) -> Ticked {
        self.tick_effects(ms).0
    }

    /// Steps once (the machine must say a step is due at `ms`), and returns the acks of the step.
    fn step(&mut self, ms: u64) -> Vec<CommandAck> {
        let (ticked, effects) = self.tick_effects(ms);
        assert_eq!(ticked, Ticked::Stepped, "expected a step at {ms} ms (run {:?})", self.m.run());
        acks(&effects)
    }

    fn run_to_end(&mut self) {
        while self.tick(0) == Ticked::Stepped {}
    }

    fn notes(&mut self) -> Vec<String> {
        self.drain();
        self.effects
            .iter()
            .filter_map(|e| if let Effect::Note { text, .. } = e { Some(text.clone()) } else { None })
            .collect()
    }

    fn last_published_flags(&self) -> u32 {
        let Some(Effect::Publish { hash }) = self.effects.iter().rev().find(|e| matches!(e, Effect::Publish { .. }))
        else {
            panic!("nothing published")
        };
        self.m.snapshot_header(*hash).flags
    }
}

fn acks(effects: &[Effect]) -> Vec<CommandAck> {
    effects.iter().filter_map(|e| if let Effect::Ack(a) = e { Some(*a) } else { None }).collect()
}

fn status(a: &CommandAck) -> AckStatus {
    AckStatus::try_from(a.status).expect("a valid status")
}

const U: [f64; 3] = [0.0, 0.0, 0.5];

#[test]
fn the_highest_client_and_seq_wins_a_step_the_others_are_superseded() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(3);
    s.register(9);
    assert!(s.send(9, 1, 0, CommandKind::Input, [0.0, 0.0, 0.9]).is_empty(), "accepted commands wait");
    assert!(s.send(3, 1, 0, CommandKind::Input, [0.0, 0.0, 0.3]).is_empty());
    let acks = s.step(0);
    let by = |id: u64| status(acks.iter().find(|a| a.client_id == id).expect("acked"));
    assert_eq!((by(9), by(3)), (AckStatus::Applied, AckStatus::Superseded));
    assert!(acks.iter().all(|a| a.step == 0));
    assert_eq!(s.m.world().held_input().z, 0.9);
    assert!(s.effects.contains(&Effect::Journal(Entry::Input { step: 0, client: 9, seq: 1, u: [0.0, 0.0, 0.9] })));
}

#[test]
fn refusals_name_their_reason_in_the_ack() {
    let mut s = sut(true, Pace::Fast, 100);
    let one = |s: &mut Sut, c, seq, step, kind, u| {
        let a = s.send(c, seq, step, kind, u);
        assert_eq!(a.len(), 1, "one ack for a refused command");
        status(&a[0])
    };
    assert_eq!(one(&mut s, 5, 1, 0, CommandKind::Input, U), AckStatus::UnknownClient);
    s.register(5);
    assert_eq!(one(&mut s, 5, 1, 0, CommandKind::Input, [f64::NAN, 0.0, 0.0]), AckStatus::NonFinite);
    assert_eq!(one(&mut s, 5, 1, 0, CommandKind::Input, [11.0, 0.0, 0.0]), AckStatus::AboveBound);
    let bad = TargetCommand { client_id: 5, seq: 1, kind: 7, ..Default::default() };
    assert_eq!(status(&acks(&s.handle(Event::Command(&bad), 0))[0]), AckStatus::BadKind);
    s.step(0);
    assert_eq!(one(&mut s, 5, 1, 0, CommandKind::Input, U), AckStatus::Late);
    let mut builtin = sut(false, Pace::Fast, 100);
    builtin.register(5);
    assert_eq!(one(&mut builtin, 5, 1, 0, CommandKind::Input, U), AckStatus::BuiltinControl);
    assert!(builtin.send(5, 2, 0, CommandKind::Done, U).is_empty(), "done is fine under builtin control");
}

#[test]
fn refused_commands_do_not_use_up_a_seq_and_stale_ones_echo_their_own() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(5);
    s.step(0);
    assert_eq!(status(&s.send(5, 1, 0, CommandKind::Input, U)[0]), AckStatus::Late);
    assert!(s.send(5, 1, 1, CommandKind::Input, U).is_empty(), "seq 1 is still free after a refusal");
    let stale = s.send(5, 1, 2, CommandKind::Input, U);
    assert_eq!((status(&stale[0]), stale[0].seq), (AckStatus::StaleSeq, 1));
    assert_eq!(status(&s.send(5, 0, 2, CommandKind::Input, U)[0]), AckStatus::StaleSeq);
}

#[test]
fn the_queue_of_future_commands_is_bounded() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(5);
    for i in 0..MAX_PENDING as u64 {
        assert!(s.send(5, i + 1, 10 + i, CommandKind::Done, U).is_empty());
    }
    let full = s.send(5, MAX_PENDING as u64 + 1, 5, CommandKind::Done, U);
    assert_eq!(status(&full[0]), AckStatus::QueueFull);
}

#[test]
fn a_reset_supersedes_queued_commands_keeps_the_run_state_and_publishes() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(5);
    s.step(0);
    s.send(5, 1, 50, CommandKind::Input, U);
    let r = s.ok(ControlRequest::new(ControlKind::Reset));
    let superseded = acks(&s.effects);
    assert_eq!((status(&superseded[0]), superseded[0].seq), (AckStatus::Superseded, 1));
    assert_eq!((r.status.step, r.status.epoch), (0, 1));
    assert_eq!(r.status.run_state, RunState::Running as u32, "reset does not pause");
    let mut journaled = s.effects.iter().filter_map(|e| if let Effect::Journal(j) = e { Some(j) } else { None });
    assert!(matches!(journaled.next_back(), Some(Entry::Hash { step: 0, .. })), "the new start's hash journaled last");
    assert_eq!(s.tick(0), Ticked::Stepped);
}

#[test]
fn done_for_step_k_makes_a_participant_ready_through_k() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 1000, TimeoutPolicy::Pause);
    assert!(matches!(s.tick(0), Ticked::Wait(_)), "step 0 waits for the participant");
    s.send(5, 1, 2, CommandKind::Done, U);
    for _ in 0..3 {
        s.step(0);
    }
    assert!(matches!(s.tick(0), Ticked::Wait(_)), "done(2) allows steps 0, 1, 2, not 3");
    let r = s.ok(ControlRequest::new(ControlKind::Status));
    assert_eq!((r.status.step, r.status.participants, r.status.waiting_for), (3, 1, 1));
}

#[test]
fn lockstep_waits_for_min_participants_before_its_first_step() {
    let mut settings = settings(true);
    settings.min_participants = 2;
    let mut s = sut_with(settings, Pace::Lockstep, 100);
    s.join(5, 1000, TimeoutPolicy::Hold);
    s.send(5, 1, 0, CommandKind::Done, U);
    assert!(matches!(s.tick(5000), Ticked::Wait(_)), "one of two: no step, not even after a deadline");
    s.join(6, 1000, TimeoutPolicy::Hold);
    s.send(6, 1, 0, CommandKind::Done, U);
    s.step(5000);
    assert!(s.notes().iter().any(|n| n == "lockstep starts with 2 participants"));
}

#[test]
fn hold_steps_at_the_deadline_with_the_last_input() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 200, TimeoutPolicy::Hold);
    s.send(5, 1, 0, CommandKind::Input, U);
    s.step(0);
    assert_eq!(s.tick(10), Ticked::Wait(super::machine::IDLE_WAIT), "long waits are cut to look around");
    assert_eq!(s.tick(180), Ticked::Wait(Duration::from_millis(30)), "the deadline counts from 10 ms");
    s.step(210);
    assert_eq!(s.m.world().held_input().z, 0.5, "held");
    assert!(s.notes().iter().any(|n| n.contains("missed its 200 ms deadline for step 1: policy hold")));
}

#[test]
fn behind_a_gateway_a_lockstep_wait_sends_its_snapshot_again_for_hosts_that_missed_it() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 10_000, TimeoutPolicy::Hold);
    s.m.handle(Event::Nodes(&NodeCensus { gateway: true, ..Default::default() }), s.t0);
    s.send(5, 1, 0, CommandKind::Input, U);
    s.step(0);
    let published = |s: &mut Sut, ms: u64| {
        let (next, effects) = s.tick_effects(ms);
        assert!(matches!(next, Ticked::Wait(w) if w <= REPUBLISH_EVERY), "{next:?} at {ms} ms");
        let steps: Vec<u64> = effects
            .iter()
            .filter_map(|e| if let Effect::Publish { hash } = e { Some(s.m.snapshot_header(*hash).step) } else { None })
            .collect();
        steps
    };
    assert_eq!(published(&mut s, 0), [] as [u64; 0], "the step published snapshot 1 once");
    assert_eq!(published(&mut s, 249), [] as [u64; 0]);
    assert_eq!(published(&mut s, 250), [1], "again after 250 ms of waiting for step 1's commands");
    assert_eq!(published(&mut s, 499), [] as [u64; 0]);
    assert_eq!(published(&mut s, 500), [1], "and every 250 ms on");
    s.send(5, 2, 1, CommandKind::Input, U);
    s.step(510);
    assert_eq!(published(&mut s, 520), [] as [u64; 0], "a new step starts the count again");
    assert_eq!(published(&mut s, 770), [2]);
    // No gateway here any more: a local recorder's slots are not spent on copies.
    s.m.handle(Event::Nodes(&NodeCensus::default()), s.t0);
    assert_eq!(published(&mut s, 1020), [] as [u64; 0]);
    assert_eq!(published(&mut s, 5000), [] as [u64; 0]);
}

#[test]
fn pause_policy_pauses_and_the_snapshot_says_so() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 100, TimeoutPolicy::Pause);
    assert!(matches!(s.tick(0), Ticked::Wait(_)));
    assert_eq!(s.tick(100), Ticked::Wait(super::machine::IDLE_WAIT));
    assert_eq!(*s.m.run(), Run::Paused);
    let r = s.ok(ControlRequest::new(ControlKind::Status));
    assert_eq!((r.status.flags & FLAG_PAUSED, r.status.run_state), (FLAG_PAUSED, RunState::Paused as u32));
}

#[test]
fn evict_removes_the_participant_and_with_none_left_the_server_holds() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 100, TimeoutPolicy::Evict);
    s.tick(0);
    let (ticked, effects) = s.tick_effects(100);
    assert!(matches!(ticked, Ticked::Wait(_)));
    let notice = acks(&effects);
    assert_eq!((notice.len(), status(&notice[0]), notice[0].client_id, notice[0].step), (1, AckStatus::Evicted, 5, 0));
    let notes = s.notes();
    assert!(notes.iter().any(|n| n == "evicted lockstep client 5"), "{notes:?}");
    assert!(notes.iter().any(|n| n.contains("no lockstep participant left")), "{notes:?}");
    assert!(matches!(s.tick(10_000), Ticked::Wait(_)), "holds with no participant");
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 0);
    s.join(5, 100, TimeoutPolicy::Evict);
    s.send(5, 1, 0, CommandKind::Done, U);
    s.step(10_000);
}

#[test]
fn abort_policy_stops_the_server_with_the_reason() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 100, TimeoutPolicy::Abort);
    s.tick(0);
    s.tick(100);
    assert_eq!(s.m.exit(), Some(&Exit::Aborted("lockstep client 5 missed its 100 ms deadline for step 0".into())));
    assert!(s.refused(ControlRequest::new(ControlKind::Resume)).contains("shutting down"));
}

#[test]
fn the_snapshot_at_a_run_until_target_already_carries_paused() {
    let mut s = sut(false, Pace::Fast, 100);
    s.ok(ControlRequest::new(ControlKind::Pause));
    assert_eq!(s.tick(0), Ticked::Wait(super::machine::IDLE_WAIT));
    s.ok(ControlRequest::new(ControlKind::RunUntil).with_arg(3));
    s.step(0);
    s.step(0);
    assert_eq!(s.last_published_flags() & FLAG_PAUSED, 0);
    s.step(0);
    assert_eq!(s.last_published_flags() & FLAG_PAUSED, FLAG_PAUSED, "step 3's snapshot says paused");
    assert_eq!(*s.m.run(), Run::Paused);
    let r = s.ok(ControlRequest::new(ControlKind::Step).with_arg(2));
    assert_eq!((r.status.run_state, r.status.stop_at), (RunState::RunningTo as u32, 5));
    s.run_to_end();
    assert_eq!(s.m.world().step_index(), 5);
}

#[test]
fn run_until_goes_past_the_finished_until_step_and_resume_does_not() {
    let mut s = sut(false, Pace::Fast, 4);
    s.run_to_end();
    assert_eq!((s.m.world().step_index(), s.m.run()), (4, &Run::Finished));
    assert_eq!(s.last_published_flags() & FLAG_FINISHED, FLAG_FINISHED, "the until step's snapshot says finished");
    assert!(s.refused(ControlRequest::new(ControlKind::Resume)).contains("use step or run-until"));
    assert!(s.refused(ControlRequest::new(ControlKind::RunUntil).with_arg(4)).contains("not after the current step 4"));
    s.ok(ControlRequest::new(ControlKind::RunUntil).with_arg(7));
    s.run_to_end();
    assert_eq!((s.m.world().step_index(), s.m.run()), (7, &Run::Paused));
    s.ok(ControlRequest::new(ControlKind::Resume));
    s.step(0);
    assert_eq!(s.m.run(), &Run::Finished, "past until, resume finishes after one step");
}

#[test]
fn exit_at_until_stops_the_server() {
    let mut settings = settings(false);
    settings.exit_at_until = true;
    let mut s = sut_with(settings, Pace::Fast, 3);
    s.run_to_end();
    assert_eq!(s.m.exit(), Some(&Exit::Until));
    assert_eq!(s.last_published_flags() & FLAG_FINISHED, FLAG_FINISHED, "the until step's snapshot says finished");
}

#[test]
fn realtime_steps_at_absolute_deadlines_and_counts_overruns() {
    // dt = 0.01 at factor 2: one step every 5 ms from the anchor.
    let mut s = sut(false, Pace::Realtime(2.0), 100);
    assert_eq!(s.tick(1), Ticked::Wait(Duration::from_millis(4)));
    s.step(5);
    assert_eq!(s.tick(6), Ticked::Wait(Duration::from_millis(4)), "due at 10 ms, not 5 ms after the last");
    s.step(30);
    assert_eq!(s.m.overruns(), 1, "more than one period late");
}

#[test]
fn requests_that_say_nothing_valid_are_refused_with_the_fix() {
    let mut s = sut(false, Pace::Fast, 100);
    let mut save = ControlRequest::new(ControlKind::SaveState);
    save.text[..6].copy_from_slice(b"/tmp/\xfe");
    assert!(s.refused(save).starts_with("save-state: `text` is not valid UTF-8 (byte 5"));
    assert!(s
        .refused(ControlRequest { kind: 42, ..Default::default() })
        .starts_with("unknown control request kind 42"));
    assert!(s.refused(ControlRequest::new(ControlKind::SetPace).with_text("slow").unwrap()).contains("lockstep"));
    assert!(s.refused(ControlRequest::new(ControlKind::Leave).with_client(8)).contains("not registered"));
    let r = s.request(ControlRequest::new(ControlKind::Status), 0);
    assert_eq!((r.ok, r.status.step, r.status.run_state), (1, 0, RunState::Running as u32), "state intact");
}

#[test]
fn the_run_information_names_the_model() {
    let mut s = sut(true, Pace::Fast, 100);
    let info = s.ok(ControlRequest::new(ControlKind::Info)).info;
    assert_eq!((info.n, info.dt, info.c_q, info.c_p, info.until_step), (6, 0.01, 5.0, 0.1, 100));
    assert_eq!(info.target_law, sim_protocol::TargetLawKind::External as u32);
    assert_eq!(info.law, sim_protocol::LawKind::Exact as u32);
    assert_eq!(info.scenario(), "paper-complete-exact");
    assert_eq!(info.snapshot_bytes, Limits::default().snapshot_bytes(6));
}

#[test]
fn register_and_join_publish_the_current_step_again() {
    // A client behind a gateway gets the step the server waits on only if it is published again.
    let mut s = sut(true, Pace::Lockstep, 100);
    s.drain();
    let published = |s: &Sut| s.effects.iter().filter(|e| matches!(e, Effect::Publish { .. })).count();
    let before = published(&s);
    s.register(1);
    assert_eq!(published(&s), before + 1, "register publishes again");
    s.join(2, 500, TimeoutPolicy::Hold);
    assert_eq!(published(&s), before + 2, "join publishes again");
}

fn code(r: &ControlResponse) -> RefusalCode {
    RefusalCode::try_from(r.code).expect("a valid refusal code")
}

fn join_with_node(s: &mut Sut, id: u64, node: u128, deadline_ms: u64, policy: TimeoutPolicy, ms: u64) {
    let mut req = ControlRequest::new(ControlKind::Join).with_client(id).with_arg(deadline_ms).with_node(node);
    req.policy = policy as u32;
    let r = s.request(req, ms);
    assert_eq!(r.ok, 1, "refused: {}", r.message());
}

fn census(s: &mut Sut, alive: &[u128]) {
    let nodes = NodeCensus { alive: alive.to_vec(), ..NodeCensus::default() };
    s.handle(Event::Nodes(&nodes), 0);
}

#[test]
fn a_joiner_of_a_long_idle_server_gets_its_whole_deadline() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 100, TimeoutPolicy::Evict);
    s.tick(0);
    s.tick(100); // 5 is evicted; the server waits for step 0 with nobody, for 10 s
    assert!(matches!(s.tick(10_000), Ticked::Wait(_)));
    join_with_node(&mut s, 6, 0, 1000, TimeoutPolicy::Evict, 10_000);
    assert!(matches!(s.tick(10_900), Ticked::Wait(_)));
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 1, "not evicted at once");
    s.tick(11_001);
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 0, "evicted after its deadline");
}

#[test]
fn a_participant_whose_process_died_is_removed_under_every_policy() {
    for policy in TimeoutPolicy::ALL {
        let mut s = sut(true, Pace::Lockstep, 100);
        join_with_node(&mut s, 5, 77, 60_000, *policy, 0);
        join_with_node(&mut s, 6, 88, 60_000, *policy, 0);
        census(&mut s, &[]);
        assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 2, "never seen alive: kept");
        census(&mut s, &[77, 88]);
        census(&mut s, &[88]);
        let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
        assert_eq!((st.participants, st.clients), (1, 2), "{policy}: 5 leaves lockstep, stays registered");
        assert!(s.notes().iter().any(|n| n.contains("lockstep client 5 removed: its process is gone")), "{policy}");
        s.send(6, 1, 0, CommandKind::Done, U);
        s.step(0);
    }
}

#[test]
fn a_node_listed_dead_is_gone_even_if_never_seen_alive() {
    let mut s = sut(true, Pace::Lockstep, 100);
    join_with_node(&mut s, 5, 77, 60_000, TimeoutPolicy::Hold, 0);
    let nodes = NodeCensus { dead: vec![77], ..NodeCensus::default() };
    s.m.handle(Event::Nodes(&nodes), s.t0);
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 0);
}

#[test]
fn a_new_process_that_gives_no_node_does_not_inherit_the_old_ones() {
    let mut s = sut(true, Pace::Lockstep, 100);
    join_with_node(&mut s, 5, 77, 60_000, TimeoutPolicy::Hold, 0);
    census(&mut s, &[77]);
    join_with_node(&mut s, 5, 0, 60_000, TimeoutPolicy::Hold, 0); // a restart that sends no node
    let nodes = NodeCensus { dead: vec![77], ..NodeCensus::default() };
    s.m.handle(Event::Nodes(&nodes), s.t0);
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 1, "77's death is not 5's now");
}

#[test]
fn two_deaths_in_one_census_say_once_that_nobody_is_left() {
    let mut s = sut(true, Pace::Lockstep, 100);
    join_with_node(&mut s, 5, 77, 60_000, TimeoutPolicy::Hold, 0);
    join_with_node(&mut s, 6, 88, 60_000, TimeoutPolicy::Hold, 0);
    s.tick(0);
    s.send(5, 1, 0, CommandKind::Done, U);
    s.send(6, 1, 0, CommandKind::Done, U);
    s.step(0);
    let nodes = NodeCensus { dead: vec![77, 88], ..NodeCensus::default() };
    s.m.handle(Event::Nodes(&nodes), s.t0);
    let empty = s.notes().iter().filter(|n| n.contains("no lockstep participant left")).count();
    assert_eq!(empty, 1);
}

#[test]
fn a_node_in_an_unknown_state_is_not_judged() {
    let mut s = sut(true, Pace::Lockstep, 100);
    join_with_node(&mut s, 5, 77, 60_000, TimeoutPolicy::Hold, 0);
    census(&mut s, &[77]);
    let nodes = NodeCensus { unknown: vec![77], ..NodeCensus::default() };
    s.m.handle(Event::Nodes(&nodes), s.t0);
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.participants, 1);
}

#[test]
fn when_empty_decides_what_lockstep_does_without_participants() {
    for (policy, expect) in [(WhenEmpty::Wait, "waits"), (WhenEmpty::Run, "steps"), (WhenEmpty::Pause, "pauses")] {
        let mut settings = settings(true);
        settings.when_empty = policy;
        let mut s = sut_with(settings, Pace::Lockstep, 100);
        s.join(5, 100, TimeoutPolicy::Hold);
        s.send(5, 1, 0, CommandKind::Done, U);
        s.step(0);
        s.ok(ControlRequest::new(ControlKind::Leave).with_client(5));
        assert!(s.notes().iter().any(|n| n.contains(&format!("--when-empty {policy}"))), "{policy}: announced");
        let next = s.tick(1);
        let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
        assert_eq!(st.when_empty, policy as u32, "status shows the policy");
        match policy {
            WhenEmpty::Wait => assert!(matches!(next, Ticked::Wait(_)), "{expect}"),
            WhenEmpty::Run => assert_eq!(next, Ticked::Stepped, "{expect}"),
            WhenEmpty::Pause => assert_eq!(st.run_state, RunState::Paused as u32, "{expect}"),
        }
    }
}

#[test]
fn a_gap_in_a_clients_seqs_is_reported_as_lost() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(5);
    let first = s.send(5, 3, 10, CommandKind::Done, U);
    assert_eq!((status(&first[0]), first[0].seq, first[0].apply_at_step), (AckStatus::Lost, 1, 2), "from 1");
    s.register(5);
    assert!(s.send(5, 1, 10, CommandKind::Done, U).is_empty());
    let acks = s.send(5, 5, 10, CommandKind::Done, U);
    assert_eq!(acks.len(), 1, "only the notice: seq 5 itself waits for its step");
    let a = acks[0];
    assert_eq!((status(&a), a.client_id, a.seq, a.apply_at_step), (AckStatus::Lost, 5, 2, 4));
    assert!(s.send(5, 6, 10, CommandKind::Done, U).is_empty(), "consecutive again: no notice");
    assert_eq!(status(&s.send(5, 7, 0, CommandKind::Input, [f64::NAN; 3])[0]), AckStatus::NonFinite);
    assert!(s.send(5, 8, 10, CommandKind::Done, U).is_empty(), "a refused seq was seen, not lost");
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Status)).status.lost, 5, "2 before the first, 3 later");
    s.register(5);
    assert!(s.send(5, 1, 10, CommandKind::Done, U).is_empty(), "a new registration starts a new sequence");
}

/// A participant's readiness for step 1 (seq 2) lost on the way and sent again as seq 3
/// (PROTOCOL.md §9, "A readiness command lost on the way"): the gap is told `lost`, the copy is
/// accepted, and the step is taken with its input.
#[test]
fn a_readiness_lost_on_the_way_and_sent_again_with_the_next_seq_is_accepted() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 1000, TimeoutPolicy::Evict);
    assert!(s.send(5, 1, 0, CommandKind::Done, U).is_empty());
    s.step(0);
    assert!(matches!(s.tick(250), Ticked::Wait(_)), "seq 2 never came: the server waits");
    let acks = s.send(5, 3, 1, CommandKind::Input, U);
    assert_eq!(acks.len(), 1, "only the notice: the copy waits for its step");
    assert_eq!((status(&acks[0]), acks[0].seq, acks[0].apply_at_step, acks[0].step), (AckStatus::Lost, 2, 2, 1));
    let acks = s.step(260);
    assert_eq!(acks.len(), 1);
    assert_eq!((status(&acks[0]), acks[0].seq, acks[0].step), (AckStatus::Applied, 3, 1));
    assert_eq!(s.m.world().held_input().z, 0.5, "its input drove the step");
    assert!(s.effects.contains(&Effect::Journal(Entry::Input { step: 1, client: 5, seq: 3, u: U })));
    let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
    assert_eq!((st.step, st.lost, st.participants), (2, 1, 1), "nobody evicted");
}

/// The original arrived after all, and the step waits for another participant: the copy queues
/// beside it. Both are acked (a done `applied` twice; an input superseded by its own copy, which
/// wins with the same u), and the state bits are those of the run without copies; the journal
/// differs only in the winner's seq, which replay does not use.
#[test]
fn a_readiness_sent_again_while_its_step_waits_for_another_changes_no_bits() {
    let run = |copies: bool| {
        let mut s = sut(true, Pace::Lockstep, 100);
        s.join(5, 10_000, TimeoutPolicy::Evict);
        s.join(6, 10_000, TimeoutPolicy::Evict);
        let mut seq = 0;
        let mut acks = Vec::new();
        let mut inputs = Vec::new();
        for k in 0..4 {
            let (kind, u) =
                if k % 2 == 0 { (CommandKind::Input, [0.1 * k as f64, 0.0, 0.5]) } else { (CommandKind::Done, U) };
            for _ in 0..if copies { 3 } else { 1 } {
                seq += 1;
                assert!(s.send(5, seq, k, kind, u).is_empty(), "queued");
            }
            assert!(matches!(s.tick(0), Ticked::Wait(_)), "participant 6 is not ready");
            assert!(s.send(6, k + 1, k, CommandKind::Done, U).is_empty());
            acks.extend(s.step(0).into_iter().filter(|a| a.client_id == 5).map(|a| (status(&a), a.seq)));
        }
        for e in &s.effects {
            if let Effect::Journal(Entry::Input { step, u, .. }) = e {
                inputs.push((*step, *u));
            }
        }
        let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
        assert_eq!((st.lost, st.participants), (0, 2));
        (s.m.world().state_hash(), s.m.world().held_input(), inputs, acks)
    };
    let (hash, held, inputs, _) = run(false);
    let (hash_copies, held_copies, inputs_copies, acks) = run(true);
    assert_eq!((hash, held, inputs), (hash_copies, held_copies, inputs_copies), "the same bits and inputs");
    use AckStatus::{Applied, Superseded};
    let input = [(Superseded, 1), (Superseded, 2), (Applied, 3)];
    assert_eq!(acks[..3], input, "the newest copy wins its step");
    assert_eq!(acks[3..6], [(Applied, 4), (Applied, 5), (Applied, 6)], "every done applied");
}

/// Only the snapshot (or the ack) of step 0 was lost: the copy of the readiness is refused
/// `late`, no gap is told, and nothing changes.
#[test]
fn a_readiness_sent_again_after_its_step_was_taken_is_late() {
    let mut s = sut(true, Pace::Lockstep, 100);
    s.join(5, 1000, TimeoutPolicy::Evict);
    assert!(s.send(5, 1, 0, CommandKind::Input, U).is_empty());
    s.step(0);
    let hash = s.m.world().state_hash();
    let acks = s.send(5, 2, 0, CommandKind::Input, U);
    assert_eq!(acks.len(), 1, "no notice: seq 2 is the next one");
    assert_eq!((status(&acks[0]), acks[0].seq, acks[0].step), (AckStatus::Late, 2, 1));
    assert!(matches!(s.tick(300), Ticked::Wait(_)), "no readiness for step 1 came of it");
    assert_eq!(s.m.world().state_hash(), hash);
    let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
    assert_eq!((st.step, st.lost, st.participants), (1, 0, 1));
    assert!(s.send(5, 3, 1, CommandKind::Done, U).is_empty(), "a refused seq uses up none: the next is accepted");
    s.step(310);
}

#[test]
fn a_client_without_an_id_gets_a_new_one() {
    let mut s = sut(true, Pace::Lockstep, 100);
    let taken = s.request(ControlRequest::new(ControlKind::Register).with_client(FIRST_ASSIGNED_ID), 0);
    assert_eq!(code(&taken), RefusalCode::InvalidValue, "ids from 2^32 are the server's: {}", taken.message());
    let a = s.ok(ControlRequest::new(ControlKind::Register)).client_id;
    let b = s.ok(ControlRequest::new(ControlKind::Join).with_arg(500)).client_id;
    assert!(a >= FIRST_ASSIGNED_ID && b >= FIRST_ASSIGNED_ID && a != b, "{a} {b}: never one in use");
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Register).with_client(a)).client_id, a, "its holder may again");
    assert_eq!(s.ok(ControlRequest::new(ControlKind::Register).with_client(7)).client_id, 7, "its own id echoed");
    assert!(s.send(a, 1, 0, CommandKind::Input, U).is_empty(), "the assigned id is registered");
    let st = s.ok(ControlRequest::new(ControlKind::Status)).status;
    assert_eq!((st.clients, st.participants), (3, 1));
}

#[test]
fn every_refusal_has_a_code() {
    let mut s = sut(false, Pace::Fast, 2);
    let ask = |s: &mut Sut, req: ControlRequest| code(&s.request(req, 0));
    assert_eq!(ask(&mut s, ControlRequest::new(ControlKind::Status)), RefusalCode::Accepted);
    assert_eq!(ask(&mut s, ControlRequest { kind: 0, ..Default::default() }), RefusalCode::Malformed);
    assert_eq!(ask(&mut s, ControlRequest::new(ControlKind::Step)), RefusalCode::Malformed);
    let slow = ControlRequest::new(ControlKind::SetPace).with_text("slow").unwrap();
    assert_eq!(ask(&mut s, slow), RefusalCode::InvalidValue);
    assert_eq!(ask(&mut s, ControlRequest::new(ControlKind::RunUntil)), RefusalCode::InvalidValue);
    assert_eq!(ask(&mut s, ControlRequest::new(ControlKind::Leave).with_client(9)), RefusalCode::UnknownClient);
    let dir = std::env::temp_dir().join(format!("sim-server-codes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("missing.save");
    let restore = |p: &std::path::Path| ControlRequest::new(ControlKind::RestoreState).with_text(p.to_str().unwrap());
    assert_eq!(ask(&mut s, restore(&missing).unwrap()), RefusalCode::FileError);
    let junk = dir.join("junk.save");
    std::fs::write(&junk, b"not a save file").unwrap();
    assert_eq!(ask(&mut s, restore(&junk).unwrap()), RefusalCode::BadFile);
    let _ = std::fs::remove_dir_all(&dir);
    s.run_to_end();
    assert_eq!(ask(&mut s, ControlRequest::new(ControlKind::Resume)), RefusalCode::WrongState);
    let r = s.request(ControlRequest::new(ControlKind::Leave).with_client(9), 0);
    assert_eq!(r.ok, 0);
    s.register(9);
    let r = s.ok(ControlRequest::new(ControlKind::Leave).with_client(9));
    assert!(r.message().contains("was not a lockstep participant"), "leaving twice is fine: {}", r.message());
}

#[test]
fn a_restore_at_or_past_a_run_until_target_answers_and_publishes_paused() {
    let mut s = sut(false, Pace::Fast, 100);
    for _ in 0..5 {
        s.step(0);
    }
    let path = std::env::temp_dir().join(format!("sim-server-restore-{}.save", std::process::id()));
    let text = path.to_str().unwrap();
    s.ok(ControlRequest::new(ControlKind::SaveState).with_text(text).unwrap());
    s.ok(ControlRequest::new(ControlKind::Reset));
    s.ok(ControlRequest::new(ControlKind::RunUntil).with_arg(3));
    let r = s.ok(ControlRequest::new(ControlKind::RestoreState).with_text(text).unwrap());
    let _ = std::fs::remove_file(&path);
    assert_eq!((r.status.step, r.status.run_state), (5, RunState::Paused as u32), "the response says paused");
    assert_eq!(s.last_published_flags() & FLAG_PAUSED, FLAG_PAUSED, "so does the restored state's snapshot");
}

#[test]
fn the_status_says_when_the_journal_stopped() {
    let mut settings = settings(false);
    settings.journal = true;
    let mut s = sut_with(settings, Pace::Fast, 100);
    let journal = |s: &mut Sut| s.ok(ControlRequest::new(ControlKind::Status)).status.journal;
    assert_eq!(journal(&mut s), JournalState::Recording as u32);
    s.m.handle(Event::JournalStopped, s.t0);
    assert_eq!(journal(&mut s), JournalState::Stopped as u32);
    assert_eq!(sut(false, Pace::Fast, 100).ok(ControlRequest::new(ControlKind::Status)).status.journal, 0, "off");
}

/// The one response among `effects`.
fn response(effects: &[Effect]) -> ControlResponse {
    let mut answers = effects.iter().filter_map(|e| if let Effect::Respond(r) = e { Some(**r) } else { None });
    let r = answers.next().expect("a response");
    assert!(answers.next().is_none(), "one response only");
    r
}

#[test]
fn a_save_asks_for_its_file_and_answers_with_what_became_of_it() {
    let mut s = sut(false, Pace::Fast, 100);
    s.step(0);
    let save = ControlRequest::new(ControlKind::SaveState).with_text("/saves/one.save").unwrap();
    let asked = s.handle(Event::Request(&save), 0);
    let [Effect::WriteSave { path, bytes }] = asked.as_slice() else { panic!("one file effect: {asked:?}") };
    assert_eq!(path.to_str(), Some("/saves/one.save"));
    let decoded = crate::savefile::decode(bytes, s.m.world()).expect("the state of this moment");
    let body = &bytes[..bytes.len() - 8];
    assert_eq!((decoded.step, decoded.checksum), (1, crate::savefile::fnv1a64(body)), "a whole save file");
    s.step(0);
    let written = s.handle(Event::File(FileDone::Written(Ok(()))), 0);
    let r = response(&written);
    assert_eq!((r.ok, r.message()), (1, "saved step 1 to /saves/one.save".to_string()), "the step asked for");
    for (fault, code) in [
        (FileFault::Forbidden("save-state: that is the journal".into()), RefusalCode::InvalidValue),
        (FileFault::Io("/saves/one.save: disk full".into()), RefusalCode::FileError),
    ] {
        s.handle(Event::Request(&save), 0);
        let r = response(&s.handle(Event::File(FileDone::Written(Err(fault.clone()))), 0));
        assert_eq!((r.ok, self::code(&r)), (0, code), "{fault:?}");
        assert!(r.message().contains(match &fault {
            FileFault::Forbidden(why) | FileFault::Io(why) => why.as_str(),
        }));
    }
    assert_eq!(s.m.world().step_index(), 2, "nothing else changed");
}

#[test]
fn a_request_while_a_file_is_pending_is_refused_and_the_pending_one_still_answered() {
    let mut s = sut(false, Pace::Fast, 100);
    let restore = ControlRequest::new(ControlKind::RestoreState).with_text("/saves/x.save").unwrap();
    assert!(matches!(s.handle(Event::Request(&restore), 0).as_slice(), [Effect::ReadSave { .. }]));
    let busy = response(&s.handle(Event::Request(&ControlRequest::new(ControlKind::Pause)), 0));
    assert_eq!((busy.ok, code(&busy)), (0, RefusalCode::WrongState), "{}", busy.message());
    assert_eq!(busy.status.run_state, RunState::Running as u32, "the pause was not carried out");
    let r = response(&s.handle(Event::File(FileDone::Read(Err(FileFault::Io("gone".into())))), 0));
    assert_eq!((r.ok, code(&r), r.message()), (0, RefusalCode::FileError, "gone".to_string()));
    assert_eq!(s.request(ControlRequest::new(ControlKind::Pause), 0).ok, 1, "answered again after");
}

#[test]
fn a_restore_from_scripted_bytes_restores_them_and_refuses_junk_by_name() {
    let mut s = sut(false, Pace::Fast, 100);
    for _ in 0..3 {
        s.step(0);
    }
    let saved = crate::savefile::encode(s.m.world());
    let hash = s.m.world().state_hash();
    s.step(0);
    let restore = ControlRequest::new(ControlKind::RestoreState).with_text("/saves/three.save").unwrap();
    s.handle(Event::Request(&restore), 0);
    let junk = response(&s.handle(Event::File(FileDone::Read(Ok(b"not a save file".to_vec()))), 0));
    assert_eq!((junk.ok, code(&junk)), (0, RefusalCode::BadFile));
    assert!(junk.message().starts_with("/saves/three.save: "), "{}", junk.message());
    assert_eq!((junk.status.step, junk.status.epoch), (4, 0), "the state is intact");
    s.handle(Event::Request(&restore), 0);
    let effects = s.handle(Event::File(FileDone::Read(Ok(saved.clone()))), 0);
    let r = response(&effects);
    assert_eq!((r.ok, r.status.step, r.status.state_hash, r.status.epoch), (1, 3, hash, 1), "{}", r.message());
    let journaled = effects.iter().find_map(|e| match e {
        Effect::Journal(Entry::Restore { step, new_step, hash, .. }) => Some((*step, *new_step, *hash)),
        _ => None,
    });
    assert_eq!(journaled, Some((4, 3, r.status.state_hash)), "the journal keeps the restore");
    assert!(effects.iter().any(|e| matches!(e, Effect::Publish { .. })), "the restored state is published");
}

#[test]
fn a_reset_gives_the_bits_of_a_world_built_afresh() {
    let mut s = sut(true, Pace::Fast, 100);
    s.register(5);
    s.send(5, 1, 0, CommandKind::Input, U);
    for _ in 0..7 {
        s.step(0);
    }
    s.ok(ControlRequest::new(ControlKind::Reset));
    let mut fresh = super::machine::fresh_world(&scenario(true, 100)).expect("a world");
    assert_eq!(s.m.world().state_hash(), fresh.state_hash(), "the start, bit for bit");
    assert_eq!(s.m.world().held_input(), fresh.held_input(), "no input held");
    for _ in 0..5 {
        s.step(0);
        fresh.step();
    }
    assert_eq!(s.m.world().state_hash(), fresh.state_hash(), "and so every step after");
}
