"""The wire types of PROTOCOL.md section 4 as ``ctypes`` mirrors, its enums (section 5), and the
protocol hash recomputed from these very mirrors (section 2).

Nothing here talks to iceoryx2. The hash is computed from the mirrors' own ``ctypes`` layout
(offsets, sizes, alignments, field names and types) and the enum tables below, with the
canonical-layout recipe of PROTOCOL.md section 2, so a mirror that drifts from the server's
layout changes :data:`PROTOCOL_HASH` and fails the compatibility check at connect time.
"""

from __future__ import annotations

import ctypes
import enum
from typing import Any

#: The schema this package implements (PROTOCOL.md, "Current version").
SCHEMA = 3

#: The protocol hash PROTOCOL.md states for schema 3. :data:`PROTOCOL_HASH` is computed from the
#: mirrors; a test checks that the two agree.
SPEC_PROTOCOL_HASH = 0xE368C7301641538B

TEXT_LEN = 192
NAME_LEN = 64
MAX_SOURCES = 8

_u8 = ctypes.c_uint8
_u32 = ctypes.c_uint32
_u64 = ctypes.c_uint64
_f64 = ctypes.c_double


class _Wire(ctypes.Structure):
    """A wire struct: ``_type_name_`` is its iceoryx2 type name."""

    _type_name_ = ""

    @classmethod
    def type_name(cls) -> str:
        """The iceoryx2 type name every side uses (``spheretrack::Name``)."""
        return cls._type_name_


class AgentState(_Wire):
    """One agent: position ``q`` then velocity ``p`` (48 bytes)."""

    _type_name_ = "spheretrack::AgentState"
    _fields_ = [("q", _f64 * 3), ("p", _f64 * 3)]


class LastApplied(_Wire):
    """The last applied input of one source."""

    _type_name_ = "spheretrack::LastApplied"
    _fields_ = [("client_id", _u64), ("seq", _u64), ("step", _u64)]


class SnapshotHeader(_Wire):
    """The user header of every snapshot; the N agents follow as the slice payload."""

    _type_name_ = "spheretrack::SnapshotHeader"
    _fields_ = [
        ("schema", _u32),
        ("flags", _u32),
        ("step", _u64),
        ("t", _f64),
        ("dt", _f64),
        ("n", _u64),
        ("state_hash", _u64),
        ("publish_ns", _u64),
        ("epoch", _u64),
        ("target_q", _f64 * 3),
        ("target_p", _f64 * 3),
        ("u", _f64 * 3),
        ("last_applied", LastApplied * MAX_SOURCES),
        ("frame", _f64 * 9),
        ("anchor", _f64 * 3),
        ("dissipated", _f64),
    ]


class TargetCommand(_Wire):
    """A command: an input ``u`` for step ``apply_at_step``, or "done"."""

    _type_name_ = "spheretrack::TargetCommand"
    _fields_ = [
        ("client_id", _u64),
        ("seq", _u64),
        ("apply_at_step", _u64),
        ("u", _f64 * 3),
        ("send_ns", _u64),
        ("kind", _u32),
        ("_pad", _u32),
    ]


class CommandAck(_Wire):
    """The server's answer to one command (or an eviction notice)."""

    _type_name_ = "spheretrack::CommandAck"
    _fields_ = [
        ("client_id", _u64),
        ("seq", _u64),
        ("apply_at_step", _u64),
        ("step", _u64),
        ("send_ns", _u64),
        ("status", _u32),
        ("_pad", _u32),
    ]


class ControlRequest(_Wire):
    """A control request."""

    _type_name_ = "spheretrack::ControlRequest"
    _fields_ = [
        ("kind", _u32),
        ("policy", _u32),
        ("client_id", _u64),
        ("arg", _u64),
        ("text", _u8 * TEXT_LEN),
        ("node", _u64 * 2),
    ]


class RunInfo(_Wire):
    """The run information (wire form; :class:`spheretrack.RunInfo` is the typed one)."""

    _type_name_ = "spheretrack::RunInfo"
    _fields_ = [
        ("n", _u64),
        ("dt", _f64),
        ("start_step", _u64),
        ("until_step", _u64),
        ("model", _u32),
        ("law", _u32),
        ("cooperation", _u32),
        ("target_law", _u32),
        ("sigma", _f64),
        ("beta", _f64),
        ("c_q", _f64),
        ("c_p", _f64),
        ("psi", _f64),
        ("k0", _f64),
        ("target_a", _f64),
        ("target_u", _f64 * 3),
        ("max_u", _f64),
        ("max_subscribers", _u32),
        ("snapshot_buffer", _u32),
        ("snapshot_bytes", _u64),
        ("scenario", _u8 * NAME_LEN),
    ]


