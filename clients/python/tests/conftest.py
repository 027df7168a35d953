"""Fixtures of the spheretrack Python tests: the Rust ``sim-server`` as a child process in its own
iceoryx2 prefix (killed, reaped and its prefix files removed at teardown), a watchdog on every
test, and helpers to run the examples and scripts as processes.

The binaries come from ``$SPHERETRACK_BIN_DIR`` or ``<repo>/target/debug`` (build them with
``cargo build --workspace --bins``).
"""

from __future__ import annotations

import ctypes
import faulthandler
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

import spheretrack

REPO = Path(__file__).resolve().parents[3]
PYTHON_DIR = REPO / "clients" / "python"
EXAMPLES = PYTHON_DIR / "examples"
INSTANCE = "t"
# Every test is killed (with a traceback of every thread) after this long: a watchdog, not a
# timing assertion.
WATCHDOG_S = 120.0
IOX_ROOT = Path("/tmp/iceoryx2")
SHM = Path("/dev/shm")

_counter = itertools.count()


def bin_dir() -> Path:
    """Where the Rust binaries are."""
    env = os.environ.get("SPHERETRACK_BIN_DIR")
    return Path(env) if env else REPO / "target" / "debug"


def binary(name: str) -> Path:
    """The path of a workspace binary; fails the test with what to do when it is missing."""
    path = bin_dir() / name
    if not path.exists():
        pytest.fail(
            f"{path} is missing: run `cargo build --workspace --bins` in {REPO} first, "
            f"or set SPHERETRACK_BIN_DIR to the folder of sim-server",
            pytrace=False,
        )
    return path


def _die_with_parent() -> None:
    """In the child: get SIGKILL when the test process dies, so no server outlives a killed run;
    and SIGINT at its default action. A test run started in the background of a non-interactive
    shell (`(cmd &)`) has SIGINT ignored, an ignored signal stays ignored across exec, and a
    Python child then never sees the Ctrl-C that the signal tests send it (it hung until their
    watchdog)."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def prefix_files(prefix: str) -> list[Path]:
    """Every file of an iceoryx2 prefix in /dev/shm and under iceoryx2's root folder."""
    out = [p for p in SHM.iterdir() if p.name.startswith(prefix)] if SHM.exists() else []
    if IOX_ROOT.exists():
        for dirpath, _, files in os.walk(IOX_ROOT):
            out.extend(Path(dirpath) / f for f in files if f.startswith(prefix))
    return out


def leftovers(prefix: str) -> list[Path]:
    """The prefix's files except the per-prefix ``global_mgmt`` segment, which iceoryx2 keeps
    by design after a clean exit (one 16-byte file per prefix and version)."""
    return [p for p in prefix_files(prefix) if not p.name.endswith("global_mgmt")]


def node_dirs(prefix: str) -> list[Path]:
    """The node folders under iceoryx2's root that hold files of ``prefix``."""
    nodes = IOX_ROOT / "nodes"
    if not nodes.exists():
        return []
    return [d for d in nodes.iterdir() if d.is_dir() and any(f.name.startswith(prefix) for f in d.iterdir())]


def remove_prefix(prefix: str) -> None:
    """Removes every file of ``prefix`` and the node folders they leave empty (call only once
    no process of the prefix is alive)."""
    for p in prefix_files(prefix):
        parent = p.parent
        p.unlink(missing_ok=True)
        if parent.parent == IOX_ROOT / "nodes":
            try:
                parent.rmdir()
            except OSError:
                pass


