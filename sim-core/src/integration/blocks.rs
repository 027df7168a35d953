//! Blocks, lanes and every summation order of a step: the one place that decides in which order
//! floating-point sums are taken, which is the determinism contract (the bits depend neither on
//! the threads nor on the vector unit nor on the schedule).
//!
//! - Agents are split into fixed chunks ([`Model::chunk`], [`crate::parallel`]); each chunk is
//!   evaluated [`BLOCK`] agents at a time into a [`Block`], small enough to stay in L1.
//! - The kinetic sum of a chunk runs in [`KineticLanes`]: agent `j` of the chunk adds to lane
//!   `j mod 8`, the lanes combined pairwise; the chunks' sums are combined in chunk order
//!   ([`combine_kinetic`]).
//! - A sum of positions or velocities runs in index order within a chunk, per component
//!   ([`OrderedSum`]), and the chunk sums are combined in chunk order ([`combine_chunk_sums`]).

use crate::geometry::Vec3;
use crate::model::{BlockOut, Model, Stage};
use crate::parallel::{n_chunks, Exec};
use crate::simd::CheckedUnit;
use crate::state::State;
use crate::vectors::{Slices, Vectors};
use std::ops::Range;

/// Agents per [`Block`] (a multiple of [`KINETIC_LANES`]): long enough for the vector loop,
/// short enough that zeroing a block (once per chunk) costs little when N is small.
pub(crate) const BLOCK: usize = 64;

/// Independent partial sums of the kinetic term (see [`KineticLanes`]).
const KINETIC_LANES: usize = 8;

/// The kinetic sum of a chunk's blocks in [`KINETIC_LANES`] lanes: agent `j` of the chunk adds to
/// lane `j mod 8`, and the lanes are combined pairwise. A fixed order that vectorises, where one
/// running sum would be a chain of dependent additions.
#[derive(Default)]
pub(crate) struct KineticLanes([f64; KINETIC_LANES]);

impl KineticLanes {
    /// Adds the kinetic terms of a block (every block but a chunk's last is full).
    #[inline(always)]
    pub(crate) fn add(&mut self, block: &Block) {
        self.add_terms(&block.e[..block.len]);
    }

    /// Adds the kinetic terms of the next agents (a multiple of [`KINETIC_LANES`] of them, but
    /// for the chunk's last).
    #[inline(always)]
    pub(crate) fn add_terms(&mut self, e: &[f64]) {
        let mut e = e.chunks_exact(KINETIC_LANES);
        for c in &mut e {
            for (lane, x) in self.0.iter_mut().zip(c) {
                *lane += x;
            }
        }
        for (lane, x) in self.0.iter_mut().zip(e.remainder()) {
            *lane += x;
        }
    }

    /// The lanes combined: `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`.
    pub(crate) fn total(&self) -> f64 {
        let [a, b, c, d, e, f, g, h] = self.0;
        ((a + b) + (c + d)) + ((e + f) + (g + h))
    }
}

/// The chunks' kinetic sums combined in chunk order.
pub(crate) fn combine_kinetic<'a>(chunks: impl IntoIterator<Item = &'a f64>) -> f64 {
    let mut total = 0.0;
    for k in chunks {
        total += k;
    }
    total
}

/// A sum of vectors within a chunk: index order, per component. The three components' chains
/// are independent, so adding a whole vector at a time runs them side by side.
#[derive(Default)]
pub(crate) struct OrderedSum([f64; 3]);

impl OrderedSum {
    /// Adds the next vector, `(x, y, z)`.
    #[inline(always)]
    pub(crate) fn add(&mut self, x: f64, y: f64, z: f64) {
        self.0[0] += x;
        self.0[1] += y;
        self.0[2] += z;
    }

    /// The sum as a vector.
    pub(crate) fn total(&self) -> Vec3 {
        Vec3::from(self.0)
    }
}

/// Chunk sums combined in chunk order.
pub(crate) fn combine_chunk_sums<'a>(sums: impl IntoIterator<Item = &'a Vec3>) -> Vec3 {
    let mut total = Vec3::zeros();
    for s in sums {
        total += s;
    }
    total
}

/// The sum of one chunk's vectors in [`OrderedSum`]'s order.
pub(crate) fn chunk_sum(v: Slices<'_>) -> Vec3 {
    let mut sum = OrderedSum::default();
    for j in 0..v.len() {
        sum.add(v.x[j], v.y[j], v.z[j]);
    }
    sum.total()
}

/// The sum of the vectors: [`chunk_sum`] per chunk, combined in chunk order.
fn chunked_sum(exec: &Exec, chunk: usize, v: &Vectors, sums: &mut [Vec3]) -> Vec3 {
    let v = v.slices();
    exec.map_ranges(chunk, v.len(), sums, |range| chunk_sum(v.range(range)));
    combine_chunk_sums(&*sums)
}

/// The accelerations and kinetic terms of up to [`BLOCK`] consecutive agents: the stage's
/// derivative, short-lived and small enough to stay in L1.
pub(crate) struct Block {
    a: [[f64; BLOCK]; 3],
    e: [f64; BLOCK],
    /// The number of agents in it.
    len: usize,
}

