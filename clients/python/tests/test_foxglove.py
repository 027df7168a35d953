"""The run for Foxglove: ``sim-monitor --mcap`` read back by the independent ``mcap`` reader of
PyPI with protobuf decoding (topics, schemas, counts, metadata, every point cloud equal bit for
bit to the states CSV of its step), a file that stays readable after Ctrl-C or a server's death,
the live view read by a WebSocket client of Foxglove's protocol, the repository's layout
against the recorded data, and ``sim-plot sphere --mcap`` drawing the same picture as from the
CSV. Needs the debug binaries built with the ``foxglove`` feature (README's test command)."""

from __future__ import annotations

import base64
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect as ws_connect

import spheretrack
from conftest import INSTANCE, REPO, Server, Servers, _die_with_parent, binary, wait_until

LAYOUT = REPO / "clients" / "foxglove-layout.json"
# The viewer that runs headless here: Rerun's (PyPI's rerun-sdk), which opens MCAP files with
# Foxglove's protobuf schemas, under Xvfb with Mesa's software Vulkan (Debian's xvfb, xauth and
# mesa-vulkan-drivers; .ci/run installs them).
RERUN = Path(sys.executable).parent / "rerun"


class Monitor:
    """A ``sim-monitor`` child process of ``server`` (stdout and stderr into files)."""

    def __init__(self, server: Server, folder: Path, *args: str) -> None:
        self.stdout = folder / "monitor.stdout"
        self.stderr = folder / "monitor.stderr"
        cmd = [str(binary("sim-monitor")), "--instance", INSTANCE, "--prefix", server.prefix, *args]
        with open(self.stdout, "wb") as out, open(self.stderr, "wb") as err:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=folder, preexec_fn=_die_with_parent)

    def output(self) -> str:
        return self.stdout.read_text(errors="replace") + self.stderr.read_text(errors="replace")

    def wait(self, timeout: float = 60.0) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            pytest.fail(f"watchdog: sim-monitor still running after {timeout} s:\n{self.output()}")

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def read_recording(path: Path) -> dict[str, Any]:
    """Everything the mcap package reads from a recording: messages by topic (protobuf decoded,
    JSON parsed), schemas, encodings, metadata and the summary."""
    out: dict[str, Any] = {"messages": {}, "schemas": {}, "encodings": {}, "metadata": {}}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out["summary"] = reader.get_summary()
        out["header"] = reader.get_header()
        for record in reader.iter_metadata():
            out["metadata"][record.name] = dict(record.metadata)
        protobuf_topics = ["/agents", "/scene", "/commands", "/acks"]
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=protobuf_topics):
            out["messages"].setdefault(channel.topic, []).append((message.log_time, decoded))
            out["schemas"][channel.topic] = schema.name
            out["encodings"][channel.topic] = (schema.encoding, channel.message_encoding)
        for schema, channel, message in reader.iter_messages(topics=["/metrics"]):
            out["messages"].setdefault("/metrics", []).append((message.log_time, json.loads(message.data)))
            out["schemas"][channel.topic] = schema.name
            out["encodings"][channel.topic] = (schema.encoding, channel.message_encoding)
    return out


def points(cloud: Any) -> np.ndarray:
    """A decoded ``foxglove.PointCloud``'s points as a structured array, read through the
    message's own field list (names, offsets, types, stride)."""
    kinds = {8: "<f8", 5: "<u4"}
    dtype = np.dtype(
        {
            "names": [f.name for f in cloud.fields],
            "formats": [kinds[f.type] for f in cloud.fields],
            "offsets": [f.offset for f in cloud.fields],
            "itemsize": cloud.point_stride,
        }
    )
    assert len(cloud.data) % cloud.point_stride == 0
    return np.frombuffer(cloud.data, dtype=dtype)


def scene_meta(update: Any) -> dict[str, str]:
    """The target entity's metadata of a decoded ``foxglove.SceneUpdate``."""
    (target,) = [e for e in update.entities if e.id == "target"]
    return {kv.key: kv.value for kv in target.metadata}


