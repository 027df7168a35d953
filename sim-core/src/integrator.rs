//! Classical RK4 with a fixed step on the whole state (target, agents, moving frame).
//!
//! The four stages are fused with their updates: one pass over the agents per stage computes
//! `k_s` for a chunk of agents and at once writes the next stage `y + c_s h k_s` and the running
//! sum `k1 + 2 k2 + 2 k3 + k4`, so the agents' data stream through memory four times per step,
//! not eight. The arithmetic is written out term by term in the classical order
//! (`y + h·k`, then `y + (((k1 + 2 k2) + 2 k3) + k4)·h/6`), so the bits are those of the textbook
//! scheme. All buffers are allocated once, when the [`crate::World`] is built; a step allocates nothing.

use crate::diagnostics::chunk_hash;
use crate::geometry::Vec3;
use crate::model::{Model, Scratch, Small};
use crate::parallel::Exec;
use crate::simd::multiversion;
use crate::state::State;
use crate::streaming::{Partials, Stages};
use crate::vectors::{SlicesMut, Vectors};

/// The RK4 stage buffers (working memory only; the state lives in [`State`]).
#[derive(Debug, Clone)]
pub(crate) struct Rk4 {
    /// Stage inputs, used alternately.
    stage: [State; 2],
    /// `k1 + 2 k2 + 2 k3 + ...` of the agents so far.
    acc_q: Vectors,
    acc_p: Vectors,
    scratch: Scratch,
    /// The streaming schedule's partials, when it is used (see [`Schedule`]).
    streaming: Option<Partials>,
    /// The hashes of the agents' chunks after the last step, when [`Rk4::set_hashing`] is on.
    hashes: ChunkHashes,
}

/// The state hash's chunk hashes, computed in the step's last pass while the agents are in cache.
#[derive(Debug, Clone, Default)]
struct ChunkHashes {
    /// Asked for, and possible: the pass chunks are the hash's chunks.
    on: bool,
    /// `hashes` hold the state after the last step.
    fresh: bool,
    hashes: Vec<u64>,
    /// Per chunk of the last pass: (kinetic sum, hash).
    finals: Vec<(f64, u64)>,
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
    /// read-only passes (7 evaluations per agent, a fifth of the memory traffic; the mean field
    /// on the sphere without flocking only).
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

/// Agents from which [`Schedule::Auto`] streams. Measured on 2 cores (BENCHMARKS.md): the stage
/// passes win up to N = 10⁵, where their buffers (192 B per agent) still stream from L3;
/// streaming wins by 1.5× at 10⁶, where they come from DRAM.
pub const STREAMING_FROM: usize = 262_144;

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
    /// Buffers for `model`'s agents on `schedule`; `None` if the model cannot stream.
    pub(crate) fn with_schedule(model: &Model, schedule: Schedule) -> Option<Self> {
        let n = model.n();
        let streaming = match schedule {
            Schedule::Auto => model.is_local_sphere() && n >= STREAMING_FROM,
            Schedule::Stages => false,
            Schedule::Streaming if model.is_local_sphere() => true,
            Schedule::Streaming => return None,
        };
        // The streaming schedule keeps only the non-agent variables of the stages.
        let buffers = if streaming { 0 } else { n };
        Some(Rk4 {
            stage: [State::zeros_like(buffers), State::zeros_like(buffers)],
            acc_q: Vectors::zeros(buffers),
            acc_p: Vectors::zeros(buffers),
            scratch: Scratch::new(buffers, model.chunk()),
            streaming: streaming.then(|| Partials::new(n, model.chunk())),
            hashes: ChunkHashes::default(),
        })
    }

    /// Computes the chunk hashes of the state hash in each step's last pass (see
    /// [`Rk4::chunk_hashes`]); only the O(N) paths hash in the step, the others never do.
    pub(crate) fn set_hashing(&mut self, model: &Model, on: bool) {
        let on = on && model.chunk() == crate::parallel::CHUNK;
        let k = crate::parallel::n_chunks(model.n(), crate::parallel::CHUNK);
        // The stage passes carry (kinetic, hash) per chunk out of the last pass; streaming
        // carries its own.
        let finals = if on && self.streaming.is_none() { k } else { 0 };
        self.hashes = ChunkHashes { on, fresh: false, hashes: vec![0; k], finals: vec![(0.0, 0); finals] };
    }

    /// The chunk hashes of the state the last step produced, if the step computed them.
    pub(crate) fn chunk_hashes(&self) -> Option<&[u64]> {
        self.hashes.fresh.then_some(&self.hashes.hashes[..])
    }

    /// The schedule in use ([`Schedule::Stages`] or [`Schedule::Streaming`]).
    pub(crate) fn schedule(&self) -> Schedule {
        if self.streaming.is_some() {
            Schedule::Streaming
        } else {
            Schedule::Stages
        }
    }

