//! Blocks, lanes and every summation order of a step: the one place that decides in which order
//! floating-point sums are taken, which is the determinism contract (the bits depend neither on
//! the threads nor on the vector unit nor on the schedule). State bits v3.
//!
//! - Agents are split into fixed chunks ([`Model::chunk`], [`crate::parallel`]); each chunk is
//!   evaluated [`BLOCK`] agents at a time into a [`Block`], small enough to stay in L1.
//! - Every sum over a chunk's agents runs in [`LANES`] lanes: agent `j` of the chunk adds to lane
//!   `j mod 8`, and the lanes are combined pairwise ([`Lanes`] for the kinetic term,
//!   [`VectorLanes`] per component for positions and velocities). A fixed order that
//!   vectorises, where one running sum would be a chain of dependent additions.
//! - The chunks' partials are combined by a fixed pairwise tree over chunk indices
//!   ([`tree_sum`]), which a run split into ranges of whole chunks can compute part by part
//!   ([`subtrees`], [`tree_of_ranges`]) with the same bits (`crate::split`).

use crate::model::{BlockOut, Model, PairSums, Stage};
use crate::parallel::{n_chunks, Exec};
use crate::simd::{multiversion, CheckedUnit};
use crate::state::State;
use crate::vectors::{Slices, Vectors};
use crate::Vec3;
use std::ops::{Add, Range};

/// Agents per [`Block`] (a multiple of [`LANES`]): long enough for the vector loop, short enough
/// that zeroing a block (once per chunk) costs little when N is small.
pub(crate) const BLOCK: usize = 64;

/// Independent partial sums of every sum over a chunk's agents.
pub(crate) const LANES: usize = 8;

/// The lanes combined: `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`.
fn pairwise([a, b, c, d, e, f, g, h]: [f64; LANES]) -> f64 {
    ((a + b) + (c + d)) + ((e + f) + (g + h))
}

/// A sum over a chunk's agents in [`LANES`] lanes (the kinetic term): agent `j` of the chunk
/// adds to lane `j mod 8`, and the lanes are combined pairwise.
#[derive(Default)]
pub(crate) struct Lanes([f64; LANES]);

impl Lanes {
    /// Adds the kinetic terms of a block (every block but a chunk's last is full).
    #[inline(always)]
    pub(crate) fn add(&mut self, block: &Block) {
        self.add_terms(&block.e[..block.len]);
    }

    /// Adds the next agents' terms (a multiple of [`LANES`] of them, but for the chunk's last).
    #[inline(always)]
    pub(crate) fn add_terms(&mut self, e: &[f64]) {
        let mut e = e.chunks_exact(LANES);
        for c in &mut e {
            for (lane, x) in self.0.iter_mut().zip(c) {
                *lane += x;
            }
        }
        for (lane, x) in self.0.iter_mut().zip(e.remainder()) {
            *lane += x;
        }
    }

    /// The lanes combined pairwise.
    pub(crate) fn total(&self) -> f64 {
        pairwise(self.0)
    }
}

/// A sum of vectors over a chunk's agents, per component in [`LANES`] lanes as [`Lanes`]: agent
/// `j` of the chunk adds to lane `j mod 8` of each component.
#[derive(Default)]
pub(crate) struct VectorLanes([[f64; LANES]; 3]);

impl VectorLanes {
    /// Adds the next agents' vectors (a multiple of [`LANES`] of them, but for the chunk's last):
    /// component `c` of agent `j`'s is `f` of element `j` of each of `inputs[c]` (slices of one
    /// length). Groups of [`LANES`] agents go lane by lane, one component at a time, which the
    /// compiler turns into vector operations.
    #[inline(always)]
    pub(crate) fn add_each<const K: usize>(&mut self, inputs: [[&[f64]; K]; 3], f: impl Fn([f64; K]) -> f64 + Copy) {
        for (lanes, inputs) in self.0.iter_mut().zip(inputs) {
            add_lanes(lanes, inputs, f);
        }
    }

    /// The sum as a vector: each component's lanes combined pairwise.
    pub(crate) fn total(&self) -> Vec3 {
        Vec3::new(pairwise(self.0[0]), pairwise(self.0[1]), pairwise(self.0[2]))
    }
}

