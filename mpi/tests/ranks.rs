//! `mpirun -np R sim-mpi run` against `sim-server run` on one process: the same metrics and states
//! files byte for byte (every f64 written round-trip exact) and the same summary, for R = 1, 2, 3,
//! 4 and 8 (R above the chunk count included) and threads per rank, for the mean field and for
//! the models whose agents sum over all the others; a bad flag and a killed rank end the job
//! with a message, never a hang.
//!
//! Needs Open MPI's `mpirun` (README's test command installs it) and the main workspace's debug
//! `sim-server` (built first by that command); both workspaces build into `../target`.

use spheretrack_tests::{bin, run_with_watchdog, TestDir};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// An `mpirun` of `R` ranks of sim-mpi, allowed as root and on more ranks than cores.
fn mpirun(ranks: usize) -> Command {
    let mut cmd = Command::new("mpirun");
    cmd.args(["--oversubscribe", "-np", &ranks.to_string()])
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        // Idle ranks yield their core: R = 8 on 2 cores would otherwise spin.
        .env("OMPI_MCA_mpi_yield_when_idle", "1")
        .arg(bin("sim-mpi"));
    cmd
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// The summary without its timing lines (the lines that differ between runs, and sim-mpi's
/// figures of its collective calls).
fn summary(out: &Output) -> String {
    let timing = |l: &&str| l.starts_with("wall time") || l.starts_with("communication");
    String::from_utf8_lossy(&out.stdout).lines().filter(|l| !timing(l)).collect::<Vec<_>>().join("\n")
}

/// `sim-server run FLAGS` and `sim-mpi run FLAGS` on each of `ranks`: equal files and summaries.
fn same_as_one_process(dir: &TestDir, name: &str, flags: &[&str], ranks: &[usize]) {
    let run = |cmd: &mut Command, tag: &str| -> Output {
        let (m, s) = (dir.path(&format!("{name}-{tag}.metrics.csv")), dir.path(&format!("{name}-{tag}.states.csv")));
        cmd.args(["run", "--quiet"]).args(flags).arg("--metrics").arg(&m).arg("--states").arg(&s);
        let out = run_with_watchdog(cmd, Duration::from_secs(300));
        assert!(out.status.success(), "{name} {tag}: {}", text(&out));
        out
    };
    let one = run(&mut Command::new(bin("sim-server")), "one");
    let read = |tag: &str, kind: &str| std::fs::read(dir.path(&format!("{name}-{tag}.{kind}.csv"))).unwrap();
    let (metrics, states) = (read("one", "metrics"), read("one", "states"));
    assert!(metrics.len() > 100 && states.len() > 1000, "{name}: the outputs have rows");
    for &r in ranks {
        let tag = format!("r{r}");
        let split = run(&mut mpirun(r), &tag);
        assert!(read(&tag, "metrics") == metrics, "{name}: metrics of {r} ranks differ from one process");
        assert!(read(&tag, "states") == states, "{name}: states of {r} ranks differ from one process");
        assert_eq!(summary(&split), summary(&one), "{name}: the summary of {r} ranks");
        assert!(text(&split).contains(&format!("× {r} processes")), "{}", text(&split));
        assert!(text(&split).contains("collective calls per rank"), "{}", text(&split));
    }
}

#[test]
fn the_mean_field_on_the_sphere_has_the_bits_of_one_process_on_any_rank_count() {
    let dir = TestDir::new("mpi-sphere");
    // 10⁴ agents: 10 chunks, so 3, 4 and 8 ranks split them unevenly; states every step.
    let flags = ["--scenario", "large-random", "--set", "random.n=10000", "--until", "0.2", "--every", "0.01"];
    same_as_one_process(&dir, "sphere-1e4", &flags, &[1, 2, 3, 4, 8]);
    // Two threads per rank, and the streaming schedule.
    let flags = [&flags[..], &["--threads", "2", "--schedule", "streaming"]].concat();
    same_as_one_process(&dir, "sphere-1e4-streaming", &flags, &[3]);
}

#[test]
fn large_n_and_the_flat_model_and_more_ranks_than_chunks_have_the_same_bits() {
    let dir = TestDir::new("mpi-more");
    let flags = ["--scenario", "large-random", "--set", "random.n=100000", "--until", "0.03", "--every", "0.01"];
    same_as_one_process(&dir, "sphere-1e5", &flags, &[2, 4]);
    // The flat model (the general stage passes) at 3 chunks, and the paper's flat data set.
    let flags = [
        "--scenario",
        "large-random",
        "--set",
        "model=flat",
        "--set",
        "law=target",
        "--set",
        "random.n=3000",
        "--until",
        "0.3",
        "--every",
        "0.05",
    ];
    same_as_one_process(&dir, "flat", &flags, &[1, 3]);
    same_as_one_process(&dir, "flat-complete", &["--scenario", "flat-complete", "--until", "1"], &[2]);
    // The paper's N = 6: one chunk, so every rank but the first holds no agent.
    let flags = ["--scenario", "paper-complete", "--until", "2", "--every", "0.1"];
    same_as_one_process(&dir, "paper-complete", &flags, &[2, 8]);
}

/// Models whose agents each sum over all the others: every rank holds the whole state,
/// integrates its chunks (the model's, 15 agents at N = 10³) and receives the others' after each
/// stage.
#[test]
fn the_pairwise_kernel_and_flocking_have_the_bits_of_one_process_on_any_rank_count() {
    let dir = TestDir::new("mpi-pairwise");
    fn random(set: &[&'static str]) -> Vec<&'static str> {
        let mut flags =
            vec!["--scenario", "large-random", "--set", "random.n=1000", "--until", "0.05", "--every", "0.01"];
        for s in set {
            flags.extend(["--set", s]);
        }
        flags
    }
    let pairwise = random(&["kernel=cucker-smale", "beta=0.5"]);
    same_as_one_process(&dir, "pairwise-1e3", &pairwise, &[1, 2, 3, 4, 8]);
    let pairwise = random(&["kernel=cucker-smale", "beta=0.3", "law=exact"]);
    same_as_one_process(&dir, "pairwise-beta-0.3", &[&pairwise[..], &["--threads", "2"]].concat(), &[3]);
    same_as_one_process(&dir, "flocking-1e3", &random(&["psi=1"]), &[2, 8]);
    // The paper's flocking data set: N = 6 in 2 chunks, so 3 ranks leave one with no agent.
    let flags = ["--scenario", "paper-flocking-complete", "--until", "2", "--every", "0.1"];
    same_as_one_process(&dir, "paper-flocking", &flags, &[3]);
}

/// The table without its `seconds` column (the last), the one that differs between two sweeps.
fn without_seconds(table: &[u8]) -> Vec<String> {
    let text = String::from_utf8(table.to_vec()).unwrap();
    text.lines().map(|l| l.rsplit_once(',').map_or(l, |(rest, _)| rest).to_string()).collect()
}

/// `mpirun -np R sim-mpi sweep` writes `sim-server sweep`'s table row for row (all but the
/// seconds), for R = 1, 3, 4 (4 ranks for 12 runs, 3 each; 3 ranks: 4 each) and 5 (uneven), to a
/// file and to the standard output; a bad grid value is refused on every rank before anything
/// runs, and no table is left behind.
#[test]
fn a_sweep_across_ranks_is_the_local_sweep_row_for_row() {
    let dir = TestDir::new("mpi-sweep");
    let flags = [
        "--scenario",
        "large-random",
        "--set",
        "random.n=1500",
        "--until",
        "2",
        "--grid",
        "c_p=1,2,4",
        "--grid",
        "random.seed=0..4",
        "--quiet",
    ];
    let local = run_with_watchdog(
        Command::new(bin("sim-server")).arg("sweep").args(flags).arg("--out").arg(dir.path("local.csv")),
        Duration::from_secs(300),
    );
    assert!(local.status.success(), "{}", text(&local));
    let want = without_seconds(&std::fs::read(dir.path("local.csv")).unwrap());
    assert_eq!(want.len(), 13, "a header and 12 rows: {want:?}");
    for r in [1, 3, 4, 5] {
        let out = dir.path(&format!("r{r}.csv"));
        let split =
            run_with_watchdog(mpirun(r).arg("sweep").args(flags).arg("--out").arg(&out), Duration::from_secs(300));
        assert!(split.status.success(), "{r} ranks: {}", text(&split));
        assert_eq!(without_seconds(&std::fs::read(&out).unwrap()), want, "{r} ranks");
    }
    let stdout = run_with_watchdog(mpirun(2).arg("sweep").args(flags), Duration::from_secs(300));
    assert!(stdout.status.success(), "{}", text(&stdout));
    assert_eq!(without_seconds(&stdout.stdout), want, "the table on the standard output, and nothing else");
    let bad = dir.path("bad.csv");
    let refused = run_with_watchdog(
        mpirun(3).arg("sweep").args(flags).args(["--grid", "c_q=1,x"]).arg("--out").arg(&bad),
        Duration::from_secs(120),
    );
    let t = text(&refused);
    assert!(!refused.status.success(), "{t}");
    assert!(t.contains("c_q=x") && t.contains("rank "), "{t}");
    assert!(!bad.exists(), "no table is left behind");
}

/// `mpirun -np R sim-mpi golden`: every entry of the golden manifest whose model splits gives
/// its hashes on 3 ranks (other counts of ranks and threads are compared with `sim-server run`
/// above, whose binary the cross-CPU test holds to the manifest); a manifest with one hash changed
/// is reported at that entry and step, exit 1.
#[test]
fn split_runs_reproduce_the_golden_manifest() {
    let dir = TestDir::new("mpi-golden");
    let out = run_with_watchdog(mpirun(3).args(["golden", "--threads", "1"]), Duration::from_secs(600));
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("entries match on 3 ranks × 1 thread(s), 0 differ"), "{t}");
    let golden =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../sim-core/tests/golden.toml")).unwrap();
    // Every entry, the pairwise kernels' and flocking's included.
    let matched: usize = t.split("golden ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    assert_eq!(matched, golden.matches("[[entry]]").count(), "{t}");
    assert!(t.contains("large-random                 ok") && t.contains("external                     ok"), "{t}");
    // Two entries of the manifest, one hash of the first changed.
    let mut blocks = golden.split("[[entry]]");
    let header = blocks.next().unwrap();
    let pick =
        |name: &str| golden.split("[[entry]]").find(|b| b.contains(&format!("name = \"{name}\""))).unwrap().to_string();
    let random = pick("large-random");
    let want = random.split('"').find(|w| w.starts_with("0x")).unwrap().to_string();
    let changed = random.replacen(&want, "0x0123456789abcdef", 1);
    let manifest = dir.path("changed.toml");
    std::fs::write(&manifest, format!("{header}[[entry]]{changed}[[entry]]{}", pick("external"))).unwrap();
    let out = run_with_watchdog(mpirun(2).arg("golden").arg("--manifest").arg(&manifest), Duration::from_secs(300));
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(
        t.contains("large-random                 DIFFERS at step 0: ")
            && t.contains("the manifest says 0x0123456789abcdef"),
        "{t}"
    );
    assert!(t.contains("1 entries match on 2 ranks × 1 thread(s), 1 differ"), "{t}");
}

/// A reader that closes rank 0's standard output early (`| head -1`) ends the job, exit 0 (the
/// other ranks are not left in a collective call): a run, and the golden check.
#[test]
fn a_reader_that_closes_the_output_early_ends_the_job() {
    let dir = TestDir::new("mpi-head");
    let golden =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../sim-core/tests/golden.toml")).unwrap();
    let mut blocks = golden.split("[[entry]]");
    let header = blocks.next().unwrap();
    let two: Vec<&str> =
        blocks.filter(|b| b.contains("name = \"large-random\"") || b.contains("name = \"external\"")).collect();
    let manifest = dir.path("two.toml");
    std::fs::write(&manifest, format!("{header}[[entry]]{}", two.join("[[entry]]"))).unwrap();
    for args in [
        vec!["run", "--quiet", "--scenario", "large-random", "--set", "random.n=3000", "--until", "1"],
        vec!["golden", "--manifest", manifest.to_str().unwrap()],
    ] {
        let mut job = mpirun(3);
        job.args(&args).stdout(Stdio::piped()).stderr(Stdio::piped());
        let started = Instant::now();
        let mut child = job.spawn().unwrap();
        let mut first = String::new();
        std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.take().unwrap()), &mut first).unwrap();
        assert!(!first.is_empty(), "{args:?}: a first line");
        // The reader is gone: the rest of rank 0's output meets a closed pipe (mpirun's, which
        // forwards it, or rank 0's own under another launcher).
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if started.elapsed() > Duration::from_secs(120) {
                let _ = child.kill();
                panic!("{args:?}: the job still runs 120 s after its reader left");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert!(status.success(), "{args:?}: {status}");
    }
}

/// `MemAvailable` of this host, in bytes.
fn available() -> u64 {
    let text = std::fs::read_to_string("/proc/meminfo").unwrap();
    let line = text.lines().find(|l| l.starts_with("MemAvailable:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

/// Each rank is held to its share of the host (two ranks here: half of it each), counting its
/// own agents only, and rank 0 also the whole state it gathers for `--states`; both refusals
/// come before anything is allocated per agent. The sizes are picked from this host's memory.
#[test]
fn each_rank_is_refused_beyond_its_share_of_the_hosts_memory() {
    let dir = TestDir::new("mpi-memory");
    let share = available() / 2;
    // 256 B per agent: each rank's half of this run needs about twice its share.
    let n = 4 * share / 256;
    let started = Instant::now();
    let out = run_with_watchdog(
        mpirun(2).args(["run", "--quiet", "--scenario", "large-random", "--set", &format!("random.n={n}")]),
        Duration::from_secs(120),
    );
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(t.contains("part 0 of 2 holds") || t.contains("part 1 of 2 holds"), "{t}");
    assert!(t.contains(&format!("of the {n} agents")) && t.contains("available to it"), "{t}");
    assert!(started.elapsed() < Duration::from_secs(60), "refused before allocating: {:?}", started.elapsed());
    // Each rank's own half fits in 60 % of its share, but rank 0's gathered states would not.
    let n = (12 * share / 10) / 256;
    let out = run_with_watchdog(
        mpirun(2)
            .args(["run", "--quiet", "--scenario", "large-random", "--set", &format!("random.n={n}"), "--states"])
            .arg(dir.path("s.csv")),
        Duration::from_secs(120),
    );
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(t.contains("rank 0 of 2: error: --states: rank 0 gathers the whole state of"), "{t}");
    assert!(!dir.path("s.csv").exists(), "nothing written");
}

#[test]
fn a_bad_flag_on_one_rank_ends_the_job_with_that_ranks_message() {
    let dir = TestDir::new("mpi-badflag");
    // Only rank 0 writes, so only it meets the missing folder; the others are already waiting
    // for it in the first collective call.
    let metrics = dir.path("no-such-folder/m.csv");
    let out = run_with_watchdog(
        mpirun(3)
            .args(["run", "--quiet", "--scenario", "large-random", "--set", "random.n=4000", "--metrics"])
            .arg(&metrics),
        Duration::from_secs(120),
    );
    assert!(!out.status.success());
    let t = text(&out);
    assert!(t.contains("rank 0 of 3: error: --metrics: cannot create"), "{t}");
    let out = run_with_watchdog(
        mpirun(2).args(["run", "--scenario", "large-random", "--threads", "0"]),
        Duration::from_secs(120),
    );
    assert!(!out.status.success() && text(&out).contains("--threads must be at least 1"), "{}", text(&out));
}

#[test]
fn a_killed_rank_ends_the_job_with_a_message_that_names_it() {
    let dir = TestDir::new("mpi-kill");
    let log = std::fs::File::create(dir.path("mpirun.log")).unwrap();
    let mut job = mpirun(3)
        .args(["run", "--quiet", "--scenario", "large-random", "--set", "random.n=20000", "--until", "100000"])
        .stdout(Stdio::from(log.try_clone().unwrap()))
        .stderr(Stdio::from(log))
        .spawn()
        .unwrap();
    // The ranks are mpirun's children (or its daemon's): find one by name.
    let start = Instant::now();
    let victim = loop {
        let ranks = ranks_of(job.id());
        if ranks.len() == 3 {
            break ranks[1];
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the ranks did not start: {ranks:?}");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(500));
    unsafe_kill(victim);
    let killed = Instant::now();
    let status = loop {
        if let Some(s) = job.try_wait().unwrap() {
            break s;
        }
        if killed.elapsed() > Duration::from_secs(60) {
            let _ = job.kill();
            panic!("the job still runs 60 s after a rank was killed");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(!status.success());
    let t = std::fs::read_to_string(dir.path("mpirun.log")).unwrap();
    assert!(t.contains(&format!("PID {victim}")) || t.contains("signal 9"), "{t}");
    eprintln!("the job ended {:?} after the kill", killed.elapsed());
}

/// The pids of sim-mpi processes below `root` (mpirun starts them, directly or through a daemon).
fn ranks_of(root: u32) -> Vec<u32> {
    let mut found = Vec::new();
    let mut frontier = vec![root];
    while let Some(pid) = frontier.pop() {
        let Ok(children) = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")) else { continue };
        for child in children.split_whitespace().filter_map(|c| c.parse::<u32>().ok()) {
            let comm = std::fs::read_to_string(format!("/proc/{child}/comm")).unwrap_or_default();
            if comm.trim() == "sim-mpi" {
                found.push(child);
            }
            frontier.push(child);
        }
    }
    found.sort_unstable();
    found
}

/// SIGKILL to `pid`.
fn unsafe_kill(pid: u32) {
    let status = Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap();
    assert!(status.success());
}
