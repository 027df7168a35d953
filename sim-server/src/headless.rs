//! `sim-server run`: integrate a scenario without IPC, write metrics and states CSVs, and print a
//! summary of the measured decay against the theory.

use crate::config::ScenarioArgs;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use sim_core::records;
use sim_core::{fit_decay_rate, Metrics, Peers, Prediction, World};
use sim_protocol::csv_file::CsvFile;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

/// Flags of `sim-server run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Write metrics (`step,t,d,d_p,energy,norm_drift,tangent_drift,...`) to this CSV.
    #[arg(long, value_name = "FILE.csv")]
    metrics: Option<PathBuf>,
    /// Write states (`step,t,body,qx,qy,qz,px,py,pz`, exact round-trip f64) to this CSV.
    #[arg(long, value_name = "FILE.csv")]
    states: Option<PathBuf>,
    /// The output interval (same as `--set every=DT_OUT`).
    #[arg(long, value_name = "DT_OUT")]
    every: Option<f64>,
    /// Never draw a progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs the scenario to `until` and prints the summary.
pub fn run(args: &RunArgs) -> Result<()> {
    run_with(args, None)
}

/// [`run`] as one part of a run split across processes (`sim-mpi run`, one part per rank): every
/// part of a mean-field run keeps its own agents only (random ones it draws alone; `[data]` and
/// `--init` it reads whole, then cuts), every part of a run whose agents each sum over all the
/// others the whole state; each integrates its own within `memory` bytes (its share of the
/// host's), and part 0 writes the outputs and the summary, which are those of the whole run on
/// one process. Every part must call it with the same flags.
pub fn run_part(args: &RunArgs, peers: Arc<dyn Peers>, memory: u64) -> Result<()> {
    run_with(args, Some((peers, memory)))
}

