"""spheretrack: a Python client of ``sim-server serve`` over iceoryx2 shared memory.

Connect to a running server, read every step's snapshot as a zero-copy NumPy view, drive the
target with commands, send control requests and take part in lockstep::

    import spheretrack

    with spheretrack.connect("default", client_id=7) as client:
        client.join_lockstep(deadline_ms=500, policy="evict")
        for _ in range(100):
            with client.snapshot(timeout=2.0) as s:        # snapshot k, zero-copy
                assert spheretrack.state_hash(s) == s.state_hash
                d = spheretrack.distance(s)                 # max_i |q_i - q_target|
                client.send([0.0, 0.0, 0.5], s.step)       # drives step k -> k+1

The wire protocol is PROTOCOL.md at the repository root; this package implements schema
:data:`SCHEMA` with protocol hash :data:`PROTOCOL_HASH` (computed from its own type mirrors).
"""

from __future__ import annotations

import signal as _signal
import sys as _sys
from typing import Any

import numpy as _np

from ._hash import reference_state_hash, state_hash, state_hash_arrays
from ._wire import (
    PROTOCOL_HASH,
    SCHEMA,
    AckStatus,
    CommandKind,
    ControlKind,
    CooperationKind,
    Flag,
    LawKind,
    JournalState,
    ModelKind,
    PaceKind,
    RefusalCode,
    RunState,
    TargetLawKind,
    TimeoutPolicy,
    WhenEmpty,
    canonical_layout,
)
from .client import Ack, Client, Reply, RunInfo, RunStatus, Snapshot, Summary, connect, fit_decay_rate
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

__version__ = "0.1.0"

__all__ = [
    "PROTOCOL_HASH",
    "SCHEMA",
    "Ack",
    "AckStatus",
    "Client",
    "ClosedError",
    "CommandKind",
    "ControlKind",
    "CooperationKind",
    "Evicted",
    "Finished",
    "Flag",
    "Full",
    "Incompatible",
    "IpcError",
    "JournalState",
    "LawKind",
    "ModelKind",
    "NotCarried",
    "NotFound",
    "PaceKind",
    "RefusalCode",
    "Refused",
    "ReleasedError",
    "Reply",
    "RunInfo",
    "RunState",
    "RunStatus",
    "ServerLost",
    "Snapshot",
    "SpheretrackError",
    "Summary",
    "TargetLawKind",
    "TimeoutPolicy",
    "WhenEmpty",
    "Timeout",
    "Unreachable",
    "canonical_layout",
    "connect",
    "distance",
    "exit_on_sigterm",
    "fit_decay_rate",
    "reference_state_hash",
    "state_hash",
    "state_hash_arrays",
]


def distance(snapshot: Any) -> float:
    """d = max_i |q_i − q_γ|, the paper's rendezvous measure (0 for N = 0)."""
    q = snapshot.q
    if len(q) == 0:
        return 0.0
    diff = q - snapshot.target_q
    return float(_np.sqrt(_np.einsum("ij,ij->i", diff, diff).max()))


def exit_on_sigterm() -> None:
    """Makes SIGTERM end the program like SIGINT does (``SystemExit(143)`` raised in the main
    thread), so ``with`` blocks, ``close()`` and the exit hooks run and no iceoryx2 node is left
    behind. Python's default for SIGTERM is to die at once, which leaves the node's files for
    the next process of the prefix to clean up."""

    def _handler(signum: int, frame: Any) -> None:
        _sys.exit(128 + signum)

    _signal.signal(_signal.SIGTERM, _handler)
