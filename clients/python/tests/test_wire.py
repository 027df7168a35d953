"""The ctypes mirrors against PROTOCOL.md: every type table, every enum table, the canonical
layout and the protocol hash (no server needed)."""

from __future__ import annotations

import ctypes
import re

import pytest

import spheretrack
from spheretrack import _wire as w

from conftest import REPO

SPEC = (REPO / "PROTOCOL.md").read_text(encoding="utf-8")


def spec_types() -> dict[str, tuple[str, int, int, list[tuple[int, int, str, str]]]]:
    """name -> (type name, size, align, [(offset, size, field, type)]) from section 4."""
    out = {}
    for m in re.finditer(
        r"^### `(\w+)`\nType name `([\w:]+)`, size (\d+), align (\d+)\.\n(.*?)(?=^### |^## )",
        SPEC,
        re.S | re.M,
    ):
        rows = re.findall(r"^\| (\d+) \| (\d+) \| (\w+) \| ([^|]+?) \|", m.group(5), re.M)
        out[m.group(1)] = (
            m.group(2),
            int(m.group(3)),
            int(m.group(4)),
            [(int(o), int(s), f, t.strip()) for o, s, f, t in rows],
        )
    return out


def spec_enums() -> dict[str, list[tuple[int, str]]]:
    """name -> [(value, name)] from section 5."""
    out = {}
    for m in re.finditer(r"^### enum `(\w+)` \(u32\)\n(.*?)(?=^### |^## )", SPEC, re.S | re.M):
        out[m.group(1)] = [(int(v), n) for v, n in re.findall(r"^\| (\d+) \| ([\w-]+) \|", m.group(2), re.M)]
    return out


def test_every_type_mirror_matches_its_table() -> None:
    types = spec_types()
    assert [t.__name__ for t in w.TYPES] == list(types), "the same types in the same order"
    for t in w.TYPES:
        type_name, size, align, fields = types[t.__name__]
        assert t.type_name() == type_name
        assert (ctypes.sizeof(t), ctypes.alignment(t)) == (size, align), t.__name__
        mine = [(getattr(t, f[0]).offset, getattr(t, f[0]).size, f[0], w.rust_type(f[1])) for f in t._fields_]
        assert mine == fields, t.__name__
        end = 0
        for offset, fsize, name, _ in mine:  # explicit padding: the fields tile the type
            assert offset == end, f"{t.__name__}.{name}: a hole before it"
            end = offset + fsize
        assert end == size


def test_every_enum_matches_its_table() -> None:
    enums = spec_enums()
    assert [e.__name__ for e in w.ENUMS] == list(enums)
    for e in w.ENUMS:
        assert [(int(m), m.wire_name) for m in e] == enums[e.__name__], e.__name__  # type: ignore[attr-defined]


def test_ack_reasons_are_the_spec_meanings() -> None:
    section = SPEC[SPEC.index("### enum `AckStatus`") :]
    for status in spheretrack.AckStatus:
        reason = status.reason.replace("|", "\\|")  # Markdown escapes | in a table cell
        assert f"| {int(status)} | {status.wire_name} | {reason} |" in section


def test_the_protocol_hash_computed_from_the_mirrors_is_the_spec_value() -> None:
    current = re.search(r"\*\*Current version:\*\* schema `(\d+)`, protocol_hash `0x([0-9a-f]+)`", SPEC)
    assert current, "PROTOCOL.md states its current version"
    assert int(current.group(1)) == spheretrack.SCHEMA == w.SCHEMA
    assert int(current.group(2), 16) == w.SPEC_PROTOCOL_HASH == spheretrack.PROTOCOL_HASH
    excerpt = re.search(r"```text canonical-layout\n(.*?)```", SPEC, re.S)
    assert excerpt and spheretrack.canonical_layout().startswith(excerpt.group(1))


def test_the_hash_sees_a_reordered_mirror() -> None:
    # What iceoryx2 cannot catch at open (same size, other field order) changes the hash.
    class Swapped(w._Wire):
        _type_name_ = "spheretrack::AgentState"
        _fields_ = [("p", ctypes.c_double * 3), ("q", ctypes.c_double * 3)]

    Swapped.__name__ = "AgentState"
    original = w.TYPES
    try:
        w.TYPES = (Swapped, *original[1:])
        assert w.fnv1a64(w.canonical_layout().encode()) != w.SPEC_PROTOCOL_HASH
    finally:
        w.TYPES = original
    assert w.fnv1a64(w.canonical_layout().encode()) == w.SPEC_PROTOCOL_HASH


def test_text_fields_are_nul_padded_utf8_and_refuse_overlong_text() -> None:
    field = w.encode_text("realtime:2", "pace")
    assert bytes(field).rstrip(b"\0") == b"realtime:2" and len(bytes(field)) == 192
    assert w.decode_text(field) == "realtime:2"
    with pytest.raises(ValueError, match="192-byte"):
        w.encode_text("x" * 193, "path")


def test_wire_names_round_trip() -> None:
    assert spheretrack.TimeoutPolicy.from_wire_name("evict") is spheretrack.TimeoutPolicy.EVICT
    assert spheretrack.RunState.RUNNING_TO.wire_name == "running-to"
    with pytest.raises(ValueError, match="hold, pause, evict, abort"):
        spheretrack.TimeoutPolicy.from_wire_name("wait")
