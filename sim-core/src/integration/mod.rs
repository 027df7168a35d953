//! Classical RK4 with a fixed step on the whole state (target, agents, moving frame), in one of
//! two schedules that give the same bits ([`Schedule`]): one pass over the agents per stage
//! ([`stages`], and [`fused`] for the mean field on the sphere) and [`streaming`] (the four
//! stages of each block of agents at once, for the mean field on the sphere at large N). Both
//! take their blocks, lanes and summation orders from [`blocks`] and their update formulas from
//! [`updates`]; the model ([`crate::model`]) gives the right-hand side of one agent and knows
//! nothing of either.
//!
//! The arithmetic is written out term by term in the classical order (`y + h·k`, then
//! `y + (((k1 + 2 k2) + 2 k3) + k4)·h/6`), so the bits are those of the textbook scheme. All
//! buffers are allocated once, when the [`crate::World`] is built; a step allocates nothing.

pub(crate) mod blocks;
mod fused;
mod stages;
pub(crate) mod streaming;
mod updates;

use crate::model::Model;
use crate::parallel::Exec;
use crate::split::{Both, Replicas};
use crate::state::State;
use crate::vectors::Vectors;
use crate::Vec3;
use blocks::{FinalChunkSums, Scratch};
use streaming::Partials;

/// The RK4 stage buffers (working memory only; the state lives in [`State`]).
#[derive(Debug)]
pub(crate) struct Rk4 {
    /// The inputs of stages 2–4 (`y + c_s h k_s`), used alternately: whole on the general stage
    /// passes, their non-agent variables only on the others.
    inputs: [State; 2],
    /// `k1 + 2 k2 + 2 k3 + ...` of the agents' positions so far (the general stage passes).
    acc_q: Vectors,
    /// ... and of their velocities (both stage passes).
    acc_p: Vectors,
    /// The velocities of stages 2–4 (the local-sphere stage passes of [`fused`]).
    velocities: [Vectors; 3],
    scratch: Scratch,
    /// The streaming schedule's partials, when it is used (see [`Schedule`]).
    streaming: Option<Partials>,
    /// The hashes of the agents' chunks after the last step, when [`Rk4::set_hashing`] is on.
    hashes: ChunkHashes,
    /// The sum of the positions the last step wrote, when its last pass took it: the next
    /// step's first mean, without a pass of its own.
    positions: Option<Vec3>,
    /// The state is the one the last step wrote, so that `hashes` and `positions` describe it
    /// (until [`Rk4::forget`] or [`Rk4::set_hashing`]).
    fresh: bool,
    /// On a part of a split run that holds the whole state: the chunks it integrates and the
    /// exchange of every part's agents after each stage pass.
    replicas: Option<Replicas>,
}

/// The state hash's chunk hashes, computed in the step's last pass while the agents are in cache.
#[derive(Debug, Clone, Default)]
struct ChunkHashes {
    /// Asked for, and possible: the pass chunks are the hash's chunks.
    on: bool,
    hashes: Vec<u64>,
}

/// The sums of a step's last pass combined by [`blocks::tree_sum`] (on every part of a split run): the kinetic sum and the new
/// positions' sum; the chunk hashes kept in `hashes` when they are on.
fn combine_finals(exec: &Exec, finals: &[FinalChunkSums], hashes: &mut ChunkHashes) -> (f64, Vec3) {
    if hashes.on {
        for (h, f) in hashes.hashes.iter_mut().zip(finals) {
            *h = f.hash;
        }
    }
    let Both(kinetic, positions) = exec.tree_sum(finals, |f| Both(f.kinetic, f.positions));
    (kinetic, positions)
}

/// How the agents' RK4 stages are organised. Both give the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Schedule {
    /// Streaming where the model allows it and N is beyond the caches, stages otherwise.
    #[default]
    Auto,
    /// One pass over the agents per stage, through stage buffers (4 evaluations per agent).
    Stages,
    /// The four stages of each block of agents at once, the stage means recomputed in three
    /// read-only passes (7 evaluations per agent, a third of the stage passes' memory traffic;
    /// the mean field on the sphere without flocking only).
    Streaming,
}

/// A schedule name that does not exist.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown schedule `{0}` (use auto, stages or streaming)")]
pub struct UnknownSchedule(pub String);

impl std::str::FromStr for Schedule {
    type Err = UnknownSchedule;
    fn from_str(s: &str) -> Result<Self, UnknownSchedule> {
        match s {
            "auto" => Ok(Schedule::Auto),
            "stages" => Ok(Schedule::Stages),
            "streaming" => Ok(Schedule::Streaming),
            _ => Err(UnknownSchedule(s.to_string())),
        }
    }
}

impl std::fmt::Display for Schedule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Schedule::Auto => "auto",
            Schedule::Stages => "stages",
            Schedule::Streaming => "streaming",
        })
    }
}

/// Agents from which [`Schedule::Auto`] streams. Measured on 2 cores with a 480 MiB L3
/// (BENCHMARKS.md): the mean field's stage passes win up to N = 2·10⁶, where their
/// 144 B per agent still come from L3 (1.3× at 10⁶); streaming wins from 4·10⁶ (1.35× at
/// 8·10⁶), where they come from DRAM. On a smaller L3 the crossover is lower: `--schedule`.
pub const STREAMING_FROM: usize = 3_000_000;

/// How `u_γ` is supplied to a step.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Input<'a> {
    /// Evaluate the model's built-in target law at each stage time.
    Law(&'a crate::model::TargetLaw),
    /// Hold this input over the whole step (zero-order hold).
    Held(Vec3),
}

