//! RK4 for the mean field on the sphere in four streaming passes over the agents, for N beyond
//! the caches.
//!
//! When every agent's acceleration depends only on itself and on the stage's shared quantities
//! ([`Model::is_local_sphere`]), the agents couple only through the four stage means `q̄_s`, and
//! each can be recomputed from `y` alone: `q̄_1` and `q̄_2` need `y` (pass 0), `q̄_3` one
//! evaluation of the right-hand side per agent (pass 1), `q̄_4` two (pass 2); the last pass runs
//! all four stages of a block of agents in L1 and writes `y`. That is 7 evaluations instead of
//! 4, but the agents' data cross memory 5 times (4 reads and 1 write of `y`) instead of about 15
//! (stage velocities and accumulators, see [`super::fused`]).
//!
//! Every value is computed by the same expression, and every sum in the same order, as in the
//! stage passes of [`super::stages`], so the bits are the same (`sim-core/tests/threads.rs`).

use super::blocks::{Block, Lanes, VectorLanes, BLOCK};
use super::updates::{final_update, small_final, small_stage, stage_update};
use super::{Input, Rk4};
use crate::hash::chunk_hash;
use crate::model::{Model, Small, Stage};
use crate::parallel::{n_chunks, Exec};
use crate::simd::CheckedUnit;
use crate::state::State;
use crate::vectors::Slices;
use crate::Vec3;

impl Rk4 {
    /// [`Schedule::Streaming`]: the stages' non-agent variables first (they do not depend on
    /// the agents), then the agents in [`step`].
    pub(super) fn step_streaming(
        &mut self,
        model: &Model,
        input: Input<'_>,
        t: f64,
        dt: f64,
        y: &mut State,
        exec: &Exec,
    ) {
        let half = 0.5 * dt;
        let u_half = input.at(t + half);
        let [a, b] = &mut self.inputs;
        let s1 = model.stage_frame(&input.at(t), y);
        let k1 = model.small_derivative(y, &s1, 0.0);
        small_stage(a, y, half, &k1);
        let s2 = model.stage_frame(&u_half, a);
        let k2 = model.small_derivative(a, &s2, 0.0);
        small_stage(b, y, half, &k2);
        let s3 = model.stage_frame(&u_half, b);
        let k3 = model.small_derivative(b, &s3, 0.0);
        small_stage(a, y, dt, &k3);
        let s4 = model.stage_frame(&input.at(t + dt), a);
        let k4 = model.small_derivative(a, &s4, 0.0);
        let mut stages = FourStages { stage: [s1, s2, s3, s4], small: [k1, k2, k3, k4] };
        let partials = self.streaming.as_mut().expect("the streaming schedule has its partials");
        let hashes = self.hashes.on.then_some(&mut self.hashes.hashes[..]);
        step(model, &mut stages, dt, y, partials, exec, hashes);
        let [k1, k2, k3, k4] = &stages.small;
        small_final(y, [k1, k2, k3, k4], dt / 6.0);
    }
}

/// The per-chunk partials of the streaming step.
#[derive(Debug, Clone, Default)]
pub(crate) struct Partials {
    /// Pass 0: the sums of the positions of stages 1 and 2.
    sums: Vec<[Vec3; 2]>,
    /// Passes 1 and 2: the sums of the positions of stage 3, then 4.
    sum: Vec<Vec3>,
    /// Pass 3: the kinetic sums of the four stages and the chunk's hash.
    finals: Vec<([f64; 4], u64)>,
}

impl Partials {
    pub(crate) fn new(n: usize, chunk: usize) -> Self {
        let k = n_chunks(n, chunk);
        Partials { sums: vec![[Vec3::zeros(); 2]; k], sum: vec![Vec3::zeros(); k], finals: vec![([0.0; 4], 0); k] }
    }
}

/// One block's RK4 stage state, by component: positions, velocities, and `k1 + 2 k2 + …`.
struct Local {
    q: [[f64; BLOCK]; 3],
    p: [[f64; BLOCK]; 3],
    acc_q: [[f64; BLOCK]; 3],
    acc_p: [[f64; BLOCK]; 3],
}

/// The stages' shared quantities and derivatives of the non-agent variables (target, frame),
/// which do not depend on the agents; each stage's mean is set once its pass has summed it.
pub(crate) struct FourStages {
    pub(crate) stage: [Stage; 4],
    pub(crate) small: [Small; 4],
}

