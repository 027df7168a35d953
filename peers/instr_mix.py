#!/usr/bin/env python3
"""The dynamic instruction mix of sim-core's hot loops (issue 25, target 4), without hardware
counters: `sim-server run` under valgrind's callgrind (`--dump-instr=yes`: an execution count for
every instruction address), each executed address disassembled from the binary (`objdump -d -M
intel`) and classified by its mnemonic and operands; per function and over the selected functions.

    python3 peers/instr_mix.py [--bin target/release/sim-server] --case meanfield [--n 10000] \
        [--steps 5] [--unit avx2] [--functions REGEX] [--keep DIR] [--json FILE]
    python3 peers/instr_mix.py --case pairwise --beta 0.3 --n 1000 --steps 3
    python3 peers/instr_mix.py -- --scenario paper-practical --until 0.1 --vector-unit baseline
    python3 peers/instr_mix.py --from-file callgrind.out --bin BIN      (analyse an earlier run)

Presets: `meanfield` is `run --scenario large-random --set random.n=N --dt DT --until steps·DT
--set every=steps·DT --threads 1 --vector-unit UNIT --quiet`; `pairwise` adds `--set
kernel=cucker-smale --set beta=B`. Arguments after `--` replace the preset (`run` is added).
N and the number of steps are read back from sim-server's own output, so that the per agent-step
column (count / (N × steps), all four RK4 stages of one agent's step together) is there for any run.

What is counted: only the self instructions of the functions whose (demangled, hash-free) name
matches `--functions` (default: sim-core's integration and model code, the pairwise tiles and
det_math; `--list` prints every function with its share and whether it is selected). What LLVM
inlined into them is theirs; what they call is not (memcpy, memset, libm, allocation, the metrics
of the output steps: printed apart as inclusive counts of the calls leaving the selection, with
their callers, unclassified; a callee that calls back into the selection, the fork-join helpers, is
named without a count). Start-up, the initial state, the metrics and output rows fall outside the
default selection, so no 0-step run is subtracted; a selected function that also runs outside the
steps (a constructor, a first-step setup) is counted whole: read the per-function tables. Each
callgrind cost line is one address of one function; `calls=` lines and the inclusive cost line
after each are not self instructions and are skipped. The parser's total of self instructions is
checked against callgrind_annotate's PROGRAM TOTALS and, per selected function, against its
file:function lines summed by function.

Classes (one per instruction, mutually exclusive): FP arithmetic by element type, packed width
(xmm/ymm/zmm) and operation (add/sub incl. hadd/addsub; mul; div; sqrt; min/max/compare/blend;
FMA: must be zero, the project forbids contraction, any is flagged; other: round, rcp, getexp…);
scalar FP (…sd/…ss, ucomisd) likewise; conversions (cvt*, pmovzx/sx); vector integer and bitwise
logic (incl. and/andn/or/xor pd, movmsk, ptest, integer blends); shuffles, permutes, broadcasts,
inserts and extracts; gathers/scatters; AVX-512 mask-register ops; moves (vector and general
purpose, each split into load / store / register); push/pop; scalar integer ALU (incl. lea,
cmp/test, cmov, setcc); branches (conditional, jmp, call, ret); other (named). The memory table is
a second view of the same instructions: those with an explicit memory operand (lea and nop are
not accesses; the implicit stack accesses of push/pop/call/ret are not counted), loads split into
data movement (moves, broadcasts, inserts, gathers) and a memory source of arithmetic, compare,
logic or conversion; stores into pure stores and read-modify-write. Flops: lanes × operations for
add/sub, mul, div, sqrt (each of div and sqrt once per lane), FMA twice; min/max/compare/blend
are not flops. Lanes are the register width over the element width: AVX-512 masking would make
that an upper bound (it does not arise here). Element type and width are the mnemonic's and the
registers': a vblendps on f64 data counts as an f32 blend, a vmovhpd load as an insert with a
load. A check that needs no reference: the flops per agent-step of one run under `--vector-unit
avx2` and `baseline` should agree (same arithmetic, other widths).

Limits: valgrind does not emulate AVX-512, so sim-core's run-time CPU check finds AVX2 at best
and the measured mix is that of the AVX2 (or baseline) unit; `--vector-unit avx512` is refused by
sim-server under valgrind. The counts are instructions retired in valgrind's model, exact and
deterministic (no sampling), but say nothing about cycles, ports or cache misses. An address
that does not fall on an instruction start of the disassembly is counted as unattributed, never
guessed. Valgrind runs the program some 50× slower: keep N × steps small (the pairwise model's
cost grows as N²). The binary is read at the path given: snapshot it if it may be rebuilt.
"""
import argparse
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

