//! The sweep as a whole: its flags, its refusals, and the split sweep's table against the local
//! one, with parts as threads of this process.

use super::*;
use clap::Parser;
use std::sync::Mutex;

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    args: SweepArgs,
}

fn args(flags: &[&str]) -> SweepArgs {
    Cli::try_parse_from(std::iter::once("sweep").chain(flags.iter().copied())).unwrap().args
}

/// A folder of its own for one test, removed at the end.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let dir = std::env::temp_dir().join(format!("sweep-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Dir(dir)
    }
    fn path(&self, name: &str) -> String {
        self.0.join(name).to_str().unwrap().to_string()
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Six short runs of the paper's fig. 1 data (N = 6), complete and practical.
const SMALL: [&str; 10] = [
    "--scenario",
    "paper-complete-exact",
    "--until",
    "5",
    "--grid",
    "c_p=0.1,0.5,1",
    "--grid",
    "law=exact,none",
    "--set",
    "fit_window=[1,4]",
];

/// The table without its last column (`seconds`).
fn without_seconds(table: &str) -> String {
    table.lines().map(|l| &l[..l.rfind(',').unwrap()]).collect::<Vec<_>>().join("\n")
}

#[test]
fn every_bad_grid_is_refused_before_anything_runs_naming_the_flag_and_the_run() {
    let dir = Dir::new("refusals");
    let out = dir.path("t.csv");
    let refusal = |grid: &str| {
        let a = args(&[
            "--scenario",
            "paper-complete-exact",
            "--until",
            "1",
            "--grid",
            "c_p=1,2",
            "--grid",
            grid,
            "--out",
            &out,
        ]);
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(!std::path::Path::new(&out).exists(), "no table for {grid}: {e}");
        e
    };
    let e = refusal("c_pp=1");
    assert!(
        e.starts_with(
            "--grid: run 0 (c_p=1, c_pp=1): scenario `paper-complete-exact`: --set c_pp=1: unknown key `c_pp`"
        ),
        "{e}"
    );
    assert!(e.contains("did you mean `c_p`?"), "{e}");
    // The bad value is run 1's; run 0 is fine.
    let e = refusal("law=exact,sideways");
    assert!(
        e.starts_with("--grid: run 1 (c_p=1, law=sideways): scenario `paper-complete-exact`: --set law=sideways"),
        "{e}"
    );
    let e = refusal("dt=0.01,-1");
    assert!(e.starts_with("--grid: run 1 (c_p=1, dt=-1)") && e.contains("dt"), "{e}");
    assert_eq!(refusal("seed"), "--grid seed: expected KEY=LIST (--grid c_p=1,2,4 or --grid random.seed=0..10)");
    assert!(refusal("c_p=3").contains("the key `c_p` is given twice"));
    let e = format!(
        "{:#}",
        run(&args(&["--scenario", "paper-complete-exact", "--grid", "c_p=1", "--jobs", "0"])).unwrap_err()
    );
    assert_eq!(e, "--jobs must be at least 1");
    assert!(Cli::try_parse_from(["sweep", "--scenario", "paper-complete-exact"]).is_err(), "--grid is required");
}

#[test]
fn the_table_has_a_row_per_run_in_plan_order_with_the_theorem_of_its_law() {
    let dir = Dir::new("table");
    let out = dir.path("t.csv");
    let mut flags = SMALL.to_vec();
    flags.extend(["--out", &out, "--quiet", "--jobs", "3"]);
    run(&args(&flags)).unwrap();
    let table = std::fs::read_to_string(&out).unwrap();
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines[0], format!("run,c_p,law,{}", COLUMNS.join(",")));
    assert_eq!(lines.len(), 7);
    let field = |row: usize, column: &str| {
        let k = lines[0].split(',').position(|c| c == column).unwrap();
        lines[row + 1].split(',').nth(k).unwrap().to_string()
    };
    for (i, (c_p, law)) in
        [("0.1", "exact"), ("0.1", "none"), ("0.5", "exact"), ("0.5", "none"), ("1", "exact"), ("1", "none")]
            .into_iter()
            .enumerate()
    {
        assert_eq!((field(i, "run"), field(i, "c_p"), field(i, "law")), (i.to_string(), c_p.into(), law.into()));
        let complete = law == "exact";
        assert_eq!(field(i, "theorem"), if complete { "1" } else { "2" });
        // A prediction only where its theorem applies; the measured fit and sup d always.
        assert_eq!(field(i, "predicted_rate").is_empty(), !complete, "row {i}");
        assert_eq!(field(i, "practical_bound").is_empty(), complete, "row {i}");
        assert!(field(i, "fit_rate").parse::<f64>().is_ok() && field(i, "sup_d").parse::<f64>().is_ok());
        assert_eq!((field(i, "final_t"), field(i, "finite")), ("5".to_string(), "true".to_string()));
        assert_eq!(field(i, "hash").len(), 16);
    }
    // μ/2 = c_p/2 for this data (c_p² < 4 c_q).
    assert_eq!(field(4, "predicted_rate"), "0.5");
    assert_eq!(field(1, "practical_bound").parse::<f64>().unwrap(), 2.0 / 0.1f64.sqrt());
    // Each run's hash is its own.
    let hashes: std::collections::BTreeSet<String> = (0..6).map(|i| field(i, "hash")).collect();
    assert_eq!(hashes.len(), 6);
}

