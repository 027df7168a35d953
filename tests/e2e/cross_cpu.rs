//! The same bits on every x86-64 CPU: the `sim-server` binary reproduces the golden manifest
//! (`sim-core/tests/golden.toml`) with glibc told to take its non-FMA, non-AVX code paths, on
//! every vector unit, and a journal recorded under one setting replays identically under another.
//!
//! glibc picks `sin`, `cos`, `pow`, … by CPU at load time; `GLIBC_TUNABLES=glibc.cpu.hwcaps=-X`
//! hides feature X from that choice, so one machine stands in for older CPUs. (The agent loops'
//! `--vector-unit` is chosen by sim-core itself, independently of the mask.)

use sim_client::sim_protocol;
use sim_core::golden::{Entry, Manifest};
use sim_core::hash::{state_hash, BITS_VERSION, HASH_VERSION};
use sim_core::{records, InitialMode, State, VectorUnit};
use spheretrack_tests::{bin, remove_prefix, run_with_watchdog, unique_prefix, TestDir};
use std::fmt::Write as _;
use std::process::{Command, Output};
use std::time::Duration;

const WATCHDOG: Duration = Duration::from_secs(120);

/// glibc's CPU-feature masks: none, then ever older CPUs (as glibc's dispatch sees them).
const MASKS: [&str; 4] = ["", "-AVX512F", "-AVX2,-FMA", "-FMA,-AVX2,-AVX512F,-AVX_Fast_Unaligned_Load"];

fn manifest() -> Manifest {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-core/tests/golden.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let m = Manifest::parse(&text).unwrap();
    assert!(m.is_current(), "{} is not blessed for this build's bits", path.display());
    m
}