DEFAULT_FUNCTIONS = r"^<?sim_core::(integration|model|det_math)::"


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(REPO, "target", "release", "sim-server"))
    ap.add_argument("--case", choices=["meanfield", "pairwise"], default="meanfield")
    ap.add_argument("--n", type=int, default=None, help="agents (default 10000 mean field, 1000 pairwise)")
    ap.add_argument("--steps", type=int, default=None, help="steps (default 5 mean field, 3 pairwise)")
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--beta", type=float, default=0.5, help="pairwise: the kernel's exponent")
    ap.add_argument("--unit", default="avx2", help="--vector-unit of sim-server (avx2, baseline, auto)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--functions", default=DEFAULT_FUNCTIONS,
                    help="regex on callgrind's function names: the functions whose mix is counted")
    ap.add_argument("--min-share", type=float, default=1.0,
                    help="print a table of its own for every selected function above this %% of the selection")
    ap.add_argument("--list", action="store_true", help="also list every function (self Ir, selected or not)")
    ap.add_argument("--mnemonics", action="store_true", help="also print the mnemonics behind each class")
    ap.add_argument("--from-file", help="analyse this callgrind output instead of running valgrind")
    ap.add_argument("--keep", help="directory for the callgrind output (default: a temporary one)")
    ap.add_argument("--json", help="also write the results to this file")
    ap.add_argument("--no-check", action="store_true", help="skip the callgrind_annotate cross-check")
    ap.add_argument("extra", nargs="*", help="after --: sim-server run arguments replacing the preset")
    return ap.parse_args()


def fmt_t(x):
    return f"{x:.10g}"


def run_args(a):
    if a.extra:
        extra = list(a.extra)
        if extra and extra[0] == "run":
            extra = extra[1:]
        return ["run"] + extra
    n = a.n if a.n is not None else (10000 if a.case == "meanfield" else 1000)
    steps = a.steps if a.steps is not None else (5 if a.case == "meanfield" else 3)
    until = fmt_t(steps * a.dt)
    args = ["run", "--scenario", "large-random", "--set", f"random.n={n}", "--dt", fmt_t(a.dt),
            "--until", until, "--set", f"every={until}", "--threads", str(a.threads),
            "--vector-unit", a.unit, "--quiet"]
    if a.case == "pairwise":
        args += ["--set", "kernel=cucker-smale", "--set", f"beta={fmt_t(a.beta)}"]
    return args


# ---------------------------------------------------------------------------------------------
# callgrind output


class Profile:
    def __init__(self):
        self.events = []
        self.positions = []
        self.summary = None
        self.totals = None
        self.cmd = None
        self.self_cost = collections.defaultdict(lambda: collections.defaultdict(int))  # (ob, fn) -> {addr: Ir}
        self.calls_out = collections.defaultdict(lambda: collections.defaultdict(int))  # (ob, fn) -> {(cob, cfn): Ir}
        self.call_counts = collections.defaultdict(lambda: collections.defaultdict(int))
        self.lines = 0


def parse_callgrind(path):
    """Self Ir per (object, function, instruction address); inclusive Ir of every call arc."""
    prof = Profile()
    names = {"ob": {}, "fl": {}, "fn": {}}
    space = {"ob": "ob", "cob": "ob", "fl": "fl", "fi": "fl", "fe": "fl", "cfi": "fl", "cfl": "fl",
             "jfi": "fl", "fn": "fn", "cfn": "fn", "jfn": "fn"}
    ob = fn = None
    cob = cfn = None
    last = []          # last position, one value per subposition
    pending = None     # "call": next cost line is a call's inclusive cost; "jump": next line is a position
    ir = 0

    def name(kind, value):
        m = re.match(r"^\((\d+)\)(?:\s(.*))?$", value)
        table = names[space[kind]]
        if not m:
            return value
        if m.group(2) is not None:
            table[m.group(1)] = m.group(2)
            return m.group(2)
        return table[m.group(1)]

    def positions(tokens):
        out = []
        for i, tok in enumerate(tokens):
            prev = last[i] if i < len(last) else 0
            if tok == "*":
                out.append(prev)
            elif tok[0] == "+":
                out.append(prev + int(tok[1:], 0))
            elif tok[0] == "-":
                out.append(prev - int(tok[1:], 0))
            else:
                out.append(int(tok, 0))
        return out

    with open(path) as f:
        for line in f:
            prof.lines += 1
            line = line.rstrip("\n")
            if not line or line[0] == "#":
                continue
            c = line[0]
            if c.isdigit() or c in "+-*":
                tok = line.split()
                npos = len(prof.positions)
                pos = positions(tok[:npos])
                costs = [int(x) for x in tok[npos:]]
                val = costs[ir] if ir < len(costs) else 0
                if pending == "call":
                    # the inclusive cost of the call announced by the calls= line: not self cost;
                    # callgrind's writer does not move its "last position" for it (dump.c).
                    prof.calls_out[(ob, fn)][(cob if cob is not None else ob, cfn)] += val
                    pending = None
                    cob = None
                    continue
                if pending == "jump":
                    pending = None
                    continue
                last = pos
                prof.self_cost[(ob, fn)][pos[0]] += val
                continue
            key, sep, value = line.partition("=")
            if sep and key in space:
                v = name(key, value)
                if key == "ob":
                    ob = v
                elif key == "fn":
                    fn = v
                    cob = None
                elif key == "cob":
                    cob = v
                elif key == "cfn":
                    cfn = v
                continue
            if sep and key == "calls":
                cnt = value.split()
                prof.call_counts[(ob, fn)][(cob if cob is not None else ob, cfn)] += int(cnt[0])
                pending = "call"
                continue
            if sep and key in ("jump", "jcnd"):
                pending = "jump"
                continue
            k, sep, v = line.partition(":")
            if sep:
                k, v = k.strip(), v.strip()
                if k == "events":
                    prof.events = v.split()
                    ir = prof.events.index("Ir") if "Ir" in prof.events else 0
                elif k == "positions":
                    prof.positions = v.split()
                elif k == "summary":
                    prof.summary = [int(x) for x in v.split()][ir]
                elif k == "totals":
                    prof.totals = [int(x) for x in v.split()][ir]
                elif k == "cmd":
                    prof.cmd = v
                continue
            raise SystemExit(f"{path}:{prof.lines}: cannot parse {line!r}")
    if not prof.positions:
        prof.positions = ["line"]
    if prof.positions[0] != "instr":
        raise SystemExit(f"{path}: no instruction addresses (positions: {' '.join(prof.positions)}); "
                         "run callgrind with --dump-instr=yes")
    return prof


