#!/usr/bin/env python3
"""A vectorized NumPy implementation of the spheretrack model, the baseline of BENCHMARKS.md.

Same model as sim-core with constant sigma (the O(N) mean-field form), the paper's periodic target
law u = a (cos t, sin t, 1), the control laws none/paper/exact, and classical RK4 on the whole
state, the moving frame S and the dissipated energy included, exactly as sim-core integrates them.

    python3 peers/numpy_sphere.py --init STATES.csv --steps K --dt DT --c-q CQ --c-p CP \
        --sigma S --a A --law exact [--out FINAL.csv]

--init takes a states CSV of `sim-server run --states` (its first step), so both implementations
start from the same bits; --out writes the final step in the same format for comparison.
Prints `numpy N steps seconds agent_steps_per_second`.
"""
import argparse
import time

import numpy as np


def read_states(path):
    rows = [l.strip().split(",") for l in open(path) if l.strip()][1:]
    step0 = rows[0][0]
    rows = [r for r in rows if r[0] == step0]
    target = next(r for r in rows if r[2] == "target")
    agents = sorted((r for r in rows if r[2] != "target"), key=lambda r: int(r[2]))
    f = lambda r: [float(x) for x in r[3:9]]
    tq, tp = np.array(f(target)[:3]), np.array(f(target)[3:])
    a = np.array([f(r) for r in agents])
    return int(step0), tq, tp, a[:, :3].copy(), a[:, 3:].copy()


def dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def rhs(t, y, prm):
    tq, tp, q, p, frame = y["tq"], y["tp"], y["q"], y["p"], y["frame"]
    sigma, c_q, c_p, a, law = prm
    u = a * np.array([np.cos(t), np.sin(t), 1.0])
    qg2 = tq @ tq
    ug = qg2 * u - (u @ tq) * tq
    ag = ug - (tp @ tp) / qg2 * tq
    w = np.cross(tq, tp)
    w_dot = np.cross(tq, ag)
    mean = sigma * q.mean(axis=0)
    qq = dot(q, q)
    acc = -(dot(p, p) / qq)[:, None] * q
    acc += qq[:, None] * mean - dot(q, mean[None, :])[:, None] * q
    acc += c_q * (qq[:, None] * tq - (q @ tq)[:, None] * q)
    rot = (q @ tq)[:, None] * tp + (tq @ tp) * q - (q @ tp)[:, None] * tq
    acc += c_p * (rot - p)
    if law in ("paper", "exact"):
        wq = q @ w
        acc += 2.0 * wq[:, None] * np.cross(q, p) + np.cross(w_dot[None, :], q)
        if law == "exact":
            acc -= wq[:, None] * (w[None, :] - (wq / qq)[:, None] * q)
    v = (p - np.cross(w[None, :], q)) @ frame  # rows of S^T x
    dframe = np.cross(w[None, :], frame.T).T
    return {
        "tq": tp,
        "tp": ag,
        "q": p,
        "p": acc,
        "frame": dframe,
        "dissipated": c_p * np.sum(v * v) / len(q),
    }


def axpy(y, h, k):
    return {key: y[key] + h * k[key] for key in y}


def rk4(t, dt, y, prm):
    k1 = rhs(t, y, prm)
    k2 = rhs(t + dt / 2, axpy(y, dt / 2, k1), prm)
    k3 = rhs(t + dt / 2, axpy(y, dt / 2, k2), prm)
    k4 = rhs(t + dt, axpy(y, dt, k3), prm)
    return {key: y[key] + dt / 6 * (k1[key] + 2 * k2[key] + 2 * k3[key] + k4[key]) for key in y}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--init", required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--dt", type=float, required=True)
    ap.add_argument("--c-q", type=float, required=True)
    ap.add_argument("--c-p", type=float, required=True)
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--a", type=float, default=0.5)
    ap.add_argument("--law", choices=["none", "paper", "exact"], default="exact")
    ap.add_argument("--out")
    args = ap.parse_args()
    step0, tq, tp, q, p = read_states(args.init)
    y = {"tq": tq, "tp": tp, "q": q, "p": p, "frame": np.eye(3), "dissipated": 0.0}
    prm = (args.sigma, args.c_q, args.c_p, args.a, args.law)
    start = time.perf_counter()
    for k in range(args.steps):
        y = rk4((step0 + k) * args.dt, args.dt, y, prm)
    seconds = time.perf_counter() - start
    n = len(q)
    print(f"numpy {n} {args.steps} {seconds:.6f} {n * args.steps / seconds:.1f}")
    if args.out:
        step = step0 + args.steps
        t = step * args.dt
        with open(args.out, "w") as f:
            f.write("step,t,body,qx,qy,qz,px,py,pz\n")
            f.write(f"{step},{t!r},target,{','.join(repr(float(x)) for x in (*y['tq'], *y['tp']))}\n")
            for i in range(n):
                f.write(f"{step},{t!r},{i},{','.join(repr(float(x)) for x in (*y['q'][i], *y['p'][i]))}\n")


if __name__ == "__main__":
    main()
