"""The client: connect to a ``sim-server serve``, receive snapshots as zero-copy NumPy views,
send commands, read acks, send control requests, take part in lockstep.

It mirrors the Rust client library ``sim_client`` (``clients/sim-client/src/lib.rs``) and PROTOCOL.md, and
works around three problems of the iceoryx2 0.10.0 Python binding:

- ``Sample.payload().len()`` counts bytes for a slice of structs (iceoryx2 #1533): the agent
  count is taken from the header (``SnapshotHeader.n``, checked against the sample's
  ``number_of_elements``), never from ``len()``.
- ``Node`` has no ``delete()``, and a node whose ports are still alive when the interpreter
  tears down can be left behind as a dead node with its files (iceoryx2 #1971). :meth:`Client.close`
  (also run by ``with``, by garbage collection and at interpreter exit, through
  ``weakref.finalize``) releases the held sample, deletes every port, then the services, then
  drops the node.
- Touching a released ``Sample`` aborts the process (a Rust panic in the binding). Snapshots
  keep their own released flag and raise :class:`~spheretrack.errors.ReleasedError` instead.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import math
import os
import time
import traceback
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence, TypeVar

import iceoryx2 as iox2  # type: ignore[import-untyped]
import numpy as np

from . import _wire as w
from ._readiness import Readiness
from .errors import (
    ClosedError,
    Evicted,
    Finished,
    Full,
    Incompatible,
    IpcError,
    NotCarried,
    NotFound,
    Refused,
    ReleasedError,
    ServerLost,
    SpheretrackError,
    Timeout,
    Unreachable,
)

__all__ = [
    "Ack",
    "Client",
    "Reply",
    "RunInfo",
    "RunStatus",
    "Snapshot",
    "Summary",
    "connect",
]

DEFAULT_PREFIX = "iox2_"


def server_node_names(instance: str) -> tuple[str, ...]:
    """The node names by which a client recognises the live server of ``instance``:
    ``sim-server-<instance>`` (the server on this host), ``sim-server-<instance>/via-gateway``
    (a ``sim-gateway`` whose server on another host answers, PROTOCOL.md section 3.1), or
    ``sim-server`` (older builds)."""
    return (f"sim-server-{instance}", f"sim-server-{instance}/via-gateway", "sim-server")


# How often a long wait checks whether the server's process is still alive, in seconds.
_LIVENESS_PERIOD = 0.5
# The longest a lockstep participant's wait sleeps between two looks at its readiness (s).
_RESEND_LOOK = 0.1
_log = logging.getLogger("spheretrack")
_T = TypeVar("_T")
# Summaries queued per subscriber (`sim_protocol::COMMAND_QUEUE`, the service's maximum).
_SUMMARY_QUEUE = 256
# How long a reader whose snapshots did not come waits for a summary, to tell a stream that is not
# carried from a server that is paused, stalled or gone (a running server sends one a step).
_SUMMARY_ASKED = 1.0
# The fixes of NotCarried, in the Rust client's words (sim_client's FULL_NOT_CARRIED, THIN_OFF,
# THIN_STOPPED), naming this package's calls.
_FULL_NOT_CARRIED = (
    "this host does not get the full `snapshot` stream (a `sim-gateway --stream light` carries only "
    "`summary` and `snapshot-thin`): read the summaries (`Client.summary()`, `sim-monitor --summary`) or "
    "the thin snapshots (`sim-ctl thin-every K`, then `Client.thin_snapshot()`, `sim-monitor --thin`)"
)
_THIN_OFF = "the server publishes no `snapshot-thin`: run `sim-ctl thin-every K` (the whole snapshot every K steps)"
_THIN_STOPPED = (
    "no `snapshot-thin` came while the server stepped on: `thin-every` was turned off (run "
    "`sim-ctl thin-every K` again) or K steps take longer than the deadline (a smaller K, or a longer timeout)"
)
# (epoch, step, flags) of the server's progress, from a summary or a status.
_Progress = tuple[int, int, int]
# iceoryx2 errors (their ``args[0]`` is the Rust variant's name) that mean "no server yet".
_ABSENT = {"DoesNotExist", "HangsInCreation", "IsMarkedForDestruction"}
_U64 = 0xFFFFFFFFFFFFFFFF


def _monotonic_ns() -> int:
    """CLOCK_MONOTONIC in ns, the clock of ``publish_ns`` and ``send_ns``."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def _variant(e: BaseException) -> str:
    """The iceoryx2 error variant of a binding exception (``'DoesNotExist'``)."""
    return str(e.args[0]) if e.args else type(e).__name__


def _not_carried(stream: str, last: tuple[int, int] | None, summary: _Progress | None) -> str | None:
    """Why a reader of ``stream`` (``snapshot`` or ``thin``) that has read ``last`` (epoch, step)
    saw no snapshot within its deadline, given the newest summary it could get: the fix when the
    summary shows the stream empty while the server is there, None when a plain timeout says as
    much (as ``sim_client``'s ``not_carried``: a summary no newer than ``last``, or a newer one
    flagged paused or finished once something was read, is a server that stopped)."""
    if summary is None:
        return None
    epoch, step, flags = summary
    newer = last is None or epoch != last[0] or step > last[1]
    stopped = bool(flags & (w.Flag.PAUSED | w.Flag.FINISHED))
    if not newer or (stopped and last is not None):
        return None
    if stream == "snapshot":
        return _FULL_NOT_CARRIED
    return _THIN_OFF if last is None else _THIN_STOPPED


def _copy(struct_type: type[w._Wire], address: int) -> Any:
    """A private copy of the wire struct at ``address``."""
    out = struct_type()
    ctypes.memmove(ctypes.addressof(out), address, ctypes.sizeof(struct_type))
    return out


# --------------------------------------------------------------------------------------------
# Typed values


@dataclass(frozen=True)
class RunInfo:
    """What the server runs (PROTOCOL.md ``RunInfo``): enough to rebuild the model. It changes
    only when the server restarts."""

    n: int
    dt: float
    start_step: int
    until_step: int
    model: w.ModelKind
    law: w.LawKind
    cooperation: w.CooperationKind
    target_law: w.TargetLawKind
    sigma: float
    beta: float
    c_q: float
    c_p: float
    psi: float
    k0: float
    target_a: float
    target_u: tuple[float, float, float]
    max_u: float
    max_subscribers: int
    #: K, the most snapshots a recorder may have queued (``--snapshot-buffer``; 1: newest only).
    snapshot_buffer: int
    snapshot_bytes: int
    scenario: str

    @classmethod
    def from_wire(cls, i: w.RunInfo) -> RunInfo:
        """From the wire struct."""
        return cls(
            n=i.n,
            dt=i.dt,
            start_step=i.start_step,
            until_step=i.until_step,
            model=w.ModelKind(i.model),
            law=w.LawKind(i.law),
            cooperation=w.CooperationKind(i.cooperation),
            target_law=w.TargetLawKind(i.target_law),
            sigma=i.sigma,
            beta=i.beta,
            c_q=i.c_q,
            c_p=i.c_p,
            psi=i.psi,
            k0=i.k0,
            target_a=i.target_a,
            target_u=(i.target_u[0], i.target_u[1], i.target_u[2]),
            max_u=i.max_u,
            max_subscribers=i.max_subscribers,
            snapshot_buffer=i.snapshot_buffer,
            snapshot_bytes=i.snapshot_bytes,
            scenario=w.decode_text(i.scenario),
        )

    @property
    def external_target(self) -> bool:
        """Whether the target is driven by commands (``--target-control external``)."""
        return self.target_law is w.TargetLawKind.EXTERNAL


