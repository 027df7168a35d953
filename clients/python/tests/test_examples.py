"""The examples, each run as a process against its own server."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

from conftest import EXAMPLES, INSTANCE, Servers, run_script


def fitted_rate(out: str) -> float:
    m = re.search(r"fitted decay rate ([0-9.e+-]+) on t in \[40, 150\]", out)
    assert m, out
    return float(m.group(1))


def test_the_evader_is_still_tracked_at_the_rate_c_p_over_2(servers: Servers) -> None:
    server = servers.start(
        "--scenario", "paper-complete-exact", "--pace", "lockstep", "--target-control", "external", "--until", "150"
    )  # fmt: skip
    out = run_script([str(EXAMPLES / "evader.py"), "--instance", INSTANCE, "--prefix", server.prefix]).stdout
    assert "away from the agents' mean" in out and "refused" not in out, out
    assert abs(fitted_rate(out) / 0.05 - 1.0) < 0.05, out


def test_the_estimator_finds_the_target_from_noisy_agents(servers: Servers, tmp_path: Path) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "lockstep")
    args = [str(EXAMPLES / "estimator.py"), "--instance", INSTANCE, "--prefix", server.prefix]
    args += ["--lockstep", "--until", "60", "--print-every", "20"]
    figure = tmp_path / "estimator.png"
    plotting = importlib.util.find_spec("matplotlib") is not None
    if plotting:
        args += ["--plot", str(figure)]
    out = run_script(args).stdout
    rows = [line.split() for line in out.splitlines() if re.match(r"^\s+\d+\.\d\d ", line)]
    assert [r[0] for r in rows] == ["0.00", "20.00", "40.00", "60.00"], out
    first, last = float(rows[0][1]), float(rows[-1][1])
    assert last < first / 10 and last < 0.1, out
    assert "6001 estimates" in out
    assert figure.exists() == plotting


def test_the_monitor_fits_the_rate_on_the_zero_copy_view(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "150")
    args = [str(EXAMPLES / "monitor.py"), "--instance", INSTANCE, "--prefix", server.prefix, "--lockstep"]
    out = run_script([*args, "--print-every", "50"]).stdout
    assert "missed steps 0" in out and "(1101 samples)" in out, out
    assert abs(fitted_rate(out) / 0.05 - 1.0) < 0.05, out


def test_the_monitor_observes_a_real_time_server(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:2", "--until", "4")
    args = [str(EXAMPLES / "monitor.py"), "--instance", INSTANCE, "--prefix", server.prefix]
    out = run_script([*args, "--window", "0", "4", "--print-every", "1"]).stdout
    assert re.search(r"fitted decay rate -?[0-9.]+ on t in \[0, 4\]", out), out