impl Input<'_> {
    #[inline]
    fn at(&self, t: f64) -> Vec3 {
        match self {
            Input::Law(law) => law.input(t, &Vec3::zeros()),
            Input::Held(u) => *u,
        }
    }
}

impl Rk4 {
    /// Buffers for `held` of `model`'s agents (all of them, or a part's) on `schedule`; `None`
    /// if the model cannot stream.
    pub(crate) fn with_schedule(model: &Model, schedule: Schedule, held: usize) -> Option<Self> {
        let n = held;
        let streaming = match schedule {
            Schedule::Auto => model.is_local_sphere() && model.n() >= STREAMING_FROM,
            Schedule::Stages => false,
            Schedule::Streaming if model.is_local_sphere() => true,
            Schedule::Streaming => return None,
        };
        // Streaming keeps only the non-agent variables of the stages; the local-sphere stage
        // passes keep the agents' velocities; the general ones whole stages.
        let (general, local) = match (streaming, model.is_local_sphere()) {
            (true, _) => (0, 0),
            (false, true) => (0, n),
            (false, false) => (n, 0),
        };
        let mut scratch = Scratch::new(general + local, model.chunk());
        if model.pairwise_sphere_kernel().is_some() {
            scratch.pre.pairs.reserve(n);
        }
        Some(Rk4 {
            inputs: [State::zeros_like(general), State::zeros_like(general)],
            acc_q: Vectors::zeros(general),
            acc_p: Vectors::zeros(general + local),
            velocities: [Vectors::zeros(local), Vectors::zeros(local), Vectors::zeros(local)],
            scratch,
            streaming: streaming.then(|| Partials::new(n, model.chunk())),
            hashes: ChunkHashes::default(),
            positions: None,
            fresh: false,
            replicas: None,
        })
    }

    /// Integrates only the chunks of `replicas`' part, and shares them with the other parts
    /// after each stage pass (a model whose agents each sum over all the others: on the general
    /// stage passes).
    pub(crate) fn replicate(&mut self, replicas: Replicas) {
        debug_assert!(self.streaming.is_none() && self.acc_q.len() == replicas.part().held.len());
        self.replicas = Some(replicas);
    }

    /// The part this integrator steps, when it holds the whole state of a split run.
    pub(crate) fn replicas(&self) -> Option<&Replicas> {
        self.replicas.as_ref()
    }

    /// Computes the chunk hashes of the state hash in each step's last pass (see
    /// [`Rk4::chunk_hashes`]); only the O(N) paths hash in the step, the others never do.
    pub(crate) fn set_hashing(&mut self, model: &Model, held: usize, on: bool) {
        let on = on && model.chunk() == crate::parallel::CHUNK;
        let k = crate::parallel::n_chunks(held, crate::parallel::CHUNK);
        self.hashes = ChunkHashes { on, hashes: vec![0; k] };
        self.fresh = false;
    }

    /// The chunk hashes of the state the last step produced, if the step computed them and
    /// nothing has changed the state since.
    pub(crate) fn chunk_hashes(&self) -> Option<&[u64]> {
        (self.fresh && self.hashes.on).then_some(&self.hashes.hashes[..])
    }

    /// Forgets what the last step learnt of the state it wrote: the caller has changed the state
    /// since (a projection, a restore).
    pub(crate) fn forget(&mut self) {
        self.fresh = false;
    }

    /// The schedule in use ([`Schedule::Stages`] or [`Schedule::Streaming`]).
    pub(crate) fn schedule(&self) -> Schedule {
        if self.streaming.is_some() {
            Schedule::Streaming
        } else {
            Schedule::Stages
        }
    }

    /// Advances `y` from time `t` to `t + dt`; the bits do not depend on `exec`'s threads, nor
    /// on whether the last step's sums were carried over ([`Rk4::forget`]): a carried sum is
    /// the one the step would take, from the same positions in the same order.
    pub(crate) fn step(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        // What is left of the last step describes `y` only if `fresh`; the stage passes take it.
        if !self.fresh {
            self.positions = None;
        }
        #[cfg(debug_assertions)]
        self.check_carried(model, y);
        self.fresh = false;
        if self.streaming.is_some() {
            self.step_streaming(model, input, t, dt, y, exec)
        } else if model.is_local_sphere() {
            self.step_local(model, input, t, dt, y, exec)
        } else {
            self.step_stages(model, input, t, dt, y, exec)
        }
        self.fresh = true;
    }

    /// The carried position sum is the one this step would take from `y` (a caller that
    /// changed the state since the last step without [`Rk4::forget`] breaks it, and the physics
    /// with it): in debug builds, each chunk's partial of it, kept by the last pass, is
    /// recomputed from `y` bit for bit. Local to this process (no collective call, so a split
    /// run makes the same calls in debug and release builds).
    #[cfg(debug_assertions)]
    fn check_carried(&self, model: &Model, y: &State) {
        if self.positions.is_none() {
            return;
        }
        let (n, chunk) = (y.q.len(), model.chunk());
        for (c, kept) in self.scratch.finals.iter().enumerate().take(crate::parallel::n_chunks(n, chunk)) {
            let sum = blocks::chunk_sum(y.q.slices().range(crate::parallel::chunk_range(c, n, chunk)));
            assert!(
                kept.positions.map(f64::to_bits) == sum.map(f64::to_bits),
                "the position sum carried from the last step is not the state's (chunk {c}: {:?}, the state's {sum:?}): \
                 the state changed without Rk4::forget",
                kept.positions
            );
        }
    }
}