fn run_with(args: &RunArgs, split: Option<(Arc<dyn Peers>, u64)>) -> Result<()> {
    if let Some(every) = args.every.filter(|e| !e.is_finite()) {
        bail!("--every must be a finite number, got {every}");
    }
    let extra: Vec<String> = args.every.iter().map(|e| format!("every={e:?}")).collect();
    let (sc, mut world) = match &split {
        Some((peers, memory)) => {
            let sc = args.scenario.load_part(&extra, peers.parts(), peers.part(), *memory)?;
            if peers.part() == 0 && args.states.is_some() {
                let whole_state = sc.part().is_some_and(|p| p.whole_state);
                crate::memory::check_gather(sc.model().n(), sc.initial().n(), whole_state, *memory)?;
            }
            let world = sc.world_part(peers.clone())?;
            (sc, world)
        }
        None => {
            let sc = args.scenario.load(&extra)?;
            let world = sc.world()?;
            (sc, world)
        }
    };
    let peers = split.map(|(peers, _)| peers);
    // The part that writes (the only one of a run on one process).
    let writes = peers.as_ref().is_none_or(|p| p.part() == 0);
    let start = world.step_index();
    if sc.until_step() < start {
        bail!("--until: the run resumes at step {start} (t = {}), after the end time", world.time());
    }
    let sink = |path: &Option<PathBuf>, header: &str, flag: &str| {
        let create = |p: &PathBuf| CsvFile::create(p, header).with_context(|| flag.to_string());
        path.as_ref().filter(|_| writes).map(create).transpose()
    };
    let mut metrics = sink(&args.metrics, &records::metrics_header(), "--metrics")?;
    let mut states = sink(&args.states, records::STATES_HEADER, "--states")?;

    let spec = world.model().spec().clone();
    let initial = world.metrics();
    let prediction = Prediction::new(&spec, initial.energy);
    let mut samples: Vec<(f64, f64)> = Vec::new();
    let mut progress = Progress::new(sc.until_step() - start, world.model().n(), args.quiet || !writes);

    // On a split run every part takes part in the metrics and the gathering of the states.
    let gather = args.states.is_some();
    let mut record = |world: &World, samples: &mut Vec<(f64, f64)>| -> Result<Metrics> {
        let (step, t) = (world.step_index(), world.time());
        let m = world.metrics();
        samples.push((t, m.d));
        if let Some(sink) = metrics.as_mut() {
            sink.append(|rows| records::write_metrics_row(rows, step, t, &m))?;
        }
        let whole = if gather { world.gather_state() } else { None };
        if let (Some(sink), Some(whole)) = (states.as_mut(), whole) {
            sink.append(|rows| records::write_state_rows(rows, step, t, &whole))?;
        }
        Ok(m)
    };

    let mut last = record(&world, &mut samples)?;
    let clock = std::time::Instant::now();
    // The integration alone, for the throughput figure (outputs are timed in the wall time).
    let mut stepping = std::time::Duration::ZERO;
    while world.step_index() < sc.until_step() {
        // Step to the next multiple of `every` (absolute, so resumed runs share the grid).
        let next = ((world.step_index() / sc.every_steps()) + 1) * sc.every_steps();
        let target = next.min(sc.until_step());
        let steps = std::time::Instant::now();
        world.step_n(target - world.step_index());
        stepping += steps.elapsed();
        last = record(&world, &mut samples)?;
        progress.update(world.step_index() - start);
    }
    let wall = clock.elapsed().as_secs_f64();
    progress.finish();
    for sink in [metrics, states].iter_mut().flatten() {
        sink.flush()?;
    }

    let [t0, t1] = sc.fit_window();
    let fit = fit_decay_rate(samples.iter().copied(), t0, t1);
    // None: no sample in the window (a run that ends before it).
    let sup_d = samples.iter().filter(|(t, _)| *t >= t0 && *t <= t1).map(|(_, d)| *d).reduce(f64::max);
    let finite = world.is_finite();
    if !writes {
        return Ok(());
    }
    sim_protocol::out!("{}", summary(&sc, &world, &prediction, &Measured { initial, last, fit, sup_d, finite }))?;
    let agent_steps = (world.step_index() - start) as f64 * world.model().n() as f64;
    let parts = peers.map_or(String::new(), |p| format!(" × {} processes", p.parts()));
    sim_protocol::outln!(
        "wall time       {wall:.3} s for {} steps; integration {:.3} s: {:.4e} agent-steps/s on {} thread(s){parts}, {}, {}",
        world.step_index() - start,
        stepping.as_secs_f64(),
        agent_steps / stepping.as_secs_f64(),
        sc.step_config().threads,
        world.vector_unit(),
        world.schedule(),
    )?;
    Ok(())
}

/// What a run measured, for its summary.
struct Measured {
    initial: Metrics,
    last: Metrics,
    fit: Option<sim_core::DecayFit>,
    sup_d: Option<f64>,
    /// The whole state is finite at the end.
    finite: bool,
}