impl Block {
    pub(crate) fn new() -> Self {
        Block { a: [[0.0; BLOCK]; 3], e: [0.0; BLOCK], len: 0 }
    }

    /// The accelerations' components.
    pub(crate) fn a(&self) -> [&[f64]; 3] {
        let [x, y, z] = &self.a;
        [&x[..self.len], &y[..self.len], &z[..self.len]]
    }

    /// The block's memory for `len` agents, for the model to fill.
    #[inline(always)]
    pub(crate) fn fill(&mut self, len: usize) -> BlockOut<'_> {
        self.len = len;
        let [x, y, z] = &mut self.a;
        BlockOut { a: [&mut x[..len], &mut y[..len], &mut z[..len]], e: &mut self.e[..len] }
    }

    fn set(&mut self, j: usize, a: Vec3, e: f64) {
        for c in 0..3 {
            self.a[c][j] = a[c];
        }
        self.e[j] = e;
    }

    pub(crate) fn get(&self, j: usize) -> Vec3 {
        Vec3::new(self.a[0][j], self.a[1][j], self.a[2][j])
    }
}

/// What the last pass of a step learns of one chunk of the state it writes, while the chunk is
/// in cache.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FinalChunkSums {
    /// The kinetic sum of stage 4.
    pub(crate) kinetic: f64,
    /// The sum of the new positions ([`chunk_sum`]), when the next step needs it.
    pub(crate) positions: Vec3,
    /// The state hash's chunk hash, when hashing is on.
    pub(crate) hash: u64,
}

/// Per-stage working memory of the right-hand side: the directions `q/|q|` for the flocking term
/// and the per-chunk partials of every reduction.
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    pub(crate) directions: Vec<Vec3>,
    sums: Vec<Vec3>,
    pub(crate) kinetic: Vec<f64>,
    /// Per chunk of a stage pass: the kinetic sum and the sum of the positions it wrote.
    pub(crate) stage_sums: Vec<(f64, Vec3)>,
    /// Per chunk of a step's last pass.
    pub(crate) finals: Vec<FinalChunkSums>,
}

impl Scratch {
    /// Scratch for `n` agents in chunks of `chunk` (see [`Model::chunk`]).
    pub(crate) fn new(n: usize, chunk: usize) -> Self {
        let k = n_chunks(n, chunk);
        Scratch {
            directions: vec![Vec3::zeros(); n],
            sums: vec![Vec3::zeros(); k],
            kinetic: vec![0.0; k],
            stage_sums: vec![(0.0, Vec3::zeros()); k],
            finals: vec![FinalChunkSums::default(); k],
        }
    }
}

/// What every agent of one stage needs: the target's motion, w_γ, w_γ', the means and, for
/// flocking on the sphere, the directions `q/|q|` (in `scratch`). The sum of the positions is
/// `positions` when the pass that wrote `y` took it ([`chunk_sum`] per chunk, combined in chunk
/// order, as here), else it is summed here.
pub(crate) fn prepare(
    model: &Model,
    u: &Vec3,
    y: &State,
    scratch: &mut Scratch,
    positions: Option<Vec3>,
    exec: &Exec,
) -> Stage {
    debug_assert_eq!(y.n(), model.n());
    let mut stage = model.stage_frame(u, y);
    let Scratch { directions, sums, .. } = scratch;
    if model.spec().cooperation == crate::Cooperation::MeanField {
        let sum = positions.unwrap_or_else(|| chunked_sum(exec, model.chunk(), &y.q, sums));
        stage.set_mean_of_sum(model, sum);
    }
    if model.needs_mean_velocity() {
        stage.set_mean_velocity_of_sum(model, chunked_sum(exec, model.chunk(), &y.p, sums));
    }
    if model.needs_directions() {
        // O(N) against the O(N²) flocking sum it serves: serial is fine.
        model.directions(&y.q, directions);
    }
    stage
}

/// Computes the accelerations of the agents `range` of `y`, [`BLOCK`] at a time, hands each
/// block to `visit(offset in range, block, length)`, and returns the kinetic sum over the range
/// in [`KineticLanes`].
#[inline(always)]
pub(crate) fn for_blocks(
    model: &Model,
    stage: &Stage,
    y: &State,
    range: Range<usize>,
    directions: &[Vec3],
    vector_unit: CheckedUnit,
    mut visit: impl FnMut(usize, &Block, usize),
) -> f64 {
    let mut block = Block::new();
    let mut kinetic = KineticLanes::default();
    for start in range.clone().step_by(BLOCK) {
        let end = (start + BLOCK).min(range.end);
        let len = end - start;
        // Each agent depends only on itself and the stage: one branch-free, vectorised loop.
        if model.is_local_sphere() {
            let (q, p) = (y.q.slices().range(start..end), y.p.slices().range(start..end));
            model.local_block(stage, q, p, vector_unit, block.fill(len));
        } else {
            block.len = len;
            for (j, i) in (start..end).enumerate() {
                let (a, e) = model.agent(i, y, stage, directions);
                block.set(j, a, e);
            }
        }
        visit(start - range.start, &block, len);
        kinetic.add(&block);
    }
    kinetic.total()
}