#[test]
fn a_row_is_what_the_run_of_its_overrides_alone_gives() {
    // Run 3 of SMALL is c_p = 0.5, law = none: as a scenario with those --set flags.
    let a = args(&SMALL);
    let plan = plan(&a).unwrap();
    let rows = run_share(&a, &plan, 0, 1, 2, u64::MAX).unwrap();
    let sc = a.scenario.load(&["c_p=0.5".into(), "law=none".into()]).unwrap();
    let mut world = sc.world().unwrap();
    world.step_n(sc.until_step());
    assert_eq!(rows[3].hash, world.state_hash());
    assert_eq!(rows[3].final_d.to_bits(), world.metrics().d.to_bits());
    assert!(rows.iter().enumerate().all(|(i, r)| r.index == i));
}

#[test]
fn an_empty_fit_window_gives_empty_fields_not_numbers() {
    let a = args(&[
        "--scenario",
        "paper-complete-exact",
        "--until",
        "1",
        "--grid",
        "c_p=0.1",
        "--set",
        "fit_window=[40,150]",
    ]);
    let plan = plan(&a).unwrap();
    let rows = run_share(&a, &plan, 0, 1, 1, u64::MAX).unwrap();
    assert_eq!((rows[0].fit_rate, rows[0].sup_d), (None, None));
    let mut line = String::new();
    format_row(&mut line, &plan, &rows[0]);
    assert!(line.starts_with("0,0.1,1,holds,0.05,,,,,1,"), "{line}");
}

#[test]
fn a_blow_up_is_a_row_with_finite_false_not_a_failure() {
    let a = args(&[
        "--scenario",
        "paper-complete-exact",
        "--until",
        "20",
        "--set",
        "every=1",
        "--grid",
        "dt=0.01,0.5",
        "--quiet",
    ]);
    let plan = plan(&a).unwrap();
    let rows = run_share(&a, &plan, 0, 1, 2, u64::MAX).unwrap();
    assert!(rows[0].finite);
    assert!(!rows[1].finite, "{:?}", rows[1]);
}

/// Parts as threads of one process, exchanging through shared memory (sim-core's split tests do
/// the same; sim-mpi's processes exchange the same words over MPI).
#[derive(Debug)]
struct Threads {
    index: usize,
    board: Arc<Board>,
}

/// A barrier that fails the test, rather than hanging it, when a part never arrives (it
/// panicked, or it hangs).
#[derive(Debug)]
struct Barrier {
    parts: usize,
    /// Arrived so far, and the generation.
    state: Mutex<(usize, u64)>,
    all: std::sync::Condvar,
}

impl Barrier {
    fn new(parts: usize) -> Self {
        Barrier { parts, state: Mutex::new((0, 0)), all: std::sync::Condvar::new() }
    }

