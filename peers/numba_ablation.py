#!/usr/bin/env python3
"""What the Numba peer's fusions are worth: the same step loop organised as sim-core organises its
stage passes, one difference at a time, all with sim-core's summation order (so every variant
gives sim-core's bits, which is checked), timed in one run against sim-core itself.

    python peers/numba_ablation.py [--sizes 10000,100000] [--threads 1] [--repeat 5] \
        [--bin target/release/sim-server] [--agent-steps 2e7]

Variants (numba_sphere.make_integrator):
  fused        the peer: per chunk one loop (right-hand side + RK4 update), then the next stage's
               position sums and the kinetic lanes from cache; mean summed serially (sim-core's order)
  lanes        the same with the mean summed in 8 lanes (the peer's default; other bits)
  split-update the agent loop stores 64 accelerations, a second loop updates (sim-core's Block
               + stage_update)
  split-mean   each stage's mean in a pass of its own over the positions (sim-core's chunked_sum)
  split-both   both: sim-core's organisation, in Numba
  velocities   the peer given sim-core's session-6 change (fused.rs): only the stage velocities
               stored, the stage positions recomputed; mean summed serially
  vel-lanes    the same with the mean summed in 8 lanes
Rates are agent-steps per second of CPU time of the calling thread (1 thread: robust to a shared
core) or of wall time (--threads > 1), medians of --repeat interleaved rounds.
"""
import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

ap = argparse.ArgumentParser()
ap.add_argument("--sizes", default="10000,100000")
ap.add_argument("--threads", type=int, default=1)
ap.add_argument("--repeat", type=int, default=5)
ap.add_argument("--agent-steps", type=float, default=2e7)
ap.add_argument("--idle-gate", type=float, default=0.0, metavar="S",
                help="before each timed run wait up to S s for a host without other work (see compare_numba)")
ap.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "sim-server"))
ARGS = ap.parse_args()
os.environ.setdefault("NUMBA_NUM_THREADS", str(max(1, ARGS.threads)))
import numba_sphere  # noqa: E402

numba_sphere._early_options(["--threads", str(ARGS.threads)])
import numba  # noqa: E402
import numpy as np  # noqa: E402

VARIANTS = {  # (serial_mean, split_update, split_mean, velocities)
    "fused": (True, False, False, False),
    "lanes": (False, False, False, False),
    "split-update": (True, True, False, False),
    "split-mean": (True, False, True, False),
    "split-both": (True, True, True, False),
    "velocities": (True, False, False, True),
    "vel-lanes": (False, False, False, True),
}
P = dict(c_q=5.0, c_p=1.0, sigma=1.0, a=0.5)


def wait_idle():
    """Up to --idle-gate seconds for the other work on the host to fall below 10 % of the CPUs."""
    deadline = time.monotonic() + ARGS.idle_gate
    while ARGS.idle_gate and time.monotonic() < deadline:
        def sample():
            f = [int(x) for x in open("/proc/stat").readline().split()[1:]]
            return sum(f), f[3] + f[4]
        t0, i0 = sample()
        time.sleep(0.5)
        t1, i1 = sample()
        if 1.0 - (i1 - i0) / max(1, t1 - t0) < 0.10:
            return


def core_run(n, steps, init, out=None):
    until = steps * 0.01
    cmd = [ARGS.bin, "run", "--scenario", "large-random", "--set", f"random.n={n}", "--until", repr(until),
           "--set", f"every={max(until, 0.01)!r}", "--threads", str(ARGS.threads), "--quiet", "--init", init,
           "--schedule", "stages"] + (["--states", out] if out else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    wall = float(text.split(" agent-steps/s")[0].split()[-1]) if steps else 0.0
    return wall, cpu


def main():
    runs = {}
    for name, v in VARIANTS.items():
        split = {(False, False): "none", (True, False): "update", (False, True): "mean", (True, True): "both"}[v[1:3]]
        numba_sphere.warm_up("exact", argparse.Namespace(dt=0.01, serial_mean=v[0], split=split, velocities=v[3], **P))
        runs[name] = numba_sphere.integrator("exact", *v)
    numba.set_num_threads(ARGS.threads)
    print(f"# numba {numba.__version__}, layer {numba.threading_layer()}, {ARGS.threads} thread(s), "
          f"load {os.getloadavg()[0]:.2f}; sim-core --schedule stages; rates in agent-steps/s of "
          f"{'CPU time (thread)' if ARGS.threads == 1 else 'wall time'}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in map(int, ARGS.sizes.split(",")):
            steps = int(max(10, min(2000, round(ARGS.agent_steps / n))))
            init = os.path.join(tmp, "init.csv")
            subprocess.run([ARGS.bin, "run", "--scenario", "large-random", "--set", f"random.n={n}", "--until", "0",
                            "--set", "every=0.01", "--quiet", "--states", init], check=True, capture_output=True)
            _, target, y0 = numba_sphere.read_states(init)
            setup = statistics.median(core_run(n, 0, init)[1] for _ in range(3))
            rates = {k: [] for k in ["sim-core"] + list(VARIANTS)}
            finals = {}
            names = ["sim-core"] + list(VARIANTS)
            for r in range(ARGS.repeat):
                for name in names[r % len(names):] + names[:r % len(names)]:
                    wait_idle()
                    if name == "sim-core":
                        wall, cpu = core_run(n, steps, init)
                        rates[name].append(n * steps / (cpu - setup) if ARGS.threads == 1 else wall)
                        continue
                    y, small = y0.copy(), numba_sphere.initial_small(target)
                    t0, c0 = time.perf_counter(), time.thread_time()
                    runs[name](y, small, 0, steps, 0.01, P["c_q"], P["c_p"], P["sigma"], P["a"])
                    t1, c1 = time.perf_counter() - t0, time.thread_time() - c0
                    rates[name].append(n * steps / (c1 if ARGS.threads == 1 else t1))
                    finals[name] = y
            out = os.path.join(tmp, "core.csv")
            core_run(n, steps, init, out)
            lines = open(out).read().splitlines()
            last = lines[-1].split(",")[0]
            core = np.array([[float(x) for x in r.split(",")[3:9]] for r in lines[1:]
                             if r.startswith(last + ",") and ",target," not in r])
            same = {k: bool(np.array_equal(core, v.T)) for k, v in finals.items()}
            # The serial-mean variants are one arithmetic in other orders of memory: the same bits
            # as `fused`, over any number of steps (sim-core's agree only for the first 24 steps:
            # its sin and cos are not glibc's, BENCHMARKS.md session 6).
            as_fused = {k: bool(np.array_equal(finals["fused"], v)) for k, v in finals.items() if VARIANTS[k][0]}
            med = {k: statistics.median(v) for k, v in rates.items()}
            base = med["fused"]
            print(f"N = {n}, {steps} steps:")
            for k in names:
                per = [a / b for a, b in zip(rates[k], rates["fused"])]
                print(f"  {k:>12} {med[k]:10.3e}  / fused {med[k] / base:5.2f} (per round median "
                      f"{statistics.median(per):.2f})" + (f"  bits = sim-core: {same[k]}" if k in same else "")
                      + (f", = fused: {as_fused[k]}" if k in as_fused else ""),
                      flush=True)
    print(f"# load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