    /// Advances `y` from time `t` to `t + dt`; the bits do not depend on `exec`'s threads.
    pub(crate) fn step(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        if self.streaming.is_some() {
            return self.step_streaming(model, input, t, dt, y, exec);
        }
        let half = 0.5 * dt;
        // Stages 2 and 3 share their time: the target law (sin, cos) is evaluated three times.
        let u_half = input.at(t + half);
        let [a, b] = &mut self.stage;
        let mut pass = Pass { model, acc_q: &mut self.acc_q, acc_p: &mut self.acc_p, scratch: &mut self.scratch, exec };
        let k1 = pass.stage(&input.at(t), y, y, a, half, true);
        small_stage(a, y, half, &k1);
        let k2 = pass.stage(&u_half, a, y, b, half, false);
        small_stage(b, y, half, &k2);
        let k3 = pass.stage(&u_half, b, y, a, dt, false);
        small_stage(a, y, dt, &k3);
        let h6 = dt / 6.0;
        let hashes = &mut self.hashes;
        let k4 = pass.last(&input.at(t + dt), a, y, h6, hashes);
        hashes.fresh = hashes.on;
        small_final(y, [&k1, &k2, &k3, &k4], h6);
    }

    /// [`Schedule::Streaming`]: the stages' non-agent variables first (they do not depend on
    /// the agents), then the agents in [`crate::streaming::step`].
    fn step_streaming(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        let half = 0.5 * dt;
        let u_half = input.at(t + half);
        let [a, b] = &mut self.stage;
        let s1 = model.stage_frame(&input.at(t), y);
        let k1 = model.small_derivative(y, &s1, &[]);
        small_stage(a, y, half, &k1);
        let s2 = model.stage_frame(&u_half, a);
        let k2 = model.small_derivative(a, &s2, &[]);
        small_stage(b, y, half, &k2);
        let s3 = model.stage_frame(&u_half, b);
        let k3 = model.small_derivative(b, &s3, &[]);
        small_stage(a, y, dt, &k3);
        let s4 = model.stage_frame(&input.at(t + dt), a);
        let k4 = model.small_derivative(a, &s4, &[]);
        let mut stages = Stages { stage: [s1, s2, s3, s4], small: [k1, k2, k3, k4] };
        let partials = self.streaming.as_mut().expect("the streaming schedule has its partials");
        let hashes = self.hashes.on.then_some(&mut self.hashes.hashes[..]);
        crate::streaming::step(model, &mut stages, dt, y, partials, exec, hashes);
        self.hashes.fresh = self.hashes.on;
        let [k1, k2, k3, k4] = &stages.small;
        small_final(y, [k1, k2, k3, k4], dt / 6.0);
    }
}

/// `y ← y + (k1 + 2 k2 + 2 k3 + k4)·h6` for the non-agent variables.
fn small_final(y: &mut State, k: [&Small; 4], h6: f64) {
    let f = |y: &mut Vec3, k: [&Vec3; 4]| *y += (k[0] + k[1] * 2.0 + k[2] * 2.0 + k[3]) * h6;
    let [k1, k2, k3, k4] = k;
    f(&mut y.target.q, [&k1.target.q, &k2.target.q, &k3.target.q, &k4.target.q]);
    f(&mut y.target.p, [&k1.target.p, &k2.target.p, &k3.target.p, &k4.target.p]);
    for c in 0..3 {
        f(&mut y.frame[c], [&k1.frame[c], &k2.frame[c], &k3.frame[c], &k4.frame[c]]);
    }
    y.dissipated += (k1.dissipated + 2.0 * k2.dissipated + 2.0 * k3.dissipated + k4.dissipated) * h6;
}

/// The next stage of the non-agent variables: `y + h k`.
fn small_stage(out: &mut State, y: &State, h: f64, k: &Small) {
    out.target.q = y.target.q + k.target.q * h;
    out.target.p = y.target.p + k.target.p * h;
    for c in 0..3 {
        out.frame[c] = y.frame[c] + k.frame[c] * h;
    }
    out.dissipated = y.dissipated + h * k.dissipated;
}

/// What every pass of [`Schedule::Stages`] over the agents borrows: the model, the agents'
/// accumulators `k1 + 2 k2 + 2 k3` (q and p), the right-hand side's scratch and the workers.
struct Pass<'a> {
    model: &'a Model,
    acc_q: &'a mut Vectors,
    acc_p: &'a mut Vectors,
    scratch: &'a mut Scratch,
    exec: &'a Exec,
}

