#!/usr/bin/env python3
"""Where sim-core's mean-field step spends its time: `perf record -e cpu-clock` of `sim-server run`
(no hardware counters needed), every sample's leaf attributed to a pass of the RK4 step through
the leaf's inlining chain (`addr2line -i`, the release build's line tables), and the CPU time
set against the wall time of the integration (what the threads did not use is waiting: fork-join,
wake-ups, or a host that gave the core to someone else).

    python3 peers/profile_core.py [--bin target/release/sim-server] [--freq 2000] \
        [--keep DIR] -- --set random.n=100000 --until 5 --threads 2 [--schedule streaming]

The arguments after `--` are those of `sim-server run --scenario large-random --quiet`. Prints
one line per category: share of the CPU samples, and of the wall time × threads.
"""
import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))

# (category, test on the leaf's inline chain joined by " < ", innermost first); first match wins.
RULES = [
    ("state hash (chunk_hash)", r"chunk_hash"),
    ("metrics and output (outside the timed step)", r"Metrics::of|diagnostics::energy|records::|Sink::|headless::run::\{\{closure\}\}|fmt::"),
    ("fused stage passes (fused_stage / fused_final: right-hand side and update in one loop)", r"fused_stage|fused_final"),
    ("agent kernel (local_sphere: the right-hand side, 8 agents per zmm)", r"local_sphere"),
    ("stage updates (stage_update / final_update: y + h k, acc, y += ...)", r"stage_update|final_update"),
    ("stage 1 acc = k1 (memcpy of copy_from_slice)", r"^__mem(move|cpy)"),
    ("kinetic lanes (KineticLanes::add / total)", r"KineticLanes"),
    ("means reduction (chunk_sum / chunked_sum: one running sum per chunk)", r"chunk_sum|chunked_sum|^[^<]*\{closure[^<]*@model\.rs|^(call_mut|spec_next|next|index|range)[^<]*@model\.rs"),
    ("streaming mean passes 0-2 (sums of q + p h, inline)", r"streaming::step|^[^<]*@streaming\.rs"),
    ("block loop and pass glue (for_blocks, pass/finish closures, slicing)", r"for_blocks|integrator::pass|integrator::finish|Slices|SlicesMut|vectors::|Zip|zip"),
    ("small state, stage frame, step setup (serial)", r"small_derivative|small_stage|small_final|stage_frame|Model::prepare|Rk4::step|World::step|TargetLaw|sincos|__cos|__sin"),
    ("team: spinning, claiming, waiting (parallel::team)", r"parallel::team|team::|Team::|claim_all"),
    ("rayon fork-join, sleep, wake-up (user side)", r"rayon|crossbeam|std::thread|futex|sched_yield|pthread"),
    ("page faults, zeroing of fresh pages", r"page_fault|clear_page|do_anonymous_page|handle_mm_fault|alloc_pages|folio|memcg"),
    ("kernel: scheduler, futex, syscalls, interrupts", r"^\[k\]|schedule|futex|syscall|_raw_spin|irq|softirq|task_switch|wake_up|try_to_wake|hrtimer|tick|rcu"),
]


def chain(names):
    """'f1 @file1 < f2 @file2 < ...', innermost first (the file of each level's source line)."""
    pairs = zip(names[0::2], names[1::2])
    return " < ".join(f"{f} @{os.path.basename(loc.split(':')[0])}" for f, loc in pairs)