    fn wait(&self) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let generation = state.1;
        state.0 += 1;
        if state.0 == self.parts {
            *state = (0, generation + 1);
            self.all.notify_all();
            return;
        }
        let limit = std::time::Duration::from_secs(120);
        let (_state, waited) =
            self.all.wait_timeout_while(state, limit, |s| s.1 == generation).unwrap_or_else(|e| e.into_inner());
        assert!(!waited.timed_out(), "a part did not reach the exchange within {limit:?}: it failed or hangs");
    }
}

#[derive(Debug)]
struct Board {
    parts: usize,
    barrier: Barrier,
    slots: Mutex<Vec<Vec<u64>>>,
}

impl Threads {
    fn team(parts: usize) -> Vec<Arc<dyn Peers>> {
        let board = Arc::new(Board { parts, barrier: Barrier::new(parts), slots: Mutex::new(vec![Vec::new(); parts]) });
        (0..parts).map(|index| Arc::new(Threads { index, board: board.clone() }) as Arc<dyn Peers>).collect()
    }

    fn exchange(&self, mine: &[u64], counts: &[usize], all: &mut [u64], receive: bool) {
        assert_eq!(mine.len(), counts[self.index], "part {} sends what its count says", self.index);
        self.board.slots.lock().unwrap()[self.index] = mine.to_vec();
        self.board.barrier.wait();
        if receive {
            let slots = self.board.slots.lock().unwrap();
            let mut at = 0;
            for (r, s) in slots.iter().enumerate() {
                assert_eq!(s.len(), counts[r], "part {r}'s count");
                all[at..at + s.len()].copy_from_slice(s);
                at += s.len();
            }
            assert_eq!(at, all.len());
        } else {
            assert!(all.is_empty());
        }
        self.board.barrier.wait();
    }
}

impl Peers for Threads {
    fn part(&self) -> usize {
        self.index
    }
    fn parts(&self) -> usize {
        self.board.parts
    }
    fn all_gather(&self, mine: &[u64], counts: &[usize], all: &mut [u64]) {
        self.exchange(mine, counts, all, true);
    }
    fn gather_to_first(&self, mine: &[u64], counts: &[usize], all: &mut [u64]) {
        self.exchange(mine, counts, all, self.index == 0);
    }
}