class RunStatus(_Wire):
    """The run status (wire form; :class:`spheretrack.RunStatus` is the typed one)."""

    _type_name_ = "spheretrack::RunStatus"
    _fields_ = [
        ("step", _u64),
        ("t", _f64),
        ("state_hash", _u64),
        ("epoch", _u64),
        ("flags", _u32),
        ("run_state", _u32),
        ("stop_at", _u64),
        ("pace", _u32),
        ("_pad", _u32),
        ("pace_factor", _f64),
        ("overruns", _u64),
        ("clients", _u64),
        ("participants", _u64),
        ("waiting_for", _u64),
        ("journal", _u32),
        ("when_empty", _u32),
        ("lost", _u64),
    ]


class ControlResponse(_Wire):
    """The answer to a control request."""

    _type_name_ = "spheretrack::ControlResponse"
    _fields_ = [
        ("ok", _u32),
        ("schema", _u32),
        ("protocol_hash", _u64),
        ("status", RunStatus),
        ("info", RunInfo),
        ("message", _u8 * TEXT_LEN),
        ("code", _u32),
        ("_pad", _u32),
        ("client_id", _u64),
    ]


class Summary(_Wire):
    """The light stream (service ``summary``): a snapshot's header and its state's metrics."""

    _type_name_ = "spheretrack::Summary"
    _fields_ = [
        ("header", SnapshotHeader),
        ("d", _f64),
        ("d_p", _f64),
        ("energy", _f64),
        ("norm_drift", _f64),
        ("tangent_drift", _f64),
    ]


class RelayTag(_Wire):
    """The user header of a control request or response carried between two gateways."""

    _type_name_ = "spheretrack::RelayTag"
    _fields_ = [
        ("gateway", _u64),
        ("id", _u64),
        ("held_epoch", _u64),
        ("held_step", _u64),
        ("missed", _u64),
        ("flags", _u32),
        ("_pad", _u32),
    ]


#: Every wire type, in the order of PROTOCOL.md section 4 (the order of the canonical layout).
TYPES: tuple[type[_Wire], ...] = (
    AgentState,
    LastApplied,
    SnapshotHeader,
    TargetCommand,
    CommandAck,
    ControlRequest,
    RunInfo,
    RunStatus,
    ControlResponse,
    Summary,
    RelayTag,
)


class WireEnum(enum.IntEnum):
    """An enum that travels as a u32. Member ``NON_FINITE`` has the wire name ``non-finite``."""

    @property
    def wire_name(self) -> str:
        """The name PROTOCOL.md, command lines and journals use."""
        assert self.name is not None
        return self.name.lower().replace("_", "-")

    @classmethod
    def from_wire_name(cls, name: str) -> Any:
        """The member with this wire name; ``ValueError`` names the valid ones."""
        for m in cls:
            if m.wire_name == name:
                return m
        valid = ", ".join(m.wire_name for m in cls)
        raise ValueError(f"{cls.__name__} `{name}`: use {valid}")

    def __str__(self) -> str:
        return self.wire_name


class CommandKind(WireEnum):
    """What a command carries."""

    INPUT = 0
    DONE = 1


class AckStatus(WireEnum):
    """The outcome of a command (PROTOCOL.md section 5)."""

    APPLIED = 0
    LATE = 1
    NON_FINITE = 2
    ABOVE_BOUND = 3
    UNKNOWN_CLIENT = 4
    BUILTIN_CONTROL = 5
    SUPERSEDED = 6
    QUEUE_FULL = 7
    BAD_KIND = 8
    STALE_SEQ = 9
    EVICTED = 10
    LOST = 11

    @property
    def reason(self) -> str:
        """What it means, for people (the spec's meaning column)."""
        return _ACK_REASONS[self]


_ACK_REASONS = {
    AckStatus.APPLIED: "applied",
    AckStatus.LATE: "late: its step had already run",
    AckStatus.NON_FINITE: "u is not finite",
    AckStatus.ABOVE_BOUND: "|u| is above the server's --max-u",
    AckStatus.UNKNOWN_CLIENT: "unknown client id: register first",
    AckStatus.BUILTIN_CONTROL: "the server drives the target itself (--target-control builtin)",
    AckStatus.SUPERSEDED: "superseded by another input for the same step, or by a reset/restore",
    AckStatus.QUEUE_FULL: "too many commands waiting for future steps",
    AckStatus.BAD_KIND: "unknown command kind",
    AckStatus.STALE_SEQ: "sequence number not above the last accepted one",
    AckStatus.EVICTED: "evicted from lockstep: it missed its deadline (policy evict); join again to go on",
    AckStatus.LOST: "never reached the server: seqs seq..=apply_at_step were lost from the commands buffer",
}


class ControlKind(WireEnum):
    """What a control request asks for."""

    STATUS = 1
    INFO = 2
    PAUSE = 3
    RESUME = 4
    STEP = 5
    RUN_UNTIL = 6
    RESET = 7
    SAVE_STATE = 8
    RESTORE_STATE = 9
    SET_PACE = 10
    SHUTDOWN = 11
    REGISTER = 12
    JOIN = 13
    LEAVE = 14
    THIN_EVERY = 15


