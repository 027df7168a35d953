//! A lockstep participant's readiness sent again (PROTOCOL.md §9, "A readiness command lost on
//! the way"): which readiness command (input or done) it sent last, when that one is due again
//! with a fresh seq, and how the answers of all its sendings reach the caller as the one answer
//! of the command it sent. No ports and no clock: [`crate::Connection`] gives the times and
//! sends, so the rules are tested here with scripted ones.
//!
//! Why: behind a `sim-gateway`, a command in the gateway's queue dies with the gateway (a
//! restart), and the server then waits for this participant while it waits for the step. The
//! same seq again would be refused `stale-seq` if the first had arrived after all; the next seq
//! is either accepted (the first was lost: the server says so with a `lost` notice), refused
//! `late` (the step was taken, only its snapshot or ack went missing) or queued beside the first
//! (a duplicate for a step that waits for someone else: a done changes nothing, an input with the
//! same `u` gives the same winner's `u`).

use crate::Ack;
use sim_protocol::AckStatus;
use std::time::{Duration, Instant};

/// The shortest wait before a readiness command is sent again, whatever the deadline: a few
/// round trips of a link with a gateway on each side, so that a step that is merely slow is not
/// taken for a lost command.
pub const RESEND_FLOOR: Duration = Duration::from_millis(100);

/// How long a participant with this lockstep `deadline` waits for its step (or an answer) before
/// it sends its readiness command again: a quarter of the deadline, so that three sendings fit
/// before the server's deadline passes (the first of them may go out while a restarted gateway
/// is not up yet, and be lost too), and never below [`RESEND_FLOOR`].
pub fn resend_interval(deadline: Duration) -> Duration {
    (deadline / 4).max(RESEND_FLOOR)
}

/// Readiness commands sent again whose answers are still awaited, at most (older ones are given
/// up: their answers then reach the caller as the server sends them).
const FOLLOWED: usize = 16;

/// A readiness command as the caller sent it, and its sendings: seqs `first..=newest`, nothing
/// else was sent between them.
#[derive(Debug, Clone, Copy)]
struct Sent {
    kind: u32,
    apply_at_step: u64,
    u: [f64; 3],
    /// The seq the caller was given.
    first: u64,
    /// The seq of the newest sending.
    newest: u64,
    /// The epoch of the newest snapshot read when it was first sent.
    epoch: Option<u64>,
    first_sent: Instant,
    last_sent: Instant,
    /// How many of its seqs were answered (an ack, or covered by a `lost` notice).
    answers: u64,
    /// The answer of its newest sending answered so far that is not `applied`: given to the
    /// caller once every sending is answered.
    best: Option<Ack>,
    /// The caller was given its answer.
    delivered: bool,
}

impl Sent {
    fn owns(&self, seq: u64) -> bool {
        (self.first..=self.newest).contains(&seq)
    }

    fn was_resent(&self) -> bool {
        self.newest > self.first
    }

    fn complete(&self) -> bool {
        self.answers > self.newest - self.first
    }

    /// An ack of one of its sendings (it was sent again): the caller gets one answer under its
    /// own seq, `applied` at once (whichever sending it was), else the newest sending's answer
    /// once all are answered (a `superseded` first sending, beaten by its own copy, is no answer
    /// while the copy's may still be `applied`).
    fn take(&mut self, ack: Ack, out: &mut Vec<Ack>) {
        self.answers += 1;
        if self.delivered {
            return;
        }
        let mine = Ack { seq: self.first, ..ack };
        if ack.status == AckStatus::Applied {
            self.delivered = true;
            out.push(mine);
            return;
        }
        if self.best.is_none_or(|b| b.send_ns <= ack.send_ns) {
            self.best = Some(mine);
        }
        self.deliver_if_complete(None, out);
    }

    /// Once every sending is answered, the caller's answer: the best one, or (all lost) a
    /// `lost` notice of its own seq, from `notice`.
    fn deliver_if_complete(&mut self, notice: Option<Ack>, out: &mut Vec<Ack>) {
        if self.delivered || !self.complete() {
            return;
        }
        let answer = self.best.or(notice.map(|n| Ack { seq: self.first, apply_at_step: self.first, ..n }));
        if let Some(a) = answer {
            self.delivered = true;
            out.push(a);
        }
    }
}

