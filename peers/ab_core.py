#!/usr/bin/env python3
"""A/B of two `sim-server` binaries on the same initial data: interleaved runs, medians, and a check
that both write the same final states bit for bit (the contract every optimisation must keep).

    python3 peers/ab_core.py A_BINARY B_BINARY [--sizes 10000,100000,1000000] [--threads 1,2] \
        [--repeat 5] [--schedule auto] [--agent-steps 4e7] [--idle-gate S] [--set KEY=VALUE ...]

Rates are agent-steps per second of `sim-server run`'s own integration figure (wall time); with
1 thread also by CPU time (the process's minus that of a 0-step run), which a busy neighbour
disturbs less; and the ratio of the best rounds, since a busy neighbour only ever slows a round down.
B/A > 1 means B is faster.
"""
import argparse
import os
import resource
import statistics
import subprocess
import tempfile
import time


def busy(window=0.5):
    def sample():
        f = [int(x) for x in open("/proc/stat").readline().split()[1:]]
        return sum(f), f[3] + f[4]
    t0, i0 = sample()
    time.sleep(window)
    t1, i1 = sample()
    return 1.0 - (i1 - i0) / max(1, t1 - t0)


SETS = []  # extra scenario overrides (--set), the same for A and B


def run(binary, n, steps, threads, init, schedule, out=None):
    until = steps * 0.01
    sets = [x for kv in SETS for x in ("--set", kv)]
    cmd = [binary, "run", "--scenario", "large-random", *sets, "--set", f"random.n={n}", "--until", repr(until),
           "--set", f"every={max(until, 0.01)!r}", "--threads", str(threads), "--quiet", "--init", init,
           "--schedule", schedule] + (["--states", out] if out else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    rate = float(text.split(" agent-steps/s")[0].split()[-1]) if steps else 0.0
    return rate, cpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--schedule", default="auto")
    ap.add_argument("--agent-steps", type=float, default=4e7)
    ap.add_argument("--idle-gate", type=float, default=0.0, metavar="S")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario override for both binaries, e.g. kernel=cucker-smale (repeatable)")
    args = ap.parse_args()
    SETS.extend(args.set)
    print(f"# A = {args.a}\n# B = {args.b}\n# schedule {args.schedule}, sets {args.set}, "
          f"load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in map(int, args.sizes.split(",")):
            steps = int(max(10, min(2000, round(args.agent_steps / n))))
            init = os.path.join(tmp, "init.csv")
            subprocess.run([args.a, "run", "--scenario", "large-random", *[x for kv in SETS for x in ("--set", kv)],
                            "--set", f"random.n={n}", "--until", "0",
                            "--set", "every=0.01", "--quiet", "--states", init], check=True, capture_output=True)
            setup = {k: statistics.median(run(b, n, 0, 1, init, args.schedule)[1] for _ in range(3))
                     for k, b in (("A", args.a), ("B", args.b))}
            for threads in map(int, args.threads.split(",")):
                rates = {"A": [], "B": []}
                cpu = {"A": [], "B": []}
                for r in range(args.repeat):
                    for k in ("AB" if r % 2 == 0 else "BA"):
                        deadline = time.monotonic() + args.idle_gate
                        while args.idle_gate and busy() > 0.10 and time.monotonic() < deadline:
                            pass
                        rate, c = run(args.a if k == "A" else args.b, n, steps, threads, init, args.schedule)
                        rates[k].append(rate)
                        cpu[k].append(n * steps / max(1e-9, c - setup[k]))
                ma, mb = statistics.median(rates["A"]), statistics.median(rates["B"])
                per = statistics.median(b / a for a, b in zip(rates["A"], rates["B"]))
                best = max(rates["B"]) / max(rates["A"])
                line = (f"N = {n:>8}, {steps:>4} steps, {threads} t: A {ma:.3e}  B {mb:.3e}  B/A {mb / ma:.2f} "
                        f"(per round {per:.2f}, best rounds {best:.2f})")
                if threads == 1:
                    ca, cb = statistics.median(cpu["A"]), statistics.median(cpu["B"])
                    line += f"; by CPU time A {ca:.3e}  B {cb:.3e}  B/A {cb / ca:.2f}"
                print(line, flush=True)
            outs = [os.path.join(tmp, f"{k}.csv") for k in "AB"]
            for b, out in zip((args.a, args.b), outs):
                run(b, n, steps, 2, init, args.schedule, out)
            same = open(outs[0]).read() == open(outs[1]).read()
            print(f"#   final states after {steps} steps (2 threads): {'bit-identical' if same else 'DIFFERENT'}",
                  flush=True)
    print(f"# load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
