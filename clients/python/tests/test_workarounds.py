"""One test per problem of the iceoryx2 0.10.0 Python binding that the package works around:
each shows the raw binding's behaviour and the package's answer to it."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import iceoryx2 as iox2
import numpy as np

import spheretrack

from conftest import (
    INSTANCE,
    PYTHON_DIR,
    Server,
    Servers,
    leftovers,
    node_dirs,
    prefix_files,
    run_script,
    spawn_script,
    wait_until,
)

CHILD = str(PYTHON_DIR / "tests" / "child.py")


def dead_nodes(prefix: str) -> int:
    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new(prefix)
    return sum(isinstance(s, iox2.NodeState.Dead) for s in iox2.Node.list(iox2.ServiceType.Ipc, cfg))


# -- #1533: payload().len() counts bytes ----------------------------------------------------


def test_payload_len_counts_bytes_so_the_agent_count_comes_from_the_header(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    out = run_script([CHILD, "raw-len", server.prefix]).stdout.split()
    # The binding's len() is 6 agents × 48 bytes; the iceoryx2 header and ours say 6.
    assert out == ["288", "6", "6"], out
    with server.connect() as client:
        s = client.snapshot(timeout=10.0)
        assert s.n == 6 and s.agents.shape == (6, 6)
        assert spheretrack.state_hash(s) == s.state_hash  # exactly the 6 agents, nothing past them


# -- one borrowed sample per subscriber -------------------------------------------------------


def test_a_held_sample_blocks_the_next_receive_so_snapshot_releases_it_first(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    with server.connect(snapshots=False) as ctl:
        child = subprocess.Popen(
            [sys.executable, CHILD, "raw-borrow", server.prefix],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert child.stdout is not None and child.stdin is not None
            assert child.stdout.readline().strip() == "ready"
            ctl.step(1)
            wait_until("step 1", lambda: ctl.status().step == 1)
            time.sleep(0.1)
            child.stdin.write("\n")
            child.stdin.flush()
            assert child.stdout.readline().strip() == "ReceiveError ExceedsMaxBorrows"
            assert child.wait(20) == 0
        finally:
            child.kill()
            child.wait()
        with server.connect() as client:
            first = client.snapshot(timeout=10.0)  # held, not released
            ctl.step(1)
            second = client.snapshot(timeout=10.0)
            assert (first.step, second.step) == (1, 2)
            assert first.released and not second.released


# -- a released sample aborts the process ------------------------------------------------------


def test_using_a_released_sample_aborts_the_binding_but_raises_in_the_package(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    raw = run_script([CHILD, "raw-released", server.prefix], check=False)
    assert raw.returncode == -signal.SIGABRT and "still alive" not in raw.stdout, raw
    assert "Accessing a released sample" in raw.stderr
    with server.connect() as client:
        with client.snapshot(timeout=10.0) as s:
            q = s.q.copy()
        for view in ("agents", "q", "p"):
            try:
                getattr(s, view)
                raise AssertionError(f"{view} after release")
            except spheretrack.ReleasedError as e:
                assert "call .copy() before releasing" in str(e)
        assert s.step == 0 and np.array_equal(s.target_q, s.target_q)  # the header is a copy
        assert q.shape == (6, 3)


# -- Node has no delete(): an exiting script must not leave its node ---------------------------


def test_a_script_that_exits_without_close_leaves_no_node(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    with server.connect(snapshots=False) as ctl:
        ctl.status()
    before = set(prefix_files(server.prefix))
    out = run_script([CHILD, "exit-holding", server.prefix]).stdout
    assert out.startswith("holding 0 (6, 3)")
    assert dead_nodes(server.prefix) == 0
    # The server drops its connections to the departed subscriber at its next look.
    wait_until("the script's files are gone", lambda: set(prefix_files(server.prefix)) <= before)
    with server.connect(snapshots=False) as ctl:
        ctl.shutdown()
    assert server.wait() == 0
    assert leftovers(server.prefix) == [] and node_dirs(server.prefix) == []


def exit_after_the_server(server: Server, mode: str) -> None:
    """Runs child MODE, shuts the server down while the child holds its ports, then lets the
    child exit (with a daemon thread still referencing them)."""
    child = subprocess.Popen(
        [sys.executable, CHILD, mode, server.prefix], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None and child.stdin is not None
        assert child.stdout.readline().strip() == "ready"
        with server.connect(snapshots=False) as ctl:
            ctl.shutdown()
        assert server.wait() == 0
        child.stdin.write("\n")
        child.stdin.flush()
        assert child.stdout.readline().strip() == "exiting"
        assert child.wait(20) == 0
    finally:
        child.kill()
        child.wait()


def test_a_client_kept_alive_by_a_thread_is_closed_at_exit_even_after_its_server(servers: Servers) -> None:
    # The raw binding, no workaround: the thread keeps the ports alive through the exit, and
    # the node is left behind, dead, with its files (nobody of the prefix is left to clean up).
    raw = servers.start("--scenario", "paper-complete-exact", "--paused")
    exit_after_the_server(raw, "raw-exit-thread")
    assert dead_nodes(raw.prefix) == 1 and leftovers(raw.prefix) != []
    # The package: nothing is left but the prefix's global_mgmt segment.
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    exit_after_the_server(server, "exit-thread")
    assert dead_nodes(server.prefix) == 0
    assert leftovers(server.prefix) == [] and node_dirs(server.prefix) == []
    assert [p.name[-11:] for p in prefix_files(server.prefix)] == ["global_mgmt"]


# -- signals: an interrupted wait goes on; SIGINT and SIGTERM end it cleanly --------------------


def test_a_signal_with_a_handler_does_not_end_the_wait(servers: Servers, tmp_path: Path) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    with server.connect(snapshots=False) as ctl:
        # Signals, then a step: the wait returns the snapshot of step 1.
        child = spawn_script([CHILD, "wait-signals", server.prefix, "10"], tmp_path, "a")
        out = tmp_path / "a.stdout"
        wait_until("the child waits", lambda: "waiting" in out.read_text())
        for _ in range(5):
            time.sleep(0.05)
            child.send_signal(signal.SIGUSR1)
        time.sleep(0.05)
        ctl.step(1)
        assert child.wait(20) == 0
        assert out.read_text().split()[1:5] == ["snapshot", "1", "signals", "5"], out.read_text()
        # Signals and no step: the wait lasts its whole timeout.
        child = spawn_script([CHILD, "wait-signals", server.prefix, "0.6"], tmp_path, "b")
        out = tmp_path / "b.stdout"
        wait_until("the child waits", lambda: "waiting" in out.read_text())
        for _ in range(4):
            time.sleep(0.05)
            child.send_signal(signal.SIGUSR1)
        assert child.wait(20) == 0
        words = out.read_text().split()
        assert words[1:4] == ["timeout", "signals", "4"] and float(words[5]) >= 0.6, words


def test_sigint_and_sigterm_end_a_waiting_client_cleanly(servers: Servers, tmp_path: Path) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--paused")
    with server.connect(snapshots=False) as ctl:
        ctl.status()
    before = set(prefix_files(server.prefix))
    for name, sig, extra, code in (
        ("int", signal.SIGINT, [], -signal.SIGINT),  # KeyboardInterrupt: Python ends by SIGINT
        ("term", signal.SIGTERM, ["sigterm"], 128 + signal.SIGTERM),  # exit_on_sigterm()
    ):
        child = spawn_script([CHILD, "wait-forever", server.prefix, *extra], tmp_path, name)
        wait_until("the child waits", lambda: "waiting" in (tmp_path / f"{name}.stdout").read_text())
        time.sleep(0.1)
        child.send_signal(sig)
        assert child.wait(20) == code, (tmp_path / f"{name}.stderr").read_text()
        assert dead_nodes(server.prefix) == 0
        wait_until(f"{name}: the client's files are gone", lambda: set(prefix_files(server.prefix)) <= before)
    assert "KeyboardInterrupt" in (tmp_path / "int.stderr").read_text()


def test_an_instance_name_is_checked_before_any_ipc() -> None:
    for bad in ("", "a/b"):
        try:
            spheretrack.connect(bad, "stpy_unused_")
            raise AssertionError("accepted")
        except ValueError as e:
            assert "no `/`" in str(e)
    assert INSTANCE == "t"