/// `run_part` on `parts` threads with `flags`: every part's result.
fn split(parts: usize, flags: &[&str]) -> Vec<Result<()>> {
    let a = args(flags);
    let team = Threads::team(parts);
    std::thread::scope(|s| {
        let handles: Vec<_> = team.iter().map(|peers| s.spawn(|| run_part(&a, peers.clone(), u64::MAX))).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn a_split_sweep_writes_the_local_table_on_any_count_of_parts() {
    let dir = Dir::new("split");
    let local = dir.path("local.csv");
    let mut flags = SMALL.to_vec();
    flags.extend(["--quiet", "--out", &local]);
    run(&args(&flags)).unwrap();
    let local = std::fs::read_to_string(&local).unwrap();
    assert_eq!(local.lines().count(), 7);
    // 7 parts: more than the runs, so one part has none.
    for parts in [1, 2, 3, 5, 7] {
        for jobs in ["1", "2"] {
            let out = dir.path(&format!("split-{parts}-{jobs}.csv"));
            let mut flags = SMALL.to_vec();
            flags.extend(["--quiet", "--out", &out, "--jobs", jobs]);
            for (r, result) in split(parts, &flags).into_iter().enumerate() {
                result.unwrap_or_else(|e| panic!("part {r} of {parts}: {e:#}"));
            }
            let table = std::fs::read_to_string(&out).unwrap();
            assert_eq!(without_seconds(&table), without_seconds(&local), "{parts} parts, {jobs} jobs");
            assert!(table.ends_with('\n'));
        }
    }
}

#[test]
fn a_run_refused_on_one_part_ends_every_part_with_an_error_and_no_table() {
    let dir = Dir::new("split-refusal");
    let out = dir.path("t.csv");
    // Run 3 (law=sideways) is part 1's of 2, and part 0's when alone.
    let flags = [
        "--scenario",
        "paper-complete-exact",
        "--until",
        "1",
        "--grid",
        "law=exact,none,exact,sideways",
        "--out",
        &out,
    ];
    for parts in [1, 2, 3] {
        let results: Vec<String> = split(parts, &flags).into_iter().map(|r| format!("{:#}", r.unwrap_err())).collect();
        let owner = 3 % parts;
        for (r, e) in results.iter().enumerate() {
            if r == owner {
                assert!(
                    e.starts_with("--grid: run 3 (law=sideways): scenario `paper-complete-exact`: --set law=sideways"),
                    "{e}"
                );
            } else {
                assert_eq!(
                    e,
                    &format!("part {owner} of {parts} stopped the sweep: run 3 (law=sideways) failed there (its error is reported there)")
                );
            }
        }
        assert!(!std::path::Path::new(&out).exists(), "{parts} parts");
    }
    // A file already there is left as it was: the table is created only once every run is accepted.
    std::fs::write(&out, "an earlier table\n").unwrap();
    for parts in [1, 2, 3] {
        assert!(split(parts, &flags).iter().all(|r| r.is_err()));
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier table\n", "{parts} parts");
    }
}

#[test]
fn runs_at_once_beyond_the_memory_are_refused_naming_jobs_on_every_part() {
    let e = format!("{:#}", check_memory(8, 8, 1_000_000, 1 << 30).unwrap_err());
    assert_eq!(
        e,
        "--jobs 8: 8 run(s) at once of up to 1000000 agents need about 2.0 GiB of memory, and 1.0 GiB is available: \
         lower --jobs"
    );
    assert!(check_memory(8, 2, 1_000_000, 1 << 30).is_ok());
    // 100 MiB for a part: one run at once fits (about 64 MiB at N = 6), two do not.
    let memory = 100 << 20;
    for (jobs, fits) in [("2", false), ("1", true)] {
        let flags = ["--scenario", "paper-complete-exact", "--until", "1", "--grid", "c_p=1,2,3", "--jobs", jobs];
        let a = args(&flags);
        let team = Threads::team(2);
        let results: Vec<Result<()>> = std::thread::scope(|s| {
            let handles: Vec<_> = team.iter().map(|peers| s.spawn(|| run_part(&a, peers.clone(), memory))).collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        if fits {
            assert!(results.iter().all(|r| r.is_ok()), "--jobs 1: {results:?}");
            continue;
        }
        // Every part fails alike: the part of the first run reports, the other says it does.
        for (r, result) in results.into_iter().enumerate() {
            let e = result.unwrap_err();
            if r == 0 {
                let e = format!("{e:#}");
                assert!(
                    e.starts_with("--grid: run 0 (c_p=1): each of the --jobs runs at once has 0.0 GiB: lower --jobs"),
                    "{e}"
                );
                assert!(e.contains("6 agents need about 0.1 GiB"), "{e}");
            } else {
                assert_eq!(e.downcast_ref::<Stopped>().map(|s| s.part), Some(0), "{e:#}");
            }
        }
    }
}

/// Runs refused on several parts: the one whose run comes first in the plan reports it (the
/// error one machine gives), the others return `Stopped` naming it, so a job prints one error.
#[test]
fn the_part_of_the_first_refused_run_reports_it_and_the_others_name_it() {
    // Runs 1 and 2 are refused: run 1 is part 1's of 2, run 2 part 0's.
    let flags = ["--scenario", "paper-complete-exact", "--until", "1", "--grid", "law=exact,sideways,upwards,exact"];
    let results = split(2, &flags);
    let errors: Vec<anyhow::Error> = results.into_iter().map(|r| r.unwrap_err()).collect();
    let run = Some("run 1 (law=sideways)".to_string());
    assert_eq!(errors[0].downcast_ref::<Stopped>(), Some(&Stopped { part: 1, parts: 2, run }), "{:#}", errors[0]);
    let own = format!("{:#}", errors[1]);
    assert!(own.starts_with("--grid: run 1 (law=sideways)"), "{own}");
    assert!(errors[1].downcast_ref::<Stopped>().is_none());
}
