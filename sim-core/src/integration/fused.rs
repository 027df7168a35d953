//! [`super::Schedule::Stages`] for the mean field on the sphere ([`Model::is_local_sphere`]): one
//! pass over the agents per RK4 stage, with the RK4 update inside the agents' loop, and through
//! a third less memory than the general passes of [`super::stages`].
//!
//! The positions' derivative is the velocity, so nothing about the positions needs storing:
//! stage `s`'s positions are `y_q + c_s h p_{s-1}` and `k1 + 2 k2 + 2 k3` of the positions is
//! `((y_p + 2 p_2) + 2 p_3)`, both recomputed, by the same expressions, from the stage
//! velocities `p_2, p_3, p_4` that are kept. Per step the agents' data cross memory 87 times
//! (array reads, reads for ownership and write-backs) where the general passes need 126. The
//! expressions are those of [`super::updates`] and the sums run in the same orders
//! ([`Lanes`], [`super::blocks::chunk_sum`], [`super::blocks::tree_sum`]), so the bits are those of the general passes.
//!
//! Every array is a parameter of its own, on purpose: a loop that writes many arrays is beyond
//! LLVM's run-time alias checks ("too many memory checks needed", and the loop stays scalar);
//! slices passed one by one into the vector unit's copy of the function are `noalias`, so it
//! needs none. Grouped in structs or arrays they are not (measured in the disassembly).

// One parameter per array, on purpose (above).
#![allow(clippy::too_many_arguments)]

use super::blocks::{chunk_sum, prepare, FinalChunkSums, Lanes, VectorLanes};
use super::updates::{small_final, small_stage};
use super::{combine_finals, Input, Rk4};
use crate::hash::chunk_hash;
use crate::model::{LocalAgent, LocalLoop, Model, Stage};
use crate::parallel::{Exec, CHUNK};
use crate::simd::{multiversion, CheckedUnit};
use crate::split::Both;
use crate::state::State;
use crate::vectors::{Slices, SlicesMut, Vectors};
use crate::Vec3;

impl Rk4 {
    /// One step on [`super::Schedule::Stages`] for a local-sphere model, with the last step's sum
    /// of the positions when it left one.
    pub(super) fn step_local(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        let (half, h6) = (0.5 * dt, dt / 6.0);
        // Stages 2 and 3 share their time: the target law (sin, cos) is evaluated three times.
        let u_half = input.at(t + half);
        // Here the stage inputs hold the non-agent variables only.
        let [a, b] = &mut self.inputs;
        let [p2, p3, p4] = &mut self.velocities;
        let (acc_p, scratch, hashes) = (&mut self.acc_p, &mut self.scratch, &mut self.hashes);
        debug_assert_eq!(model.chunk(), CHUNK, "the mean field's chunks are CHUNK agents");
        let s1 = prepare(model, &input.at(t), y, scratch, self.positions.take(), exec);
        let mut pass = |stage: &Stage, from: [&Vectors; 2], h: [f64; 2], next: &mut Vectors, first: bool| {
            let sums = &mut scratch.stage_sums;
            let velocities = StageVelocities { before: from[0], now: from[1], next, acc: &mut *acc_p };
            stage_pass(model, stage, exec, y, velocities, h, first, sums);
            let Both(kinetic, sum) = exec.tree_sum(sums, |(k, s)| Both(*k, *s));
            (kinetic, sum)
        };

        // Stage 1's positions are y_q itself: no `before`, no `h[0]`.
        let (kinetic, sum) = pass(&s1, [&y.p, &y.p], [0.0, half], p2, true);
        let k1 = model.small_derivative(y, &s1, kinetic);
        small_stage(a, y, half, &k1);

        let s2 = stage_of_sum(model, &u_half, a, sum);
        let (kinetic, sum) = pass(&s2, [&y.p, p2], [half, half], p3, false);
        let k2 = model.small_derivative(a, &s2, kinetic);
        small_stage(b, y, half, &k2);

        let s3 = stage_of_sum(model, &u_half, b, sum);
        let (kinetic, sum) = pass(&s3, [p2, p3], [half, dt], p4, false);
        let k3 = model.small_derivative(b, &s3, kinetic);
        small_stage(a, y, dt, &k3);

        let s4 = stage_of_sum(model, &input.at(t + dt), a, sum);
        final_pass(model, &s4, exec, y, [p2, p3, p4], acc_p, [dt, h6], &mut scratch.finals, hashes.on);
        let (kinetic, positions) = combine_finals(exec, &scratch.finals, hashes);
        self.positions = Some(positions);
        let k4 = model.small_derivative(a, &s4, kinetic);
        small_final(y, [&k1, &k2, &k3, &k4], h6);
    }
}