/// `lanes[j mod 8] += f(inputs[..][j])` for every `j`, in index order per lane.
#[inline(always)]
fn add_lanes<const K: usize>(lanes: &mut [f64; LANES], inputs: [&[f64]; K], f: impl Fn([f64; K]) -> f64) {
    let n = inputs.first().map_or(0, |s| s.len());
    assert!(inputs.iter().all(|s| s.len() == n), "inputs of one length");
    let full = n - n % LANES;
    for at in (0..full).step_by(LANES) {
        let group: [&[f64; LANES]; K] = inputs.map(|s| s[at..at + LANES].try_into().expect("a whole group"));
        for (l, lane) in lanes.iter_mut().enumerate() {
            *lane += f(group.map(|g| g[l]));
        }
    }
    for (j, lane) in (full..n).zip(lanes.iter_mut()) {
        *lane += f(inputs.map(|s| s[j]));
    }
}

/// Where the tree of [`tree_sum`] splits `len ≥ 2` parts: the largest power of two below `len`.
fn split(len: usize) -> usize {
    1 << (usize::BITS - 1 - (len - 1).leading_zeros())
}

/// The partials of `parts` (one per chunk, in chunk order; at least one) combined by the fixed
/// pairwise tree over chunk indices: the sum of `len ≥ 2` parts is the sum of the first
/// [`split`]`(len)` parts plus the sum of the rest. Every node of the tree so covers the chunks
/// `[i·2^l, (i+1)·2^l)` clipped to the chunk count, which depends on the model and N only.
pub(crate) fn tree_sum<P, T: Add<Output = T>>(parts: &[P], get: impl Fn(&P) -> T + Copy) -> T {
    tree_over(0..parts.len(), |c| get(&parts[c]))
}

/// [`tree_sum`] of `leaf(c)` over the chunks `chunks` (the whole run's, or a node of its tree),
/// each leaf computed when the tree reaches it (nothing is stored).
pub(crate) fn tree_over<T: Add<Output = T>>(chunks: Range<usize>, leaf: impl Fn(usize) -> T + Copy) -> T {
    match chunks.len() {
        0 => unreachable!("a sum over no chunks"),
        1 => leaf(chunks.start),
        len => {
            let mid = chunks.start + split(len);
            tree_over(chunks.start..mid, leaf) + tree_over(mid..chunks.end, leaf)
        }
    }
}

/// The nodes of [`tree_sum`]'s tree over `k` chunks that lie whole inside `owned` and are not
/// inside a larger such node, left to right, as chunk ranges: what a process that holds only the
/// chunks `owned` computes (the [`tree_sum`] of each range's partials) and hands on.
pub(crate) fn subtrees(owned: Range<usize>, k: usize) -> Vec<Range<usize>> {
    fn visit(node: Range<usize>, owned: &Range<usize>, out: &mut Vec<Range<usize>>) {
        if node.end <= owned.start || owned.end <= node.start {
            return;
        }
        if owned.start <= node.start && node.end <= owned.end {
            out.push(node);
            return;
        }
        let mid = node.start + split(node.len());
        visit(node.start..mid, owned, out);
        visit(mid..node.end, owned, out);
    }
    let mut out = Vec::new();
    if k > 0 && !owned.is_empty() {
        visit(0..k, &owned, &mut out);
    }
    out
}

/// The root of [`tree_sum`]'s tree over `k` chunks from the [`subtrees`] of parts that cover
/// every chunk once (in any order): root `i` covers the chunks `ranges[i]` and has the value
/// `value(i)`. The same bits as [`tree_sum`] over all the partials; `None` if the ranges miss a
/// chunk.
pub(crate) fn tree_of_ranges<T: Add<Output = T>>(
    k: usize,
    ranges: &[Range<usize>],
    value: impl Fn(usize) -> T + Copy,
) -> Option<T> {
    fn node<T: Add<Output = T>>(
        r: Range<usize>,
        ranges: &[Range<usize>],
        value: impl Fn(usize) -> T + Copy,
    ) -> Option<T> {
        if let Some(i) = ranges.iter().position(|s| *s == r) {
            return Some(value(i));
        }
        if r.len() < 2 {
            return None;
        }
        let mid = r.start + split(r.len());
        Some(node(r.start..mid, ranges, value)? + node(mid..r.end, ranges, value)?)
    }
    node(0..k, ranges, value)
}

/// The sum of one chunk's vectors in [`VectorLanes`].
pub(crate) fn chunk_sum(v: Slices<'_>) -> Vec3 {
    let n = v.len();
    let mut sum = VectorLanes::default();
    sum.add_each([[&v.x[..n]], [&v.y[..n]], [&v.z[..n]]], |[x]| x);
    sum.total()
}