def inline_chains(binary, addrs):
    """addr -> 'innermost < ... < outermost' function names from the line tables."""
    chains = {}
    for k in range(0, len(addrs), 2000):
        batch = addrs[k:k + 2000]
        out = subprocess.run(["addr2line", "-a", "-i", "-f", "-C", "-e", binary] + [hex(a) for a in batch],
                             capture_output=True, text=True).stdout.splitlines()
        cur, names = None, []
        for line in out:
            if re.match(r"^0x[0-9a-f]+$", line):
                if cur is not None:
                    chains[cur] = chain(names)
                cur, names = int(line, 16), []
            else:
                names.append(line)
        if cur is not None:
            chains[cur] = chain(names)
    return chains


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(HERE, "..", "target", "release", "sim-server"))
    ap.add_argument("--freq", type=int, default=2000)
    ap.add_argument("--keep", help="keep perf.data and the sample table here")
    ap.add_argument("--top", type=int, default=12, help="also list the hottest leaf functions")
    ap.add_argument("run", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    run_args = [a for a in args.run if a != "--"]
    binary = os.path.realpath(args.bin)
    tmp = args.keep or tempfile.mkdtemp()
    os.makedirs(tmp, exist_ok=True)
    data = os.path.join(tmp, "perf.data")
    cmd = [binary, "run", "--scenario", "large-random", "--quiet"] + run_args
    rec = subprocess.run(["perf", "record", "-q", "-e", "cpu-clock", "-F", str(args.freq), "-g", "-o", data, "--"] + cmd,
                         capture_output=True, text=True)
    if rec.returncode != 0:
        sys.exit(rec.stderr)
    m = re.search(r"integration ([0-9.]+) s: ([0-9.e+]+) agent-steps/s on (\d+) thread\(s\), (\S+), (\S+)", rec.stdout)
    wall_int, rate, threads, unit, schedule = float(m.group(1)), float(m.group(2)), int(m.group(3)), m.group(4), m.group(5)
    w = re.search(r"wall time\s+([0-9.]+) s", rec.stdout)
    script = subprocess.run(["perf", "script", "-i", data, "-F", "tid,ip,sym", "--no-inline", "--show-mmap-events"],
                            capture_output=True, text=True).stdout
    # Runtime addresses of the (position-independent) binary -> its link-time addresses.
    mm = re.search(r"PERF_RECORD_MMAP2 [^\[]*\[(0x[0-9a-f]+)\((0x[0-9a-f]+)\) @ (0x[0-9a-f]+) [^\]]*\]: r-xp " + re.escape(binary),
                   script)
    map_start, map_len, pgoff = (int(x, 16) for x in mm.groups())
    segs = subprocess.run(["readelf", "-lW", binary], capture_output=True, text=True).stdout
    exe = next(line.split() for line in segs.splitlines() if line.strip().startswith("LOAD") and " R E " in line)
    delta = int(exe[2], 16) - int(exe[1], 16)
    # perf script prints a user-space ip of a known binary as its file offset (older versions:
    # the runtime address); the link-time address is offset + delta.
    def to_file(ip):
        if map_start <= ip < map_start + map_len:
            return ip - map_start + pgoff + delta
        return ip + delta if pgoff <= ip < pgoff + map_len else None

    script = "\n".join(line for line in script.splitlines() if "PERF_RECORD" not in line)
    samples = []
    for block in script.strip().split("\n\n"):
        lines = block.strip().split("\n")
        if len(lines) < 2:
            continue
        tid = lines[0].strip()
        frames = []
        for line in lines[1:]:
            parts = line.strip().split(None, 1)
            ip = int(parts[0], 16)
            frames.append((ip, parts[1] if len(parts) > 1 else "?"))
        samples.append((tid, frames))
    # The leaf's inline chain, for leaves inside the binary.
    leaf_ips = sorted({to_file(f[0][0]) for _, f in samples if f and to_file(f[0][0]) is not None})
    chains = inline_chains(binary, leaf_ips)
    cats, leaves, tids = collections.Counter(), collections.Counter(), collections.Counter()
    for tid, frames in samples:
        ip, sym = frames[0]
        kernel = ip >= 0xffff000000000000
        chain = chains.get(to_file(ip)) or sym
        if kernel:
            chain = "[k] " + sym
        callers = " < ".join(s for _, s in frames[1:6])
        for name, rule in RULES:
            if re.search(rule, chain) or (name.startswith("stage 1") and re.search(rule, sym) and "integrator" in callers):
                cats[name] += 1
                break
            if name.startswith("rayon") and re.search(rule, chain + " < " + callers) and not kernel:
                cats[name] += 1
                break
        else:
            cats["other: " + chain.split(" < ")[0][:90]] += 1
        leaves[(chain.split(" < ")[-1].split(" @")[0] if not kernel else chain)[:100]] += 1
        tids[tid] += 1
    total = sum(cats.values())
    cpu = total / args.freq
    print(f"# sim-server run --scenario large-random {' '.join(run_args)}: {unit}, {schedule}, {threads} thread(s); "
          f"{rate:.4e} agent-steps/s, integration {wall_int:.3f} s of wall {w.group(1) if w else '?'} s")
    print(f"# {total} samples at {args.freq} Hz = {cpu:.2f} s CPU; threads x wall = {threads * float(w.group(1) if w else wall_int):.2f} s "
          f"(CPU/(threads x wall) = {cpu / (threads * float(w.group(1) if w else wall_int)):.0%}); samples per thread: "
          + ", ".join(str(v) for _, v in tids.most_common(4)))
    for name, v in cats.most_common():
        if v / total >= 0.002:
            print(f"{100 * v / total:6.1f}%  {name}")
    if args.top:
        print("# hottest functions (outermost inline frame of the leaf)")
        for name, v in leaves.most_common(args.top):
            print(f"   {100 * v / total:5.1f}%  {name}")


if __name__ == "__main__":
    main()
