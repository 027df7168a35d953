"""An observer that never sees the target: only the agents' positions, each with seeded Gaussian
noise. It estimates the target's position and velocity online with a constant-velocity Kalman
filter on the sphere (error state in the tangent plane at the estimate, moved along great
circles), taking the agents' noisy mean position as its measurement of the target: the agents
track the target, so that measurement's bias is at most d(t) and vanishes as they converge.
It prints its errors against the truth (read from the snapshot only to score the estimate).

Run it against any sphere server, for example::

    sim-server serve --scenario paper-complete-exact --pace lockstep
    python estimator.py --lockstep --until 100 [--plot estimator.png]

With ``--lockstep`` the server waits for this observer every step (reproducible); without it,
the filter runs on whatever snapshots arrive (it uses the actual time between them).
Figures need matplotlib (optional).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

import spheretrack


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` about the unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    r: np.ndarray = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    return r


def transport(q: np.ndarray, step: np.ndarray) -> np.ndarray:
    """The rotation that moves unit q along the great circle of the tangent vector ``step`` by
    its length (the exponential map); it also parallel-transports tangent vectors."""
    angle = float(np.linalg.norm(step))
    if angle < 1e-15:
        return np.eye(3)
    return rotation(cross(q, step) / angle, angle)


class SphereKalman:
    """Constant-velocity Kalman filter on the unit sphere.

    The state is a point ``q`` on the sphere and a tangent velocity ``v``; the filter's error
    state is (δq, δv) in the tangent plane at ``q``, in an orthonormal basis ``E`` (3 × 2) that
    is parallel-transported with ``q``. Process noise: white acceleration of spectral density
    ``accel**2``; measurement: a point on the sphere with isotropic noise ``sigma`` per axis.
    """

    def __init__(self, q0: np.ndarray, sigma: float, accel: float) -> None:
        self.q = q0 / np.linalg.norm(q0)
        a = np.array([1.0, 0.0, 0.0]) if abs(self.q[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = a - (a @ self.q) * self.q
        e1 /= np.linalg.norm(e1)
        self.E = np.column_stack([e1, cross(self.q, e1)])
        self.v = np.zeros(3)
        self.P = np.diag([sigma**2, sigma**2, 1.0, 1.0])
        self.R = np.eye(2) * sigma**2
        self.accel2 = accel**2
        self._dt = -1.0
        self._F = np.eye(4)
        self._Q = np.zeros((4, 4))

    def predict(self, dt: float) -> None:
        rot = transport(self.q, self.v * dt)
        self.q = rot @ self.q
        self.v = rot @ self.v
        self.E = rot @ self.E
        if dt != self._dt:  # the same dt every step in lockstep: built once
            self._dt = dt
            F = self._F = np.eye(4)
            F[0, 2] = F[1, 3] = dt
            q = self.accel2
            Q = self._Q = np.zeros((4, 4))
            Q[:2, :2] = np.eye(2) * q * dt**3 / 3.0
            Q[:2, 2:] = Q[2:, :2] = np.eye(2) * q * dt**2 / 2.0
            Q[2:, 2:] = np.eye(2) * q * dt
        self.P = self._F @ self.P @ self._F.T + self._Q

    def update(self, z: np.ndarray) -> None:
        z = z / np.linalg.norm(z)
        # The log map of z at q, in the basis E: the innovation.
        c = float(np.clip(z @ self.q, -1.0, 1.0))
        tangent = z - c * self.q
        norm = float(np.linalg.norm(tangent))
        log = tangent * (math.acos(c) / norm) if norm > 1e-15 else np.zeros(3)
        y = self.E.T @ log
        S = self.P[:2, :2] + self.R
        K = self.P[:, :2] @ np.linalg.inv(S)
        dx = K @ y
        self.P = self.P - K @ self.P[:2, :]
        rot = transport(self.q, self.E @ dx[:2])
        self.v = rot @ (self.v + self.E @ dx[2:])
        self.q = rot @ self.q
        self.E = rot @ self.E
        self.v -= (self.v @ self.q) * self.q  # keep it tangent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instance", default="default", help="the server's --instance")
    ap.add_argument("--prefix", default=None, help="the server's --prefix")
    ap.add_argument("--id", type=int, default=31, help="this observer's client id (for --lockstep)")
    ap.add_argument("--lockstep", action="store_true", help="join lockstep (send done each step)")
    ap.add_argument("--until", type=float, default=100.0, help="stop at this model time")
    ap.add_argument("--noise", type=float, default=0.05, help="σ of the position noise per axis")
    ap.add_argument("--accel", type=float, default=0.3, help="the filter's white-acceleration σ")
    ap.add_argument("--seed", type=int, default=20261215, help="the noise's seed")
    ap.add_argument("--print-every", type=float, default=10.0, help="model time between lines")
    ap.add_argument("--plot", default=None, metavar="FILE.png", help="a figure of the errors (matplotlib)")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the server")
    args = ap.parse_args(argv)
    spheretrack.exit_on_sigterm()
    rng = np.random.default_rng(args.seed)

    client_id = args.id if args.lockstep else 0
    rows: list[tuple[float, float, float, float]] = []  # t, position error, velocity error, d
    with spheretrack.connect(args.instance, args.prefix, timeout=args.timeout, client_id=client_id) as client:
        if client.info.model is not spheretrack.ModelKind.SPHERE:
            print("estimator: the server runs the flat model; this filter lives on the sphere", file=sys.stderr)
            return 2
        if args.lockstep:
            client.join_lockstep(2000, "abort")
        n = client.info.n
        sigma_mean = args.noise / math.sqrt(n)  # the noise of the mean of n noisy positions
        kf: SphereKalman | None = None
        last_t = 0.0
        next_print = 0.0
        print(f"{'t':>8} {'|q_est - q_target|':>20} {'|p_est - p_target|':>20} {'d(t)':>12}")
        while True:
            with client.snapshot(timeout=args.timeout) as s:
                noisy = s.q + rng.normal(0.0, args.noise, size=(n, 3))  # all this observer sees
                z = noisy.mean(axis=0)
                if kf is None:
                    kf = SphereKalman(z, sigma_mean, args.accel)
                else:
                    kf.predict(s.t - last_t)
                    kf.update(z)
                last_t = s.t
                err_q = float(np.linalg.norm(kf.q - s.target_q))
                err_p = float(np.linalg.norm(kf.v - s.target_p))
                rows.append((s.t, err_q, err_p, spheretrack.distance(s)))
                if s.t >= next_print - 1e-9:
                    print(f"{s.t:8.2f} {err_q:20.4e} {err_p:20.4e} {rows[-1][3]:12.4e}", flush=True)
                    next_print += args.print_every
                done = s.t >= args.until - 1e-9 or s.finished
                if args.lockstep and not done:
                    client.done(s.step)
            if done:
                break
        if args.lockstep:
            client.leave()
    late = [r for r in rows if r[0] >= 0.5 * args.until]
    print(
        f"estimator: {len(rows)} estimates; t >= {0.5 * args.until:g}: mean position error "
        f"{np.mean([r[1] for r in late]):.4e}, mean velocity error {np.mean([r[2] for r in late]):.4e} "
        f"(noise σ = {args.noise:g} per agent and axis)"
    )
    if args.plot:
        plot(rows, args.plot)
    return 0


def plot(rows: list[tuple[float, float, float, float]], path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("estimator: no figure: matplotlib is not installed (pip install matplotlib)")
        return
    t, eq, ep, d = (np.array(c) for c in zip(*rows))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(t, eq, label="|q_est − q_γ|")
    ax.semilogy(t, ep, label="|p_est − p_γ|")
    ax.semilogy(t, d, "k--", lw=0.8, label="d(t) = max_i |q_i − q_γ|")
    ax.set_xlabel("t")
    ax.set_title("Target estimated from noisy agent positions")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"estimator: wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