/// Advances `y` by one RK4 step of `dt`, `stages` holding the four stages' shared quantities
/// without their means; writes the state hash's chunk hashes into `hashes` if given.
pub(crate) fn step(
    model: &Model,
    stages: &mut FourStages,
    dt: f64,
    y: &mut State,
    partials: &mut Partials,
    exec: &Exec,
    hashes: Option<&mut [u64]>,
) {
    let hash = hashes.is_some();
    let (half, h6) = (0.5 * dt, dt / 6.0);
    let (chunk, vector_unit) = (model.chunk(), exec.checked_unit());
    let n = y.n();
    let (yq, yp) = (y.q.slices(), y.p.slices());

    // Pass 0: q̄_1 = mean(q), q̄_2 = mean(q + p h/2).
    exec.map_ranges(chunk, n, &mut partials.sums, |range| {
        let q = yq.range(range.clone());
        let p = yp.range(range).range(0..q.len());
        let n = q.len();
        let (qx, qy, qz, px, py, pz) = (&q.x[..n], &q.y[..n], &q.z[..n], &p.x[..n], &p.y[..n], &p.z[..n]);
        let (mut s1, mut s2) = (VectorLanes::default(), VectorLanes::default());
        s1.add_each([[qx], [qy], [qz]], |[q]| q);
        s2.add_each([[qx, px], [qy, py], [qz, pz]], |[q, p]| q + p * half);
        [s1.total(), s2.total()]
    });
    for s in 0..2 {
        let sum = exec.tree_sum(&partials.sums, |x| x[s]);
        stages.stage[s].set_mean_of_sum(model, sum);
    }

    // Pass 1: q̄_3 = mean(q + p_2 h/2), p_2 = p + a_1 h/2.
    let s1 = &stages.stage[0];
    exec.map_ranges(chunk, n, &mut partials.sum, |range| {
        let mut block = Block::new();
        let mut sum = VectorLanes::default();
        for start in range.clone().step_by(BLOCK) {
            let block_range = start..(start + BLOCK).min(range.end);
            let (q, p) = (yq.range(block_range.clone()), yp.range(block_range));
            model.local_block(s1, q, p, vector_unit, block.fill(q.len()));
            // q + p_2 h/2 with p_2 = p + a_1 h/2.
            sum_of_next(&mut sum, q, p, block.a(), half, half);
        }
        sum.total()
    });
    stages.stage[2].set_mean_of_sum(model, exec.tree_sum(&partials.sum, |x| *x));

    // Pass 2: q̄_4 = mean(q + p_3 h), p_3 = p + a_2 h/2.
    let [s1, s2, ..] = &stages.stage;
    exec.map_ranges(chunk, n, &mut partials.sum, |range| {
        let (mut block, mut local) = (Block::new(), Local::new());
        let mut sum = VectorLanes::default();
        for start in range.clone().step_by(BLOCK) {
            let block_range = start..(start + BLOCK).min(range.end);
            let (q, p) = (yq.range(block_range.clone()), yp.range(block_range));
            let len = q.len();
            model.local_block(s1, q, p, vector_unit, block.fill(len));
            local.first_stage(vector_unit, q, p, &block, half);
            model.local_block(s2, local.q(len), local.p(len), vector_unit, block.fill(len));
            // q + p_3 h with p_3 = p + a_2 h/2.
            sum_of_next(&mut sum, q, p, block.a(), half, dt);
        }
        sum.total()
    });
    stages.stage[3].set_mean_of_sum(model, exec.tree_sum(&partials.sum, |x| *x));

    // Pass 3: the four stages of each block, then y ← y + (k1 + 2 k2 + 2 k3 + k4) h/6.
    let stage = &stages.stage;
    exec.map_chunks(chunk, (&mut y.q, &mut y.p), &mut partials.finals, |_, (mut q, mut p)| {
        let (mut block, mut local) = (Block::new(), Local::new());
        let mut kinetic: [Lanes; 4] = Default::default();
        for start in (0..q.len()).step_by(BLOCK) {
            let j = start..(start + BLOCK).min(q.len());
            let len = j.len();
            let (bq, bp) = (q.range(j.clone()), p.range(j.clone()));
            model.local_block(&stage[0], bq, bp, vector_unit, block.fill(len));
            kinetic[0].add(&block);
            local.first_stage(vector_unit, bq, bp, &block, half);
            model.local_block(&stage[1], local.q(len), local.p(len), vector_unit, block.fill(len));
            kinetic[1].add(&block);
            local.next_stage(vector_unit, bq, bp, &block, half);
            model.local_block(&stage[2], local.q(len), local.p(len), vector_unit, block.fill(len));
            kinetic[2].add(&block);
            local.next_stage(vector_unit, bq, bp, &block, dt);
            model.local_block(&stage[3], local.q(len), local.p(len), vector_unit, block.fill(len));
            kinetic[3].add(&block);
            local.finish(vector_unit, q.range_mut(j.clone()), p.range_mut(j), &block, h6);
        }
        // The chunk is still in cache: hashing it now costs a fraction of a later pass.
        let h = if hash { chunk_hash(vector_unit, q.as_slices(), p.as_slices()) } else { 0 };
        (kinetic.map(|k| k.total()), h)
    });
    for s in 0..4 {
        let total = exec.tree_sum(&partials.finals, |(k, _)| k[s]);
        stages.small[s].dissipated = model.dissipation_rate(total);
    }
    if let Some(hashes) = hashes {
        for (h, (_, x)) in hashes.iter_mut().zip(&partials.finals) {
            *h = *x;
        }
    }
}

