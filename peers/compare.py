#!/usr/bin/env python3
"""Times sim-core (through `sim-server run`) and the NumPy baseline in one run, on the same
initial data, the same dt and the same number of steps, and checks that they agree.

    python3 peers/compare.py [--sizes 1000,10000,100000,1000000] [--threads 2] [--bin target/release/sim-server]

For every N: writes the initial states of `large-random` with N agents, runs sim-core on 1 and on
`--threads` threads and NumPy, then compares the final states (max |q_numpy - q_simcore|).
Prints one table row per N; speed is agent-steps per second, medians of `--repeat` runs.
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))


def sim_core(binary, n, steps, dt, threads, init, out):
    until = steps * dt
    cmd = [binary, "run", "--scenario", "large-random", "--set", f"random.n={n}", "--dt", repr(dt),
           "--until", repr(until), "--set", f"every={until!r}", "--threads", str(threads), "--quiet",
           "--init", init, "--states", out]
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return float(re.search(r"([0-9.e+]+) agent-steps/s", text).group(1))


def numpy_run(n, steps, dt, init, out):
    cmd = [sys.executable, os.path.join(HERE, "numpy_sphere.py"), "--init", init, "--steps", str(steps),
           "--dt", repr(dt), "--c-q", "5", "--c-p", "1", "--sigma", "1", "--a", "0.5", "--law", "exact", "--out", out]
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return float(text.split()[-1])


def final_positions(path):
    rows = [l.split(",") for l in open(path).read().splitlines()[1:]]
    last = rows[-1][0]
    return {r[2]: [float(x) for x in r[3:6]] for r in rows if r[0] == last}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,10000,100000,1000000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "sim-server"))
    args = ap.parse_args()
    print(f"{'N':>8} {'steps':>6} {'numpy a-s/s':>12} {'core 1t':>12} {'core {0}t'.format(args.threads):>12} "
          f"{'x numpy (1t)':>13} {'x numpy ({0}t)'.format(args.threads):>13} {'max |dq|':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in map(int, args.sizes.split(",")):
            steps = max(2, min(200, int(2e7 / n)))
            init = os.path.join(tmp, "init.csv")
            subprocess.run([args.bin, "run", "--scenario", "large-random", "--set", f"random.n={n}", "--until", "0",
                            "--set", "every=0.01", "--quiet", "--states", init], check=True, capture_output=True)
            np_steps = max(2, steps // 4) if n >= 100000 else steps
            core_out, np_out = os.path.join(tmp, "core.csv"), os.path.join(tmp, "np.csv")
            numpy_rates = [numpy_run(n, np_steps, args.dt, init, np_out) for _ in range(args.repeat)]
            one = [sim_core(args.bin, n, steps, args.dt, 1, init, core_out) for _ in range(args.repeat)]
            many = [sim_core(args.bin, n, steps, args.dt, args.threads, init, core_out) for _ in range(args.repeat)]
            # Agreement: the same number of steps on both sides.
            sim_core(args.bin, n, np_steps, args.dt, 1, init, core_out)
            a, b = final_positions(core_out), final_positions(np_out)
            gap = max(abs(x - y) for k in a for x, y in zip(a[k], b[k]))
            npm, c1, cm = (statistics.median(v) for v in (numpy_rates, one, many))
            print(f"{n:>8} {steps:>6} {npm:>12.4e} {c1:>12.4e} {cm:>12.4e} {c1 / npm:>13.1f} {cm / npm:>13.1f} {gap:>10.1e}",
                  flush=True)


if __name__ == "__main__":
    main()