/// A stage's shared quantities from its non-agent variables and the sum of its positions (what
/// [`prepare`] does for a local-sphere model, whose stages need nothing else).
fn stage_of_sum(model: &Model, u: &Vec3, small: &State, sum: Vec3) -> Stage {
    let mut stage = model.stage_frame(u, small);
    stage.set_mean_of_sum(model, sum);
    stage
}

/// The velocities a stage 1–3 pass reads and writes.
struct StageVelocities<'a> {
    /// The previous stage's (`y_p` in stages 1 and 2): this stage's positions are
    /// `y_q + h[0]·before`.
    before: &'a Vectors,
    /// This stage's (`y_p` in stage 1).
    now: &'a Vectors,
    /// The next stage's, written: `y_p + h[1]·a`.
    next: &'a mut Vectors,
    /// `k1 + 2 k2 + …` of the velocities, updated.
    acc: &'a mut Vectors,
}

/// Stages 1–3 (`first`: stage 1, whose positions are `y_q` and whose `acc = a`, not `acc += 2a`):
/// per chunk, the kinetic sum and the sum of the next stage's positions into `sums`.
fn stage_pass(
    model: &Model,
    stage: &Stage,
    exec: &Exec,
    y: &State,
    v: StageVelocities<'_>,
    h: [f64; 2],
    first: bool,
    sums: &mut [(f64, Vec3)],
) {
    let unit = exec.checked_unit();
    let StageVelocities { before, now, next, acc } = v;
    exec.map_chunks(CHUNK, (next, acc), sums, |c, (next, acc)| {
        let r = c * CHUNK..c * CHUNK + next.len();
        let read = |v| part(v, &r);
        let chunk = StageChunk { y: [read(&y.q), read(&y.p)], before: read(before), now: read(now), next, acc };
        if first {
            stage_chunk::<true>(model, stage, unit, h, chunk)
        } else {
            stage_chunk::<false>(model, stage, unit, h, chunk)
        }
    });
}

/// Stage 4, `y` updated in place: per chunk, the kinetic sum, the sum of the new positions (the
/// next step's first mean) and, if `hash`, the state hash's chunk hash, into `finals`.
fn final_pass(
    model: &Model,
    stage: &Stage,
    exec: &Exec,
    y: &mut State,
    [p2, p3, p4]: [&Vectors; 3],
    acc: &Vectors,
    h: [f64; 2],
    finals: &mut [FinalChunkSums],
    hash: bool,
) {
    let unit = exec.checked_unit();
    exec.map_chunks(CHUNK, (&mut y.q, &mut y.p), finals, |c, (mut yq, mut yp)| {
        let r = c * CHUNK..c * CHUNK + yq.len();
        let read = |v| part(v, &r);
        let chunk = FinalChunk { y: [yq.reborrow(), yp.reborrow()], p: [read(p2), read(p3), read(p4)], acc: read(acc) };
        let kinetic = final_chunk(model, stage, unit, h, chunk);
        // The chunk is still in cache: summing and hashing it now costs a fraction of a pass.
        let (q, p) = (yq.as_slices(), yp.as_slices());
        FinalChunkSums { kinetic, positions: chunk_sum(q), hash: if hash { chunk_hash(unit, q, p) } else { 0 } }
    });
}

/// The vectors `r` of `v`.
fn part<'a>(v: &'a Vectors, r: &std::ops::Range<usize>) -> Slices<'a> {
    v.slices().range(r.clone())
}

/// The slices of one chunk of a stage 1–3 pass (see [`StageVelocities`]).
struct StageChunk<'a> {
    /// The step's start, `y_q` and `y_p`.
    y: [Slices<'a>; 2],
    before: Slices<'a>,
    now: Slices<'a>,
    next: SlicesMut<'a>,
    acc: SlicesMut<'a>,
}