/// Adds the block's `q + (p + a·h_p)·h_q` to `sum` (the block's agents are the next of its
/// chunk, [`BLOCK`] a multiple of the lanes).
#[inline(always)]
fn sum_of_next(sum: &mut VectorLanes, q: Slices<'_>, p: Slices<'_>, a: [&[f64]; 3], h_p: f64, h_q: f64) {
    let n = q.len();
    let (p, [ax, ay, az]) = (p.range(0..n), a);
    let (qx, qy, qz, px, py, pz) = (&q.x[..n], &q.y[..n], &q.z[..n], &p.x[..n], &p.y[..n], &p.z[..n]);
    let (ax, ay, az) = (&ax[..n], &ay[..n], &az[..n]);
    sum.add_each([[qx, px, ax], [qy, py, ay], [qz, pz, az]], |[q, p, a]| q + (p + a * h_p) * h_q);
}

impl Local {
    fn new() -> Self {
        let z = [[0.0; BLOCK]; 3];
        Local { q: z, p: z, acc_q: z, acc_p: z }
    }

    fn q(&self, len: usize) -> Slices<'_> {
        Slices { x: &self.q[0][..len], y: &self.q[1][..len], z: &self.q[2][..len] }
    }

    fn p(&self, len: usize) -> Slices<'_> {
        Slices { x: &self.p[0][..len], y: &self.p[1][..len], z: &self.p[2][..len] }
    }

    /// Stage 2 from `y` = (q, p) and `a_1`: `q_2 = q + p h`, `p_2 = p + a_1 h`, `acc = k1`.
    fn first_stage(&mut self, vector_unit: CheckedUnit, q: Slices<'_>, p: Slices<'_>, a: &Block, h: f64) {
        self.advance(vector_unit, q, p, a, h, true);
    }

    /// The next stage from the current one (in place) and its acceleration: `q' = q + p_s h`,
    /// `p' = p + a_s h`, `acc += 2 k_s`.
    fn next_stage(&mut self, vector_unit: CheckedUnit, q: Slices<'_>, p: Slices<'_>, a: &Block, h: f64) {
        self.advance(vector_unit, q, p, a, h, false);
    }

    fn advance(&mut self, vector_unit: CheckedUnit, q: Slices<'_>, p: Slices<'_>, a: &Block, h: f64, first: bool) {
        let len = q.len();
        let Local { q: lq, p: lp, acc_q, acc_p } = self;
        // The velocity of the current stage is the derivative of the position: p of `y` for
        // stage 1, the local one afterwards. The positions are updated first, while `lp` still
        // holds the current stage.
        for c in 0..3 {
            let (y, d): (&[f64], &[f64]) =
                if first { (q.components()[c], p.components()[c]) } else { (q.components()[c], &lp[c][..len]) };
            stage_update(vector_unit, &mut lq[c][..len], &mut acc_q[c][..len], y, d, h, first);
        }
        for (c, a) in a.a().into_iter().enumerate() {
            stage_update(vector_unit, &mut lp[c][..len], &mut acc_p[c][..len], p.components()[c], a, h, first);
        }
    }

    /// `y ← y + (acc + k4) h/6` for the block's `y` components.
    fn finish(&self, vector_unit: CheckedUnit, q: [&mut [f64]; 3], p: [&mut [f64]; 3], a: &Block, h6: f64) {
        let len = q[0].len();
        for (c, y) in q.into_iter().enumerate() {
            final_update(vector_unit, y, &self.acc_q[c][..len], &self.p[c][..len], h6);
        }
        for (c, (y, a)) in p.into_iter().zip(a.a()).enumerate() {
            final_update(vector_unit, y, &self.acc_p[c][..len], a, h6);
        }
    }
}
