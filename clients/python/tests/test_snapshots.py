"""Snapshots: bit for bit the headless run, the state hash recomputed in NumPy equals the server's,
and the agents are a view of the shared-memory sample, not a copy."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

import numpy as np
import pytest

import spheretrack

from conftest import Servers, binary


def headless_states(folder: Path, scenario: str, until: str, every: str, *sets: str) -> dict[int, np.ndarray]:
    """step -> (N + 1, 6) array (row 0 the target) from ``sim-server run --states``."""
    states = folder / "states.csv"
    args = [str(binary("sim-server")), "run", "--scenario", scenario, "--until", until, "--every", every, "--quiet"]
    for s in sets:
        args += ["--set", s]
    subprocess.run([*args, "--states", str(states)], check=True, capture_output=True, timeout=60)
    rows: dict[int, list[list[float]]] = {}
    with open(states) as f:
        for r in csv.DictReader(f):
            body = r["body"]
            values = [float(r[k]) for k in ("qx", "qy", "qz", "px", "py", "pz")]  # exact round trip
            entry = rows.setdefault(int(r["step"]), [])
            # The target first, then the agents in index order.
            assert body == ("target" if not entry else str(len(entry) - 1)), r
            entry.append(values)
    return {k: np.array(v) for k, v in rows.items()}


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def test_lockstep_snapshots_equal_the_headless_run_bit_for_bit(servers: Servers, tmp_path: Path) -> None:
    expected = headless_states(tmp_path, "paper-complete-exact", "3", "0.1")
    assert len(expected) == 31
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "3")
    seen = {}
    with server.connect(client_id=4) as client:
        client.join_lockstep(5000, "abort")
        while True:
            s = client.snapshot(timeout=10.0)
            assert spheretrack.state_hash(s) == s.state_hash, f"step {s.step}"
            assert s.n == 6 and s.agents.shape == (6, 6)
            if s.step in expected:
                seen[s.step] = np.vstack([np.r_[s.target_q, s.target_p], s.agents])
            if s.finished:
                break
            client.done(s.step)
        assert client.missed_steps == 0
        assert s.step == 300 and s.t == 3.0
    assert sorted(seen) == sorted(expected)
    for step, state in expected.items():
        assert np.array_equal(bits(seen[step]), bits(state)), f"step {step} differs"


def test_the_numpy_hash_equals_the_server_hash_over_many_chunks(servers: Servers) -> None:
    # 2500 agents: two full chunks of 1024 and a short one (452 agents, a partial lane block).
    server = servers.start("--scenario", "large-random", "--set", "random.n=2500", "--paused")
    with server.connect() as client:
        for k in range(3):
            s = client.snapshot(timeout=10.0)
            assert s.n == 2500
            vectorised = spheretrack.state_hash(s)
            reference = spheretrack.reference_state_hash(s.target_q, s.target_p, s.q, s.p)
            assert vectorised == reference == s.state_hash == client.status().state_hash
            client.step(1)


def test_the_agents_are_a_read_only_view_of_the_shared_memory_sample(servers: Servers) -> None:
    server = servers.start("--scenario", "large-random", "--set", "random.n=20000", "--paused")
    with server.connect() as client:
        s = client.snapshot(timeout=10.0)
        a = s.agents
        assert a.shape == (20000, 6) and a.dtype == np.float64
        assert not a.flags.owndata and not a.flags.writeable
        with pytest.raises(ValueError):
            a.flags.writeable = True  # the buffer itself is read-only
        with pytest.raises(ValueError):
            a[0, 0] = 1.0
        assert np.shares_memory(s.q, a) and np.shares_memory(s.p, a)
        # The address lies in a mapping of one of the server's /dev/shm segments of this prefix.
        address = a.__array_interface__["data"][0]
        mapping = mapped_file(address)
        assert mapping is not None and mapping.startswith(f"/dev/shm/{server.prefix}"), mapping
        assert mapped_file(s.copy().agents.__array_interface__["data"][0]) != mapping


def mapped_file(address: int) -> str | None:
    """The file mapped at ``address`` in this process (from /proc/self/maps)."""
    for line in Path("/proc/self/maps").read_text().splitlines():
        parts = line.split(maxsplit=5)
        lo, hi = (int(x, 16) for x in parts[0].split("-"))
        if lo <= address < hi:
            return parts[5] if len(parts) == 6 else ""
    return None


def test_header_fields_are_typed_and_consistent(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused", "--target-control", "external")
    with server.connect() as client:
        info = client.info
        assert info.scenario == "paper-complete-exact" and info.n == 6 and info.dt == 0.01
        assert info.law is spheretrack.LawKind.EXACT and info.external_target
        assert info.c_p == 0.1 and info.max_subscribers == 8
        assert info.snapshot_buffer == 1  # S·(K + 1) + 2 snapshots of 64 + 432 + 48·N bytes
        assert info.snapshot_bytes == (8 * (1 + 1) + 2) * (64 + 432 + 48 * 6)
        s = client.snapshot(timeout=10.0)
        assert s.step == 0 and s.epoch == 0 and s.dt == 0.01
        assert s.flags == spheretrack.Flag.PAUSED | spheretrack.Flag.EXTERNAL and s.paused
        assert s.header.schema == spheretrack.SCHEMA
        st = client.status()
        assert st.run_state is spheretrack.RunState.PAUSED and st.pace is spheretrack.PaceKind.FAST
        assert repr(s).startswith("Snapshot(epoch=0, step=0")