/// A command due to be sent again ([`Readiness::due`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Resend {
    pub kind: u32,
    pub apply_at_step: u64,
    pub u: [f64; 3],
    /// The seq the caller was given.
    pub first: u64,
    /// The interval that passed without its step.
    pub interval: Duration,
}

/// The last readiness command of a participant, and those sent again whose answers are awaited.
#[derive(Debug, Default)]
pub(crate) struct Readiness {
    current: Option<Sent>,
    resent: Vec<Sent>,
}

impl Readiness {
    /// A readiness command went out as `seq` (its first sending); `epoch`: the newest read
    /// snapshot's.
    pub fn sent(&mut self, kind: u32, apply_at_step: u64, u: [f64; 3], seq: u64, epoch: Option<u64>, now: Instant) {
        let sent = Sent {
            kind,
            apply_at_step,
            u,
            first: seq,
            newest: seq,
            epoch,
            first_sent: now,
            last_sent: now,
            answers: 0,
            best: None,
            delivered: false,
        };
        if let Some(old) = self.current.replace(sent) {
            if old.was_resent() && !old.complete() {
                if self.resent.len() == FOLLOWED {
                    self.resent.remove(0);
                }
                self.resent.push(old);
            }
        }
    }

    /// Forgets every command (a new registration starts a new sequence of seqs).
    pub fn clear(&mut self) {
        *self = Readiness::default();
    }

    /// The last readiness command, if it is due again at `now`: it is the newest command sent
    /// (`newest_seq`), nothing answered any of its sendings, the newest snapshot read (`last`,
    /// epoch and step) is of its epoch and not after its step, its last sending is a
    /// [`resend_interval`] old, and its first less than the `deadline`.
    pub fn due(&self, now: Instant, deadline: Duration, newest_seq: u64, last: Option<(u64, u64)>) -> Option<Resend> {
        let s = self.current.as_ref()?;
        if s.answers > 0 || s.newest != newest_seq {
            return None;
        }
        if let Some((epoch, step)) = last {
            if s.epoch != Some(epoch) || step > s.apply_at_step {
                return None;
            }
        }
        let interval = resend_interval(deadline);
        let due = now.duration_since(s.last_sent) >= interval && now.duration_since(s.first_sent) < deadline;
        due.then_some(Resend { kind: s.kind, apply_at_step: s.apply_at_step, u: s.u, first: s.first, interval })
    }

    /// The last readiness command went out again as `seq`.
    pub fn resent(&mut self, seq: u64, now: Instant) {
        let s = self.current.as_mut().expect("resent only when due");
        s.newest = seq;
        s.last_sent = now;
    }

    /// An ack or notice of this client's (not an eviction): what the caller gets of it is
    /// appended to `out`. The answers of a command sent again arrive as one, under the caller's
    /// seq; a `lost` notice leaves out the seqs of such commands (they were sent again: their
    /// answer comes, or a `lost` of the caller's seq when every sending was lost). Every other
    /// ack passes as it is.
    pub fn answer(&mut self, ack: Ack, out: &mut Vec<Ack>) {
        if ack.status == AckStatus::Lost {
            self.lost(ack, out);
        } else {
            match self.current.iter_mut().chain(self.resent.iter_mut()).find(|s| s.owns(ack.seq)) {
                Some(s) if s.was_resent() => s.take(ack, out),
                Some(s) => {
                    s.answers += 1;
                    out.push(ack);
                }
                None => out.push(ack),
            }
        }
        self.resent.retain(|s| !s.complete());
    }

    /// A `lost` notice (seqs `ack.seq..=ack.apply_at_step`): the seqs of commands sent again are
    /// answers of theirs, the others pass as notices.
    fn lost(&mut self, ack: Ack, out: &mut Vec<Ack>) {
        let mut ranges = vec![(ack.seq, ack.apply_at_step)];
        for s in self.current.iter_mut().chain(self.resent.iter_mut()) {
            let covered = ack.apply_at_step.min(s.newest).saturating_add(1).saturating_sub(ack.seq.max(s.first));
            if covered == 0 {
                continue;
            }
            if !s.was_resent() {
                // Lost for good: passed on as it is, and never sent again (a later command
                // reached the server, so this one is not the newest).
                s.answers += covered;
                continue;
            }
            s.answers += covered;
            ranges = ranges.into_iter().flat_map(|r| without(r, (s.first, s.newest))).collect();
            s.deliver_if_complete(Some(ack), out);
        }
        out.extend(ranges.into_iter().map(|(first, last)| Ack { seq: first, apply_at_step: last, ..ack }));
    }
}

