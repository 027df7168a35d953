"""An external target controller that tries to escape: at every step it pushes the target away from
the agents' mean position, along the sphere, with the largest input the scenario uses. The agents'
exact law (erratum E1) still tracks it: d(t) = max_i |q_i - q_target| decays at the theory's rate
c_p/2 whatever the target does, and this script prints the fitted rate next to it.

Run it against a lockstep server with an external target, for example::

    sim-server serve --scenario paper-complete-exact --pace lockstep --target-control external --until 150
    python evader.py

The controller joins lockstep, so the server takes each step only once this script has sent the
input for it: the run is reproducible, whatever the machine's speed.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import spheretrack


def escape_input(s: spheretrack.Snapshot, amplitude: float, previous: np.ndarray) -> np.ndarray:
    """u = amplitude · (the unit tangent at the target pointing away from the agents' mean)."""
    qg = s.target_q
    away = qg - s.q.mean(axis=0)
    tangent = away - (away @ qg) * qg / (qg @ qg)
    norm = float(np.linalg.norm(tangent))
    if not np.isfinite(norm) or norm == 0.0:
        return previous  # the mean sits exactly on the target: keep pushing the same way
    u: np.ndarray = amplitude * tangent / norm
    return u


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instance", default="default", help="the server's --instance")
    ap.add_argument("--prefix", default=None, help="the server's --prefix")
    ap.add_argument("--id", type=int, default=21, help="this controller's client id")
    ap.add_argument("--until", type=float, default=150.0, help="stop at this model time")
    ap.add_argument("--window", type=float, nargs=2, default=(40.0, 150.0), metavar=("T0", "T1"),
                    help="the fit window of ln d(t)")  # fmt: skip
    ap.add_argument("--amplitude", type=float, default=None,
                    help="|u| of the escape (default: the scenario's a·√2, the size of its own law)")  # fmt: skip
    ap.add_argument("--deadline-ms", type=int, default=2000, help="the lockstep deadline per step")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the server")
    args = ap.parse_args(argv)
    spheretrack.exit_on_sigterm()

    with spheretrack.connect(args.instance, args.prefix, timeout=args.timeout, client_id=args.id) as client:
        info = client.info
        if not info.external_target:
            print("evader: the server drives its target itself: start it with --target-control external",
                  file=sys.stderr)  # fmt: skip
            return 2
        amplitude = args.amplitude if args.amplitude is not None else info.target_a * np.sqrt(2.0)
        amplitude = min(amplitude, info.max_u)
        client.join_lockstep(args.deadline_ms, "abort")
        every = max(1, round(0.1 / info.dt))  # d(t) every 0.1 model time units
        u = np.zeros(3)
        samples: list[tuple[float, float]] = []
        while True:
            with client.snapshot(timeout=args.timeout) as s:
                if s.step % every == 0:
                    samples.append((s.t, spheretrack.distance(s)))
                if s.t >= args.until - 0.5 * info.dt or s.finished:
                    break
                u = escape_input(s, amplitude, u)
                client.send(u, s.step)
        refused = [a for a in client.acks() if not a.applied]
        client.leave()
    t0, t1 = args.window
    fit = spheretrack.fit_decay_rate(samples, t0, t1)
    theory = info.c_p / 2.0
    print(f"evader: |u| = {amplitude:.4f} away from the agents' mean, {len(samples)} samples of d(t)")
    print(f"evader: d(0) = {samples[0][1]:.4e}, d({samples[-1][0]:g}) = {samples[-1][1]:.4e}")
    if refused:
        print(f"evader: {len(refused)} inputs refused, first {refused[0]!r}")
    if fit is None:
        print(f"evader: no fit: fewer than two samples in t in [{t0:g}, {t1:g}]")
        return 1
    rate, used = fit
    print(
        f"fitted decay rate {rate:.6f} on t in [{t0:g}, {t1:g}] ({used} samples); "
        f"theory c_p/2 = {theory:.6f} ({100.0 * (rate / theory - 1.0):+.2f} %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