/// `sim-server` with `args` under the glibc mask `mask` (empty: none).
fn sim_server(mask: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(bin("sim-server"));
    cmd.args(args).env_remove("GLIBC_TUNABLES");
    if !mask.is_empty() {
        cmd.env("GLIBC_TUNABLES", format!("glibc.cpu.hwcaps={mask}"));
    }
    let out = run_with_watchdog(&mut cmd, WATCHDOG);
    assert!(
        out.status.success(),
        "sim-server {args:?} under mask `{mask}`: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// The state hash of `step` in a states CSV (which round-trips every bit).
fn csv_hash(text: &str, step: u64) -> u64 {
    let rec = records::read_step(text, Some(step)).unwrap_or_else(|e| panic!("step {step}: {e}"));
    let (q, p) = rec.agents.iter().map(|b| (b.q, b.p)).unzip();
    let state = State::new(rec.target, q, p, InitialMode::Raw).unwrap();
    state_hash(&state)
}

/// Runs `entry` headless and returns its state hash at each of its steps.
fn run_hashes(dir: &TestDir, entry: &Entry, mask: &str, unit: VectorUnit, threads: usize) -> Vec<u64> {
    let dt = entry.scenario().unwrap().step_config().dt;
    let last = *entry.steps.last().unwrap();
    let every = entry.steps.iter().fold(0, |g, &s| gcd(g, s));
    let states = dir.path(&format!("{}.csv", entry.name));
    let (until, every, threads) =
        (format!("{:?}", last as f64 * dt), format!("{:?}", every as f64 * dt), threads.to_string());
    let mut args = vec!["run", "--scenario", &entry.scenario, "--until", &until, "--every", &every, "--quiet"];
    for s in &entry.set {
        args.extend(["--set", s]);
    }
    args.extend(["--vector-unit", unit.name(), "--threads", &threads, "--states", states.to_str().unwrap()]);
    sim_server(mask, &args);
    let text = std::fs::read_to_string(&states).unwrap();
    entry.steps.iter().map(|&s| csv_hash(&text, s)).collect()
}

/// A journal of `entry` (its scenario, inputs and golden hashes) as `sim-server serve` writes them.
fn journal_of(entry: &Entry) -> String {
    let mut j = String::new();
    let _ = writeln!(j, "spheretrack-journal 2");
    let _ = writeln!(j, "build {} protocol {:016x}", env!("CARGO_PKG_VERSION"), sim_protocol::protocol_hash());
    let _ = writeln!(j, "state hash-v{HASH_VERSION} bits-v{BITS_VERSION}");
    let _ = writeln!(j, "hash-every 1\nscenario-begin\n{}scenario-end\ninit 0", entry.scenario().unwrap().toml());
    let mut lines: Vec<(u64, String)> = entry
        .inputs
        .iter()
        .enumerate()
        .map(|(seq, i)| {
            let [x, y, z] = i.u.map(|c| format!("{:016x}", c.to_bits()));
            (i.step, format!("input {} 1 {seq} {x} {y} {z}", i.step))
        })
        .collect();
    lines.extend(entry.steps.iter().zip(&entry.hashes).map(|(s, h)| (*s, format!("hash {s} {h:016x}"))));
    lines.sort_by_key(|(s, _)| *s);
    for (_, l) in lines {
        let _ = writeln!(j, "{l}");
    }
    j
}

#[test]
fn the_binary_reproduces_the_golden_manifest_under_every_cpu_feature_mask_and_vector_unit() {
    let manifest = manifest();
    let units: Vec<VectorUnit> = VectorUnit::available().collect();
    let dir = TestDir::new("cross_cpu");
    let mut failures = Vec::new();
    let mut runs = 0;
    for entry in &manifest.entries {
        assert_eq!(entry.hashes.len(), entry.steps.len(), "`{}` is not blessed", entry.name);
        if !entry.inputs.is_empty() {
            // Held inputs come from commands: replay the entry as a journal.
            let path = dir.path(&format!("{}.journal", entry.name));
            std::fs::write(&path, journal_of(entry)).unwrap();
            for mask in MASKS {
                let out = sim_server(mask, &["replay", "--journal", path.to_str().unwrap(), "--verify"]);
                let said = String::from_utf8_lossy(&out.stdout);
                if !said.starts_with("identical") {
                    failures.push(format!("`{}` replayed under mask `{mask}`: {said}", entry.name));
                }
                runs += 1;
            }
            continue;
        }
        for (k, mask) in MASKS.iter().enumerate() {
            for (u, &unit) in units.iter().enumerate() {
                let threads = 1 + (k + u) % 2;
                let got = run_hashes(&dir, entry, mask, unit, threads);
                runs += 1;
                for ((step, want), got) in entry.steps.iter().zip(&entry.hashes).zip(got) {
                    if got != *want {
                        failures.push(format!(
                            "`{}` step {step}, mask `{mask}`, {unit}, {threads} thread(s): manifest {want:#018x}, \
                             sim-server {got:#018x}",
                            entry.name
                        ));
                    }
                }
            }
        }
    }
    eprintln!("{runs} runs of {} entries on units {units:?}", manifest.entries.len());
    assert!(failures.is_empty(), "the bits depend on the CPU features:\n{}", failures.join("\n"));
}

#[test]
fn a_journal_recorded_under_one_cpu_setting_replays_identically_under_another() {
    let dir = TestDir::new("cross_cpu_journal");
    let prefix = unique_prefix("cross_cpu_journal");
    remove_prefix(&prefix);
    let journal = dir.path("journal");
    let best = VectorUnit::best();
    // N = 2000 takes in the random initial data's cos/sin at agent 1817 that the system libm's
    // FMA and SSE2 code paths rounded differently; t passes 8.86, where the target law's did.
    sim_server(
        "",
        &[
            "serve",
            "--scenario",
            "large-random",
            "--set",
            "random.n=2000",
            "--until",
            "10",
            "--exit-at-until",
            "--vector-unit",
            best.name(),
            "--instance",
            "x",
            "--prefix",
            &prefix,
            "--journal",
            journal.to_str().unwrap(),
        ],
    );
    remove_prefix(&prefix);
    let text = std::fs::read_to_string(&journal).unwrap();
    assert!(text.contains(&format!("\nstate hash-v{HASH_VERSION} bits-v{BITS_VERSION}\n")), "{}", &text[..200]);
    let mask = MASKS[MASKS.len() - 1];
    let out = sim_server(mask, &["replay", "--journal", journal.to_str().unwrap(), "--verify"]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.starts_with("identical: 1001 hashes"), "recorded on {best}, replayed under `{mask}`: {said}");
}