class Server:
    """A ``sim-server serve`` child process in its own prefix."""

    def __init__(self, prefix: str, folder: Path, args: list[str], name: str) -> None:
        self.prefix = prefix
        self.folder = folder
        self.name = name
        self.args = ["serve", "--instance", INSTANCE, "--prefix", prefix, *args]
        self.stdout = folder / f"{name}.stdout"
        self.stderr = folder / f"{name}.stderr"
        with open(self.stdout, "wb") as out, open(self.stderr, "wb") as err:
            self.proc = subprocess.Popen(
                [str(binary("sim-server")), *self.args],
                stdout=out,
                stderr=err,
                cwd=folder,
                env={**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")},
                preexec_fn=_die_with_parent,
            )

    def connect(self, client_id: int = 0, **kw: Any) -> spheretrack.Client:
        """A client of this server."""
        kw.setdefault("timeout", 20.0)
        return spheretrack.connect(INSTANCE, self.prefix, client_id=client_id, **kw)

    def log(self) -> str:
        """The server's stderr so far."""
        return self.stderr.read_text(errors="replace")

    def wait(self, timeout: float = 30.0) -> int:
        """Waits for the exit (a watchdog: kills it after ``timeout``); returns the exit code."""
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"watchdog: {self.name} still running after {timeout} s; log:\n{self.log()}")

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


class Servers:
    """Starts servers for one test; kills and reaps them and removes their prefix files after it."""

    def __init__(self, folder: Path, test: str) -> None:
        self.folder = folder
        self.test = test
        self.started: list[Server] = []
        self.prefixes: set[str] = set()

    def new_prefix(self) -> str:
        """A prefix no other test (or run) uses; its files are removed after the test."""
        short = "".join(c for c in self.test if c.isalnum())[:16]
        prefix = f"stpy_{short}_{os.getpid()}_{next(_counter)}_"
        remove_prefix(prefix)
        self.prefixes.add(prefix)
        return prefix

    def start(self, *args: str, prefix: str | None = None, name: str = "server") -> Server:
        """``sim-server serve ARGS`` in a fresh prefix (or ``prefix``)."""
        server = Server(prefix or self.new_prefix(), self.folder, list(args), f"{name}{len(self.started)}")
        self.started.append(server)
        return server

    def close(self) -> None:
        for s in self.started:
            s.kill()
        for prefix in self.prefixes | {s.prefix for s in self.started}:
            remove_prefix(prefix)


@pytest.fixture(autouse=True)
def watchdog() -> Iterator[None]:
    """Ends the whole run with every thread's traceback if one test hangs."""
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def servers(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Servers]:
    """Start servers with ``servers.start(args...)``; all are killed and cleaned up after the test."""
    s = Servers(tmp_path, request.node.name)
    try:
        yield s
    finally:
        s.close()


def run_script(
    args: list[str], timeout: float = 60.0, cwd: Path | None = None, check: bool = True
) -> subprocess.CompletedProcess[str]:
    """Runs a Python script of this package's environment as a process with a watchdog."""
    try:
        out = subprocess.run(
            [sys.executable, *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=cwd,
            preexec_fn=_die_with_parent,
        )
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"watchdog: {args} still running after {timeout} s; stdout:\n{e.stdout!r}\nstderr:\n{e.stderr!r}")
    if check and out.returncode != 0:
        pytest.fail(f"{args} exited with {out.returncode}\nstdout:\n{out.stdout}\nstderr:\n{out.stderr}")
    return out


def spawn_script(args: list[str], folder: Path, name: str) -> subprocess.Popen[bytes]:
    """Starts a Python script as a process (stdout/stderr to files in ``folder``)."""
    out = open(folder / f"{name}.stdout", "wb")
    err = open(folder / f"{name}.stderr", "wb")
    return subprocess.Popen(
        [sys.executable, *args], stdout=out, stderr=err, cwd=folder, preexec_fn=_die_with_parent
    )


def wait_until(what: str, done: Any, timeout: float = 20.0, every: float = 0.01) -> Any:
    """Polls ``done()`` until it returns something true (a watchdog, not a timing assertion)."""
    start = time.monotonic()
    while True:
        value = done()
        if value:
            return value
        if time.monotonic() - start > timeout:
            pytest.fail(f"watchdog: {what} after {timeout} s")
        time.sleep(every)