@dataclass(frozen=True)
class RunStatus:
    """What the server is doing (PROTOCOL.md ``RunStatus``), after the request it answered."""

    step: int
    t: float
    state_hash: int
    epoch: int
    flags: w.Flag
    run_state: w.RunState
    stop_at: int
    pace: w.PaceKind
    pace_factor: float
    overruns: int
    clients: int
    participants: int
    waiting_for: int
    #: The journal: off, recording, or stopped (a write failed: it ends there).
    journal: w.JournalState = w.JournalState.OFF
    #: What lockstep does without participants (``--when-empty``).
    when_empty: w.WhenEmpty = w.WhenEmpty.WAIT
    #: Commands known lost so far (gaps in clients' consecutive seqs).
    lost: int = 0

    @classmethod
    def from_wire(cls, s: w.RunStatus) -> RunStatus:
        """From the wire struct."""
        return cls(
            step=s.step,
            t=s.t,
            state_hash=s.state_hash,
            epoch=s.epoch,
            flags=w.Flag(s.flags),
            run_state=w.RunState(s.run_state),
            stop_at=s.stop_at,
            pace=w.PaceKind(s.pace),
            pace_factor=s.pace_factor,
            overruns=s.overruns,
            clients=s.clients,
            participants=s.participants,
            waiting_for=s.waiting_for,
            journal=w.JournalState(s.journal),
            when_empty=w.WhenEmpty(s.when_empty),
            lost=s.lost,
        )


@dataclass(frozen=True)
class Reply:
    """The answer to a control request (refusals raise :class:`~spheretrack.errors.Refused`
    unless ``request(..., check=False)``)."""

    #: The server's confirmation or, when refused, its reason: for people (``paused at step K``).
    message: str
    #: The status after the request.
    status: RunStatus
    #: Whether it was carried out.
    ok: bool = True
    #: ``accepted``, or what kind of refusal (for programs; ``message`` says it for people).
    code: w.RefusalCode = w.RefusalCode.ACCEPTED
    #: ``register`` and ``join``: the client's id (the assigned one when it asked with 0).
    client_id: int = 0


@dataclass(frozen=True, repr=False)
class Ack:
    """The server's answer to one command. Match it to the command by ``seq``."""

    client_id: int
    seq: int
    apply_at_step: int
    #: Applied or superseded: that step; refused on arrival: the server's step then.
    step: int
    send_ns: int
    status: w.AckStatus

    @property
    def reason(self) -> str:
        """What the status means, for people."""
        return self.status.reason

    @property
    def applied(self) -> bool:
        """Whether the command was applied."""
        return self.status is w.AckStatus.APPLIED

    def __repr__(self) -> str:
        return (
            f"Ack(seq={self.seq}, apply_at_step={self.apply_at_step}, step={self.step}, "
            f"status={self.status.wire_name}, reason={self.reason!r})"
        )

    @classmethod
    def from_wire(cls, a: w.CommandAck) -> Ack:
        """From the wire struct."""
        return cls(a.client_id, a.seq, a.apply_at_step, a.step, a.send_ns, w.AckStatus(a.status))


# --------------------------------------------------------------------------------------------
# Snapshots


@dataclass(frozen=True)
class Summary:
    """One step of the light stream (service ``summary``, PROTOCOL.md 3.6): the snapshot's
    header without the agents, and the server's metrics of that state (MODEL.md §6):
    d = max |q_i − q_γ|, d_p = max |p_i − p_γ|, the energy E, and the largest ||q| − 1| and
    |<q, p>| over the agents and the target."""

    step: int
    t: float
    epoch: int
    state_hash: int
    n: int
    d: float
    d_p: float
    energy: float
    norm_drift: float
    tangent_drift: float
    flags: w.Flag
    header: w.SnapshotHeader

    @classmethod
    def from_wire(cls, s: w.Summary) -> Summary:
        h = s.header
        return cls(
            step=int(h.step),
            t=float(h.t),
            epoch=int(h.epoch),
            state_hash=int(h.state_hash),
            n=int(h.n),
            d=float(s.d),
            d_p=float(s.d_p),
            energy=float(s.energy),
            norm_drift=float(s.norm_drift),
            tangent_drift=float(s.tangent_drift),
            flags=w.Flag(int(h.flags)),
            header=h,
        )

    @property
    def finished(self) -> bool:
        """Whether the run reached its end (``--until``)."""
        return bool(self.flags & w.Flag.FINISHED)


class Snapshot:
    """One snapshot. ``agents`` is a **read-only NumPy view of the shared-memory sample**, shape
    ``(N, 6)`` float64 (each row q then p), without a copy; ``q`` and ``p`` are views of its
    columns. The header fields are copied (432 bytes) and stay readable after release.

    The sample stays borrowed until :meth:`release`, the end of a ``with`` block, the client's
    next :meth:`Client.snapshot` or :meth:`Client.close`. After that ``agents``, ``q`` and ``p``
    raise :class:`~spheretrack.errors.ReleasedError`; arrays taken from them before must not be
    used any more (the memory then holds other steps). :meth:`copy` detaches the data.
    """

    __slots__ = ("_header", "_sample", "_agents", "received_ns", "__weakref__")

    def __init__(self, header: w.SnapshotHeader, agents: np.ndarray, sample: Any, received_ns: int) -> None:
        self._header = header
        self._agents: np.ndarray | None = agents
        self._sample = sample
        #: CLOCK_MONOTONIC at receipt, ns (compare with ``publish_ns``).
        self.received_ns = received_ns

    # -- the view -------------------------------------------------------------------------

    @property
    def agents(self) -> np.ndarray:
        """The agents as an ``(N, 6)`` read-only float64 array: columns q.x, q.y, q.z, p.x,
        p.y, p.z. A view of shared memory unless this snapshot is a :meth:`copy`."""
        if self._agents is None:
            raise ReleasedError(self._header.step)
        return self._agents

    @property
    def q(self) -> np.ndarray:
        """The agents' positions, ``(N, 3)``, a view of ``agents[:, 0:3]``."""
        return self.agents[:, 0:3]

    @property
    def p(self) -> np.ndarray:
        """The agents' velocities, ``(N, 3)``, a view of ``agents[:, 3:6]``."""
        return self.agents[:, 3:6]

    @property
    def released(self) -> bool:
        """Whether the data are gone (only a borrowed snapshot can be released)."""
        return self._agents is None

    @property
    def borrowed(self) -> bool:
        """Whether this snapshot still holds its shared-memory sample."""
        return self._sample is not None

    def release(self) -> None:
        """Returns the sample to the server. Idempotent; a no-op for a copy."""
        sample, self._sample = self._sample, None
        if sample is not None:
            self._agents = None
            sample.delete()

    def copy(self) -> Snapshot:
        """An owned snapshot: the agents copied out of shared memory (``release`` is a no-op)."""
        agents = np.array(self.agents, dtype=np.float64, copy=True)
        agents.flags.writeable = False
        header = w.SnapshotHeader.from_buffer_copy(self._header)
        return Snapshot(header, agents, None, self.received_ns)

    def __enter__(self) -> Snapshot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    # -- the header -----------------------------------------------------------------------

    @property
    def header(self) -> w.SnapshotHeader:
        """The wire header (a private copy)."""
        return self._header

    @property
    def step(self) -> int:
        """k: the state is at t = k·dt."""
        return int(self._header.step)

    @property
    def t(self) -> float:
        """k·dt, model time."""
        return float(self._header.t)

    @property
    def dt(self) -> float:
        """The fixed step."""
        return float(self._header.dt)

    @property
    def n(self) -> int:
        """N, the number of agents (from the header, never from ``payload().len()``)."""
        return int(self._header.n)

    @property
    def state_hash(self) -> int:
        """The server's state hash of this state (recompute it with :func:`spheretrack.state_hash`)."""
        return int(self._header.state_hash)

    @property
    def flags(self) -> w.Flag:
        """The ``Flag`` bits."""
        return w.Flag(self._header.flags)

    @property
    def epoch(self) -> int:
        """Resets and restores so far; a new epoch is a discontinuity."""
        return int(self._header.epoch)

    @property
    def publish_ns(self) -> int:
        """CLOCK_MONOTONIC at publish, ns."""
        return int(self._header.publish_ns)

    @property
    def target_q(self) -> np.ndarray:
        """The target's position q_γ, shape (3,)."""
        return np.array(self._header.target_q, dtype=np.float64)

    @property
    def target_p(self) -> np.ndarray:
        """The target's velocity p_γ, shape (3,)."""
        return np.array(self._header.target_p, dtype=np.float64)

    @property
    def u(self) -> np.ndarray:
        """u_γ held over the step that led here (external target), or the built-in law's u_γ at t."""
        return np.array(self._header.u, dtype=np.float64)

    @property
    def frame(self) -> np.ndarray:
        """The moving frame S as a 3×3 matrix (columns as sent), a diagnostic."""
        return np.array(self._header.frame, dtype=np.float64).reshape(3, 3).T

    @property
    def anchor(self) -> np.ndarray:
        """x_γ, the target's position in the moving frame, a diagnostic."""
        return np.array(self._header.anchor, dtype=np.float64)

    @property
    def dissipated(self) -> float:
        """∫ 2 c_p E_k dt so far, a diagnostic."""
        return float(self._header.dissipated)

    @property
    def last_applied(self) -> list[tuple[int, int, int]]:
        """(client_id, seq, step) of the last applied input of each registered source (used slots)."""
        return [(s.client_id, s.seq, s.step) for s in self._header.last_applied if s.client_id]

    @property
    def paused(self) -> bool:
        """Whether it was published paused."""
        return bool(self._header.flags & w.Flag.PAUSED)

    @property
    def finished(self) -> bool:
        """Whether the server had reached its --until."""
        return bool(self._header.flags & w.Flag.FINISHED)

    def __repr__(self) -> str:
        state = "copy" if self._sample is None and self._agents is not None else (
            "released" if self._agents is None else "borrowed"
        )
        return f"Snapshot(epoch={self.epoch}, step={self.step}, t={self.t:g}, n={self.n}, {state})"