fn summary(sc: &sim_core::Scenario, world: &World, p: &Prediction, m: &Measured) -> String {
    let Measured { initial, last, fit, sup_d, finite } = m;
    let (fit, sup_d, finite) = (*fit, *sup_d, *finite);
    let spec = world.model().spec();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "scenario        {} (model {}, law {}, N = {}, dt = {}, {})",
        sc.name(),
        spec.geometry.name(),
        spec.law.name(),
        spec.n,
        world.dt(),
        if world.config().projection { "RK4 + projection" } else { "plain RK4" }
    );
    let _ = writeln!(s, "steps           {} (t = {})", world.step_index(), world.time());
    let _ = writeln!(s, "final d         {:.6e}", last.d);
    let _ = writeln!(s, "final d_p       {:.6e}", last.d_p);
    let [t0, t1] = sc.fit_window();
    // A window the run never reached: say so and what to change, not a fit of nothing.
    // A window the run reached but no output row fell in (rows every `every`): say that instead.
    let started = sc.start_step() as f64 * world.dt();
    let empty = if started > t1 {
        format!("no samples: the run resumes at t = {started}, after the window t in [{t0}, {t1}]")
    } else if world.time() < t0 {
        format!(
            "no samples: the run ends at t = {} before the window t in [{t0}, {t1}]; raise --until or change the \
             scenario's fit_window",
            world.time()
        )
    } else {
        format!(
            "no samples: no output row (one every {} steps) falls in the window t in [{t0}, {t1}]; lower --every",
            sc.every_steps()
        )
    };
    // With an acceleration-aware law (u_i = u_γ) the theory predicts complete rendezvous at the
    // rate μ/2 (Theorem 1); without one (U = 0) only practical rendezvous, d below a bound
    // (Theorem 2), and no decay rate: each case prints its own prediction.
    if spec.law != sim_core::ControlLaw::None {
        match fit {
            Some(f) => {
                // A run that ends inside the window is fitted on the part it reached.
                let cut =
                    if world.time() < t1 { format!("; the run ends at t = {}", world.time()) } else { String::new() };
                let _ = writeln!(
                    s,
                    "decay rate      {:.6} fitted (least squares of log d on t in [{}, {}], {} samples{cut})",
                    f.rate, f.t0, f.t1, f.samples
                );
            }
            None if sup_d.is_none() => {
                let _ = writeln!(s, "decay rate      {empty}");
            }
            None => {
                let _ = writeln!(s, "decay rate      no fit: fewer than two samples in t in [{t0}, {t1}]");
            }
        }
        let _ = writeln!(
            s,
            "predicted rate  {:.6} (complete rendezvous, Theorem 1: mu/2, mu = -max Re eig M = {:.6})",
            p.distance_rate, p.mu
        );
        if let Some(f) = fit {
            let _ = writeln!(s, "ratio           {:.4} (fitted / predicted)", f.rate / p.distance_rate);
        }
    } else {
        match sup_d {
            Some(sup) => {
                let _ = writeln!(
                    s,
                    "sup d           {sup:.6e} on t in [{t0}, {t1}] (practical rendezvous: no decay predicted)"
                );
            }
            None => {
                let _ = writeln!(s, "sup d           {empty}");
            }
        }
        let _ = writeln!(
            s,
            "practical bound {:.6} (2/sqrt(c_p), the paper's empirical bound on d, Fig 3/4)",
            p.practical_bound
        );
    }
    let eig = |ev: &[(f64, f64)]| {
        ev.iter()
            .map(|(re, im)| if *im == 0.0 { format!("{re:.4}") } else { format!("{re:.4}{im:+.4}i") })
            .collect::<Vec<_>>()
            .join(", ")
    };
    let _ = writeln!(s, "eigenvalues M   {}", eig(&p.eigenvalues_m));
    let _ = writeln!(s, "eigenvalues M_inf {}", eig(&p.eigenvalues_m_inf));
    let _ = writeln!(
        s,
        "theorem 1       {} (c_q > sigma: {}; 2E(0) = {:.6} vs sigma (1 + c_q/sigma)^2 = {:.6})",
        if p.theorem1_holds { "condition holds" } else { "condition fails" },
        spec.c_q > spec.sigma,
        p.theorem1_lhs,
        p.theorem1_rhs
    );
    if spec.law == sim_core::ControlLaw::None {
        let _ = writeln!(s, "theorem 2       D = {:.6} (the rate constant of its bound)", p.theorem2_d);
    }
    let _ = writeln!(
        s,
        "energy          E(0) = {:.9}, E + dissipated: {:.9} (change {:.3e})",
        initial.energy,
        last.energy + last.dissipated,
        last.energy + last.dissipated - initial.energy - initial.dissipated
    );
    let _ = writeln!(s, "drift           |q|-1: {:.3e} agents, {:.3e} target", last.norm_drift, last.target_norm_drift);
    if !finite {
        let _ = writeln!(s, "warning         the state is no longer finite (the integration blew up): reduce dt");
    }
    s
}