/// The slices of one chunk of the stage 4 pass.
struct FinalChunk<'a> {
    /// The state, updated in place.
    y: [SlicesMut<'a>; 2],
    /// The velocities of stages 2, 3 and 4.
    p: [Slices<'a>; 3],
    acc: Slices<'a>,
}

/// A stage 1–3 chunk: its kinetic sum and the sum of the next stage's positions.
fn stage_chunk<const FIRST: bool>(
    model: &Model,
    stage: &Stage,
    unit: CheckedUnit,
    h: [f64; 2],
    c: StageChunk<'_>,
) -> (f64, Vec3) {
    struct Run<'a, const FIRST: bool>(CheckedUnit, [f64; 2], StageChunk<'a>);
    impl<const FIRST: bool> LocalLoop for Run<'_, FIRST> {
        type Output = (f64, Vec3);
        #[inline(always)]
        fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) -> (f64, Vec3) {
            let Run(unit, [h0, h1], StageChunk { y: [yq, yp], before: o, now: p, next, acc }) = self;
            let [[nx, ny, nz], [ax, ay, az]] = [next, acc].map(SlicesMut::into_components);
            fused_stage::<LAW, K0, FIRST>(
                unit, agent, h0, h1, yq.x, yq.y, yq.z, yp.x, yp.y, yp.z, o.x, o.y, o.z, p.x, p.y, p.z, nx, ny, nz, ax,
                ay, az,
            )
        }
    }
    model.local_loop(stage, Run::<FIRST>(unit, h, c))
}

/// The stage 4 chunk with `h = [dt, dt/6]`: its kinetic sum.
fn final_chunk(model: &Model, stage: &Stage, unit: CheckedUnit, h: [f64; 2], c: FinalChunk<'_>) -> f64 {
    struct Run<'a>(CheckedUnit, [f64; 2], FinalChunk<'a>);
    impl LocalLoop for Run<'_> {
        type Output = f64;
        #[inline(always)]
        fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) -> f64 {
            let Run(unit, [h, h6], FinalChunk { y: [yq, yp], p: [p2, p3, p4], acc: a }) = self;
            let [[qx, qy, qz], [px, py, pz]] = [yq, yp].map(SlicesMut::into_components);
            fused_final::<LAW, K0>(
                unit, agent, h, h6, qx, qy, qz, px, py, pz, p2.x, p2.y, p2.z, p3.x, p3.y, p3.z, p4.x, p4.y, p4.z, a.x,
                a.y, a.z,
            )
        }
    }
    model.local_loop(stage, Run(unit, h, c))
}

/// Cuts every named slice to `$r` (all of the same length then, so the loop needs no bounds
/// checks).
macro_rules! cut {
    ($r:expr; $($s:ident),*) => { $(let $s = &$s[$r.clone()];)* };
    (mut $r:expr; $($s:ident),*) => { $(let $s = &mut $s[$r.clone()];)* };
}

/// The agents of a stage 1–3 chunk: positions `y_q + h0·o` (`y_q` when `FIRST`), velocities
/// `p`; writes the next stage's velocities `n = y_p + h1·a` and `acc = a` (`FIRST`) or
/// `acc += 2a`, and sums the next stage's positions `y_q + h1·p` in [`super::blocks::chunk_sum`]'s order.
#[inline(always)]
fn fused_stage_body<const LAW: u8, const K0: bool, const FIRST: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    h0: f64,
    h1: f64,
    yqx: &[f64],
    yqy: &[f64],
    yqz: &[f64],
    ypx: &[f64],
    ypy: &[f64],
    ypz: &[f64],
    ox: &[f64],
    oy: &[f64],
    oz: &[f64],
    px: &[f64],
    py: &[f64],
    pz: &[f64],
    nx: &mut [f64],
    ny: &mut [f64],
    nz: &mut [f64],
    ax: &mut [f64],
    ay: &mut [f64],
    az: &mut [f64],
) -> (f64, Vec3) {
    let n = yqx.len();
    let r = 0..n;
    cut!(r; yqx, yqy, yqz, ypx, ypy, ypz, ox, oy, oz, px, py, pz);
    cut!(mut r; nx, ny, nz, ax, ay, az);
    let mut e = [0.0; CHUNK];
    let e = &mut e[..n];
    for j in 0..n {
        // The expressions of `updates::stage_update`, component by component.
        let q = if FIRST {
            Vec3::new(yqx[j], yqy[j], yqz[j])
        } else {
            Vec3::new(yqx[j] + ox[j] * h0, yqy[j] + oy[j] * h0, yqz[j] + oz[j] * h0)
        };
        let (a, k) = agent.at(q, Vec3::new(px[j], py[j], pz[j]));
        e[j] = k;
        [nx[j], ny[j], nz[j]] = [ypx[j] + a.x * h1, ypy[j] + a.y * h1, ypz[j] + a.z * h1];
        if FIRST {
            [ax[j], ay[j], az[j]] = [a.x, a.y, a.z];
        } else {
            ax[j] += a.x * 2.0;
            ay[j] += a.y * 2.0;
            az[j] += a.z * 2.0;
        }
    }
    let mut kinetic = Lanes::default();
    kinetic.add_terms(e);
    // The next stage's positions are stored nowhere: summed here, from the chunk's data still
    // in cache, in `chunk_sum`'s lanes.
    let mut next = VectorLanes::default();
    next.add_each([[yqx, px], [yqy, py], [yqz, pz]], |[q, p]| q + p * h1);
    (kinetic.total(), next.total())
}

