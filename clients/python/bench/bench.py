"""Benchmarks of the Python client (figures, not tests; see BENCHMARKS.md).

    python clients/python/bench/bench.py roundtrip [--steps 20000] [--wait W] [--server-wait W]
    python clients/python/bench/bench.py view [--n 1000000]

``roundtrip``: a lockstep server (N = 6, external target) driven from Python; one round trip is
"snapshot k received → input for k sent → snapshot k+1 received".

``view``: a paused server at N = 10⁶ (``large-random``); the time of ``client.snapshot()`` (receive,
header copy, the agents as a NumPy view), of building the view alone, and of ``np.array(view)``
(a 48 MB copy).

Each starts its own ``sim-server`` (from ``$SPHERETRACK_BIN_DIR``, default ``target/release``) in
a private iceoryx2 prefix and stops it at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np

import spheretrack
from spheretrack.client import _view

REPO = Path(__file__).resolve().parents[3]


@contextlib.contextmanager
def server(*args: str) -> Iterator[str]:
    """A ``sim-server serve`` in a fresh prefix; yields the prefix."""
    bin_dir = Path(os.environ.get("SPHERETRACK_BIN_DIR", REPO / "target" / "release"))
    exe = bin_dir / "sim-server"
    if not exe.exists():
        sys.exit(f"bench: {exe} is missing: run `cargo build --release --workspace --bins` (or set SPHERETRACK_BIN_DIR)")
    prefix = f"stbench_{os.getpid()}_"
    proc = subprocess.Popen(
        [str(exe), "serve", "--instance", "bench", "--prefix", prefix, *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield prefix
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        for d in ("/dev/shm", "/tmp/iceoryx2"):
            for root, _, files in os.walk(d):
                for f in files:
                    if f.startswith(prefix):
                        with contextlib.suppress(OSError):
                            os.unlink(os.path.join(root, f))


def percentiles(ns: np.ndarray) -> dict[str, float]:
    us = ns / 1e3
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "mean_us": float(us.mean()),
        "max_us": float(us.max()),
    }


def roundtrip(steps: int, warmup: int, wait: str, server_wait: str) -> dict[str, object]:
    args = ["--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external"]
    args += ["--wait", server_wait]
    with server(*args, "--until", str(math.ceil((steps + warmup + 10) * 0.01))) as prefix:
        with spheretrack.connect("bench", prefix, timeout=20.0, client_id=1, wait=wait) as client:
            client.join_lockstep(5000, "abort")
            a = client.info.target_a
            samples = np.empty(steps + warmup, dtype=np.int64)
            transit = np.empty(steps + warmup, dtype=np.int64)
            s = client.snapshot(timeout=10.0)
            received = time.perf_counter_ns()
            start = time.perf_counter()
            for i in range(steps + warmup):
                t = s.t
                client.send((a * math.cos(t), a * math.sin(t), a), s.step)
                s = client.snapshot(timeout=10.0)
                now = time.perf_counter_ns()
                samples[i] = now - received
                transit[i] = s.received_ns - s.publish_ns  # CLOCK_MONOTONIC on both sides
                received = now
            wall = time.perf_counter() - start
            assert client.missed_steps == 0
    out: dict[str, object] = {"round_trip": percentiles(samples[warmup:])}
    out["publish_to_snapshot_returned"] = percentiles(transit[warmup:])
    out.update(steps=steps, rate_per_s=(steps + warmup) / wall)
    return out


def view(n: int, repeats: int) -> dict[str, object]:
    need = (1 * (1 + 1) + 2) * (64 + 432 + 48 * n)  # S·(K + 1) + 2 samples, S = K = 1 (PROTOCOL.md 3.2)
    st = os.statvfs("/dev/shm")
    free = st.f_bavail * st.f_frsize
    if need > 0.8 * free:
        sys.exit(f"bench: N = {n} needs {need / 2**20:.0f} MiB of /dev/shm, {free / 2**20:.0f} MiB are free")
    args = ["--scenario", "large-random", "--set", f"random.n={n}", "--paused", "--max-subscribers", "1"]
    with server(*args) as prefix:
        with spheretrack.connect("bench", prefix, timeout=120.0) as client:
            assert client.info.snapshot_bytes == need
            receive, access, copy, mean_view, mean_copy, build = [], [], [], [], [], []
            s = client.snapshot(timeout=60.0)
            for _ in range(repeats):
                step = s.step
                s.release()
                client.step(1)
                while client.status().step == step:  # the snapshot is there before we look
                    time.sleep(0.001)
                time.sleep(0.01)
                t0 = time.perf_counter_ns()
                s = client.snapshot(timeout=60.0)  # receive + header copy + the (N, 6) view
                t1 = time.perf_counter_ns()
                for _ in range(1000):
                    agents = s.agents
                t2 = time.perf_counter_ns()
                owned = np.array(agents)  # what a copy costs
                t3 = time.perf_counter_ns()
                m1 = agents[:, 0:3].mean(axis=0)
                t4 = time.perf_counter_ns()
                m2 = owned[:, 0:3].mean(axis=0)
                t5 = time.perf_counter_ns()
                assert agents.shape == (n, 6) and np.array_equal(m1, m2)
                sample, header = s._sample, s.header
                t6 = time.perf_counter_ns()
                for _ in range(100):
                    _view(sample, header)
                build.append((time.perf_counter_ns() - t6) / 100)
                receive.append(t1 - t0)
                access.append((t2 - t1) / 1000)
                copy.append(t3 - t2)
                mean_view.append(t4 - t3)
                mean_copy.append(t5 - t4)
                del owned, agents
            s.release()

    def med(xs: list[int] | list[float]) -> float:
        return float(np.median(xs)) / 1e3

    return {
        "n": n,
        "repeats": repeats,
        "snapshot_bytes": need,
        "snapshot_call_us": med(receive),
        "view_build_us": med(build),
        "agents_property_us": med(access),
        "np_array_copy_us": med(copy),
        "mean_of_q_on_view_us": med(mean_view),
        "mean_of_q_on_copy_us": med(mean_copy),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("roundtrip", help="lockstep round trip at N = 6")
    r.add_argument("--steps", type=int, default=20000)
    r.add_argument("--warmup", type=int, default=1000)
    r.add_argument("--wait", default="block", help="block, spin, hybrid or hybrid:US (the client's waits)")
    r.add_argument("--server-wait", default="block", help="the server's --wait")
    v = sub.add_parser("view", help="snapshot view vs copy at large N")
    v.add_argument("--n", type=int, default=1_000_000)
    v.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    if args.what == "roundtrip":
        result = roundtrip(args.steps, args.warmup, args.wait, args.server_wait)
    else:
        result = view(args.n, args.repeats)
    print(json.dumps({args.what: result}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