/// The seqs of `range` outside `cut` (both inclusive), as up to two ranges.
fn without(range: (u64, u64), cut: (u64, u64)) -> impl Iterator<Item = (u64, u64)> {
    let (a, b) = range;
    let (f, n) = cut;
    if b < f || a > n {
        return [Some((a, b)), None].into_iter().flatten();
    }
    let below = (a < f).then(|| (a, f - 1));
    let above = (b > n).then(|| (n + 1, b));
    [below, above].into_iter().flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_protocol::CommandKind;

    const DEADLINE: Duration = Duration::from_millis(1000);
    const DONE: u32 = CommandKind::Done as u32;

    fn ack(seq: u64, step: u64, status: AckStatus) -> Ack {
        Ack { client_id: 7, seq, apply_at_step: 10, step, send_ns: seq, status }
    }

    fn lost(first: u64, last: u64) -> Ack {
        Ack { client_id: 7, seq: first, apply_at_step: last, step: 10, send_ns: 0, status: AckStatus::Lost }
    }

    /// A participant that read snapshot 10 of epoch 0 and sent done(10) as seq 5 at t0.
    fn sent(t0: Instant) -> Readiness {
        let mut r = Readiness::default();
        r.sent(DONE, 10, [0.0; 3], 5, Some(0), t0);
        r
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn answers(r: &mut Readiness, acks: &[Ack]) -> Vec<Ack> {
        let mut out = Vec::new();
        for a in acks {
            r.answer(*a, &mut out);
        }
        out
    }

    #[test]
    fn the_interval_is_a_quarter_of_the_deadline_and_never_below_the_floor() {
        assert_eq!(resend_interval(Duration::from_secs(10)), Duration::from_millis(2500));
        assert_eq!(resend_interval(Duration::from_millis(200)), RESEND_FLOOR);
    }

    #[test]
    fn due_each_interval_until_the_deadline_while_nothing_answers_and_the_step_does_not_come() {
        let t0 = Instant::now();
        let mut r = sent(t0);
        let last = Some((0, 10));
        assert_eq!(r.due(ms(t0, 249), DEADLINE, 5, last), None, "a quarter of the deadline first");
        let due = r.due(ms(t0, 250), DEADLINE, 5, last).expect("due");
        assert_eq!((due.kind, due.apply_at_step, due.first, due.interval), (DONE, 10, 5, Duration::from_millis(250)));
        r.resent(6, ms(t0, 250));
        assert_eq!(r.due(ms(t0, 400), DEADLINE, 6, last), None, "an interval after the last sending");
        assert!(r.due(ms(t0, 500), DEADLINE, 6, last).is_some());
        r.resent(7, ms(t0, 750));
        assert_eq!(r.due(ms(t0, 1000), DEADLINE, 7, last), None, "the deadline has passed: the policy decides");
    }

    #[test]
    fn not_due_once_the_step_a_new_epoch_an_answer_or_another_command_came() {
        let t0 = Instant::now();
        let late = ms(t0, 300);
        assert!(sent(t0).due(late, DEADLINE, 5, None).is_some(), "nothing read since: due");
        assert_eq!(sent(t0).due(late, DEADLINE, 5, Some((0, 11))), None, "the step came");
        assert_eq!(sent(t0).due(late, DEADLINE, 5, Some((1, 0))), None, "a reset or restore");
        assert_eq!(sent(t0).due(late, DEADLINE, 6, Some((0, 10))), None, "another command went out since");
        let mut r = sent(t0);
        assert_eq!(answers(&mut r, &[ack(5, 10, AckStatus::Applied)]), [ack(5, 10, AckStatus::Applied)]);
        assert_eq!(r.due(late, DEADLINE, 5, Some((0, 10))), None, "answered: the server has it");
    }

    #[test]
    fn lost_then_accepted_reaches_the_caller_as_its_own_seq_applied() {
        let t0 = Instant::now();
        let mut r = sent(t0);
        r.resent(6, ms(t0, 250));
        let out = answers(&mut r, &[lost(5, 5)]);
        assert!(out.is_empty(), "the notice of a command sent again is no answer of it: {out:?}");
        assert_eq!(r.due(ms(t0, 500), DEADLINE, 6, Some((0, 10))), None, "a sending arrived: no more");
        assert_eq!(
            answers(&mut r, &[ack(6, 10, AckStatus::Applied)]),
            [Ack { seq: 5, ..ack(6, 10, AckStatus::Applied) }]
        );
    }

    #[test]
    fn the_first_applied_and_the_copy_late_is_one_answer_applied() {
        let t0 = Instant::now();
        let mut r = sent(t0);
        r.resent(6, ms(t0, 250));
        let out = answers(&mut r, &[ack(5, 10, AckStatus::Applied), ack(6, 11, AckStatus::Late)]);
        assert_eq!(out, [ack(5, 10, AckStatus::Applied)]);
    }

    #[test]
    fn only_the_copy_answered_late_is_given_once_every_sending_is_answered() {
        let t0 = Instant::now();
        let mut r = sent(t0);
        r.resent(6, ms(t0, 250));
        assert!(answers(&mut r, &[ack(6, 11, AckStatus::Late)]).is_empty(), "the first may still be applied");
        // The next command shows the first lost after all (it was the snapshot that was lost).
        r.sent(DONE, 11, [0.0; 3], 7, Some(0), ms(t0, 300));
        assert_eq!(answers(&mut r, &[lost(5, 5)]), [Ack { seq: 5, ..ack(6, 11, AckStatus::Late) }]);
    }

    #[test]
    fn an_input_superseded_by_its_own_copy_is_applied_for_the_caller() {
        let t0 = Instant::now();
        let mut r = Readiness::default();
        r.sent(CommandKind::Input as u32, 10, [0.0, 0.0, 0.5], 5, Some(0), t0);
        let due = r.due(ms(t0, 250), DEADLINE, 5, Some((0, 10))).expect("due");
        assert_eq!(due.u, [0.0, 0.0, 0.5], "the same u");
        r.resent(6, ms(t0, 250));
        let out = answers(&mut r, &[ack(5, 10, AckStatus::Superseded), ack(6, 10, AckStatus::Applied)]);
        assert_eq!(out, [Ack { seq: 5, ..ack(6, 10, AckStatus::Applied) }]);
    }

    #[test]
    fn every_sending_lost_is_one_lost_notice_of_the_callers_seq_and_other_seqs_pass() {
        let t0 = Instant::now();
        let mut r = sent(t0);
        r.resent(6, ms(t0, 250));
        r.resent(7, ms(t0, 500));
        r.sent(DONE, 10, [0.0; 3], 8, Some(0), ms(t0, 600));
        let out = answers(&mut r, &[lost(3, 7)]);
        assert_eq!(out, [lost(5, 5), lost(3, 4)], "seq 5 for the command, 3 and 4 as they were");
        assert_eq!(answers(&mut r, &[ack(8, 10, AckStatus::Applied)]), [ack(8, 10, AckStatus::Applied)]);
    }

    #[test]
    fn acks_of_commands_never_sent_again_pass_as_they_are() {
        let mut r = sent(Instant::now());
        let acks = [ack(2, 9, AckStatus::Applied), lost(3, 4), ack(5, 10, AckStatus::Superseded)];
        assert_eq!(answers(&mut r, &acks), acks);
    }

    #[test]
    fn a_cut_range_keeps_what_is_outside_it() {
        let cut = |r, c| without(r, c).collect::<Vec<_>>();
        assert_eq!(cut((1, 3), (5, 7)), [(1, 3)]);
        assert_eq!(cut((1, 9), (5, 7)), [(1, 4), (8, 9)]);
        assert_eq!(cut((5, 6), (5, 7)), []);
        assert_eq!(cut((6, 9), (5, 7)), [(8, 9)]);
    }
}