def _view(sample: Any, header: w.SnapshotHeader) -> np.ndarray:
    """The sample's agents as a read-only (N, 6) float64 view of shared memory."""
    n = int(header.n)
    count = sample.header.number_of_elements  # NOT sample.payload().len(): bytes (#1533)
    if count != n:
        raise IpcError(f"snapshot of step {header.step}: the header says N = {n}, the sample holds {count} agents")
    if n == 0:
        view = np.empty((0, 6), dtype=np.float64)
        view.flags.writeable = False
        return view
    return np.asarray(_Memory(sample.payload_ptr, n))


class _Memory:
    """The agents of a sample as NumPy's array interface: read-only (NumPy then refuses to make
    the array writeable), no owner (the snapshot holds the sample)."""

    __slots__ = ("__array_interface__",)

    def __init__(self, address: int, n: int) -> None:
        self.__array_interface__ = {
            "data": (address, True),
            "shape": (n, 6),
            "typestr": "<f8",
            "version": 3,
        }


# --------------------------------------------------------------------------------------------
# Ports


class _Ports:
    """The iceoryx2 objects of one client, released in order by :meth:`close`."""

    def __init__(self, node: Any) -> None:
        self.node: Any = node
        self.services: list[Any] = []
        self.snapshot_service: Any = None
        self.control_service: Any = None
        self.snapshots: Any = None
        self.snapshot_event: Any = None
        self.summaries: Any = None
        # The snapshot-thin subscriber and the summaries (newest only) read beside it.
        self.thin: Any = None
        self.progress: Any = None
        self.commands: Any = None
        self.acks: Any = None
        self.control: Any = None
        self.wake: Any = None
        self.current: Snapshot | None = None
        self.closed = False

    def close(self) -> None:
        """Releases the held sample, deletes every port, drops the services, then the node."""
        if self.closed:
            return
        self.closed = True
        if self.current is not None:
            self.current.release()
            self.current = None
        ports = ("snapshots", "thin", "progress", "snapshot_event", "summaries", "commands", "acks", "control", "wake")
        for name in ports:
            port = getattr(self, name)
            setattr(self, name, None)
            if port is not None:
                port.delete()
        self.services.clear()
        self.snapshot_service = None
        self.control_service = None
        self.node = None
        gc.collect()  # ctypes views of responses or samples may sit in reference cycles


def _make_config(prefix: str | None) -> Any:
    cfg = iox2.config.default()
    if prefix is not None:
        try:
            cfg.global_cfg.prefix = iox2.FileName.new(prefix)
        except Exception as e:  # the binding raises its own error types
            raise ValueError(f"prefix `{prefix}`: not a valid file name ({_variant(e)})") from None
    return cfg


def parse_wait(wait: str) -> float:
    """How long a wait polls before it blocks, in seconds, from ``block`` (0), ``spin`` (for
    ever), ``hybrid`` (200 µs) or ``hybrid:US`` (as the Rust clients' ``--wait``)."""
    if wait == "block":
        return 0.0
    if wait == "spin":
        return math.inf
    if wait == "hybrid":
        return 200e-6
    if wait.startswith("hybrid:") and wait[7:].isdigit():
        return int(wait[7:]) * 1e-6
    raise ValueError(f"wait `{wait}`: use block, spin, hybrid or hybrid:MICROSECONDS")


class _Absent(Exception):
    """A service does not exist (yet)."""


def _open(what: str, builder: Any) -> Any:
    """``builder.open()``, its failure classified. The exceptions are raised outside the
    ``except`` clause, so they chain no binding exception: its traceback would hold the builder,
    and through it the node, for as long as the caller keeps the exception."""
    try:
        return builder.open()
    except (iox2.PublishSubscribeOpenError, iox2.EventOpenError, iox2.RequestResponseOpenError) as e:
        variant = _variant(e)
    if variant in _ABSENT:
        raise _Absent(what)
    if variant == "ExceedsMaxNumberOfNodes":
        raise Full(f"as many processes as its {what} service admits")
    raise Incompatible.at_open(what, variant)


def _port(what: str, limit: int, exceeded: str, builder: Any) -> Any:
    """``builder.create()``; ``Full`` naming the limit when the service has as many ports as it
    admits (raised outside the ``except`` clause, as in :func:`_open`)."""
    try:
        return builder.create()
    except Exception as e:
        variant = _variant(e)
    if variant == exceeded:
        raise Full(f"its {limit} {what}")
    raise IpcError(f"{what}: {variant}")


# --------------------------------------------------------------------------------------------
# The client


