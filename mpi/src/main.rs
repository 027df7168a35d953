//! `sim-mpi`: one spheretrack run split across MPI ranks, with the bits of one process.
//!
//! `mpirun -np R sim-mpi run <the flags of sim-server run>`: each rank integrates a contiguous
//! range of whole chunks of agents (`sim_core::Part`; it holds only those for the mean field,
//! the whole state where each agent sums over all the others, receiving the others' agents
//! after each stage); the sums over all agents that each RK4 stage needs combine through
//! sim-core's fixed tree over chunk indices, every rank gathering every rank's subtree roots
//! ([`MpiPeers`]) and finishing the same tree. Rank 0 writes
//! the metrics, states and summary, which are those of `sim-server run` on one process, bit for
//! bit, for any R and any threads per rank.
//!
//! A failure on any rank (a bad flag, an unwritable file) is printed with the rank's number and
//! aborts the whole job (`MPI_Abort`), so that no rank waits for one that has gone; a sweep's
//! ranks agree on a failure first, and one of them prints it. Rank 0 writes to the standard
//! output only after the last collective call, so a reader that closes it (`| head`) strands no
//! rank.

mod golden;
mod peers;

use clap::{Parser, Subcommand};
use mpi::traits::Communicator;
use peers::MpiPeers;
use sim_core::Peers;
use std::process::ExitCode;
use std::sync::Arc;

/// The examples at the end of `--help`.
const EXAMPLES: &str = r#"Examples:
  mpirun -np 4 sim-mpi run --scenario large-random --set random.n=1000000 --until 1
  mpirun -np 2 sim-mpi run --scenario paper-complete --metrics m.csv --threads 2
  mpirun --hostfile hosts -np 64 sim-mpi run --scenario large-random --set random.n=100000000"#;

/// sim-mpi: run a scenario split across MPI ranks, with the same bits as one process
#[derive(Debug, Parser)]
#[command(version, after_help = EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// sim-mpi run: `sim-server run` split across the job's ranks; rank 0 writes the outputs
    #[command(
        after_help = "Examples:\n  mpirun -np 4 sim-mpi run --scenario large-random --set random.n=100000 --metrics m.csv\n  mpirun -np 2 sim-mpi run --scenario flat-complete --states s.csv --every 0.5"
    )]
    Run(sim_server::headless::RunArgs),
    /// sim-mpi sweep: `sim-server sweep` spread across the job's ranks (run i on rank i mod R); rank 0 writes the table
    #[command(
        after_help = "The table is the same as `sim-server sweep`'s, row for row, but for its seconds column. Each rank runs\n\
          --jobs runs at once (default: the CPUs it may use divided by --threads; how many it may use is the\n\
          binding's: Open MPI binds a rank to a core for up to 2 ranks, to a socket or NUMA node beyond, MPICH\n\
          to nothing; give --jobs 1 with one rank per core).\n\n\
          Examples:\n  mpirun -np 4 sim-mpi sweep --scenario large-random --grid c_p=1,2,4 --grid random.seed=0..100 --out sweep.csv\n  \
          mpirun --hostfile hosts -np 64 sim-mpi sweep --scenario large-random --grid c_p=0.5,1,2,4 --grid random.seed=0..1000"
    )]
    Sweep(sim_server::sweep::SweepArgs),
    /// sim-mpi golden: check the golden manifest's state hashes on runs split across the job's ranks
    #[command(after_help = "Exits 1 when a hash differs (every rank computes every hash, so all agree).\n\n\
          Examples:\n  mpirun -np 3 sim-mpi golden\n  mpirun -np 8 --oversubscribe sim-mpi golden --threads 2")]
    Golden(golden::GoldenArgs),
}

