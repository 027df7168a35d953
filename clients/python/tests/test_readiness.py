"""A lockstep participant's readiness sent again (PROTOCOL.md section 9, "A readiness command
lost on the way"): the rules with scripted times and acks, as the Rust client's tests have them,
and once against a real server, with the loss made by a seq that never went out."""

from __future__ import annotations

import time

from spheretrack import _wire as w
from spheretrack._readiness import RESEND_FLOOR, Readiness, resend_interval
from spheretrack.client import Ack

from conftest import Servers

DONE = int(w.CommandKind.DONE)
INPUT = int(w.CommandKind.INPUT)
DEADLINE = 1.0


def ack(seq: int, step: int, status: w.AckStatus) -> Ack:
    return Ack(7, seq, 10, step, seq, status)


def lost(first: int, last: int) -> Ack:
    return Ack(7, first, last, 10, 0, w.AckStatus.LOST)


def sent() -> Readiness:
    """Read snapshot 10 of epoch 0, sent done(10) as seq 5 at t = 0."""
    r = Readiness()
    r.sent(DONE, 10, (0.0, 0.0, 0.0), 5, 0, 0.0)
    return r


def answers(r: Readiness, acks: list[Ack]) -> list[Ack]:
    out: list[Ack] = []
    for a in acks:
        r.answer(a, out)
    return out


def test_the_interval_is_a_quarter_of_the_deadline_and_never_below_the_floor() -> None:
    assert resend_interval(10.0) == 2.5
    assert resend_interval(0.2) == RESEND_FLOOR


def test_due_each_interval_until_the_deadline() -> None:
    r = sent()
    last = (0, 10)
    assert r.due(0.249, DEADLINE, 5, last) is None
    due = r.due(0.25, DEADLINE, 5, last)
    assert due is not None and (due.kind, due.apply_at_step, due.first, due.interval) == (DONE, 10, 5, 0.25)
    r.resent(6, 0.25)
    assert r.due(0.4, DEADLINE, 6, last) is None
    assert r.due(0.5, DEADLINE, 6, last) is not None
    r.resent(7, 0.75)
    assert r.due(1.0, DEADLINE, 7, last) is None, "the deadline has passed: the policy decides"


def test_not_due_once_the_step_a_new_epoch_an_answer_or_another_command_came() -> None:
    assert sent().due(0.3, DEADLINE, 5, None) is not None
    assert sent().due(0.3, DEADLINE, 5, (0, 11)) is None
    assert sent().due(0.3, DEADLINE, 5, (1, 0)) is None
    assert sent().due(0.3, DEADLINE, 6, (0, 10)) is None
    r = sent()
    assert answers(r, [ack(5, 10, w.AckStatus.APPLIED)]) == [ack(5, 10, w.AckStatus.APPLIED)]
    assert r.due(0.3, DEADLINE, 5, (0, 10)) is None


def test_the_answers_of_all_sendings_reach_the_caller_as_one() -> None:
    r = sent()
    r.resent(6, 0.25)
    assert answers(r, [lost(5, 5)]) == []
    assert r.due(0.5, DEADLINE, 6, (0, 10)) is None, "a sending arrived: no more"
    assert answers(r, [ack(6, 10, w.AckStatus.APPLIED)]) == [Ack(7, 5, 10, 10, 6, w.AckStatus.APPLIED)]
    r = sent()
    r.resent(6, 0.25)
    assert answers(r, [ack(5, 10, w.AckStatus.APPLIED), ack(6, 11, w.AckStatus.LATE)]) == [
        ack(5, 10, w.AckStatus.APPLIED)
    ]
    r = Readiness()
    r.sent(INPUT, 10, (0.0, 0.0, 0.5), 5, 0, 0.0)
    r.resent(6, 0.25)
    out = answers(r, [ack(5, 10, w.AckStatus.SUPERSEDED), ack(6, 10, w.AckStatus.APPLIED)])
    assert out == [Ack(7, 5, 10, 10, 6, w.AckStatus.APPLIED)], "superseded by its own copy: applied"


def test_every_sending_lost_is_one_notice_of_the_callers_seq_and_other_seqs_pass() -> None:
    r = sent()
    r.resent(6, 0.25)
    r.resent(7, 0.5)
    r.sent(DONE, 10, (0.0, 0.0, 0.0), 8, 0, 0.6)
    assert answers(r, [lost(3, 7)]) == [lost(5, 5), lost(3, 4)]
    assert answers(r, [ack(8, 10, w.AckStatus.APPLIED)]) == [ack(8, 10, w.AckStatus.APPLIED)]
    plain = [ack(2, 9, w.AckStatus.APPLIED), lost(3, 4), ack(5, 10, w.AckStatus.SUPERSEDED)]
    assert answers(sent(), plain) == plain


def test_a_readiness_that_never_reached_the_server_is_sent_again_and_the_step_taken(servers: Servers) -> None:
    server = servers.start(
        "--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external",
    )  # fmt: skip
    with server.connect(client_id=1) as client:
        client.join_lockstep(800, "evict")
        with client.snapshot(timeout=10.0) as s:
            k, epoch = s.step, s.epoch
        # done(k) "sent" as the next seq, lost on the way: the seq is used, nothing goes out.
        client._seq += 1
        first = client._seq
        client._readiness.sent(DONE, k, (0.0, 0.0, 0.0), first, epoch, time.monotonic())
        with client.snapshot(timeout=10.0) as s:
            assert s.step == k + 1, "sent again after 200 ms: the server took the step"
        assert client.seq == first + 1
        assert client.wait_ack(first).status is w.AckStatus.APPLIED, "the copy's answer, as the caller's seq"
        assert client.acks() == [], "and nothing else: the notice of the lost sending is not the caller's"
        assert client.status().lost == 1, "the server told the first sending lost"
        client.leave()
