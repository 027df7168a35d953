//! The runs of a sweep: checked before any starts, then integrated on `--jobs` threads from an
//! atomic work queue, each measured as `sim-server run` measures its run, the results kept by run
//! index so that nothing depends on the scheduling.

use super::grid::Plan;
use super::SweepArgs;
use anyhow::{anyhow, bail, Result};
use sim_core::{fit_decay_rate, ControlLaw, Prediction, Scenario};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Which of the paper's theorems predicts a run, as `sim-server run`'s summary decides: an
/// acceleration-aware control law gives complete rendezvous at the rate μ/2 (Theorem 1), no
/// law (`law = "none"`) practical rendezvous, d below a bound and no decay rate (Theorem 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Theorem {
    /// Complete rendezvous at the rate `μ/2`.
    Complete,
    /// Practical rendezvous below `2/√c_p`.
    Practical,
}

impl Theorem {
    /// The theorem's number in the paper: the `theorem` column.
    pub fn number(self) -> u32 {
        match self {
            Theorem::Complete => 1,
            Theorem::Practical => 2,
        }
    }
}

/// What one run measured and what the theory predicts for it: a row of the table.
///
/// A quantity that does not exist for the run is `None` (an empty field): no fit when the fit
/// window holds fewer than two usable samples, no predicted rate under Theorem 2, no bound under
/// Theorem 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The run's index in the plan.
    pub index: usize,
    /// The theorem that predicts it.
    pub theorem: Theorem,
    /// Theorem 1's sufficient condition (`c_q > σ` or `2E(0) < σ (1 + c_q/σ)²`) holds.
    pub theorem1_holds: bool,
    /// `μ/2`, Theorem 1's rate of d.
    pub predicted_rate: Option<f64>,
    /// The decay rate of d fitted on the scenario's fit window ([`sim_core::fit_decay_rate`]).
    pub fit_rate: Option<f64>,
    /// `2/√c_p`, the paper's empirical bound on d under Theorem 2.
    pub practical_bound: Option<f64>,
    /// Theorem 2's rate constant D.
    pub theorem2_d: Option<f64>,
    /// The largest d sampled in the fit window.
    pub sup_d: Option<f64>,
    /// The time at the end.
    pub final_t: f64,
    /// d at the end.
    pub final_d: f64,
    /// d_p at the end.
    pub final_d_p: f64,
    /// The whole state is finite at the end (false: the integration blew up, not a failure).
    pub finite: bool,
    /// [`sim_core::World::state_hash`] at the end.
    pub hash: u64,
    /// The run's wall time (building its world and integrating), in seconds.
    pub seconds: f64,
}

impl Row {
    /// The words of [`Row::to_words`].
    pub const WORDS: usize = 15;

    /// Appends the row as [`Row::WORDS`] raw 64-bit words (f64 as their bits), to cross
    /// between the parts of a split sweep unchanged.
    pub fn to_words(&self, out: &mut Vec<u64>) {
        let options = [self.predicted_rate, self.fit_rate, self.practical_bound, self.theorem2_d, self.sup_d];
        let present = options.iter().enumerate().fold(0u64, |m, (k, x)| m | (u64::from(x.is_some()) << k));
        out.extend([self.index as u64, u64::from(self.theorem.number()), u64::from(self.theorem1_holds), present]);
        out.extend(options.iter().map(|x| x.unwrap_or(0.0).to_bits()));
        out.extend([self.final_t, self.final_d, self.final_d_p].map(f64::to_bits));
        out.extend([u64::from(self.finite), self.hash, self.seconds.to_bits()]);
    }

    /// The row of [`Row::to_words`]'s words.
    pub fn from_words(w: &[u64]) -> Result<Row> {
        let w: &[u64; Row::WORDS] =
            w.try_into().map_err(|_| anyhow!("a row of {} words, not {}", w.len(), Row::WORDS))?;
        let f = |k: usize| f64::from_bits(w[k]);
        let option = |k: usize| (w[3] >> k & 1 == 1).then(|| f(4 + k));
        let theorem = match w[1] {
            1 => Theorem::Complete,
            2 => Theorem::Practical,
            other => bail!("a row with theorem {other}"),
        };
        Ok(Row {
            index: usize::try_from(w[0])?,
            theorem,
            theorem1_holds: w[2] == 1,
            predicted_rate: option(0),
            fit_rate: option(1),
            practical_bound: option(2),
            theorem2_d: option(3),
            sup_d: option(4),
            final_t: f(9),
            final_d: f(10),
            final_d_p: f(11),
            finite: w[12] == 1,
            hash: w[13],
            seconds: f(14),
        })
    }
}

/// A run that failed: its index and why.
#[derive(Debug)]
pub(super) struct Failed {
    pub(super) index: usize,
    pub(super) error: anyhow::Error,
}

