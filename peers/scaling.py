#!/usr/bin/env python3
"""How one `sim-server` binary scales from 1 thread to T: rounds that run 1 thread and T threads
back to back (alternating which goes first), so that both see the same host, then the median of
the per-round ratios and the ratio of the best rounds (a busy neighbour only ever slows a round
down). The final states of 1 and T threads are compared bit for bit.

    python3 peers/scaling.py BINARY [--sizes 100,1000,10000] [--threads 2] [--repeat 21] \
        [--agent-steps 2e6] [--set KEY=VALUE ...]

For the pairwise kernel (issue 14, target 4):

    python3 peers/scaling.py target/release/sim-server --set kernel=cucker-smale --set beta=0.5
"""
import argparse
import os
import statistics
import subprocess
import tempfile

import ab_core


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--sizes", default="100,1000,10000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=21)
    ap.add_argument("--agent-steps", type=float, default=2e6,
                    help="per run, divided by N for the mean field; by N² for O(N²) models (--quadratic)")
    ap.add_argument("--quadratic", action="store_true", help="the model is O(N²): steps = agent-steps·100/N²")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    ab_core.SETS.extend(args.set)
    t = args.threads
    print(f"# {args.binary}, sets {args.set}, 1 against {t} threads, load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in map(int, args.sizes.split(",")):
            per = args.agent_steps * 100 / n if args.quadratic else args.agent_steps
            steps = int(max(10, min(20000, round(per / n))))
            init = os.path.join(tmp, "init.csv")
            subprocess.run([args.binary, "run", "--scenario", "large-random", *[x for kv in args.set for x in ("--set", kv)],
                            "--set", f"random.n={n}", "--until", "0", "--set", "every=0.01", "--quiet",
                            "--states", init], check=True, capture_output=True)
            rates = {1: [], t: []}
            for r in range(args.repeat):
                for threads in ((1, t) if r % 2 == 0 else (t, 1)):
                    rates[threads].append(ab_core.run(args.binary, n, steps, threads, init, "auto")[0])
            ratio = statistics.median(b / a for a, b in zip(rates[1], rates[t]))
            best = max(rates[t]) / max(rates[1])
            outs = [os.path.join(tmp, f"{k}.csv") for k in (1, t)]
            for threads, out in zip((1, t), outs):
                ab_core.run(args.binary, n, steps, threads, init, "auto", out)
            same = open(outs[0]).read() == open(outs[1]).read()
            print(f"N = {n:>7}, {steps:>5} steps: 1 t {statistics.median(rates[1]):.3e}  {t} t "
                  f"{statistics.median(rates[t]):.3e}  {t} t / 1 t: per round {ratio:.2f}, best rounds {best:.2f}; "
                  f"final states {'bit-identical' if same else 'DIFFERENT'}", flush=True)
    print(f"# load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
