"""The thinned stream: ``Client.thin_snapshot()`` reads the whole snapshot every K steps after
``thin-every K`` as a zero-copy view equal to the headless run; a stream the server does not
publish is named with its fix (``NotCarried``); a run that reaches its ``--until`` ends with
``Finished``, not ``ServerLost``, on the thin and the summary stream alike."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import spheretrack
from spheretrack._wire import ControlKind

from conftest import Servers
from test_snapshots import bits, headless_states


def test_thin_snapshots_are_every_kth_step_of_the_headless_run_as_views(servers: Servers, tmp_path: Path) -> None:
    expected = headless_states(tmp_path, "paper-complete-exact", "2", "0.01")
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:2", "--until", "2", "--paused")
    # A reader of the thinned stream only: it takes none of the server's snapshot slots.
    with server.connect(snapshots=False) as client:
        client.request(ControlKind.THIN_EVERY, arg=5)
        client.open_thin()
        client.resume()
        steps = []
        previous = None
        while True:
            s = client.thin_snapshot(timeout=10.0)
            # One sample lent at a time: the next call released the previous one.
            assert previous is None or previous.released
            previous = s
            a = s.agents
            assert s.step % 5 == 0, s.step
            assert not a.flags.owndata and not a.flags.writeable, "a view of the sample, not a copy"
            assert spheretrack.state_hash(s) == s.state_hash, f"step {s.step}"
            state = np.vstack([np.r_[s.target_q, s.target_p], a])
            assert np.array_equal(bits(state), bits(expected[s.step])), f"step {s.step} differs"
            steps.append(s.step)
            if s.finished:
                break
        # Released, its view is gone and its header stays.
        s.release()
        with pytest.raises(spheretrack.ReleasedError):
            _ = s.agents
        assert s.step == 200 and client.missed_steps == 0
    assert steps == sorted(set(steps)) and len(steps) >= 20, steps


def test_thin_snapshot_without_thin_every_says_to_run_it(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:2")
    with server.connect() as client:
        with pytest.raises(spheretrack.NotCarried) as err:
            client.thin_snapshot(timeout=1.0)
        message = str(err.value)
        assert "yet the server is there" in message and "run `sim-ctl thin-every K`" in message, message
        assert isinstance(err.value, spheretrack.Timeout), "code that handles timeouts handles it"
        # The full stream is there: a plain snapshot comes.
        assert client.snapshot(timeout=10.0).step >= 0
        del err


def test_thin_and_summary_readers_end_with_finished_at_exit_at_until(servers: Servers) -> None:
    # Until step 103: no multiple of K = 5, so no thin snapshot carries the end of the run.
    server = servers.start(
        "--scenario", "paper-complete-exact", "--pace", "realtime:2", "--until", "1.03", "--exit-at-until", "--paused"
    )
    with server.connect(snapshots=False) as thin, server.connect(snapshots=False) as light:
        thin.request(ControlKind.THIN_EVERY, arg=5)
        thin.open_thin()
        light.open_summaries()
        thin.resume()
        last = None
        with pytest.raises(spheretrack.Finished) as ended:
            while True:
                last = thin.thin_snapshot(timeout=10.0).step
        assert last is not None and last % 5 == 0 and last <= 100, last
        assert ended.value.step == last and isinstance(ended.value, spheretrack.ServerLost)
        summaries = []
        with pytest.raises(spheretrack.Finished) as light_ended:
            while True:
                summaries.append(light.summary(timeout=10.0))
        assert summaries[-1].step == 103 and summaries[-1].finished
        assert light_ended.value.step == 103
        del ended, light_ended
    assert server.wait() == 0


def test_a_server_stopped_before_its_until_is_lost_not_finished(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:2", "--until", "1000")
    with server.connect(snapshots=False) as client:
        client.request(ControlKind.THIN_EVERY, arg=5)
        first = client.thin_snapshot(timeout=10.0)
        assert first.step % 5 == 0
        server.proc.terminate()  # SIGTERM: a clean exit, its node removed as at --exit-at-until
        server.wait()
        with pytest.raises(spheretrack.ServerLost) as err:
            while True:
                client.thin_snapshot(timeout=10.0)
        assert not isinstance(err.value, spheretrack.Finished), str(err.value)
        del err
