"""A lockstep participant's readiness sent again (PROTOCOL.md section 9, "A readiness command
lost on the way"), as the Rust client does it (``clients/sim-client/src/readiness.rs``).

Which readiness command (input or done) a participant sent last, when it is due again with a
fresh seq, and how the answers of all its sendings reach the caller as the one answer of the
command it sent. No ports and no clock: :class:`~spheretrack.client.Client` gives the times
and sends, so the rules are tested with scripted ones (``tests/test_readiness.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator

from . import _wire as w

if TYPE_CHECKING:
    from .client import Ack

#: The shortest wait (s) before a readiness command is sent again, whatever the deadline: a few
#: round trips of a link with a gateway on each side, so that a slow step is not taken for a
#: lost command.
RESEND_FLOOR = 0.1

#: Commands sent again whose answers are still awaited, at most (older ones are given up).
_FOLLOWED = 16


def resend_interval(deadline: float) -> float:
    """How long (s) a participant with this lockstep ``deadline`` (s) waits for its step (or an
    answer) before it sends its readiness command again: a quarter of the deadline, so that
    three sendings fit before the server's deadline passes (the first may go out while a
    restarted gateway is not up yet, and be lost too), never below :data:`RESEND_FLOOR`."""
    return max(deadline / 4.0, RESEND_FLOOR)


@dataclass
class _Sent:
    """A readiness command as the caller sent it, and its sendings: seqs ``first..=newest``."""

    kind: int
    apply_at_step: int
    u: tuple[float, float, float]
    first: int
    newest: int
    epoch: int | None
    first_sent: float
    last_sent: float
    answers: int = 0
    best: Ack | None = None
    delivered: bool = False

    def owns(self, seq: int) -> bool:
        return self.first <= seq <= self.newest

    def was_resent(self) -> bool:
        return self.newest > self.first

    def complete(self) -> bool:
        return self.answers > self.newest - self.first

    def take(self, ack: Ack, out: list[Ack]) -> None:
        """An ack of one of its sendings (it was sent again): ``applied`` reaches the caller at
        once under its seq, anything else (the first ``superseded`` by its own copy, a copy
        ``late``) once every sending is answered, the newest sending's."""
        self.answers += 1
        if self.delivered:
            return
        mine = dataclasses.replace(ack, seq=self.first)
        if ack.status is w.AckStatus.APPLIED:
            self.delivered = True
            out.append(mine)
            return
        if self.best is None or self.best.send_ns <= ack.send_ns:
            self.best = mine
        self.deliver_if_complete(None, out)

    def deliver_if_complete(self, notice: Ack | None, out: list[Ack]) -> None:
        if self.delivered or not self.complete():
            return
        answer = self.best
        if answer is None and notice is not None:
            answer = dataclasses.replace(notice, seq=self.first, apply_at_step=self.first)
        if answer is not None:
            self.delivered = True
            out.append(answer)


@dataclass(frozen=True)
class Resend:
    """A command due to be sent again (:meth:`Readiness.due`)."""

    kind: int
    apply_at_step: int
    u: tuple[float, float, float]
    #: The seq the caller was given.
    first: int
    #: The interval (s) that passed without its step.
    interval: float


class Readiness:
    """The last readiness command of a participant, and those sent again whose answers are
    awaited."""

    def __init__(self) -> None:
        self._current: _Sent | None = None
        self._resent: list[_Sent] = []

    def sent(
        self,
        kind: int,
        apply_at_step: int,
        u: tuple[float, float, float],
        seq: int,
        epoch: int | None,
        now: float,
    ) -> None:
        """A readiness command went out as ``seq`` (its first sending); ``epoch``: the newest
        read snapshot's."""
        old, self._current = self._current, _Sent(kind, apply_at_step, u, seq, seq, epoch, now, now)
        if old is not None and old.was_resent() and not old.complete():
            if len(self._resent) == _FOLLOWED:
                self._resent.pop(0)
            self._resent.append(old)

    def clear(self) -> None:
        """Forgets every command (a new registration starts a new sequence of seqs)."""
        self._current = None
        self._resent = []

    def due(self, now: float, deadline: float, newest_seq: int, last: tuple[int, int] | None) -> Resend | None:
        """The last readiness command if it is due again at ``now``: it is the newest command
        sent, nothing answered any of its sendings, the newest snapshot read (``last``: epoch,
        step) is of its epoch and not after its step, its last sending is an interval old and
        its first less than the ``deadline`` (s)."""
        s = self._current
        if s is None or s.answers > 0 or s.newest != newest_seq:
            return None
        if last is not None and (s.epoch != last[0] or last[1] > s.apply_at_step):
            return None
        interval = resend_interval(deadline)
        if now - s.last_sent >= interval and now - s.first_sent < deadline:
            return Resend(s.kind, s.apply_at_step, s.u, s.first, interval)
        return None

    def resent(self, seq: int, now: float) -> None:
        """The last readiness command went out again as ``seq``."""
        assert self._current is not None, "resent only when due"
        self._current.newest = seq
        self._current.last_sent = now

    def _all(self) -> Iterator[_Sent]:
        if self._current is not None:
            yield self._current
        yield from self._resent

    def answer(self, ack: Ack, out: list[Ack]) -> None:
        """An ack or notice of this client's (not an eviction): what the caller gets of it is
        appended to ``out``. The answers of a command sent again arrive as one, under the
        caller's seq; a ``lost`` notice leaves out the seqs of such commands. Every other ack
        passes as it is."""
        if ack.status is w.AckStatus.LOST:
            self._lost(ack, out)
        else:
            owner = next((s for s in self._all() if s.owns(ack.seq)), None)
            if owner is not None and owner.was_resent():
                owner.take(ack, out)
            else:
                if owner is not None:
                    owner.answers += 1
                out.append(ack)
        self._resent = [s for s in self._resent if not s.complete()]

    def _lost(self, ack: Ack, out: list[Ack]) -> None:
        ranges = [(ack.seq, ack.apply_at_step)]
        for s in self._all():
            covered = max(0, min(ack.apply_at_step, s.newest) + 1 - max(ack.seq, s.first))
            if covered == 0:
                continue
            s.answers += covered
            if not s.was_resent():
                continue  # lost for good, passed on as it is
            ranges = [piece for r in ranges for piece in _without(r, (s.first, s.newest))]
            s.deliver_if_complete(ack, out)
        out.extend(dataclasses.replace(ack, seq=a, apply_at_step=b) for a, b in ranges)


def _without(r: tuple[int, int], cut: tuple[int, int]) -> list[tuple[int, int]]:
    """The seqs of ``r`` outside ``cut`` (both inclusive), as up to two ranges."""
    (a, b), (f, n) = r, cut
    if b < f or a > n:
        return [r]
    pieces = []
    if a < f:
        pieces.append((a, f - 1))
    if b > n:
        pieces.append((n + 1, b))
    return pieces