/// Each run's share of `memory` when `jobs` of `runs` run at once.
fn budget(memory: u64, jobs: usize, runs: usize) -> u64 {
    memory / jobs.clamp(1, runs.max(1)) as u64
}

/// Run `index`'s scenario: the flags with the run's overrides after `--set`, `--dt` and `--until`,
/// refused beyond `memory` bytes (a run's share: the memory at the sweep's start over the runs
/// at once, so that `--jobs` runs together fit and none is refused for what the others hold).
fn scenario(args: &SweepArgs, plan: &Plan, index: usize, memory: u64) -> Result<Scenario> {
    let sc = args.scenario.load_within(&plan.overrides(index), memory).map_err(|e| {
        let too_large =
            matches!(e.downcast_ref::<sim_core::ScenarioError>(), Some(sim_core::ScenarioError::TooLarge { .. }));
        if too_large {
            e.context(format!(
                "each of the --jobs runs at once has {:.1} GiB: lower --jobs",
                memory as f64 / (1u64 << 30) as f64
            ))
        } else {
            e
        }
    })?;
    if sc.until_step() < sc.start_step() {
        bail!("--until: the run resumes at step {} (after until = {})", sc.start_step(), sc.until());
    }
    Ok(sc)
}

/// Checks the scenario of every run of part `part` of `parts` ([`Plan::share`]) on `jobs` threads
/// before any starts (a scenario is parsed, its world built and dropped: a few at a time); the
/// error of the first bad run names `--grid` and the run's values. Returns the largest agent
/// count among them.
/// `memory` is what the part may use, shared by its `jobs` runs at once.
pub fn validate(args: &SweepArgs, plan: &Plan, part: usize, parts: usize, jobs: usize, memory: u64) -> Result<usize> {
    validate_share(args, plan, part, parts, jobs, memory).map_err(|f| f.error)
}

pub(super) fn validate_share(
    args: &SweepArgs,
    plan: &Plan,
    part: usize,
    parts: usize,
    jobs: usize,
    memory: u64,
) -> Result<usize, Failed> {
    let runs: Vec<usize> = plan.share(part, parts).collect();
    let budget = budget(memory, jobs, runs.len());
    let n = each(&runs, jobs, |i| scenario(args, plan, i, budget).map(|sc| sc.model().n())).map_err(
        |Failed { index, error }| Failed { index, error: error.context(format!("--grid: {}", plan.describe(index))) },
    )?;
    Ok(n.into_iter().max().unwrap_or(0))
}

/// Runs the runs of part `part` of `parts` (the indices `i` with `i % parts == part`) on `jobs`
/// threads, each world on `--threads` threads, and returns their rows in index order. The first
/// run that fails stops the others; its error names it.
/// `memory` is what the part may use, shared by its `jobs` runs at once.
pub fn run_share(
    args: &SweepArgs,
    plan: &Plan,
    part: usize,
    parts: usize,
    jobs: usize,
    memory: u64,
) -> Result<Vec<Row>> {
    run_share_of(args, plan, part, parts, jobs, memory).map_err(|f| f.error)
}

pub(super) fn run_share_of(
    args: &SweepArgs,
    plan: &Plan,
    part: usize,
    parts: usize,
    jobs: usize,
    memory: u64,
) -> Result<Vec<Row>, Failed> {
    let runs: Vec<usize> = plan.share(part, parts).collect();
    let budget = budget(memory, jobs, runs.len());
    let bar = progress(runs.len(), args.quiet || part != 0);
    let rows = each(&runs, jobs, |i| {
        let row = measure(args, plan, i, budget);
        bar.inc(1);
        row
    });
    bar.finish_and_clear();
    rows.map_err(|Failed { index, error }| Failed { index, error: error.context(plan.describe(index)) })
}

/// A bar of runs done on stderr, drawn only when stderr is a terminal.
fn progress(runs: usize, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::with_draw_target(Some(runs as u64), indicatif::ProgressDrawTarget::stderr());
    let style = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} runs  ETA {eta}")
        .expect("a valid template")
        .progress_chars("█▉▊▋▌▍▎▏ ");
    bar.set_style(style);
    bar
}