/// The sum of the vectors: [`chunk_sum`] per chunk, combined by [`tree_sum`].
fn chunked_sum(exec: &Exec, chunk: usize, v: &Vectors, sums: &mut [Vec3]) -> Vec3 {
    let v = v.slices();
    exec.map_ranges(chunk, v.len(), sums, |range| chunk_sum(v.range(range)));
    exec.tree_sum(sums, |s| *s)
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

    #[inline(always)]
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

/// The accelerations and kinetic terms of the agents `range` (at most [`BLOCK`]) of any model but the
/// local sphere's into `block`, agent by agent: compiled for each vector unit, so that the
/// pairwise kernels' distances and weights run on its vectors (the sums over the other agents
/// stay in index order: the same bits on every unit). `vector_unit` is the unit this copy is
/// compiled for, which the loops written per unit (`model::tile`) take.
#[inline(always)]
fn general_block_body(
    vector_unit: CheckedUnit,
    model: &Model,
    stage: &Stage,
    y: &State,
    range: Range<usize>,
    pre: &PerAgent,
    block: &mut Block,
) {
    block.len = range.len();
    if let Some(kernel) = model.pairwise_sphere_kernel() {
        let (directions, pairs) = (&pre.directions[..], &pre.pairs);
        model.pairwise_sphere_agents(vector_unit, kernel, range, y, stage, directions, pairs, |j, a, e| {
            block.set(j, a, e)
        });
        return;
    }
    for (j, i) in range.enumerate() {
        let (a, e) = model.agent(i, y, stage, &pre.directions);
        block.set(j, a, e);
    }
}

multiversion!(fn general_block<>(vector_unit: CheckedUnit, model: &Model, stage: &Stage, y: &State, range: Range<usize>,
    pre: &PerAgent, block: &mut Block) => general_block_body);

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
    pub(crate) pre: PerAgent,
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
            pre: PerAgent { directions: vec![Vec3::zeros(); n], pairs: PairSums::default() },
            sums: vec![Vec3::zeros(); k],
            kinetic: vec![0.0; k],
            stage_sums: vec![(0.0, Vec3::zeros()); k],
            finals: vec![FinalChunkSums::default(); k],
        }
    }
}

/// What a stage computes for every agent before its passes: the directions `q/|q|` for
/// flocking on the sphere, and the pairwise sums when they are taken at once
/// ([`Model::pairs_at_once`]).
#[derive(Debug, Clone, Default)]
pub(crate) struct PerAgent {
    pub(crate) directions: Vec<Vec3>,
    pub(crate) pairs: PairSums,
}

/// What every agent of one stage needs: the target's motion, w_γ, w_γ', the means and, in
/// `scratch`, for flocking on the sphere the directions `q/|q|` and for the Cucker–Smale kernel
/// on the sphere its sums of every agent at once ([`Model::pairs_at_once`]; else they are
/// marked stale). The sum of the positions is
/// `positions` when the pass that wrote `y` took it ([`chunk_sum`] per chunk, combined by
/// [`tree_sum`], as here), else it is summed here.
pub(crate) fn prepare(
    model: &Model,
    u: &Vec3,
    y: &State,
    scratch: &mut Scratch,
    positions: Option<Vec3>,
    exec: &Exec,
) -> Stage {
    let mut stage = model.stage_frame(u, y);
    let Scratch { pre, sums, .. } = scratch;
    if model.spec().cooperation == crate::Cooperation::MeanField {
        let sum = positions.unwrap_or_else(|| chunked_sum(exec, model.chunk(), &y.q, sums));
        stage.set_mean_of_sum(model, sum);
    }
    if model.needs_mean_velocity() {
        stage.set_mean_velocity_of_sum(model, chunked_sum(exec, model.chunk(), &y.p, sums));
    }
    if model.needs_directions() {
        // O(N) against the O(N²) flocking sum it serves: serial is fine.
        model.directions(&y.q, &mut pre.directions);
    }
    match model.pairs_at_once(exec) {
        Some(beta) => pre.pairs.compute(model, beta, &y.q, exec),
        None => pre.pairs.forget(),
    }
    stage
}