/// The agents of the stage 4 chunk: positions `y_q + h·p3`, velocities `p4`; updates
/// `y_q += (((y_p + 2 p2) + 2 p3) + p4)·h6` (the positions' `acc + k4`, its terms the stage
/// velocities) and `y_p += (acc + a)·h6`.
#[inline(always)]
fn fused_final_body<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    h: f64,
    h6: f64,
    qx: &mut [f64],
    qy: &mut [f64],
    qz: &mut [f64],
    px: &mut [f64],
    py: &mut [f64],
    pz: &mut [f64],
    p2x: &[f64],
    p2y: &[f64],
    p2z: &[f64],
    p3x: &[f64],
    p3y: &[f64],
    p3z: &[f64],
    p4x: &[f64],
    p4y: &[f64],
    p4z: &[f64],
    ax: &[f64],
    ay: &[f64],
    az: &[f64],
) -> f64 {
    let n = qx.len();
    let r = 0..n;
    cut!(mut r; qx, qy, qz, px, py, pz);
    cut!(r; p2x, p2y, p2z, p3x, p3y, p3z, p4x, p4y, p4z, ax, ay, az);
    let mut e = [0.0; CHUNK];
    let e = &mut e[..n];
    for j in 0..n {
        let q = Vec3::new(qx[j] + p3x[j] * h, qy[j] + p3y[j] * h, qz[j] + p3z[j] * h);
        let (a, k) = agent.at(q, Vec3::new(p4x[j], p4y[j], p4z[j]));
        e[j] = k;
        // The expressions of `updates::stage_update` and `updates::final_update`; the
        // positions first, while `p` still holds `y_p = k1`.
        qx[j] += (((px[j] + p2x[j] * 2.0) + p3x[j] * 2.0) + p4x[j]) * h6;
        qy[j] += (((py[j] + p2y[j] * 2.0) + p3y[j] * 2.0) + p4y[j]) * h6;
        qz[j] += (((pz[j] + p2z[j] * 2.0) + p3z[j] * 2.0) + p4z[j]) * h6;
        px[j] += (ax[j] + a.x) * h6;
        py[j] += (ay[j] + a.y) * h6;
        pz[j] += (az[j] + a.z) * h6;
    }
    let mut kinetic = Lanes::default();
    kinetic.add_terms(e);
    kinetic.total()
}

multiversion!(fn fused_stage<const LAW: u8, const K0: bool, const FIRST: bool>(
    agent: LocalAgent<'_, LAW, K0>, h0: f64, h1: f64,
    yqx: &[f64], yqy: &[f64], yqz: &[f64], ypx: &[f64], ypy: &[f64], ypz: &[f64],
    ox: &[f64], oy: &[f64], oz: &[f64], px: &[f64], py: &[f64], pz: &[f64],
    nx: &mut [f64], ny: &mut [f64], nz: &mut [f64], ax: &mut [f64], ay: &mut [f64], az: &mut [f64],
) -> (f64, Vec3) => fused_stage_body);

multiversion!(fn fused_final<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>, h: f64, h6: f64,
    qx: &mut [f64], qy: &mut [f64], qz: &mut [f64], px: &mut [f64], py: &mut [f64], pz: &mut [f64],
    p2x: &[f64], p2y: &[f64], p2z: &[f64], p3x: &[f64], p3y: &[f64], p3z: &[f64],
    p4x: &[f64], p4y: &[f64], p4z: &[f64], ax: &[f64], ay: &[f64], az: &[f64],
) -> f64 => fused_final_body);
