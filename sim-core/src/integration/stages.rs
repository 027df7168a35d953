//! [`super::Schedule::Stages`] for every model but the mean field on the sphere (which has its
//! own, leaner passes in [`super::fused`]): one pass over the agents per RK4 stage. Each pass
//! computes `k_s` for a chunk of agents, a [`super::blocks::Block`] at a time, and at once writes
//! the next stage `y + c_s h k_s` and the running sum `k1 + 2 k2 + 2 k3 + k4`, so the agents'
//! data stream through memory four times per step, not eight. [`Model::derivative`] is its first
//! pass without the updates.

use super::blocks::{chunk_sum, for_blocks, prepare, FinalChunkSums, PerAgent, Scratch};
use super::updates::{final_update, small_final, small_stage, stage_update};
use super::{combine_finals, ChunkHashes, Input, Rk4};
use crate::hash::chunk_hash;
use crate::model::{Cooperation, Model, Small};
use crate::parallel::{n_chunks, Exec};
use crate::split::{Both, Replicas};
use crate::state::State;
use crate::vectors::{SlicesMut, Vectors};
use crate::Vec3;
use std::ops::Range;

impl Rk4 {
    /// One step on [`super::Schedule::Stages`], with the last step's sum of the positions when
    /// it left one.
    pub(super) fn step_stages(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        let half = 0.5 * dt;
        // Stages 2 and 3 share their time: the target law (sin, cos) is evaluated three times.
        let u_half = input.at(t + half);
        let [a, b] = &mut self.inputs;
        let mut pass = Pass {
            model,
            acc_q: &mut self.acc_q,
            acc_p: &mut self.acc_p,
            scratch: &mut self.scratch,
            exec,
            replicas: self.replicas.as_ref(),
            sum: self.positions.take(),
        };
        let k1 = pass.stage(&input.at(t), y, y, a, half, true);
        small_stage(a, y, half, &k1);
        let k2 = pass.stage(&u_half, a, y, b, half, false);
        small_stage(b, y, half, &k2);
        let k3 = pass.stage(&u_half, b, y, a, dt, false);
        small_stage(a, y, dt, &k3);
        let h6 = dt / 6.0;
        let (k4, positions) = pass.last(&input.at(t + dt), a, y, h6, &mut self.hashes);
        self.positions = positions;
        small_final(y, [&k1, &k2, &k3, &k4], h6);
    }
}

impl Model {
    /// The right-hand side `f(y)` for the input `u = u_γ(t)`, on the calling thread (for tests
    /// and analysis: it allocates its result and working memory; the integrator never calls it).
    ///
    /// The result also holds the moving frame's `S' = W S` and the dissipation rate `2 c_p E_k`
    /// (MODEL.md §6); these are diagnostics and never feed back into the motion. The integrator
    /// fuses the same per-agent code with its stage updates (see [`crate::Schedule`]), so the bits
    /// are those of a step's first stage.
    ///
    /// # Panics
    ///
    /// If `y` has another number of agents than the model.
    pub fn derivative(&self, u: &Vec3, y: &State) -> State {
        assert_eq!(y.n(), self.n(), "the state has {} agents but the model has n = {}", y.n(), self.n());
        let mut dy = State::zeros_like(self.n());
        let mut scratch = Scratch::new(self.n(), self.chunk());
        self.derivative_into(u, y, &mut dy, &mut scratch, &Exec::serial());
        dy
    }

    /// Writes `dy = f(y)` into buffers of the model's shape ([`Scratch::new`] for `n` agents and
    /// the model's chunk). Allocates nothing. The result does not depend on `exec`'s threads.
    fn derivative_into(&self, u: &Vec3, y: &State, dy: &mut State, scratch: &mut Scratch, exec: &Exec) {
        assert_eq!(scratch.kinetic.len(), n_chunks(self.n(), self.chunk()), "scratch of another shape");
        let stage = prepare(self, u, y, scratch, None, exec);
        let Scratch { pre, kinetic, .. } = scratch;
        let pre: &PerAgent = pre;
        let chunk = self.chunk();
        exec.map_chunks(chunk, (&mut dy.q, &mut dy.p), kinetic, |c, (mut dq, mut dp)| {
            let base = c * chunk;
            for_blocks(self, &stage, y, base..base + dq.len(), pre, exec.checked_unit(), |start, block, len| {
                for j in 0..len {
                    dq.set(start + j, y.p.get(base + start + j));
                    dp.set(start + j, block.get(j));
                }
            })
        });
        let small = self.small_derivative(y, &stage, exec.tree_sum(kinetic, |k| *k));
        dy.target = small.target;
        dy.frame = small.frame;
        dy.dissipated = small.dissipated;
    }
}