/// Computes the accelerations of the agents `range` of `y`, [`BLOCK`] at a time, hands each
/// block to `visit(offset in range, block, length)`, and returns the kinetic sum over the range
/// in [`Lanes`].
#[inline(always)]
pub(crate) fn for_blocks(
    model: &Model,
    stage: &Stage,
    y: &State,
    range: Range<usize>,
    pre: &PerAgent,
    vector_unit: CheckedUnit,
    mut visit: impl FnMut(usize, &Block, usize),
) -> f64 {
    let mut block = Block::new();
    let mut kinetic = Lanes::default();
    for start in range.clone().step_by(BLOCK) {
        let end = (start + BLOCK).min(range.end);
        let len = end - start;
        // Each agent depends only on itself and the stage: one branch-free, vectorised loop.
        if model.is_local_sphere() {
            let (q, p) = (y.q.slices().range(start..end), y.p.slices().range(start..end));
            model.local_block(stage, q, p, vector_unit, block.fill(len));
        } else {
            general_block(vector_unit, vector_unit, model, stage, y, start..end, pre, &mut block);
        }
        visit(start - range.start, &block, len);
        kinetic.add(&block);
    }
    kinetic.total()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A sum that shows its grouping: any other tree would give another text.
    #[derive(Clone, Debug, PartialEq)]
    struct Expr(String);

    impl Add for Expr {
        type Output = Expr;
        fn add(self, other: Expr) -> Expr {
            Expr(format!("({}+{})", self.0, other.0))
        }
    }

    fn leaves(k: usize) -> Vec<Expr> {
        (0..k).map(|c| Expr(c.to_string())).collect()
    }

    #[test]
    fn the_tree_pairs_aligned_powers_of_two() {
        let sum = |k| tree_sum(&leaves(k), |e| e.clone()).0;
        assert_eq!(sum(1), "0");
        assert_eq!(sum(2), "(0+1)");
        assert_eq!(sum(3), "((0+1)+2)");
        assert_eq!(sum(4), "((0+1)+(2+3))");
        assert_eq!(sum(6), "(((0+1)+(2+3))+(4+5))");
        assert_eq!(sum(7), "(((0+1)+(2+3))+((4+5)+6))");
    }

    #[test]
    fn lanes_take_agent_j_in_lane_j_mod_8_and_pair_them() {
        // Magnitudes far apart, so that any other order rounds differently.
        let x: Vec<f64> = (0..21).map(|j| if j % 3 == 0 { 1e16 } else { 1.0 + j as f64 }).collect();
        let mut lanes = [0.0; LANES];
        for (j, v) in x.iter().enumerate() {
            lanes[j % LANES] += v;
        }
        let expected = pairwise(lanes);
        let mut v = Vectors::zeros(x.len());
        for (j, x) in x.iter().enumerate() {
            v.set(j, Vec3::new(*x, -x, 0.5 * x));
        }
        let sum = chunk_sum(v.slices());
        assert_eq!(sum.x.to_bits(), expected.to_bits());
        assert_eq!(sum.y.to_bits(), (-expected).to_bits());
        let mut e = Lanes::default();
        e.add_terms(&x[..16]);
        e.add_terms(&x[16..]);
        assert_eq!(e.total().to_bits(), expected.to_bits());
        let serial: f64 = x.iter().sum();
        assert_ne!(serial.to_bits(), expected.to_bits(), "the data must tell the orders apart");
    }

    /// The same tree, as another language would write it without recursion: neighbours paired
    /// level by level, an odd last one carried up (PROTOCOL.md and the Numba peer use this form).
    #[test]
    fn the_tree_is_neighbours_paired_level_by_level() {
        for k in 1..200 {
            let mut level = leaves(k);
            while level.len() > 1 {
                let mut pairs = level.chunks(2);
                level =
                    pairs.by_ref().map(|p| if let [a, b] = p { a.clone() + b.clone() } else { p[0].clone() }).collect();
            }
            assert_eq!(level[0], tree_sum(&leaves(k), |e| e.clone()), "k = {k}");
        }
    }

    proptest! {
        /// A run split into ranges of whole chunks, any count of them: each part's subtrees,
        /// gathered in any order, give the whole tree's root, grouped alike.
        #[test]
        fn parts_of_whole_chunks_rebuild_the_same_tree(k in 1usize..300, cuts in proptest::collection::vec(0usize..300, 0..10), reverse: bool) {
            let all = leaves(k);
            let whole = tree_sum(&all, |e| e.clone());
            let mut bounds: Vec<usize> = cuts.into_iter().map(|c| c % (k + 1)).chain([0, k]).collect();
            bounds.sort_unstable();
            let mut roots = Vec::new();
            for w in bounds.windows(2) {
                let subtrees = subtrees(w[0]..w[1], k);
                prop_assert_eq!(subtrees.iter().map(|r| r.len()).sum::<usize>(), w[1] - w[0]);
                for r in subtrees {
                    let v = tree_sum(&all[r.clone()], |e| e.clone());
                    roots.push((r, v));
                }
            }
            if reverse {
                roots.reverse();
            }
            let ranges: Vec<Range<usize>> = roots.iter().map(|(r, _)| r.clone()).collect();
            prop_assert_eq!(tree_of_ranges(k, &ranges, |i| roots[i].1.clone()), Some(whole));
        }
    }
}