impl Pass<'_> {
    /// Stages 1–3: `k_s = f(input)`, `next = y + h k_s`, `acc (+)= weight · k_s`.
    fn stage(&mut self, u: &Vec3, input: &State, y: &State, next: &mut State, h: f64, first: bool) -> Small {
        let (model, exec) = (self.model, self.exec);
        let (acc_q, acc_p, scratch) = (&mut *self.acc_q, &mut *self.acc_p, &mut *self.scratch);
        let stage = model.prepare(u, input, scratch, exec);
        let Scratch { directions, kinetic, .. } = scratch;
        let directions: &[Vec3] = directions;
        let (chunk, vector_unit) = (model.chunk(), exec.checked_unit());
        let parts = ((&mut next.q, &mut next.p), (acc_q, acc_p));
        exec.map_chunks(chunk, parts, kinetic, |c, ((mut nq, mut np), (mut aq, mut ap))| {
            let base = c * chunk;
            model.for_blocks(&stage, input, base..base + nq.len(), directions, vector_unit, |start, block, len| {
                let (i, j) = (base + start, start..start + len);
                let (dq, yq, yp) = (input.p.slices().range(i..i + len), y.q.slices().range(i..i + len), y.p.slices());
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
            })
        });
        model.small_derivative(input, &stage, kinetic)
    }

    /// Stage 4: `k_4 = f(input)` and `y ← y + (acc + k_4)·h6`, in place.
    fn last(&mut self, u: &Vec3, input: &State, y: &mut State, h6: f64, hashes: &mut ChunkHashes) -> Small {
        let (model, exec) = (self.model, self.exec);
        let (acc_q, acc_p, scratch) = (&mut *self.acc_q, &mut *self.acc_p, &mut *self.scratch);
        let stage = model.prepare(u, input, scratch, exec);
        let Scratch { directions, kinetic, .. } = scratch;
        let directions: &[Vec3] = directions;
        let (chunk, vector_unit, hash) = (model.chunk(), exec.checked_unit(), hashes.on);
        let parts = ((&mut y.q, &mut y.p), (acc_q, acc_p));
        let finals = if hash { &mut hashes.finals[..] } else { &mut [][..] };
        let run = |c: usize, ((mut yq, mut yp), (mut aq, mut ap)): ChunkParts<'_>| {
            let base = c * chunk;
            let kinetic =
                model.for_blocks(&stage, input, base..base + yq.len(), directions, vector_unit, |start, block, len| {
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
            // The chunk is still in cache: hashing it now costs a fraction of a later pass.
            let h = if hash { chunk_hash(vector_unit, yq.as_slices(), yp.as_slices()) } else { 0 };
            (kinetic, h)
        };
        if hash {
            exec.map_chunks(
                chunk,
                parts,
                finals,
                |c, parts: ((SlicesMut<'_>, SlicesMut<'_>), (SlicesMut<'_>, SlicesMut<'_>))| run(c, parts),
            );
            for ((k, h), (e, x)) in kinetic.iter_mut().zip(hashes.hashes.iter_mut()).zip(hashes.finals.iter()) {
                *k = *e;
                *h = *x;
            }
        } else {
            exec.map_chunks(chunk, parts, kinetic, |c, parts| run(c, parts).0);
        }
        model.small_derivative(input, &stage, kinetic)
    }
}

/// A chunk of the last pass: the state's q and p, the accumulators' q and p.
type ChunkParts<'a> = ((SlicesMut<'a>, SlicesMut<'a>), (SlicesMut<'a>, SlicesMut<'a>));

/// The three components of four arrays, component by component.
#[inline(always)]
fn zip4<A, B, C, D>(a: [A; 3], b: [B; 3], c: [C; 3], d: [D; 3]) -> impl Iterator<Item = (A, B, C, D)> {
    a.into_iter().zip(b).zip(c).zip(d).map(|(((a, b), c), d)| (a, b, c, d))
}

/// One component of a stage 1–3 update: `next = y + d·h`, and `acc = d` (stage 1) or
/// `acc += d·2`.
#[inline(always)]
fn stage_update_body(next: &mut [f64], acc: &mut [f64], y: &[f64], d: &[f64], h: f64, first: bool) {
    let n = next.len();
    let (acc, y, d) = (&mut acc[..n], &y[..n], &d[..n]);
    for j in 0..n {
        next[j] = y[j] + d[j] * h;
    }
    if first {
        acc.copy_from_slice(d);
    } else {
        for j in 0..n {
            acc[j] += d[j] * 2.0;
        }
    }
}

/// One component of the final update: `y += (acc + d)·h6`.
#[inline(always)]
fn final_update_body(y: &mut [f64], acc: &[f64], d: &[f64], h6: f64) {
    let n = y.len();
    let (acc, d) = (&acc[..n], &d[..n]);
    for j in 0..n {
        y[j] += (acc[j] + d[j]) * h6;
    }
}

multiversion!(pub(crate) fn stage_update<>(next: &mut [f64], acc: &mut [f64], y: &[f64], d: &[f64], h: f64, first: bool)
    => stage_update_body);
multiversion!(pub(crate) fn final_update<>(y: &mut [f64], acc: &[f64], d: &[f64], h6: f64) => final_update_body);