def annotate_check(path, prof, selected):
    """callgrind_annotate's PROGRAM TOTALS and its self Ir per function, against the parser's."""
    try:
        out = subprocess.run(["callgrind_annotate", "--threshold=100", "--inclusive=no", path],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        return {"error": str(e)}
    total = None
    per_fn = collections.defaultdict(int)
    for line in out.splitlines():
        m = re.match(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(.*)$", line)
        if not m:
            continue
        cnt, rest = int(m.group(1).replace(",", "")), m.group(2)
        if rest.strip() == "PROGRAM TOTALS":
            total = cnt
            continue
        if rest.startswith("*") or rest.startswith("<") or rest.startswith(">"):
            continue
        rest = re.sub(r" \[/[^\[\]]*\]$", "", rest)
        _, _, fname = rest.partition(":")
        per_fn[fname] += cnt
    mine_total = sum(sum(d.values()) for d in prof.self_cost.values())
    mine_sel = collections.defaultdict(int)
    for (ob, fn) in selected:
        mine_sel[fn] += sum(prof.self_cost[(ob, fn)].values())
    fn_rows = [{"function": fn, "parser": v, "callgrind_annotate": per_fn.get(fn)} for fn, v in mine_sel.items()]
    return {"parser_total": mine_total, "annotate_total": total, "file_summary": prof.summary,
            "file_totals": prof.totals, "functions": fn_rows,
            "ok": total == mine_total and all(r["parser"] == r["callgrind_annotate"] for r in fn_rows)}


# ---------------------------------------------------------------------------------------------
# disassembly


def text_symbols(binary):
    """demangled name -> [address] of the binary's function symbols (nm)."""
    out = subprocess.run(["nm", "-C", "--defined-only", binary], capture_output=True, text=True, check=True).stdout
    syms = collections.defaultdict(list)
    for line in out.splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[1] in "tTwW":
            syms[parts[2]].append(int(parts[0], 16))
    return syms


def load_bias(prof, keys, syms):
    """callgrind address - file address: the mode over selected functions of (lowest executed
    address - the nearest symbol address of the same name at or below it). 0 for a PIE here
    (callgrind writes object-relative addresses), kept general."""
    votes = collections.Counter()
    for key in keys:
        addrs = prof.self_cost[key]
        if not addrs or key[1] not in syms:
            continue
        lo = min(addrs)
        # the entry usually executes: a difference shared by many functions is the bias
        for c in {lo - s for s in syms[key[1]] if lo - s >= 0}:
            votes[c] += 1
    if not votes:
        return 0, 0
    bias, n = votes.most_common(1)[0]
    if votes.get(0, 0) == n:
        bias = 0
    return bias, n


def disassemble(binary, addrs):
    """file address -> (mnemonic with prefixes, operands) for the ranges covering addrs."""
    insns = {}
    if not addrs:
        return insns
    addrs = sorted(addrs)
    ranges = []
    lo = hi = addrs[0]
    for a in addrs[1:]:
        if a - hi > 65536:
            ranges.append((lo, hi))
            lo = a
        hi = a
    ranges.append((lo, hi))
    pat = re.compile(r"^\s*([0-9a-f]+):\s+(.*)$")
    for lo, hi in ranges:
        out = subprocess.run(["objdump", "-d", "--no-show-raw-insn", "-M", "intel", "-w",
                              f"--start-address={lo:#x}", f"--stop-address={hi + 16:#x}", binary],
                             capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            m = pat.match(line)
            if m:
                insns[int(m.group(1), 16)] = m.group(2).strip()
    return insns


# ---------------------------------------------------------------------------------------------
# classification

PREFIXES = {"lock", "rep", "repz", "repe", "repnz", "repne", "notrack", "bnd", "data16", "addr32",
            "cs", "ds", "es", "ss", "fs", "gs", "{vex}", "{vex3}", "{evex}", "rex", "rex.w"}
VREG = re.compile(r"\b([xyz])mm\d+")
MEMW = re.compile(r"\b([XYZ])MMWORD PTR")
GPR = re.compile(r"\b(r[a-d]x|r[sd]i|r[sb]p|r\d+[dwb]?|e[a-d]x|e[sd]i|e[sb]p|[a-d][xlh]|[sd]il|[sb]pl|[sd]i|[sb]p)\b")
WIDTH = {"x": "xmm", "y": "ymm", "z": "zmm"}
WBITS = {"xmm": 128, "ymm": 256, "zmm": 512}

INT_ALU = set("""add sub adc sbb inc dec neg not and or xor andn shl shr sar sal rol ror rcl rcr shld shrd
shlx shrx sarx rorx imul mul div idiv lea cmp test bt bts btr btc bsf bsr tzcnt lzcnt popcnt pdep pext
bzhi blsr blsi blsmsk bextr bswap cdq cqo cdqe cwde cbw cwd cwde xadd cmpxchg adcx adox mulx crc32""".split())
GPR_MOVES = {"mov", "movabs", "movzx", "movsx", "movsxd", "movbe", "xchg", "movnti"}
OTHER_NAMED = {"nop", "endbr64", "endbr32", "vzeroupper", "vzeroall", "ud2", "int3", "hlt", "pause",
               "lfence", "mfence", "sfence", "cpuid", "xgetbv", "rdtsc", "rdtscp", "syscall", "leave",
               "ldmxcsr", "stmxcsr", "vldmxcsr", "vstmxcsr", "fxsave", "xsave", "xrstor", "emms"}
FP_OPS = {"add": "add/sub", "sub": "add/sub", "addsub": "add/sub", "hadd": "add/sub", "hsub": "add/sub",
          "mul": "mul", "div": "div", "sqrt": "sqrt",
          "min": "min/max/cmp/blend", "max": "min/max/cmp/blend", "blend": "min/max/cmp/blend",
          "blendv": "min/max/cmp/blend", "blendm": "min/max/cmp/blend", "ucomi": "min/max/cmp/blend",
          "comi": "min/max/cmp/blend"}
FP_OP_ORDER = ["add/sub", "mul", "div", "sqrt", "min/max/cmp/blend", "FMA", "other"]
FLOP_OPS = {"add/sub": 1, "mul": 1, "div": 1, "sqrt": 1, "FMA": 2}


def operands_split(ops):
    out, depth, cur = [], 0, ""
    for ch in ops:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def width_of(ops):
    ws = [WIDTH[m] for m in VREG.findall(ops)] + [WIDTH[m.lower()] for m in MEMW.findall(ops)]
    if not ws:
        return None
    return max(ws, key=lambda w: WBITS[w])


def classify(text):
    """(class label, op group for flops or None, lanes, loads, stores, memory role, mnemonic)."""
    text = text.split("#")[0].strip()
    if text.startswith("(bad)"):
        return ("other: (bad)", None, 0, False, False, None, "(bad)")
    parts = text.split(None, 1)
    while parts and parts[0] in PREFIXES and len(parts) > 1:
        parts = parts[1].split(None, 1)
    m = parts[0] if parts else ""
    ops = parts[1] if len(parts) > 1 else ""
    opl = operands_split(ops)
    w = width_of(ops)
    vec = w is not None
    mem_ops = [i for i, o in enumerate(opl) if "[" in o]
    first_mem = 0 in mem_ops
    src_mem = any(i > 0 for i in mem_ops)
    label, group, lanes, role = None, None, 0, None
    loads = stores = False

    def memflags(kind):
        # kind: "move" (first operand written), "read" (every operand read), "rmw" (first read+written)
        nonlocal loads, stores
        if kind == "read":
            loads = bool(mem_ops)
        elif kind == "move":
            stores, loads = first_mem, src_mem
        else:
            stores = first_mem
            loads = bool(mem_ops)

    if m in ("jmp",) or m in ("call", "ret", "loop", "loope", "loopne") or (m.startswith("j") and m != "jmp"):
        label = {"jmp": "branch: jmp", "call": "branch: call", "ret": "branch: ret"}.get(m, "branch: conditional")
        memflags("read")
        role = "control" if loads else None
    elif m in OTHER_NAMED or m.startswith("prefetch"):
        label = f"other: {m}"
        if mem_ops and m != "nop" and not m.startswith("prefetch"):
            memflags("read" if m in ("ldmxcsr", "vldmxcsr", "xrstor") else "move")
            role = "other"
    elif m.startswith("f") and not vec:
        label = f"other: x87 {m}"
        if mem_ops:
            memflags("move")
            role = "other"
    elif re.match(r"^k(mov|and|andn|or|xor|xnor|not|shiftl|shiftr|ortest|test|unpck|add)[bwdq]", m):
        label = "AVX-512 mask-register ops"
        memflags("move")
        role = "move" if loads or stores else None
    elif re.match(r"^vf(n?m(add|sub)|maddsub|msubadd)\d{3}([ps])([sd])$", m):
        mm = re.match(r"^vf(n?m(add|sub)|maddsub|msubadd)\d{3}([ps])([sd])$", m)
        packed, elem = mm.group(3) == "p", "f64" if mm.group(4) == "d" else "f32"
        group = "FMA"
        label = f"packed {elem} {w} FMA" if packed else f"scalar {elem} FMA"
        lanes = WBITS[w] // (64 if elem == "f64" else 32) if packed else 1
        memflags("rmw")
        role = "compute"
    elif re.match(r"^v?p?(gather|scatter)", m):
        label = "gather/scatter"
        memflags("move")
        role = "move"
    elif vec and ("cvt" in m or re.match(r"^v?pmov(zx|sx)", m)
                  or (re.match(r"^vpmov(s|us)?[qdwb][qdwb]$", m))):
        label = "conversions"
        memflags("move")
        role = "compute"
    elif vec and (re.match(r"^v?mov(a|u)p[sd]$", m) or re.match(r"^v?movdq[au](8|16|32|64)?$", m)
                  or m in ("movq", "vmovq", "movd", "vmovd", "movsd", "vmovsd", "movss", "vmovss",
                           "movntpd", "vmovntpd", "movntps", "vmovntps", "movntdq", "vmovntdq",
                           "movntdqa", "vmovntdqa", "lddqu", "vlddqu", "vmaskmovpd", "vmaskmovps",
                           "vpmaskmovq", "vpmaskmovd")):
        memflags("move")
        label = "vector moves: " + ("store" if stores else "load" if loads else "register")
        role = "move"
    elif vec and (re.match(r"^v?(p?broadcast|movddup|movshdup|movsldup|insert|extract|perm|vperm|"
                           r"shuf|pshuf|unpck|punpck|palignr|valign|compress|expand|movhlps|movlhps|"
                           r"movhp|movlp|pinsr|pextr|vpinsr|vpextr)", m) or m.startswith("vperm")
                  or m.startswith("vpunpck") or m.startswith("vpshuf") or m.startswith("vpalignr")
                  or m.startswith("vpcompress") or m.startswith("vpexpand")):
        label = f"shuffle/permute/broadcast/insert/extract {w}"
        memflags("move")
        role = "move"
    elif vec and (m.startswith("p") or m.startswith("vp") or re.match(r"^v?(and|andn|or|xor)p[sd]$", m)
                  or re.match(r"^v?movmskp[sd]$", m) or re.match(r"^v?testp[sd]$", m)):
        label = f"vector integer/logic {w}"
        memflags("read" if re.match(r"^v?p?test", m) else "move")
        role = "compute"
    elif vec and re.match(r"^v?([a-z_]+?\d*)([ps])([sd])$", m):
        mm = re.match(r"^v?([a-z_]+?\d*)([ps])([sd])$", m)
        base, packed, elem = mm.group(1), mm.group(2) == "p", "f64" if mm.group(3) == "d" else "f32"
        if base.startswith("cmp"):
            group = "min/max/cmp/blend"
        else:
            group = FP_OPS.get(base, "other")
        label = f"packed {elem} {w} {group}" if packed else f"scalar {elem} {group}"
        lanes = (WBITS[w] // (64 if elem == "f64" else 32) if packed else 1) if group in FLOP_OPS else 0
        if base in ("ucomi", "comi"):
            memflags("read")
        else:
            memflags("move")
        role = "compute"
        if group == "other":
            label += f" ({m})"
    elif m in GPR_MOVES or (m.startswith("mov") and not vec) or m in ("movq", "movd"):
        memflags("move" if m != "xchg" else "rmw")
        label = "GPR moves: " + ("store" if stores else "load" if loads else "register")
        role = "move"
    elif m in ("push", "pop"):
        label = "push/pop"
        memflags("read" if m == "push" else "move")
        role = "move" if loads or stores else None
    elif m in INT_ALU or m.startswith("cmov") or m.startswith("set"):
        label = "scalar integer ALU"
        if m == "lea":
            pass
        elif m in ("cmp", "test", "bt"):
            memflags("read")
        elif m.startswith("cmov"):
            memflags("move")
        elif m.startswith("set"):
            memflags("move")
        else:
            memflags("rmw")
        role = "compute"
    else:
        label = f"other: {m}"
        if mem_ops:
            memflags("move")
            role = "other"
    if not (loads or stores):
        role = None
    return (label, group if label.startswith(("packed", "scalar")) else None, lanes, loads, stores, role, m)


def row_order(label):
    order = []
    for elem in ("f64", "f32"):
        for w in ("xmm", "ymm", "zmm"):
            for op in FP_OP_ORDER:
                order.append(f"packed {elem} {w} {op}")
        for op in FP_OP_ORDER:
            order.append(f"scalar {elem} {op}")
    order.append("conversions")
    for w in ("xmm", "ymm", "zmm"):
        order.append(f"vector integer/logic {w}")
    for w in ("xmm", "ymm", "zmm"):
        order.append(f"shuffle/permute/broadcast/insert/extract {w}")
    order += ["gather/scatter", "AVX-512 mask-register ops",
              "vector moves: load", "vector moves: store", "vector moves: register",
              "GPR moves: load", "GPR moves: store", "GPR moves: register", "push/pop",
              "scalar integer ALU", "branch: conditional", "branch: jmp", "branch: call", "branch: ret"]
    base = label.split(" (")[0]
    if base in order:
        return (order.index(base), label)
    if label.startswith("other"):
        return (len(order) + 1, label)
    if label.startswith("unattributed"):
        return (len(order) + 2, label)
    return (len(order), label)


class Mix:
    def __init__(self):
        self.rows = collections.Counter()
        self.total = 0
        self.flops = 0
        self.fma = 0
        self.mem = collections.Counter()
        self.unattributed = 0
        self.addresses = 0

    def add(self, cls, count):
        label, group, lanes, loads, stores, role, m = cls
        self.rows[label] += count
        self.total += count
        if group in FLOP_OPS:
            self.flops += count * lanes * FLOP_OPS[group]
        if group == "FMA":
            self.fma += count
        if loads:
            self.mem["loads: " + {"move": "data movement (mov, broadcast, insert, gather)",
                                  "compute": "memory source of arithmetic/compare/logic/convert",
                                  "control": "indirect branch target",
                                  "other": "other"}[role]] += count
        if stores:
            self.mem["stores: " + ("read-modify-write (or load and store)" if loads else
                                   "pure stores (mov, extract, setcc)")] += count
        if loads or stores:
            self.mem["instructions with a memory operand"] += count

    def add_unattributed(self, count):
        self.rows["unattributed (address not an instruction start)"] += count
        self.total += count
        self.unattributed += count

    def merge(self, other):
        self.rows.update(other.rows)
        self.total += other.total
        self.flops += other.flops
        self.fma += other.fma
        self.mem.update(other.mem)
        self.unattributed += other.unattributed
        self.addresses += other.addresses

    def as_dict(self, agent_steps):
        per = (lambda c: c / agent_steps) if agent_steps else (lambda c: None)
        return {"instructions": self.total, "per_agent_step": per(self.total),
                "flops": self.flops, "flops_per_agent_step": per(self.flops),
                "flops_per_instruction": self.flops / self.total if self.total else None,
                "fma_instructions": self.fma, "unattributed": self.unattributed,
                "classes": {k: {"count": v, "per_agent_step": per(v)}
                            for k, v in sorted(self.rows.items(), key=lambda kv: row_order(kv[0]))},
                "memory": dict(self.mem)}


def print_mix(title, mix, agent_steps):
    print(f"\n== {title}")
    ps = agent_steps
    print(f"   {mix.total:,} instructions" + (f", {mix.total / ps:.2f} per agent-step" if ps else "")
          + f"; {mix.flops:,} flops" + (f" ({mix.flops / ps:.2f} per agent-step)" if ps else "")
          + (f", {mix.flops / mix.total:.3f} flops per instruction" if mix.total else ""))
    if mix.fma:
        print(f"   !! {mix.fma:,} FMA instructions: the project forbids FMA contraction")
    hdr = f"   {'class':<58}{'count':>15}{'%':>8}" + (f"{'/agent-step':>13}" if ps else "")
    print(hdr)
    for label, c in sorted(mix.rows.items(), key=lambda kv: row_order(kv[0])):
        line = f"   {label:<58}{c:>15,}{100 * c / mix.total:>7.2f}%"
        if ps:
            line += f"{c / ps:>13.3f}"
        print(line)
    if mix.mem:
        print(f"   {'memory (a second view of the same instructions)':<58}")
        keys = ["instructions with a memory operand"] + sorted(k for k in mix.mem if k.startswith("loads")) \
            + sorted(k for k in mix.mem if k.startswith("stores"))
        for k in keys:
            if k in mix.mem:
                c = mix.mem[k]
                line = f"     {k:<56}{c:>15,}{100 * c / mix.total:>7.2f}%"
                if ps:
                    line += f"{c / ps:>13.3f}"
                print(line)


# ---------------------------------------------------------------------------------------------


def main():
    a = parse_args()
    binary = os.path.realpath(a.bin)
    if not os.path.exists(binary):
        raise SystemExit(f"no binary at {binary}")
    info = {"binary": binary}
    tmp = None
    if a.from_file:
        out_file = a.from_file
        stdout = ""
    else:
        if not shutil.which("valgrind"):
            raise SystemExit("valgrind not found")
        outdir = a.keep or (tmp := tempfile.mkdtemp(prefix="instr_mix."))
        os.makedirs(outdir, exist_ok=True)
        out_file = os.path.join(outdir, "callgrind.out")
        args = run_args(a)
        # --skip-plt=no: PLT stubs as functions of their own, so that no "skipped" cost is
        # written onto a call instruction of a selected function.
        cmd = ["valgrind", "--tool=callgrind", "--dump-instr=yes", "--skip-plt=no",
               f"--callgrind-out-file={out_file}", binary] + args
        print("$ " + " ".join(cmd), flush=True)
        r = subprocess.run(cmd, capture_output=True, text=True)
        stdout = r.stdout
        if r.returncode != 0:
            sys.stderr.write(r.stdout + r.stderr)
            raise SystemExit(f"valgrind/sim-server failed ({r.returncode})")
        info["command"] = cmd
    n = re.search(r"\bN = (\d+)", stdout)
    steps = re.search(r"^steps\s+(\d+)", stdout, re.M)
    unit = re.search(r"on \d+ thread\(s\), (\w+), (\w+)\s*$", stdout, re.M)
    agent_steps = int(n.group(1)) * int(steps.group(1)) if n and steps else None
    if agent_steps is None and a.from_file and a.n and a.steps:
        agent_steps = a.n * a.steps   # given by hand for a profile made earlier
    info.update({"N": int(n.group(1)) if n else None, "steps": int(steps.group(1)) if steps else None,
                 "agent_steps": agent_steps, "vector_unit": unit.group(1) if unit else None,
                 "schedule": unit.group(2) if unit else None})
    for line in stdout.splitlines():
        if line.startswith(("scenario", "steps", "wall time")):
            print("   " + line)

    prof = parse_callgrind(out_file)
    info["callgrind_cmd"] = prof.cmd
    sel_re = re.compile(a.functions)
    obj_self = None
    for (ob, fn) in prof.self_cost:
        if ob and os.path.realpath(ob) == binary:
            obj_self = ob
    if obj_self is None:
        names = sorted({ob for ob, _ in prof.self_cost if ob})
        raise SystemExit(f"{binary} is not among the profile's objects: {names}")
    selected = [k for k in prof.self_cost if k[0] == obj_self and k[1] and sel_re.search(k[1])
                and sum(prof.self_cost[k].values()) > 0]
    grand = sum(sum(d.values()) for d in prof.self_cost.values())
    sel_total = sum(sum(prof.self_cost[k].values()) for k in selected)

    if a.list:
        print(f"\n== every function, self Ir ({grand:,} in all); * = selected by --functions")
        rows = sorted(((sum(d.values()), k) for k, d in prof.self_cost.items()), reverse=True)
        for c, (ob, fn) in rows:
            if c * 10000 < grand:
                break
            mark = "*" if (ob, fn) in selected else " "
            print(f" {mark} {c:>14,} {100 * c / grand:6.2f}%  {fn}  [{os.path.basename(ob or '?')}]")

    syms = text_symbols(binary)
    bias, votes = load_bias(prof, selected, syms)
    info["load_bias"] = bias
    addrs = {addr - bias for k in selected for addr in prof.self_cost[k]}
    insns = disassemble(binary, addrs)

    total = Mix()
    per_fn = {}
    other_mnemonics = collections.Counter()
    by_class = collections.defaultdict(collections.Counter)
    for k in selected:
        mix = Mix()
        for addr, c in prof.self_cost[k].items():
            if c == 0:
                continue
            text = insns.get(addr - bias)
            mix.addresses += 1
            if text is None:
                mix.add_unattributed(c)
                continue
            cls = classify(text)
            if cls[0].startswith("other"):
                other_mnemonics[cls[6]] += c
            by_class[cls[0]][cls[6]] += c
            mix.add(cls, c)
        per_fn[k[1]] = mix
        total.merge(mix)

    # calls leaving the selection: inclusive cost, not in the mix. A callee from which a selected
    # function is reachable again (a fork-join helper calling back into the loops) has selected
    # instructions inside its inclusive cost: named, not counted.
    sel_set = set(selected)
    graph = {k: set(v) for k, v in prof.calls_out.items()}
    reenters = {}

    def reaches_selection(start):
        if start in reenters:
            return reenters[start]
        seen, todo = {start}, [start]
        while todo:
            for nxt in graph.get(todo.pop(), ()):
                if nxt in sel_set:
                    reenters[start] = True
                    return True
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        reenters[start] = False
        return False

    out_calls = collections.Counter()
    out_reenter = collections.Counter()
    out_callers = collections.defaultdict(collections.Counter)
    for k in selected:
        for callee, c in prof.calls_out[k].items():
            if callee in sel_set:
                continue
            (out_reenter if reaches_selection(callee) else out_calls)[callee] += c
            out_callers[callee][k[1]] += c
    print(f"\n   callgrind: {grand:,} instructions in all (self Ir over every function); the selection "
          f"(--functions {a.functions!r}): {sel_total:,} = {100 * sel_total / grand:.2f}%, "
          f"{len(selected)} functions, {total.addresses:,} distinct addresses; load bias {bias:#x}")
    if info["vector_unit"]:
        print(f"   vector unit {info['vector_unit']} (under valgrind: never AVX-512, whatever the host has), "
              f"schedule {info['schedule']}")
    if agent_steps:
        print(f"   agent-steps N × steps = {agent_steps:,} (the /agent-step column: all 4 RK4 stages of one agent's step)")
    else:
        print("   agent-steps unknown (N and steps not found in sim-server's output): no /agent-step column")
    print_mix("all selected functions", total, agent_steps)
    shown = sorted(per_fn.items(), key=lambda kv: -kv[1].total)
    rest = []
    for fn, mix in shown:
        if sel_total and 100 * mix.total / sel_total >= a.min_share:
            print_mix(f"{fn}  ({100 * mix.total / sel_total:.1f}% of the selection)", mix, agent_steps)
        else:
            rest.append((fn, mix.total))
    if rest:
        print(f"\n== selected functions below {a.min_share}% of the selection (in the totals above)")
        for fn, c in rest:
            print(f"   {c:>14,}  {fn}")
    if out_calls or out_reenter:
        print("\n== calls from the selection to functions outside it: inclusive Ir, NOT in the mix above")
        for (ob, fn), c in out_calls.most_common():
            if c == 0:
                continue
            line = f"   {c:>14,}"
            if agent_steps:
                line += f" ({c / agent_steps:10.3f}/agent-step)"
            callers = ", ".join(f for f, _ in out_callers[(ob, fn)].most_common(3))
            print(f"{line}  {fn}  [{os.path.basename(ob or '?')}]  <- {callers}")
        for (ob, fn), c in out_reenter.most_common():
            print(f"   {'(not summed)':>14}  {fn}  [{os.path.basename(ob or '?')}]: calls back into the "
                  "selection, its inclusive cost holds selected instructions")
    if a.mnemonics:
        print("\n== mnemonics per class (all selected functions)")
        for label in sorted(by_class, key=row_order):
            print(f"   {label}: " + ", ".join(f"{m} {c:,}" for m, c in by_class[label].most_common(10)))
    if other_mnemonics:
        print("\n   'other' mnemonics: " + ", ".join(f"{m} {c:,}" for m, c in other_mnemonics.most_common(12)))

    check = None
    if not a.no_check:
        check = annotate_check(out_file, prof, selected)
        if "error" in check:
            print(f"\n   callgrind_annotate check not run: {check['error']}")
        else:
            bad = [r for r in check["functions"] if r["parser"] != r["callgrind_annotate"]]
            print(f"\n   check: parser total {check['parser_total']:,}, callgrind_annotate PROGRAM TOTALS "
                  f"{check['annotate_total']:,}, file summary {check['file_summary']:,} -> "
                  f"{'equal' if check['parser_total'] == check['annotate_total'] == check['file_summary'] else 'DIFFERENT'}; "
                  f"per selected function: {len(check['functions']) - len(bad)} of {len(check['functions'])} equal"
                  + "".join(f"\n     DIFFERENT {r['function']}: {r['parser']} vs {r['callgrind_annotate']}" for r in bad))
    print(f"   unattributed (address not an instruction start of the disassembly): {total.unattributed:,}")

    if a.json:
        doc = {"run": info, "total_ir": grand, "selected_ir": sel_total, "functions_regex": a.functions,
               "all_selected": total.as_dict(agent_steps),
               "functions": {fn: m.as_dict(agent_steps) for fn, m in per_fn.items()},
               "calls_out_inclusive_ir": {f"{fn} [{ob}]": c for (ob, fn), c in out_calls.items()},
               "calls_out_reentering": [f"{fn} [{ob}]" for (ob, fn) in out_reenter],
               "check": check}
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)
    if tmp and not a.keep:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