class Client:
    """A connection to one server instance; make one with :func:`connect`.

    Use it as a context manager, or call :meth:`close`; it is also closed when garbage
    collected and at interpreter exit, so a script that exits leaves no iceoryx2 node behind.
    """

    def __init__(
        self, ports: _Ports, instance: str, prefix: str, client_id: int, request_timeout: float, spin: float = 0.0
    ) -> None:
        self._p = ports
        self._spin = spin
        self._finalizer = weakref.finalize(self, ports.close)
        self.instance = instance
        self.prefix = prefix
        self.client_id = client_id
        self.request_timeout = request_timeout
        self._seq = 0
        self._last: tuple[int, int] | None = None
        self._last_summary: tuple[int, int] | None = None
        self._last_thin: tuple[int, int] | None = None
        # The newest summary a thin reader has seen: (epoch, step, flags).
        self._seen: _Progress | None = None
        self.missed_steps = 0
        self._lockstep_ms: int | None = None
        self._evicted_at: int | None = None
        self._acks: deque[Ack] = deque(maxlen=65536)
        self._server_ids: set[int] = set()
        # Reached through this host's sim-gateway (no server of the instance on this host).
        self._via_gateway = False
        self._asking_gateway = False
        self._info: RunInfo | None = None
        self._recording = False
        # The last lockstep readiness command, sent again while its step does not come, and the
        # answers of those sent again (PROTOCOL.md section 9).
        self._readiness = Readiness()

    # -- lifetime -------------------------------------------------------------------------

    def close(self) -> None:
        """Releases the held snapshot, deletes every port and drops the node. Idempotent."""
        self._finalizer()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` ran."""
        return self._p.closed

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _ports(self) -> _Ports:
        if self._p.closed:
            raise ClosedError()
        return self._p

    # -- information ----------------------------------------------------------------------

    @property
    def info(self) -> RunInfo:
        """The server's run information (from the connect-time ``info`` request)."""
        assert self._info is not None
        return self._info

    @property
    def seq(self) -> int:
        """The seq of the last command sent."""
        return self._seq

    @property
    def joined(self) -> bool:
        """Whether this client is a lockstep participant (as far as it knows)."""
        return self._lockstep_ms is not None

    def status(self) -> RunStatus:
        """The server's status now."""
        return self.request(w.ControlKind.STATUS).status

    # -- control requests -----------------------------------------------------------------

    def request(
        self,
        kind: w.ControlKind | int,
        *,
        arg: int = 0,
        client_id: int = 0,
        policy: w.TimeoutPolicy | int = 0,
        text: str | bytes = b"",
        timeout: float | None = None,
        check: bool = True,
    ) -> Reply:
        """Sends one control request and waits for its answer. Raises
        :class:`~spheretrack.errors.Refused` with the server's message when it is refused
        (unless ``check`` is false). Low level: prefer the named methods."""
        response = self._request_raw(kind, arg=arg, client_id=client_id, policy=policy, text=text, timeout=timeout)
        message = w.decode_text(response.message)
        try:
            code = w.RefusalCode(response.code)
        except ValueError:
            code = w.RefusalCode.MALFORMED if response.ok != 1 else w.RefusalCode.ACCEPTED
        if check and response.ok != 1:
            name = kind.wire_name if isinstance(kind, w.ControlKind) else f"kind {int(kind)}"
            raise Refused(name, message, code)
        return Reply(message, RunStatus.from_wire(response.status), response.ok == 1, code, int(response.client_id))

    def _request_raw(
        self,
        kind: w.ControlKind | int,
        *,
        arg: int = 0,
        client_id: int = 0,
        policy: w.TimeoutPolicy | int = 0,
        text: str | bytes = b"",
        timeout: float | None = None,
    ) -> w.ControlResponse:
        p = self._ports()
        req = w.ControlRequest(kind=int(kind), policy=int(policy), client_id=client_id, arg=arg)
        req.text = w.encode_text(text, f"the text of `{kind}`")
        if int(kind) in (w.ControlKind.REGISTER, w.ControlKind.JOIN):
            # The node id lets the server see this process die (a participant is then removed).
            node = int(p.node.id.value)
            req.node[0], req.node[1] = node & 0xFFFFFFFFFFFFFFFF, node >> 64
        wait = self.request_timeout if timeout is None else timeout

        def send() -> Any:
            try:
                pending = p.control.send_copy(req)
            except Exception as e:
                raise IpcError(f"send the `{kind}` request: {_variant(e)}") from None
            p.wake.notify()
            return pending

        start = time.monotonic()
        next_check = start + _LIVENESS_PERIOD
        pending = send()
        try:
            spins = 0
            while True:
                if pending.number_of_server_connections == 0:
                    # No server received it (one that is still starting: its services exist
                    # before its control port does): send it again. A request that a server
                    # received is never sent twice.
                    if time.monotonic() - start > wait:
                        raise self._silence("control response", wait)
                    time.sleep(0.005)
                    pending.delete()
                    pending = send()
                    continue
                resp = pending.receive()
                if resp is not None:
                    out: w.ControlResponse = _copy(w.ControlResponse, resp.payload_ptr)
                    resp.delete()
                    return out
                now = time.monotonic()
                if now - start > wait:
                    raise self._silence("control response", wait)
                if now >= next_check:
                    next_check = now + _LIVENESS_PERIOD
                    if self._server_gone():
                        raise ServerLost(f"its process is gone (no answer to `{kind}` for {now - start:.2f} s)")
                spins += 1
                time.sleep(0 if spins < 20 else 0.0002)
        finally:
            pending.delete()

    def pause(self) -> Reply:
        """Stop stepping (running or running-to → paused)."""
        return self.request(w.ControlKind.PAUSE)

    def resume(self) -> Reply:
        """Resume stepping (refused once the run reached --until: use step or run_until)."""
        return self.request(w.ControlKind.RESUME)

    def step(self, n: int = 1) -> Reply:
        """Run ``n`` ≥ 1 more steps, then pause."""
        return self.request(w.ControlKind.STEP, arg=int(n))

    def run_until(self, k: int) -> Reply:
        """Run until step ``k`` (after the current step), then pause."""
        return self.request(w.ControlKind.RUN_UNTIL, arg=int(k))

    def reset(self) -> Reply:
        """Back to the scenario's initial state (new epoch; waiting commands are superseded)."""
        return self.request(w.ControlKind.RESET)

    def save(self, path: str | os.PathLike[str]) -> Reply:
        """Save the exact state to ``path``, a file on the server's host. A relative path is made
        absolute here (against this process's working directory), since client and server share
        the host but not their working directories."""
        return self.request(w.ControlKind.SAVE_STATE, text=os.path.abspath(os.fspath(path)))

    def restore(self, path: str | os.PathLike[str]) -> Reply:
        """Restore a state written by :meth:`save` (new epoch)."""
        return self.request(w.ControlKind.RESTORE_STATE, text=os.path.abspath(os.fspath(path)))

    def set_pace(self, pace: str) -> Reply:
        """``"fast"``, ``"realtime"``, ``"realtime:F"`` (F > 0) or ``"lockstep"``."""
        return self.request(w.ControlKind.SET_PACE, text=pace)

    def shutdown(self) -> Reply:
        """Shut the server down cleanly (it answers, then exits with code 0)."""
        return self.request(w.ControlKind.SHUTDOWN)

    def register(self) -> Reply:
        """Register as a command source; starts a new seq sequence. A client that connected
        without an id (``client_id=0``) gets one from the server: :attr:`client_id` then holds it."""
        reply = self.request(w.ControlKind.REGISTER, client_id=self.client_id)
        self._take_id(reply)
        self._seq = 0
        self._readiness.clear()
        return reply

    def join_lockstep(self, deadline_ms: int, policy: w.TimeoutPolicy | str = w.TimeoutPolicy.EVICT) -> Reply:
        """Become a lockstep participant: the server waits up to ``deadline_ms`` each step for
        this client's input or done, then applies ``policy`` (hold, pause, evict or abort). A
        client without an id gets one, as with :meth:`register`."""
        pol = w.TimeoutPolicy.from_wire_name(policy) if isinstance(policy, str) else w.TimeoutPolicy(policy)
        ms = max(1, int(deadline_ms))
        reply = self.request(w.ControlKind.JOIN, client_id=self.client_id, arg=ms, policy=pol)
        if self.client_id == 0:
            self._seq = 0
            self._readiness.clear()
        self._take_id(reply)
        self._lockstep_ms = ms
        self._evicted_at = None
        return reply

    def leave(self) -> Reply:
        """Stop being a lockstep participant (the client stays registered)."""
        reply = self.request(w.ControlKind.LEAVE, client_id=self.client_id)
        self._lockstep_ms = None
        return reply

    def _take_id(self, reply: Reply) -> None:
        if reply.client_id:
            self.client_id = reply.client_id

    # -- snapshots ------------------------------------------------------------------------

    def snapshot(self, timeout: float = 5.0) -> Snapshot:
        """The newest snapshot (after :meth:`record`: the next in order), waiting up to
        ``timeout`` seconds for one newer than the last returned. Releases the previously
        returned snapshot first (the server lends each subscriber one sample at a time).

        Raises :class:`~spheretrack.errors.Evicted` when this lockstep participant was evicted,
        :class:`~spheretrack.errors.ServerLost` when the server's process is gone
        (:class:`~spheretrack.errors.Finished` when it exited at its ``--until`` after this
        client read that step), :class:`~spheretrack.errors.Timeout` when it is alive but sent
        nothing newer (:class:`~spheretrack.errors.NotCarried` when its summaries show it
        stepping all the same: this host does not get the full stream, as behind a
        ``sim-gateway --stream light``; read :meth:`summary` or :meth:`thin_snapshot`).
        A signal other than SIGINT/SIGTERM that interrupts the wait does not end it.
        """
        p = self._ports()
        if p.snapshots is None:
            raise ValueError("snapshot(): this client connected with snapshots=False")
        if p.current is not None:
            p.current.release()
            p.current = None
        return self._wait("snapshot", timeout, lambda: self._receive(p), stream="snapshot")

    def _wait(self, what: str, timeout: float, take: Callable[[], _T | None], stream: str = "") -> _T:
        """``take()`` until it returns something, waiting on the snapshot event (which the server
        notifies after each snapshot and summary) up to ``timeout`` seconds, with the liveness
        and eviction checks of :meth:`snapshot`. ``stream`` (``snapshot``, ``thin`` or
        ``summary``) is what is read, for the end of the run and the account of a silence."""
        p = self._ports()
        seen_before = self._seen
        start = time.monotonic()
        deadline = start + timeout
        next_check = start + _LIVENESS_PERIOD
        while True:
            if self.client_id != 0:
                # Every client receives every client's acks into a 512-deep buffer: take ours
                # out at each look, so a driver that never calls acks() loses none of them.
                self._poll_acks()
            if self._lockstep_ms is not None:
                self._check_evicted()
                newest = {"snapshot": self._last, "thin": self._last_thin, "summary": self._last_summary}
                if stream in newest:
                    self._resend_readiness(newest[stream])
            got = take()
            if got is not None:
                return got
            if stream == "thin":
                self._watch_progress()
            now = time.monotonic()
            if now >= deadline:
                raise self._silence(what, timeout, stream, seen_before)
            if now >= next_check:
                next_check = now + _LIVENESS_PERIOD
                if self._server_gone():
                    ended = self._ended(stream)
                    if ended is not None:
                        raise Finished(ended)
                    raise ServerLost(f"its process is gone (no {what} for {now - start:.2f} s)")
            if now - start < self._spin:
                continue  # poll again (wait="spin" or "hybrid")
            wait = min(deadline - now, next_check - now)
            if self._lockstep_ms is not None:
                wait = min(wait, _RESEND_LOOK)
            failure = None
            try:
                p.snapshot_event.timed_wait(iox2.Duration.from_secs_f64(max(wait, 0.0)))
            except iox2.ListenerWaitError as e:
                failure = e.args[0] if e.args else "?"
            # A signal interrupted the wait (`InterruptSignal`). Python runs its handler about
            # here: SIGINT raises KeyboardInterrupt (and SIGTERM ends the process, or raises
            # SystemExit after exit_on_sigterm()); after any other signal the wait goes on with
            # the remaining deadline.
            if failure is not None and failure != "InterruptSignal":
                raise IpcError(f"wait for a {what}: {failure}")

    def _receive(self, p: _Ports, thin: bool = False) -> Snapshot | None:
        """The newest sample of ``snapshot`` (a recorder: the oldest unread one) or of
        ``snapshot-thin`` as a snapshot if it is new, else None."""
        sub = p.thin if thin else p.snapshots
        recording = self._recording and not thin
        last = self._last_thin if thin else self._last
        sample = sub.receive()
        while sample is not None:
            if not recording and sub.has_samples():
                # Newest only. One sample may be borrowed: drop this one before the next.
                sample.delete()
                sample = sub.receive()
                continue
            header = _copy(w.SnapshotHeader, sample.user_header_ptr)
            key = (int(header.epoch), int(header.step))
            if key != last:
                break
            # Already returned: the history copy a new subscriber gets.
            sample.delete()
            sample = sub.receive() if recording else None
        if sample is None:
            return None
        if thin:
            # Steps between thin snapshots are left out by design, not missed.
            self._last_thin = key
        else:
            if self._last is not None and self._last[0] == key[0] and key[1] > self._last[1] + 1:
                self.missed_steps += key[1] - self._last[1] - 1
            self._last = key
        try:
            view = _view(sample, header)
        except BaseException:
            sample.delete()
            raise
        snap = Snapshot(header, view, sample, _monotonic_ns())
        p.current = snap
        return snap

    def record(self) -> int:
        """From now on :meth:`snapshot` returns every snapshot in order, oldest first, instead
        of the newest: the server keeps up to its ``--snapshot-buffer`` K snapshots for this
        client, so a recorder that looks late still reads every step (more than K behind, it
        misses the oldest, counted in ``missed_steps``). Returns K.

        In lockstep, a recorder that has read snapshot k may send ``done(k + K - 2)``: the
        server then never overwrites a snapshot it has not read, and waits for it only when it
        is that far behind (PROTOCOL.md 3.2)."""
        p = self._ports()
        k = self.info.snapshot_buffer
        if k < 2:
            raise SpheretrackError(
                "the server keeps only the newest snapshot per subscriber: start it with "
                "--snapshot-buffer K (say 256) to record every step without lockstep"
            )
        if p.snapshot_service is None:
            raise ValueError("record(): this client connected with snapshots=False")
        if p.current is not None:
            p.current.release()
            p.current = None
        old, p.snapshots = p.snapshots, None
        old.delete()
        p.snapshots = _port(
            "snapshot subscribers",
            p.snapshot_service.static_config.max_subscribers,
            "ExceedsMaxSupportedSubscribers",
            p.snapshot_service.subscriber_builder().buffer_size(k),
        )
        self._recording = True
        return k

    @property
    def recording(self) -> bool:
        """Whether :meth:`record` made this client read every snapshot in order."""
        return self._recording

    # -- the light stream -----------------------------------------------------------------

    def open_summaries(self) -> None:
        """Subscribes to the ``summary`` service now (the first :meth:`summary` does it
        otherwise): before a join, so that the summary the server publishes for the joining
        client is not missed. The server publishes a summary of every step while the service has
        a subscriber; up to 256 wait in order."""
        p = self._ports()
        if p.summaries is not None:
            return
        node = p.node

        def name(leaf: str) -> Any:
            return iox2.ServiceName.new(f"spheretrack/{self.instance}/{leaf}")

        try:
            service = _open("summary", node.service_builder(name("summary")).publish_subscribe(w.Summary))
            event = None
            if p.snapshot_event is None:
                event = _open("snapshot event", node.service_builder(name("snapshot")).event())
        except _Absent:
            raise IpcError("the server has no summary service (a server older than the light stream?)") from None
        p.services.append(service)
        p.summaries = _port(
            "summary subscribers",
            service.static_config.max_subscribers,
            "ExceedsMaxSupportedSubscribers",
            service.subscriber_builder().buffer_size(_SUMMARY_QUEUE),
        )
        if event is not None:
            p.services.append(event)
            p.snapshot_event = _port(
                "snapshot listeners",
                event.static_config.max_listeners,
                "ExceedsMaxSupportedListeners",
                event.listener_builder(),
            )

    def summary(self, timeout: float = 5.0) -> Summary:
        """The next :class:`Summary`, in order (the light stream: a reader behind a gateway gets
        every step's header and metrics without the agents), waiting up to ``timeout`` seconds;
        subscribes first if :meth:`open_summaries` was not called. Raises as :meth:`snapshot`
        (:class:`~spheretrack.errors.Finished` once the server exited after the summary of its
        until step was read)."""
        self.open_summaries()
        p = self._ports()

        def take() -> Summary | None:
            while True:
                sample = p.summaries.receive()
                if sample is None:
                    return None
                try:
                    s = Summary.from_wire(_copy(w.Summary, sample.payload_ptr))
                finally:
                    sample.delete()
                key = (s.epoch, s.step)
                if key != self._last_summary:
                    self._last_summary = key
                    return s
                # Sent again while lockstep waits (PROTOCOL.md section 9, rule 7): already returned.

        return self._wait("summary", timeout, take, stream="summary")

    # -- the thinned stream ---------------------------------------------------------------

    def open_thin(self) -> None:
        """Subscribes to ``snapshot-thin`` now (the first :meth:`thin_snapshot` does it
        otherwise), and to the summaries that tell its silences apart, newest only (the server
        computes them, a pass over the agents a step, while someone subscribes)."""
        p = self._ports()
        if p.thin is not None:
            return
        node = p.node

        def name(leaf: str) -> Any:
            return iox2.ServiceName.new(f"spheretrack/{self.instance}/{leaf}")

        try:
            thin = _open(
                "snapshot-thin",
                node.service_builder(name("snapshot-thin"))
                .publish_subscribe(iox2.Slice[w.AgentState])
                .user_header(w.SnapshotHeader),
            )
            summary = _open("summary", node.service_builder(name("summary")).publish_subscribe(w.Summary))
            event = None
            if p.snapshot_event is None:
                event = _open("snapshot event", node.service_builder(name("snapshot")).event())
        except _Absent:
            raise IpcError("the server has no snapshot-thin service (a server older than the light stream?)") from None
        p.services.extend([thin, summary])
        p.thin = _port(
            "snapshot-thin readers",
            thin.static_config.max_subscribers,
            "ExceedsMaxSupportedSubscribers",
            thin.subscriber_builder().buffer_size(1),
        )
        p.progress = _port(
            "summary subscribers",
            summary.static_config.max_subscribers,
            "ExceedsMaxSupportedSubscribers",
            summary.subscriber_builder().buffer_size(1),
        )
        if event is not None:
            p.services.append(event)
            p.snapshot_event = _port(
                "snapshot listeners",
                event.static_config.max_listeners,
                "ExceedsMaxSupportedListeners",
                event.listener_builder(),
            )

    def thin_snapshot(self, timeout: float = 5.0) -> Snapshot:
        """The newest snapshot of ``snapshot-thin``: the whole snapshot that the server publishes
        every K steps once ``sim-ctl thin-every K`` was sent, the stream a ``sim-gateway --stream
        light`` carries beside the summaries. Waits up to ``timeout`` seconds for one newer than
        the last returned; subscribes first if :meth:`open_thin` was not called. The same
        zero-copy view as :meth:`snapshot`, under the same rule: the previously returned
        snapshot, of either stream, is released first. Steps between two thin snapshots are not
        counted in ``missed_steps``.

        Raises :class:`~spheretrack.errors.NotCarried` when none comes while the server is there
        (no ``thin-every`` yet, or turned off), :class:`~spheretrack.errors.Finished` when the
        server exited at its ``--until`` after its summaries showed the run finished (the until
        step need not be a multiple of K), and otherwise as :meth:`snapshot`."""
        self.open_thin()
        p = self._ports()
        if p.current is not None:
            p.current.release()
            p.current = None
        return self._wait("thin snapshot (snapshot-thin)", timeout, lambda: self._receive(p, thin=True), stream="thin")

    def _watch_progress(self) -> None:
        """Keeps the newest summary of the thin reader's progress subscriber."""
        p = self._p
        if p.progress is None or p.closed:
            return
        while True:
            sample = p.progress.receive()
            if sample is None:
                return
            try:
                h = _copy(w.Summary, sample.payload_ptr).header
            finally:
                sample.delete()
            self._seen = (int(h.epoch), int(h.step), int(h.flags))

    def _ended(self, stream: str) -> int | None:
        """The last step read on ``stream`` if the run had reached its until step by then (or,
        reading ``snapshot-thin``, if the server's summaries showed it finished); else None."""
        last = {"snapshot": self._last, "thin": self._last_thin, "summary": self._last_summary}.get(stream)
        if last is None or self._info is None:
            return None
        until = self._info.until_step
        seen = self._seen
        if last[1] >= until or (
            stream == "thin" and seen is not None and (bool(seen[2] & w.Flag.FINISHED) or seen[1] >= until)
        ):
            return last[1]
        return None

    def _ask_summary(self, last: tuple[int, int] | None) -> _Progress | None:
        """The newest summary that comes within ``_SUMMARY_ASKED`` to a subscriber opened for the
        question and deleted after (so that the server stops computing them), returned early once
        one is newer than ``last``."""
        p = self._p
        newest: _Progress | None = None
        try:
            service = _open(
                "summary",
                p.node.service_builder(iox2.ServiceName.new(f"spheretrack/{self.instance}/summary")).publish_subscribe(
                    w.Summary
                ),
            )
        except (SpheretrackError, _Absent):
            return None
        sub = None
        try:
            sub = service.subscriber_builder().buffer_size(1).create()
            deadline = time.monotonic() + _SUMMARY_ASKED
            while time.monotonic() < deadline:
                sample = sub.receive()
                while sample is not None:
                    try:
                        h = _copy(w.Summary, sample.payload_ptr).header
                    finally:
                        sample.delete()
                    newest = (int(h.epoch), int(h.step), int(h.flags))
                    sample = sub.receive()
                if newest is not None and (last is None or newest[0] != last[0] or newest[1] > last[1]):
                    break
                # The server notifies the snapshot event after each summary.
                if p.snapshot_event is not None:
                    try:
                        p.snapshot_event.timed_wait(iox2.Duration.from_secs_f64(0.05))
                    except iox2.ListenerWaitError:
                        pass
                else:
                    time.sleep(0.05)
        except Exception:  # the binding raises its own types; a failed question is no answer
            pass
        finally:
            # Ports before the node, always (the node may be dropped right after the error).
            if sub is not None:
                sub.delete()
            del service
        return newest

    # -- commands and acks ----------------------------------------------------------------

    def send(self, u: Sequence[float] | np.ndarray, apply_at_step: int) -> int:
        """Sends ``u`` (3 floats) to drive step ``apply_at_step`` (k → k+1) and the steps after,
        until another input is applied; returns the command's seq. The server checks it and
        acks it (:meth:`acks`)."""
        return self.send_command(w.CommandKind.INPUT, apply_at_step, u)

    def done(self, step: int) -> int:
        """Tells a lockstep server this client is done with ``step`` (no new input); returns the seq."""
        return self.send_command(w.CommandKind.DONE, step)

    def send_command(
        self,
        kind: w.CommandKind | int,
        apply_at_step: int,
        u: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        *,
        seq: int | None = None,
        client_id: int | None = None,
    ) -> int:
        """A raw command (any kind value, any seq: for tests of the server's checks). Without
        ``seq`` the client's next seq is used.

        While joined, an input or done sent with the next seq is this participant's readiness: a
        wait for a snapshot (or summary) that sees neither its step come nor any answer of it for
        a quarter of the deadline (at least 0.1 s) sends it again with the next seq, until the
        deadline (PROTOCOL.md section 9, "A readiness command lost on the way"; logged as a
        warning on the ``spheretrack`` logger). The answers of all its sendings reach
        :meth:`acks` as one, under the seq returned here."""
        own_seq = seq is None and client_id is None
        seq = self._transmit(kind, apply_at_step, u, seq, client_id)
        readiness = int(kind) in (int(w.CommandKind.INPUT), int(w.CommandKind.DONE))
        if own_seq and readiness and self._lockstep_ms is not None:
            newest = self._last or self._last_thin or self._last_summary
            x, y, z = (float(c) for c in u)
            epoch = None if newest is None else newest[0]
            self._readiness.sent(int(kind), int(apply_at_step), (x, y, z), seq, epoch, time.monotonic())
        return seq

    def _transmit(
        self,
        kind: w.CommandKind | int,
        apply_at_step: int,
        u: Sequence[float] | np.ndarray,
        seq: int | None,
        client_id: int | None,
    ) -> int:
        """Sends a command (with the next seq unless ``seq`` is given) and wakes the server."""
        p = self._ports()
        if seq is None:
            self._seq += 1
            seq = self._seq
        x, y, z = (float(c) for c in u)
        cmd = w.TargetCommand(
            client_id=self.client_id if client_id is None else client_id,
            seq=seq & _U64,
            apply_at_step=int(apply_at_step),
            send_ns=_monotonic_ns(),
            kind=int(kind),
        )
        cmd.u[0], cmd.u[1], cmd.u[2] = x, y, z
        try:
            p.commands.send_copy(cmd)
        except Exception as e:
            raise IpcError(f"send a command: {_variant(e)}") from None
        p.wake.notify()
        return seq

    def _resend_readiness(self, last: tuple[int, int] | None) -> None:
        """Sends the last readiness command again when it is due (``last``: the newest snapshot
        or summary of the stream waited on)."""
        assert self._lockstep_ms is not None
        now = time.monotonic()
        due = self._readiness.due(now, self._lockstep_ms / 1000.0, self._seq, last)
        if due is None:
            return
        seq = self._transmit(due.kind, due.apply_at_step, due.u, None, None)
        self._readiness.resent(seq, now)
        kind = "input" if due.kind == int(w.CommandKind.INPUT) else "done"
        _log.warning(
            "lockstep: no step after %s for step %d (seq %d) within %.3f s, and no answer: sent it again as seq %d",
            kind,
            due.apply_at_step,
            due.first,
            due.interval,
            seq,
        )

    def acks(self) -> list[Ack]:
        """The acks of this client's commands that arrived since the last call (eviction notices
        are kept apart: they make :meth:`snapshot` raise :class:`~spheretrack.errors.Evicted`)."""
        self._poll_acks()
        out = list(self._acks)
        self._acks.clear()
        return out

    def wait_ack(self, seq: int, timeout: float = 5.0) -> Ack:
        """Waits for the ack of ``seq``; the other acks that arrive meanwhile stay for :meth:`acks`."""
        start = time.monotonic()
        next_check = start + _LIVENESS_PERIOD
        while True:
            self._poll_acks()
            for a in self._acks:
                # A `lost` notice answers every seq of its range seq..=apply_at_step.
                lost = a.status is w.AckStatus.LOST and a.seq <= seq <= a.apply_at_step
                if a.seq == seq or lost:
                    # A notice answers every seq of its range: it stays for the others, until its last.
                    if not (lost and seq < a.apply_at_step):
                        self._acks.remove(a)
                    return a
            now = time.monotonic()
            if now - start > timeout:
                raise self._silence(f"ack of seq {seq}", timeout)
            if now >= next_check:
                next_check = now + _LIVENESS_PERIOD
                if self._server_gone():
                    raise ServerLost(f"its process is gone (no ack of seq {seq} for {now - start:.2f} s)")
            time.sleep(0.0001)

    def _poll_acks(self) -> None:
        p = self._ports()
        while (sample := p.acks.receive()) is not None:
            ack = _copy(w.CommandAck, sample.payload_ptr)
            sample.delete()
            if self.client_id == 0 or ack.client_id != self.client_id:
                continue
            if ack.status == w.AckStatus.EVICTED:
                self._evicted_at = int(ack.step)
            else:
                given: list[Ack] = []
                self._readiness.answer(Ack.from_wire(ack), given)
                self._acks.extend(given)

    def _check_evicted(self) -> None:
        """Evicted once an eviction notice came (the caller polled the acks)."""
        if self._evicted_at is not None and self._lockstep_ms is not None:
            step, ms = self._evicted_at, self._lockstep_ms
            self._lockstep_ms = None
            self._evicted_at = None
            raise Evicted(step, ms)

    # -- the server's liveness ------------------------------------------------------------

    def _server_nodes(self) -> set[int]:
        """Ids of the live server nodes attached to this instance's control service."""
        names = server_node_names(self.instance)
        ids = set()
        for state in self._p.control_service.nodes:
            if isinstance(state, iox2.NodeState.Alive):
                details = state._0.details
                if details is not None and details.name.as_str() in names:
                    ids.add(state._0.id.value)
        return ids

    def _server_gone(self) -> bool:
        """Whether the server seen at connect has no live node any more (False when unknown)."""
        if not self._server_ids or self._p.closed:
            return False
        try:
            return not (self._server_nodes() & self._server_ids)
        except Exception:
            return False

    def _live_names(self) -> set[str]:
        """Names of the live nodes attached to this instance's control service."""
        names = set()
        for state in self._p.control_service.nodes:
            if isinstance(state, iox2.NodeState.Alive):
                details = state._0.details
                if details is not None:
                    names.add(details.name.as_str())
        return names

    def _gateway_account(self) -> str | None:
        """What this host's sim-gateway says of a silence (it answers control itself while the
        far side is silent, PROTOCOL.md section 3.6); None when the server answers through it."""
        try:
            if f"sim-gateway/{self.instance}" not in self._live_names():
                return "the sim-gateway on this host, through which the server was reached, has exited"
        except Exception:
            return None
        self._asking_gateway = True
        try:
            reply = self.request(w.ControlKind.STATUS, timeout=1.0, check=False)
        except SpheretrackError:
            return "the sim-gateway on this host does not answer either"
        finally:
            self._asking_gateway = False
        return None if reply.ok else f"the sim-gateway on this host says: {reply.message}"

    def _silence(
        self, what: str, waited: float, stream: str = "", seen_before: _Progress | None = None
    ) -> SpheretrackError:
        if self._server_gone():
            return ServerLost(f"no {what} for {waited:g} s and its process is gone")
        if stream in ("snapshot", "thin") and not self._asking_gateway:
            not_carried = self._not_carried(what, waited, stream, seen_before)
            if not_carried is not None:
                return not_carried
        if self._via_gateway and not self._asking_gateway:
            why = self._gateway_account()
            if why is not None:
                return Unreachable(what, waited, why)
        return Timeout(what, waited)

    def _not_carried(self, what: str, waited: float, stream: str, seen_before: _Progress | None) -> NotCarried | None:
        """:class:`NotCarried` when a summary (or, with nothing read yet, an answer to
        ``status``) shows the server there although ``stream`` brought nothing
        (:func:`_not_carried`)."""
        last = self._last if stream == "snapshot" else self._last_thin
        if stream == "snapshot":
            summary = self._ask_summary(last)
        else:
            # Only a summary that came during this wait shows the server stepping now.
            self._watch_progress()
            summary = self._seen if self._seen != seen_before else None
        if summary is None and last is None:
            # A paused server publishes no summary, but answers; and a stream that ever had a
            # snapshot would have handed it over at once (history 1).
            try:
                reply = self.request(w.ControlKind.STATUS, timeout=1.0, check=False)
            except SpheretrackError:
                reply = None
            if reply is not None and reply.ok:
                summary = (reply.status.epoch, reply.status.step, int(reply.status.flags))
        fix = _not_carried(stream, last, summary)
        if fix is None or summary is None:
            return None
        return NotCarried(what, waited, summary[1], fix)

    def __repr__(self) -> str:
        state = "closed" if self.closed else f"step {self._last[1]}" if self._last else "connected"
        return f"<spheretrack.Client instance={self.instance!r} prefix={self.prefix!r} id={self.client_id} {state}>"


def connect(
    instance: str = "default",
    prefix: str | None = None,
    timeout: float = 10.0,
    client_id: int = 0,
    *,
    register: bool = True,
    snapshots: bool = True,
    request_timeout: float = 5.0,
    wait: str = "block",
) -> Client:
    """Connects to the server of ``instance`` under the iceoryx2 ``prefix`` (default ``iox2_``),
    retrying for ``timeout`` seconds while its services do not exist, then checks that it speaks
    this package's protocol (schema and protocol hash) and, for ``client_id`` ≥ 1, registers as
    a command source (unless ``register`` is false). ``client_id`` 0 is a pure observer.
    ``snapshots=False`` opens no snapshot subscriber (a control-only client, not counted against
    ``--max-subscribers``). ``wait`` is how :meth:`Client.snapshot` waits: ``block`` on the
    server's notification (the default), ``spin`` (poll, burning a core), or ``hybrid[:US]``
    (poll for US µs, 200 by default, then block), as the Rust clients' ``--wait``.

    Raises :class:`~spheretrack.errors.NotFound`, :class:`~spheretrack.errors.Full`,
    :class:`~spheretrack.errors.Incompatible`, :class:`~spheretrack.errors.Timeout` or
    :class:`~spheretrack.errors.ServerLost`.
    """
    if not instance or "/" in instance:
        raise ValueError(f"instance `{instance}`: must be non-empty and contain no `/`")
    if not 0 <= client_id <= _U64:
        raise ValueError(f"client_id {client_id}: must be a u64")
    spin = parse_wait(wait)
    iox2.set_log_level(iox2.LogLevel.Error)
    cfg = _make_config(prefix)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(f"spheretrack-py-{client_id}"))
        .config(cfg)
        # The package never calls Node.wait or a WaitSet; Python keeps its own signal handling.
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    start = time.monotonic()
    ports = _Ports(node)
    client = Client(ports, instance, prefix or DEFAULT_PREFIX, client_id, request_timeout, spin)
    try:
        _open_ports(node, ports, instance, prefix or DEFAULT_PREFIX, timeout, snapshots)
        client._server_ids = client._server_nodes()
        names = client._live_names()
        client._via_gateway = f"sim-gateway/{instance}" in names and f"sim-server-{instance}" not in names
        left = max(timeout - (time.monotonic() - start), 1.0)
        resp = client._request_raw(w.ControlKind.INFO, timeout=left)
        if resp.protocol_hash != w.PROTOCOL_HASH or resp.schema != w.SCHEMA:
            raise Incompatible(resp.protocol_hash, w.PROTOCOL_HASH, resp.schema, w.SCHEMA)
        client._info = RunInfo.from_wire(resp.info)
        if client_id != 0 and register:
            client.register()
    except BaseException as e:
        # Release the node now, not when the caller drops the exception: the frames of its
        # traceback hold references to it.
        del node
        client.close()
        _clear_frames(e)
        gc.collect()
        raise
    return client


def _clear_frames(e: BaseException | None) -> None:
    """Clears the locals of the finished frames of ``e``'s traceback and of the exceptions it
    chains (a service object in one of them would keep the node alive)."""
    seen: set[int] = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        traceback.clear_frames(e.__traceback__)
        for chained in (e.__cause__,):
            if chained is not None:
                _clear_frames(chained)
        e = e.__context__


def _server_alive(config: Any, instance: str) -> bool:
    """Whether a live server node of ``instance`` exists in the prefix of ``config``."""
    names = server_node_names(instance)
    for state in iox2.Node.list(iox2.ServiceType.Ipc, config):
        if isinstance(state, iox2.NodeState.Alive):
            details = state._0.details
            if details is not None and details.name.as_str() in names:
                return True
    return False


def _open_ports(node: Any, ports: _Ports, instance: str, prefix: str, timeout: float, snapshots: bool) -> None:
    def name(leaf: str) -> Any:
        return iox2.ServiceName.new(f"spheretrack/{instance}/{leaf}")

    start = time.monotonic()
    while True:
        try:
            # A killed server's services stay in shared memory until the next server of the
            # prefix cleans them up: without a live server node, they count as absent.
            if not _server_alive(node.config, instance):
                raise _Absent("server")
            control = _open(
                "control",
                node.service_builder(name("control")).request_response(w.ControlRequest, w.ControlResponse),
            )
            snapshot = snapshot_event = None
            if snapshots:
                snapshot = _open(
                    "snapshot",
                    node.service_builder(name("snapshot"))
                    .publish_subscribe(iox2.Slice[w.AgentState])
                    .user_header(w.SnapshotHeader),
                )
                snapshot_event = _open("snapshot event", node.service_builder(name("snapshot")).event())
            commands = _open("commands", node.service_builder(name("commands")).publish_subscribe(w.TargetCommand))
            acks = _open("acks", node.service_builder(name("acks")).publish_subscribe(w.CommandAck))
            wake = _open("wake event", node.service_builder(name("wake")).event())
            break
        except _Absent:
            if time.monotonic() - start >= timeout:
                raise NotFound(instance, prefix, timeout) from None
            time.sleep(0.02)
    ports.services = [s for s in (control, snapshot, snapshot_event, commands, acks, wake) if s is not None]
    ports.control_service = control
    ports.snapshot_service = snapshot
    # A full service is not a missing server: say which limit was hit.
    if snapshot is not None:
        assert snapshot_event is not None
        ports.snapshots = _port(
            "snapshot subscribers",
            snapshot.static_config.max_subscribers,
            "ExceedsMaxSupportedSubscribers",
            # One queued snapshot, the newest, whatever the service allows a recorder.
            snapshot.subscriber_builder().buffer_size(1),
        )
        ports.snapshot_event = _port(
            "snapshot listeners",
            snapshot_event.static_config.max_listeners,
            "ExceedsMaxSupportedListeners",
            snapshot_event.listener_builder(),
        )
    ports.commands = _port(
        "command publishers",
        commands.static_config.max_publishers,
        "ExceedsMaxSupportedPublishers",
        commands.publisher_builder(),
    )
    ports.acks = _port(
        "ack subscribers", acks.static_config.max_subscribers, "ExceedsMaxSupportedSubscribers", acks.subscriber_builder()
    )
    ports.control = _port(
        "control clients", control.static_config.max_clients, "ExceedsMaxSupportedClients", control.client_builder()
    )
    ports.wake = _port(
        "wake notifiers", wake.static_config.max_notifiers, "ExceedsMaxSupportedNotifiers", wake.notifier_builder()
    )


def fit_decay_rate(
    samples: Iterable[tuple[float, float]], t0: float, t1: float
) -> tuple[float, int] | None:
    """The decay rate of d(t) on ``[t0, t1]``: least squares of ln d against t, rate = −slope
    (as ``sim_core::fit_decay_rate``). Returns (rate, samples used), or None with fewer than
    two usable samples (d > 0 and finite)."""
    n = 0
    st = sy = stt = sty = 0.0
    for t, y in samples:
        if t0 <= t <= t1 and y > 0.0 and math.isfinite(y):
            ly = math.log(y)
            n += 1
            st += t
            sy += ly
            stt += t * t
            sty += t * ly
    if n < 2:
        return None
    denom = n * stt - st * st
    if denom == 0.0:
        return None
    return -(n * sty - st * sy) / denom, n