def states_csv(path: Path) -> dict[int, dict[str, list[float]]]:
    """``step → body → [qx, qy, qz, px, py, pz]`` of a states CSV (Python's float() reads the
    exact digits back to the same bits)."""
    rows: dict[int, dict[str, list[float]]] = {}
    lines = path.read_text().splitlines()
    assert lines[0] == "step,t,body,qx,qy,qz,px,py,pz"
    for line in lines[1:]:
        step, _t, body, *values = line.split(",")
        rows.setdefault(int(step), {})[body] = [float(v) for v in values]
    return rows


def bits(a: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype="<f8")).view("<u8")


def test_the_recording_reads_back_in_an_independent_reader(servers: Servers, tmp_path: Path) -> None:
    server = servers.start(
        "--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "1",
        "--target-control", "external", "--min-participants", "2", "--snapshot-buffer", "64",
    )  # fmt: skip
    recording, states = tmp_path / "run.mcap", tmp_path / "states.csv"
    monitor = Monitor(
        server, tmp_path, "--lockstep", "--record", "--timeout", "30", "--mcap", str(recording),
        "--mcap-every", "10", "--states", str(states), "--every", "0.1",
    )  # fmt: skip
    refused_at = 50
    try:
        with server.connect(client_id=7) as client:
            client.join_lockstep(20000, "abort")
            while True:
                s = client.snapshot(timeout=30.0)
                step, finished = s.step, s.finished
                s.release()
                if finished:
                    break
                if step == refused_at:
                    # Above --max-u (1000): refused at once (for a later step, so that the
                    # refusal cannot stand in for this step's input in lockstep).
                    client.send((2000.0, 0.0, 0.0), step + 10)
                client.send((0.0, 0.01 * step, 0.5), step)
        assert monitor.wait() == 0, monitor.output()
    finally:
        monitor.kill()
    r = read_recording(recording)
    msgs = r["messages"]

    assert set(msgs) == {"/agents", "/scene", "/metrics", "/commands", "/acks"}
    assert r["schemas"] == {
        "/agents": "foxglove.PointCloud",
        "/scene": "foxglove.SceneUpdate",
        "/metrics": "spheretrack.Metrics",
        "/commands": "foxglove.Log",
        "/acks": "foxglove.Log",
    }
    assert r["encodings"]["/metrics"] == ("jsonschema", "json")
    assert r["encodings"]["/agents"] == ("protobuf", "protobuf")
    assert r["summary"] is not None, "no summary: the file was not closed"
    assert {c.compression for c in r["summary"].chunk_indexes} == {"zstd"}

    # Every step 0..=100 read (lockstep and --record); a frame every 10 steps.
    steps = [m["step"] for _, m in msgs["/metrics"]]
    assert steps == list(range(0, 101))
    frame_steps = [int(scene_meta(u)["step"]) for _, u in msgs["/scene"]]
    assert frame_steps == list(range(0, 101, 10))
    assert len(msgs["/agents"]) == len(frame_steps)
    stats = r["summary"].statistics
    assert stats.message_count == sum(len(v) for v in msgs.values())

    # The inputs applied, one per step, and the acks with the refusal and its reason.
    assert len(msgs["/commands"]) == 100
    assert all(m.message.startswith("client 7 seq ") for _, m in msgs["/commands"])
    first = msgs["/commands"][0][1].message
    assert "applied at step 0" in first and "u_γ = (0, 0, 0.5)" in first, first
    refusals = [m for _, m in msgs["/acks"] if m.message.startswith("client 7 ") and "refused" in m.message]
    assert len(refusals) == 1, [m.message for m in refusals]
    assert "above-bound" in refusals[0].message and f"for step {refused_at + 10}" in refusals[0].message
    assert refusals[0].level == 3  # WARNING
    applied = [m for _, m in msgs["/acks"] if m.message.startswith("client 7 ") and "applied" in m.message]
    assert 90 <= len(applied) <= 100

    # The run's information.
    run, end = r["metadata"]["spheretrack.run"], r["metadata"]["spheretrack.end"]
    assert run["scenario"] == "paper-complete-exact"
    assert (run["model"], run["law"], run["target_law"]) == ("sphere", "exact", "external")
    assert (run["n"], float(run["dt"]), run["until_step"]) == ("6", 0.01, "100")
    assert run["protocol_hash"] == f"{spheretrack.PROTOCOL_HASH:016x}"
    assert int(run["bits_version"]) >= 1 and int(run["hash_version"]) >= 1
    assert (end["end"], end["frames"], end["steps"], end["last_step"]) == ("finished", "11", "101", "100")

    # Every frame equals the states CSV of its step, bit for bit.
    csv = states_csv(states)
    assert sorted(csv) == frame_steps
    for (t_scene, update), (t_cloud, cloud) in zip(msgs["/scene"], msgs["/agents"]):
        assert t_scene == t_cloud
        step = int(scene_meta(update)["step"])
        p = points(cloud)
        assert list(p["agent"]) == list(range(6))
        want = np.array([csv[step][str(i)] for i in range(6)])
        got = np.stack([p[k] for k in ("x", "y", "z", "vx", "vy", "vz")], axis=1)
        assert (bits(got) == bits(want)).all(), f"step {step}"
        (target,) = [e for e in update.entities if e.id == "target"]
        pos = target.spheres[0].pose.position
        assert (bits([pos.x, pos.y, pos.z]) == bits(csv[step]["target"][:3])).all()

    # The theory's envelope starts at d(0) and decays at μ/2; log10 fields for the Plot panel.
    m0, m50 = msgs["/metrics"][0][1], msgs["/metrics"][50][1]
    assert m0["envelope"] == m0["d"]
    rate = m0["predicted_rate"]
    assert math.isclose(m50["envelope"], m0["d"] * math.exp(-rate * m50["t"]), rel_tol=1e-12)
    assert math.isclose(m50["log10"]["d"], math.log10(m50["d"]), rel_tol=1e-12)
    assert math.isclose(m0["practical_bound"], 2 / math.sqrt(0.1), rel_tol=1e-12)

    # The layout shows topics and fields that the recording has.
    check_layout(msgs)

    # sim-plot draws the same picture from the recording as from the CSV of the same steps.
    pngs = []
    for source in (["--states", str(states)], ["--mcap", str(recording)]):
        out = tmp_path / f"sphere-{source[0][2:]}"
        cmd = [str(binary("sim-plot")), "sphere", *source, "--times", "0,0.5,1", "--out", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        pngs.append(out.with_suffix(".png").read_bytes())
    assert pngs[0] == pngs[1]
    assert len(pngs[0]) > 10_000


def check_layout(msgs: dict[str, list[Any]]) -> None:
    """The repository's Foxglove layout names only topics the recording has, and its Plot
    paths resolve to numbers in a ``/metrics`` message."""
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    kinds = {key.split("!")[0] for key in panels}
    assert {"3D", "Plot", "RosOut"} <= kinds, kinds
    metrics = msgs["/metrics"][-1][1]
    for key, config in panels.items():
        if key.startswith("3D!"):
            assert set(config["topics"]) <= set(msgs), key
        elif key.startswith("Plot!"):
            assert config["paths"], key
            for path in config["paths"]:
                topic, _, fields = path["value"].partition(".")
                assert topic == "/metrics", path
                value: Any = metrics
                for f in fields.split("."):
                    value = value[f]
                assert isinstance(value, (int, float)) and not isinstance(value, bool), path
        elif key.startswith("RosOut!"):
            assert config["topicToRender"] in msgs, key
    # Every panel is placed in the tree.
    placed: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert placed == set(panels)


@pytest.mark.parametrize("cut", ["ctrl-c", "server-killed"])
def test_a_run_cut_short_leaves_a_clean_file(servers: Servers, tmp_path: Path, cut: str) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:2", "--until", "1000")
    recording = tmp_path / "cut.mcap"
    monitor = Monitor(server, tmp_path, "--mcap", str(recording), "--mcap-every", "5", "--timeout", "2")
    try:
        with server.connect(snapshots=False) as ctl:
            wait_until("50 steps", lambda: ctl.status().step >= 50, timeout=30)
        if cut == "ctrl-c":
            monitor.proc.send_signal(signal.SIGINT)
            assert monitor.wait() == 128 + signal.SIGINT, monitor.output()
        else:
            server.kill()
            assert monitor.wait() == 2, monitor.output()
            assert f"saved what it recorded to {recording}" in monitor.output()
    finally:
        monitor.kill()
    r = read_recording(recording)
    assert r["summary"] is not None, "no summary: the file was not closed"
    end = r["metadata"]["spheretrack.end"]
    want = "stopped by SIGINT" if cut == "ctrl-c" else "the server stopped, stalled or died"
    assert end["end"].startswith(want), end
    assert int(end["frames"]) == len(r["messages"]["/agents"]) == len(r["messages"]["/scene"]) >= 5
    assert int(end["steps"]) == len(r["messages"]["/metrics"])


def decoder(schema_b64: str, name: str) -> Any:
    """The protobuf class of ``name`` from a channel's advertised schema (a base64
    FileDescriptorSet)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_a_live_viewer_decodes_the_frame_of_a_snapshot(servers: Servers, tmp_path: Path) -> None:
    server = servers.start(
        "--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "100", "--min-participants", "1"
    )  # fmt: skip
    monitor = Monitor(server, tmp_path, "--foxglove", "127.0.0.1:0", "--foxglove-fps", "1000", "--timeout", "60")
    received: list[tuple[int, int, bytes]] = []
    try:
        found = wait_until("the live view's address", lambda: re.search(r"ws://127\.0\.0\.1:(\d+)", monitor.output()))
        url = f"ws://127.0.0.1:{found.group(1)}"
        with ws_connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=20) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            channels: dict[str, dict[str, Any]] = {}
            while not {"/agents", "/metrics"} <= set(channels):
                message = ws.recv(timeout=20)
                if isinstance(message, str):
                    op = json.loads(message)
                    if op["op"] == "advertise":
                        channels.update({c["topic"]: c for c in op["channels"]})
            assert {"/agents", "/scene", "/metrics", "/commands", "/acks"} <= set(channels)
            agents, metrics = channels["/agents"], channels["/metrics"]
            assert (agents["encoding"], agents["schemaName"]) == ("protobuf", "foxglove.PointCloud")
            assert (metrics["encoding"], metrics["schemaName"]) == ("json", "spheretrack.Metrics")
            subscriptions = {1: "/agents", 2: "/metrics"}
            ws.send(
                json.dumps(
                    {"op": "subscribe", "subscriptions": [{"id": 1, "channelId": agents["id"]}, {"id": 2, "channelId": metrics["id"]}]}
                )
            )
            stop = threading.Event()

            def collect() -> None:
                while not stop.is_set():
                    try:
                        m = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    except Exception:
                        return
                    if isinstance(m, bytes) and m[0] == 1:  # MessageData: opcode, subscription, log time, payload
                        received.append((int.from_bytes(m[1:5], "little"), int.from_bytes(m[5:13], "little"), m[13:]))

            thread = threading.Thread(target=collect, daemon=True)
            thread.start()
            seen: dict[int, tuple[np.ndarray, np.ndarray, float, int, float]] = {}
            with server.connect(client_id=9) as client:
                client.join_lockstep(20000, "abort")
                for _ in range(40):
                    s = client.snapshot(timeout=20.0)
                    seen[s.step] = (s.q.copy(), s.p.copy(), s.t, s.state_hash, spheretrack.distance(s))
                    step = s.step
                    s.release()
                    # The monitor reads the newest snapshot: give it time to send each step's
                    # frame (a frame sent before the subscription took effect is not seen).
                    deadline = time.monotonic() + 2.0
                    while time.monotonic() < deadline and not any(
                        sub == 1 and round(ns / 1e7) == step for sub, ns, _ in list(received)
                    ):
                        time.sleep(0.005)
                    client.done(step)
            stop.set()
            thread.join(5)
    finally:
        monitor.kill()
    cloud_class = decoder(agents["schema"], "foxglove.PointCloud")
    frames = metrics_seen = 0
    for sub, ns, payload in list(received):
        step = round(ns / 1e7)  # log time: t in ns, t = step · 0.01
        if step not in seen:
            continue
        q, p, t, state_hash, d = seen[step]
        if subscriptions[sub] == "/agents":
            pts = points(cloud_class.FromString(payload))
            assert (bits(np.stack([pts["x"], pts["y"], pts["z"]], axis=1)) == bits(q)).all(), f"step {step}"
            assert (bits(np.stack([pts["vx"], pts["vy"], pts["vz"]], axis=1)) == bits(p)).all(), f"step {step}"
            frames += 1
        else:
            m = json.loads(payload)
            assert (m["step"], m["t"], m["state_hash"]) == (step, t, f"{state_hash:016x}")
            assert math.isclose(m["d"], d, rel_tol=1e-13)
            metrics_seen += 1
    assert frames >= 30 and metrics_seen >= 30, (frames, metrics_seen)


def test_a_viewer_opens_the_recording_and_draws_it(servers: Servers, tmp_path: Path) -> None:
    xvfb = shutil.which("xvfb-run")
    if xvfb is None or not RERUN.exists():
        pytest.fail(
            "the headless viewer is missing: apt-get install xvfb xauth mesa-vulkan-drivers, and "
            "rerun-sdk in the test environment (run-tests.sh installs it)",
            pytrace=False,
        )
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "2", "--min-participants", "1")
    recording = tmp_path / "view.mcap"
    monitor = Monitor(server, tmp_path, "--lockstep", "--timeout", "30", "--mcap", str(recording))
    try:
        assert monitor.wait() == 0, monitor.output()
    finally:
        monitor.kill()
    shot = tmp_path / "shot.png"
    cmd = [xvfb, "-a", "-s", "-screen 0 1280x800x24", str(RERUN), str(recording), "--window-size", "1024x640", "--screenshot-to", str(shot)]
    env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path), "RERUN_ANALYTICS": "0"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, preexec_fn=_die_with_parent)
    assert done.returncode == 0 and shot.exists(), done.stdout + done.stderr
    assert "Loading" in done.stderr and "Screenshot saved" in done.stderr, done.stderr
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3)
    assert len(pixels) >= 1024 * 640
    colours, counts = np.unique(pixels, axis=0, return_counts=True)
    # Not blank: the viewer's panels, text and the points, not one flat colour.
    assert len(colours) > 100 and counts.max() < 0.9 * len(pixels), (len(colours), counts.max() / len(pixels))


def test_a_viewer_that_reads_nothing_never_holds_the_monitor(servers: Servers, tmp_path: Path) -> None:
    # At 4× real time the 200 steps take 0.5 s: the frames sent are bounded by --foxglove-fps
    # times the wall time, and a fast pace left 0.1 s (97 frames once, on a quick host); 100 is
    # more than the live backlog (64) and a socket buffer hold, so the monitor must have gone on.
    server = servers.start(
        "--scenario", "large-random", "--pace", "realtime:4", "--until", "2", "--snapshot-buffer", "256"
    )  # fmt: skip
    monitor = Monitor(
        server, tmp_path, "--record", "--foxglove", "127.0.0.1:0", "--foxglove-fps", "1000",
        "--foxglove-max-points", "10000", "--timeout", "60",
    )  # fmt: skip
    try:
        found = wait_until("the live view's address", lambda: re.search(r"ws://127\.0\.0\.1:(\d+)", monitor.output()))
        with ws_connect(f"ws://127.0.0.1:{found.group(1)}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
            channels: dict[str, Any] = {}
            while "/agents" not in channels:
                op = json.loads(ws.recv(timeout=20))
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/agents"]["id"]}]}))
            # From here on this viewer reads nothing: 600 kB frames pile up in its socket and
            # its queue, and the monitor goes on reading every step.
            assert monitor.wait(180) == 0, monitor.output()
            out = monitor.output()
    finally:
        monitor.kill()
    assert "1 viewers connected at the end" in out, out
    assert int(re.search(r"foxglove: (\d+) live frames sent", out).group(1)) >= 100, out
    assert re.search(r"^missed steps 0$", out, re.M), out


def test_the_demo_writes_its_recording_beside_its_figures(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    cmd = [str(binary("sim-demo")), "--mcap", "--until", "45", "--out", str(out)]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=_die_with_parent)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"watchdog: sim-demo still running after 300 s: {e.stdout!r} {e.stderr!r}")
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"for Foxglove              {out / 'run.mcap'}" in done.stdout, done.stdout
    r = read_recording(out / "run.mcap")
    # The demo's recorder reads every step (lockstep with --record): a frame and metrics each.
    steps = [m["step"] for _, m in r["messages"]["/metrics"]]
    assert steps == list(range(0, 4501))
    assert len(r["messages"]["/agents"]) == len(r["messages"]["/scene"]) == 4501
    assert len(r["messages"]["/commands"]) == 4500  # sim-drive's input of every step
    assert r["metadata"]["spheretrack.run"]["scenario"] == "paper-complete-exact"
    assert r["metadata"]["spheretrack.end"]["end"] == "finished"
    assert (out / "sphere.png").exists() and (out / "decay.png").exists()