class RefusalCode(WireEnum):
    """Why a control request was refused (``ControlResponse.code``), for programs."""

    ACCEPTED = 0
    MALFORMED = 1
    INVALID_VALUE = 2
    WRONG_STATE = 3
    UNKNOWN_CLIENT = 4
    FILE_ERROR = 5
    BAD_FILE = 6
    LIMIT = 7
    UNAVAILABLE = 8


class TimeoutPolicy(WireEnum):
    """What a lockstep server does when a participant misses its deadline."""

    HOLD = 0
    PAUSE = 1
    EVICT = 2
    ABORT = 3


class PaceKind(WireEnum):
    """The pace the server steps at."""

    FAST = 0
    REALTIME = 1
    LOCKSTEP = 2


class RunState(WireEnum):
    """What the server is doing."""

    RUNNING = 0
    RUNNING_TO = 1
    PAUSED = 2
    FINISHED = 3
    STOPPING = 4


class JournalState(WireEnum):
    """The state of the server's journal (``RunStatus.journal``)."""

    OFF = 0
    RECORDING = 1
    STOPPED = 2


class WhenEmpty(WireEnum):
    """What a lockstep server does once its last participant is gone (``--when-empty``)."""

    WAIT = 0
    RUN = 1
    PAUSE = 2


class ModelKind(WireEnum):
    """The model's geometry."""

    SPHERE = 0
    FLAT = 1


class LawKind(WireEnum):
    """The agents' extra control law."""

    NONE = 0
    PAPER = 1
    EXACT = 2
    TARGET = 3


class CooperationKind(WireEnum):
    """How the agents cooperate."""

    MEAN_FIELD = 0
    CONSTANT = 1
    CUCKER_SMALE = 2


class TargetLawKind(WireEnum):
    """Who drives the target, and how."""

    PERIODIC = 0
    CONSTANT = 1
    EXTERNAL = 2


class Flag(enum.IntFlag):
    """The bits of ``flags`` in snapshots and statuses."""

    PAUSED = 1
    FINISHED = 2
    EXTERNAL = 4

    @property
    def wire_name(self) -> str:
        """The name in PROTOCOL.md (single bits only)."""
        return (self.name or str(int(self))).lower()


#: Every wire enum, in the order of PROTOCOL.md section 5.
ENUMS: tuple[type[WireEnum] | type[Flag], ...] = (
    CommandKind,
    AckStatus,
    ControlKind,
    RefusalCode,
    TimeoutPolicy,
    PaceKind,
    RunState,
    JournalState,
    WhenEmpty,
    ModelKind,
    LawKind,
    CooperationKind,
    TargetLawKind,
    Flag,
)

_SCALARS = {
    ctypes.c_uint8: "u8",
    ctypes.c_uint32: "u32",
    ctypes.c_uint64: "u64",
    ctypes.c_double: "f64",
}


def rust_type(t: Any) -> str:
    """The type of a mirror field as PROTOCOL.md's tables write it (``[f64; 3]``, ``RunStatus``)."""
    if isinstance(t, type) and issubclass(t, ctypes.Array):
        return f"[{rust_type(t._type_)}; {t._length_}]"
    if isinstance(t, type) and issubclass(t, _Wire):
        return t.__name__
    for scalar, name in _SCALARS.items():
        if t is scalar:
            return name
    raise TypeError(f"no wire name for {t!r}")


def canonical_layout() -> str:
    """The canonical layout text of PROTOCOL.md section 2, computed from the mirrors above."""
    lines = [f"schema {SCHEMA}"]
    for t in TYPES:
        lines.append(f"type {t.__name__} {t.type_name()} {ctypes.sizeof(t)} {ctypes.alignment(t)}")
        fields = sorted(t._fields_, key=lambda f: getattr(t, f[0]).offset)
        for field in fields:
            name, ftype = field[0], field[1]
            desc = getattr(t, name)
            lines.append(f"  field {name} {desc.offset} {desc.size} {rust_type(ftype)}")
    for e in ENUMS:
        lines.append(f"enum {e.__name__}")
        for member in e:
            lines.append(f"  value {int(member)} {member.wire_name}")
    return "".join(line + "\n" for line in lines)


def fnv1a64(data: bytes) -> int:
    """64-bit FNV-1a of ``data``."""
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


#: The protocol hash of the mirrors in this module (computed, not pinned).
PROTOCOL_HASH = fnv1a64(canonical_layout().encode("utf-8"))


def encode_text(text: str | bytes, what: str) -> Any:
    """``text`` NUL-padded into a 192-byte field; ``ValueError`` when it does not fit."""
    raw = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    if len(raw) > TEXT_LEN:
        raise ValueError(f"{what}: {len(raw)} bytes do not fit the {TEXT_LEN}-byte text field")
    field = (_u8 * TEXT_LEN)()
    ctypes.memmove(field, raw, len(raw))
    return field


def decode_text(field: Any) -> str:
    """A NUL-padded UTF-8 text field as ``str`` (invalid bytes replaced: for people only)."""
    raw = bytes(field)
    end = raw.find(b"\0")
    return (raw if end < 0 else raw[:end]).decode("utf-8", errors="replace")