fn main() -> ExitCode {
    // Flags first, on every rank alike: `--help` and a bad flag end before MPI starts.
    let cli = Cli::parse();
    // Funneled: only this thread calls MPI (sim-core's worker threads never do).
    let Some((universe, _)) = mpi::initialize_with_threading(mpi::Threading::Funneled) else {
        eprintln!("sim-mpi: error: MPI was initialised already");
        return ExitCode::from(2);
    };
    let world = universe.world();
    // The ranks on this host share its memory: each is refused beyond its share, as `sim-server
    // run` is beyond the host's (the ranks of a host read MemAvailable at about the same time).
    let ranks_here = world.split_shared(world.rank()).size().max(1) as u64;
    let share = sim_server::memory::available() / ranks_here;
    let peers = Arc::new(MpiPeers::new(world));
    let (rank, ranks) = (peers.rank(), peers.ranks());
    let result = match &cli.command {
        Command::Run(args) => sim_server::headless::run_part(args, peers.clone(), share),
        Command::Sweep(args) => sim_server::sweep::run_part(args, peers.clone(), share),
        Command::Golden(args) => match golden::run(args, peers.clone()) {
            // Every rank has every hash: all end alike, with no abort.
            Ok(checked) if checked.differ > 0 => return ExitCode::from(1),
            other => other.map(|_| ()),
        },
    };
    // After a run, every rank takes part in the traffic report, rank 0 too when a reader closed
    // its standard output during the summary (every collective call of the run was made by
    // then). A sweep's table may be the standard output: its calls are few and not the point.
    let result = match (&cli.command, result) {
        (Command::Run(_), Ok(())) => report_traffic(&peers, true),
        (Command::Run(_), Err(err)) if sim_protocol::stdout::closed_by_reader(err.as_ref()) => {
            report_traffic(&peers, false).and(Err(err))
        }
        (_, result) => result,
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // `sim-mpi run | head -1` on rank 0: the reader has what it wanted.
        Err(err) if sim_protocol::stdout::closed_by_reader(err.as_ref()) => ExitCode::SUCCESS,
        // Another rank reports why the sweep stopped.
        Err(err) if err.downcast_ref::<sim_server::sweep::Stopped>().is_some() => ExitCode::from(2),
        Err(err) => {
            eprintln!("sim-mpi: rank {rank} of {ranks}: error: {err:#}");
            match cli.command {
                // A sweep's ranks agree on every failure before they stop: none waits for this one.
                Command::Sweep(_) => ExitCode::from(2),
                // The other ranks may be waiting in a collective call for this one: end them all.
                Command::Run(_) | Command::Golden(_) => peers.abort(2),
            }
        }
    }
}

/// Prints, on rank 0 when `print`, what the run's collective calls took on every rank: the
/// count, and the time inside them (transfer, and the wait for the slowest rank), as the fewest
/// and most of any rank; itself a collective call.
fn report_traffic(peers: &MpiPeers, print: bool) -> anyhow::Result<()> {
    let mine = peers.traffic();
    let ranks = peers.ranks();
    let mut all = vec![0; 3 * ranks];
    peers.all_gather(&[mine.calls, mine.words, mine.seconds.to_bits()], &vec![3; ranks], &mut all);
    if peers.rank() != 0 || !print {
        return Ok(());
    }
    let seconds: Vec<f64> = all.chunks_exact(3).map(|t| f64::from_bits(t[2])).collect();
    let by = |a: &(usize, &f64), b: &(usize, &f64)| a.1.total_cmp(b.1);
    let (fewest, least) = seconds.iter().enumerate().min_by(by).map_or((0, 0.0), |(r, s)| (r, *s));
    let (most_at, most) = seconds.iter().enumerate().max_by(by).map_or((0, 0.0), |(r, s)| (r, *s));
    let per_call = |s: f64| 1e6 * s / mine.calls.max(1) as f64;
    // The rank that waits least is the slowest to compute: the others wait for it.
    sim_protocol::outln!(
        "communication   {} collective calls per rank ({} words received by rank 0); inside them from {least:.3} s (rank \
         {fewest}, {:.1} µs a call) to {most:.3} s (rank {most_at}, {:.1} µs a call)",
        mine.calls,
        mine.words,
        per_call(least),
        per_call(most),
    )?;
    Ok(())
}