/// Run `index`, measured with `sim-server run`'s definitions: d sampled at the start, at every
/// multiple of `every` and at the end; the fit and sup d over the scenario's fit window.
fn measure(args: &SweepArgs, plan: &Plan, index: usize, memory: u64) -> Result<Row> {
    let clock = Instant::now();
    let sc = scenario(args, plan, index, memory)?;
    let mut world = sc.world()?;
    let spec = world.model().spec().clone();
    let initial = world.metrics();
    let prediction = Prediction::new(&spec, initial.energy);
    let mut samples = vec![(world.time(), initial.d)];
    let mut last = initial;
    while world.step_index() < sc.until_step() {
        let next = ((world.step_index() / sc.every_steps()) + 1) * sc.every_steps();
        world.step_n(next.min(sc.until_step()) - world.step_index());
        last = world.metrics();
        samples.push((world.time(), last.d));
    }
    let [t0, t1] = sc.fit_window();
    let fit = fit_decay_rate(samples.iter().copied(), t0, t1);
    let sup_d = samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, d)| *d).reduce(f64::max);
    let theorem = if spec.law == ControlLaw::None { Theorem::Practical } else { Theorem::Complete };
    let complete = theorem == Theorem::Complete;
    Ok(Row {
        index,
        theorem,
        theorem1_holds: prediction.theorem1_holds,
        predicted_rate: complete.then_some(prediction.distance_rate),
        fit_rate: fit.map(|f| f.rate),
        practical_bound: (!complete).then_some(prediction.practical_bound),
        theorem2_d: (!complete).then_some(prediction.theorem2_d),
        sup_d,
        final_t: world.time(),
        final_d: last.d,
        final_d_p: last.d_p,
        finite: world.is_finite(),
        hash: world.state_hash(),
        seconds: clock.elapsed().as_secs_f64(),
    })
}

/// `f` of every item of `items` on `jobs` scoped threads taking the next item from an atomic
/// counter; the results in the order of `items`. After a failure no further item is taken, but
/// those taken finish, so the error returned is that of the first failing item in `items`,
/// whatever the scheduling.
fn each<T: Send>(items: &[usize], jobs: usize, f: impl Fn(usize) -> Result<T> + Sync) -> Result<Vec<T>, Failed> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let failed: Mutex<Option<(usize, Failed)>> = Mutex::new(None);
    let work = || {
        let mut done = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            let at = next.fetch_add(1, Ordering::Relaxed);
            let Some(&index) = items.get(at) else { break };
            match f(index) {
                Ok(v) => done.push((at, v)),
                Err(error) => {
                    stop.store(true, Ordering::Relaxed);
                    let mut first = failed.lock().unwrap_or_else(|e| e.into_inner());
                    if first.as_ref().is_none_or(|(a, _)| at < *a) {
                        *first = Some((at, Failed { index, error }));
                    }
                }
            }
        }
        done
    };
    let jobs = jobs.clamp(1, items.len().max(1));
    let done: Vec<Vec<(usize, T)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (1..jobs).map(|_| s.spawn(work)).collect();
        let mine = work();
        let mut all: Vec<Vec<(usize, T)>> =
            handles.into_iter().map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))).collect();
        all.push(mine);
        all
    });
    if let Some((_, f)) = failed.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(f);
    }
    let mut slots: Vec<Option<T>> = std::iter::repeat_with(|| None).take(items.len()).collect();
    for (at, v) in done.into_iter().flatten() {
        slots[at] = Some(v);
    }
    Ok(slots.into_iter().map(|v| v.expect("every item is done when none failed")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(index: usize, complete: bool) -> Row {
        Row {
            index,
            theorem: if complete { Theorem::Complete } else { Theorem::Practical },
            theorem1_holds: complete,
            predicted_rate: complete.then_some(0.05),
            fit_rate: Some(-0.0),
            practical_bound: (!complete).then_some(f64::MIN_POSITIVE),
            theorem2_d: None,
            sup_d: Some(f64::NAN),
            final_t: 200.0,
            final_d: 1e-300,
            final_d_p: f64::INFINITY,
            finite: !complete,
            hash: u64::MAX - 3,
            seconds: 0.25,
        }
    }

    #[test]
    fn a_row_crosses_as_words_bit_for_bit() {
        for r in [row(0, true), row(7, false)] {
            let mut w = Vec::new();
            r.to_words(&mut w);
            assert_eq!(w.len(), Row::WORDS);
            let back = Row::from_words(&w).unwrap();
            let mut again = Vec::new();
            back.to_words(&mut again);
            assert_eq!(w, again);
            assert_eq!(
                (back.predicted_rate, back.practical_bound, back.theorem2_d),
                (r.predicted_rate, r.practical_bound, None)
            );
            assert_eq!(back.fit_rate.unwrap().to_bits(), (-0.0f64).to_bits());
        }
        assert!(Row::from_words(&[0; 3]).is_err());
    }

    #[test]
    fn the_queue_keeps_the_items_order_and_reports_the_first_failure_in_it() {
        let items: Vec<usize> = (0..50).map(|i| i * 3).collect();
        for jobs in [1, 2, 3, 8, 100] {
            let out = each(&items, jobs, |i| Ok(i + 1)).unwrap();
            assert_eq!(out, items.iter().map(|i| i + 1).collect::<Vec<_>>(), "jobs {jobs}");
            let bad = |i: usize| if i % 7 == 5 { Err(anyhow!("bad {i}")) } else { Ok(i) };
            let e = each(&items, jobs, bad).unwrap_err();
            assert_eq!((e.index, e.error.to_string()), (12, "bad 12".to_string()), "jobs {jobs}");
        }
        assert!(each(&[], 4, Ok).unwrap().is_empty());
    }
}
