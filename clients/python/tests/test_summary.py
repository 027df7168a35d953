"""The light stream: a summary of every step, in order, that agrees with the snapshot of the same
step (header, hash, d up to rounding) and needs no snapshot subscriber."""

from __future__ import annotations

import math

import spheretrack

from conftest import Servers


def test_every_step_has_a_summary_that_matches_its_snapshot(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "lockstep", "--until", "2")
    with server.connect(client_id=4) as client:
        client.open_summaries()
        client.join_lockstep(5000, "abort")
        first = None
        while True:
            s = client.snapshot(timeout=10.0)
            m = client.summary(timeout=10.0)
            first = first or m
            assert (m.epoch, m.step, m.t, m.n) == (s.epoch, s.step, s.t, s.n)
            assert m.state_hash == s.state_hash == spheretrack.state_hash(s), f"step {s.step}"
            # The same d up to rounding (NumPy's einsum sums the squares in its own order).
            assert math.isclose(m.d, spheretrack.distance(s), rel_tol=1e-14), f"step {s.step}"
            assert all(math.isfinite(x) for x in (m.d_p, m.energy, m.norm_drift, m.tangent_drift))
            if s.finished:
                assert m.finished
                break
            client.done(s.step)
        assert first.step == 0 and m.step == 200
        assert m.d < first.d, "d decays under the exact law"


def test_a_light_reader_needs_no_snapshot_subscriber(servers: Servers) -> None:
    server = servers.start("--scenario", "paper-complete-exact", "--pace", "realtime:5", "--until", "1000")
    with server.connect(snapshots=False) as client:
        steps = [client.summary(timeout=10.0).step for _ in range(40)]
    # After the newest (history 1), every step in order.
    assert steps == list(range(steps[0], steps[0] + 40)), steps