/// What every pass of [`super::Schedule::Stages`] over the agents borrows: the model, the agents'
/// accumulators `k1 + 2 k2 + 2 k3` (q and p), the right-hand side's scratch and the workers.
struct Pass<'a> {
    model: &'a Model,
    acc_q: &'a mut Vectors,
    acc_p: &'a mut Vectors,
    scratch: &'a mut Scratch,
    exec: &'a Exec,
    /// On a part of a split run that holds the whole state: the part's chunks are the ones the
    /// passes integrate, shared with the other parts after each.
    replicas: Option<&'a Replicas>,
    /// The sum of the positions the last pass wrote (the next stage's input), for its mean; or
    /// of the step's start, carried over from the last step.
    sum: Option<Vec3>,
}

impl Pass<'_> {
    /// Stages 1–3: `k_s = f(input)`, `next = y + h k_s`, `acc (+)= weight · k_s`, and the sum of
    /// `next`'s positions for the next stage's mean, while they are in cache.
    fn stage(&mut self, u: &Vec3, input: &State, y: &State, next: &mut State, h: f64, first: bool) -> Small {
        let (model, exec, replicas) = (self.model, self.exec, self.replicas);
        let (acc_q, acc_p, scratch) = (&mut *self.acc_q, &mut *self.acc_p, &mut *self.scratch);
        let stage = prepare(model, u, input, scratch, self.sum.take(), exec);
        let Scratch { pre, stage_sums, .. } = scratch;
        let pre: &PerAgent = pre;
        let (chunk, vector_unit) = (model.chunk(), exec.checked_unit());
        let (chunks, agents) = own(model, replicas, next.q.len());
        let a = || agents.clone();
        let parts = ((cut(&mut next.q, a()), cut(&mut next.p, a())), (cut(acc_q, a()), cut(acc_p, a())));
        // A part that holds the whole state has every input; the mean is summed from it whole.
        let sum_next = model.spec().cooperation == Cooperation::MeanField && replicas.is_none();
        let stage_sums = &mut stage_sums[chunks.clone()];
        if !agents.is_empty() {
            exec.map_chunks(chunk, parts, stage_sums, |c, ((mut nq, mut np), (mut aq, mut ap))| {
                let base = (chunks.start + c) * chunk;
                let r = base..base + nq.len();
                let kinetic = for_blocks(model, &stage, input, r, pre, vector_unit, |start, block, len| {
                    let (i, j) = (base + start, start..start + len);
                    let (dq, yq, yp) =
                        (input.p.slices().range(i..i + len), y.q.slices().range(i..i + len), y.p.slices());
                    let yp = yp.range(i..i + len);
                    let (nq, np, aq, ap) =
                        (nq.range_mut(j.clone()), np.range_mut(j.clone()), aq.range_mut(j.clone()), ap.range_mut(j));
                    let dp = block.a();
                    for (n, a, y, d) in zip4(nq, aq, [yq.x, yq.y, yq.z], [dq.x, dq.y, dq.z]) {
                        stage_update(vector_unit, n, a, y, d, h, first);
                    }
                    for (n, a, y, d) in zip4(np, ap, [yp.x, yp.y, yp.z], dp) {
                        stage_update(vector_unit, n, a, y, d, h, first);
                    }
                });
                (kinetic, if sum_next { chunk_sum(nq.as_slices()) } else { Vec3::zeros() })
            });
        }
        let Both(kinetic, sum) = match replicas {
            Some(replicas) => {
                let sums = replicas.tree_sum(stage_sums, |(k, s)| Both(*k, *s));
                replicas.share(&mut next.q, &mut next.p);
                sums
            }
            None => exec.tree_sum(stage_sums, |(k, s)| Both(*k, *s)),
        };
        self.sum = sum_next.then_some(sum);
        model.small_derivative(input, &stage, kinetic)
    }

    /// Stage 4: `k_4 = f(input)` and `y ← y + (acc + k_4)·h6`, in place; with the sum of the
    /// new positions when the model's mean needs it (for the next step).
    fn last(
        &mut self,
        u: &Vec3,
        input: &State,
        y: &mut State,
        h6: f64,
        hashes: &mut ChunkHashes,
    ) -> (Small, Option<Vec3>) {
        let (model, exec, replicas) = (self.model, self.exec, self.replicas);
        let (acc_q, acc_p, scratch) = (&mut *self.acc_q, &mut *self.acc_p, &mut *self.scratch);
        let stage = prepare(model, u, input, scratch, self.sum.take(), exec);
        let Scratch { pre, finals, .. } = scratch;
        let pre: &PerAgent = pre;
        let (chunk, vector_unit, hash) = (model.chunk(), exec.checked_unit(), hashes.on);
        let (chunks, agents) = own(model, replicas, y.q.len());
        let sum_next = model.spec().cooperation == Cooperation::MeanField && replicas.is_none();
        let a = || agents.clone();
        let parts = ((cut(&mut y.q, a()), cut(&mut y.p, a())), (cut(acc_q, a()), cut(acc_p, a())));
        let own_finals = &mut finals[chunks.clone()];
        if !agents.is_empty() {
            exec.map_chunks(chunk, parts, own_finals, |c, ((mut yq, mut yp), (mut aq, mut ap))| {
                let base = (chunks.start + c) * chunk;
                let r = base..base + yq.len();
                let kinetic = for_blocks(model, &stage, input, r, pre, vector_unit, |start, block, len| {
                    let (i, j) = (base + start, start..start + len);
                    let dq = input.p.slices().range(i..i + len);
                    let (yq, yp, aq, ap) =
                        (yq.range_mut(j.clone()), yp.range_mut(j.clone()), aq.range_mut(j.clone()), ap.range_mut(j));
                    let dp = block.a();
                    for (y, a, d) in yq.into_iter().zip(aq).zip([dq.x, dq.y, dq.z]).map(|((y, a), d)| (y, a, d)) {
                        final_update(vector_unit, y, a, d, h6);
                    }
                    for (y, a, d) in yp.into_iter().zip(ap).zip(dp).map(|((y, a), d)| (y, a, d)) {
                        final_update(vector_unit, y, a, d, h6);
                    }
                });
                // The chunk is still in cache: summing and hashing it now costs a fraction of a pass.
                let (q, p) = (yq.as_slices(), yp.as_slices());
                let positions = if sum_next { chunk_sum(q) } else { Vec3::zeros() };
                FinalChunkSums { kinetic, positions, hash: if hash { chunk_hash(vector_unit, q, p) } else { 0 } }
            });
        }
        let (kinetic, positions) = match replicas {
            Some(replicas) => {
                // Only the O(N) paths hash in the step, and these chunks are not the hash's.
                debug_assert!(!hash);
                let Both(kinetic, positions) = replicas.tree_sum(own_finals, |f| Both(f.kinetic, f.positions));
                replicas.share(&mut y.q, &mut y.p);
                (kinetic, positions)
            }
            None => combine_finals(exec, finals, hashes),
        };
        (model.small_derivative(input, &stage, kinetic), sum_next.then_some(positions))
    }
}

/// The agents `r` of `v`, to cut into chunks.
fn cut(v: &mut Vectors, r: Range<usize>) -> SlicesMut<'_> {
    v.slices_mut().into_range(r)
}

/// The chunks a pass integrates and their agents, in a state of `held` agents: all of them, or
/// the part's of a part that holds the whole state.
fn own(model: &Model, replicas: Option<&Replicas>, held: usize) -> (Range<usize>, Range<usize>) {
    match replicas {
        Some(r) => (r.part().chunks.clone(), r.part().agents.clone()),
        None => (0..n_chunks(held, model.chunk()), 0..held),
    }
}

/// The three components of four arrays, component by component.
#[inline(always)]
fn zip4<A, B, C, D>(a: [A; 3], b: [B; 3], c: [C; 3], d: [D; 3]) -> impl Iterator<Item = (A, B, C, D)> {
    a.into_iter().zip(b).zip(c).zip(d).map(|(((a, b), c), d)| (a, b, c, d))
}
