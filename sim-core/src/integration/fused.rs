//! The stage passes of [`super::Schedule::Stages`] for the mean field on the sphere, with the
//! RK4 update fused into the agents' loop: each agent's acceleration goes from registers into
//! `next = y + h k` and `acc (+)= k` (stages 1–3) or into `y += (acc + k)·h/6` (stage 4), so the
//! memory-bound streams of the update overlap the compute-bound right-hand side instead of
//! following it. The expressions are those of [`super::updates`] and the kinetic sum runs in the
//! same [`KineticLanes`], so the bits are those of the split form, which the other models keep.
//!
//! Every array is a parameter of its own, on purpose: a loop that writes twelve arrays is beyond
//! LLVM's run-time alias checks ("too many memory checks needed", and the loop stays scalar);
//! slices passed one by one into the vector unit's copy of the function are `noalias`, so it
//! needs none. Grouped in structs or arrays they are not (measured in the disassembly).

// One parameter per array, on purpose (above).
#![allow(clippy::too_many_arguments)]

use super::blocks::KineticLanes;
use crate::geometry::Vec3;
use crate::model::{LocalAgent, LocalLoop, Model, Stage};
use crate::parallel::CHUNK;
use crate::simd::{multiversion, CheckedUnit};
use crate::vectors::{Slices, SlicesMut};

/// The slices of one chunk of a stage 1–3 pass.
pub(super) struct StageChunk<'a> {
    /// The stage's input (its velocities are the positions' derivative).
    pub(super) input: [Slices<'a>; 2],
    /// The step's start `y`.
    pub(super) y: [Slices<'a>; 2],
    /// The next stage's input, written.
    pub(super) next: [SlicesMut<'a>; 2],
    /// `k1 + 2 k2 + …`, updated.
    pub(super) acc: [SlicesMut<'a>; 2],
}

/// The slices of one chunk of the stage 4 pass.
pub(super) struct FinalChunk<'a> {
    pub(super) input: [Slices<'a>; 2],
    pub(super) acc: [Slices<'a>; 2],
    /// The state, updated in place.
    pub(super) y: [SlicesMut<'a>; 2],
}

/// Stages 1–3 of a chunk (`FIRST`: stage 1, `acc = k` rather than `acc += 2k`) with step `h`;
/// returns the chunk's kinetic sum.
pub(super) fn stage_chunk<const FIRST: bool>(
    model: &Model,
    stage: &Stage,
    unit: CheckedUnit,
    h: f64,
    c: StageChunk<'_>,
) -> f64 {
    struct Run<'a, const FIRST: bool>(CheckedUnit, f64, StageChunk<'a>);
    impl<const FIRST: bool> LocalLoop for Run<'_, FIRST> {
        type Output = f64;
        #[inline(always)]
        fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) -> f64 {
            let Run(unit, h, StageChunk { input: [iq, ip], y: [yq, yp], next: [nq, np], acc: [aq, ap] }) = self;
            let [[nqx, nqy, nqz], [npx, npy, npz], [aqx, aqy, aqz], [apx, apy, apz]] =
                [nq, np, aq, ap].map(SlicesMut::into_components);
            fused_stage::<LAW, K0, FIRST>(
                unit, agent, h, iq.x, iq.y, iq.z, ip.x, ip.y, ip.z, yq.x, yq.y, yq.z, yp.x, yp.y, yp.z, nqx, nqy, nqz,
                npx, npy, npz, aqx, aqy, aqz, apx, apy, apz,
            )
        }
    }
    model.local_loop(stage, Run::<FIRST>(unit, h, c))
}

/// Stage 4 of a chunk with `h6 = h/6`; returns the chunk's kinetic sum.
pub(super) fn final_chunk(model: &Model, stage: &Stage, unit: CheckedUnit, h6: f64, c: FinalChunk<'_>) -> f64 {
    struct Run<'a>(CheckedUnit, f64, FinalChunk<'a>);
    impl LocalLoop for Run<'_> {
        type Output = f64;
        #[inline(always)]
        fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) -> f64 {
            let Run(unit, h6, FinalChunk { input: [iq, ip], acc: [aq, ap], y: [yq, yp] }) = self;
            let [[yqx, yqy, yqz], [ypx, ypy, ypz]] = [yq, yp].map(SlicesMut::into_components);
            fused_final::<LAW, K0>(
                unit, agent, h6, iq.x, iq.y, iq.z, ip.x, ip.y, ip.z, aq.x, aq.y, aq.z, ap.x, ap.y, ap.z, yqx, yqy, yqz,
                ypx, ypy, ypz,
            )
        }
    }
    model.local_loop(stage, Run(unit, h6, c))
}

/// Cuts every named slice to `$r` (all of the same length then, so the loop needs no bounds
/// checks).
macro_rules! cut {
    ($r:expr; $($s:ident),*) => { $(let $s = &$s[$r.clone()];)* };
    (mut $r:expr; $($s:ident),*) => { $(let $s = &mut $s[$r.clone()];)* };
}

#[inline(always)]
fn fused_stage_body<const LAW: u8, const K0: bool, const FIRST: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    h: f64,
    qx: &[f64],
    qy: &[f64],
    qz: &[f64],
    px: &[f64],
    py: &[f64],
    pz: &[f64],
    yqx: &[f64],
    yqy: &[f64],
    yqz: &[f64],
    ypx: &[f64],
    ypy: &[f64],
    ypz: &[f64],
    nqx: &mut [f64],
    nqy: &mut [f64],
    nqz: &mut [f64],
    npx: &mut [f64],
    npy: &mut [f64],
    npz: &mut [f64],
    aqx: &mut [f64],
    aqy: &mut [f64],
    aqz: &mut [f64],
    apx: &mut [f64],
    apy: &mut [f64],
    apz: &mut [f64],
) -> f64 {
    let n = qx.len();
    let r = 0..n;
    cut!(r; qx, qy, qz, px, py, pz, yqx, yqy, yqz, ypx, ypy, ypz);
    cut!(mut r; nqx, nqy, nqz, npx, npy, npz, aqx, aqy, aqz, apx, apy, apz);
    let mut e = [0.0; CHUNK];
    let e = &mut e[..n];
    for j in 0..n {
        let (a, k) = agent.at(Vec3::new(qx[j], qy[j], qz[j]), Vec3::new(px[j], py[j], pz[j]));
        e[j] = k;
        // The updates of `updates::stage_update`, component by component.
        let (dq, dp) = ([px[j], py[j], pz[j]], [a.x, a.y, a.z]);
        [nqx[j], nqy[j], nqz[j]] = [yqx[j] + dq[0] * h, yqy[j] + dq[1] * h, yqz[j] + dq[2] * h];
        [npx[j], npy[j], npz[j]] = [ypx[j] + dp[0] * h, ypy[j] + dp[1] * h, ypz[j] + dp[2] * h];
        if FIRST {
            [aqx[j], aqy[j], aqz[j]] = dq;
            [apx[j], apy[j], apz[j]] = dp;
        } else {
            aqx[j] += dq[0] * 2.0;
            aqy[j] += dq[1] * 2.0;
            aqz[j] += dq[2] * 2.0;
            apx[j] += dp[0] * 2.0;
            apy[j] += dp[1] * 2.0;
            apz[j] += dp[2] * 2.0;
        }
    }
    let mut kinetic = KineticLanes::default();
    kinetic.add_terms(e);
    kinetic.total()
}

#[inline(always)]
fn fused_final_body<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    h6: f64,
    qx: &[f64],
    qy: &[f64],
    qz: &[f64],
    px: &[f64],
    py: &[f64],
    pz: &[f64],
    aqx: &[f64],
    aqy: &[f64],
    aqz: &[f64],
    apx: &[f64],
    apy: &[f64],
    apz: &[f64],
    yqx: &mut [f64],
    yqy: &mut [f64],
    yqz: &mut [f64],
    ypx: &mut [f64],
    ypy: &mut [f64],
    ypz: &mut [f64],
) -> f64 {
    let n = qx.len();
    let r = 0..n;
    cut!(r; qx, qy, qz, px, py, pz, aqx, aqy, aqz, apx, apy, apz);
    cut!(mut r; yqx, yqy, yqz, ypx, ypy, ypz);
    let mut e = [0.0; CHUNK];
    let e = &mut e[..n];
    for j in 0..n {
        let (a, k) = agent.at(Vec3::new(qx[j], qy[j], qz[j]), Vec3::new(px[j], py[j], pz[j]));
        e[j] = k;
        // The update of `updates::final_update`, component by component.
        yqx[j] += (aqx[j] + px[j]) * h6;
        yqy[j] += (aqy[j] + py[j]) * h6;
        yqz[j] += (aqz[j] + pz[j]) * h6;
        ypx[j] += (apx[j] + a.x) * h6;
        ypy[j] += (apy[j] + a.y) * h6;
        ypz[j] += (apz[j] + a.z) * h6;
    }
    let mut kinetic = KineticLanes::default();
    kinetic.add_terms(e);
    kinetic.total()
}

multiversion!(fn fused_stage<const LAW: u8, const K0: bool, const FIRST: bool>(
    agent: LocalAgent<'_, LAW, K0>, h: f64,
    qx: &[f64], qy: &[f64], qz: &[f64], px: &[f64], py: &[f64], pz: &[f64],
    yqx: &[f64], yqy: &[f64], yqz: &[f64], ypx: &[f64], ypy: &[f64], ypz: &[f64],
    nqx: &mut [f64], nqy: &mut [f64], nqz: &mut [f64], npx: &mut [f64], npy: &mut [f64], npz: &mut [f64],
    aqx: &mut [f64], aqy: &mut [f64], aqz: &mut [f64], apx: &mut [f64], apy: &mut [f64], apz: &mut [f64],
) -> f64 => fused_stage_body);

multiversion!(fn fused_final<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>, h6: f64,
    qx: &[f64], qy: &[f64], qz: &[f64], px: &[f64], py: &[f64], pz: &[f64],
    aqx: &[f64], aqy: &[f64], aqz: &[f64], apx: &[f64], apy: &[f64], apz: &[f64],
    yqx: &mut [f64], yqy: &mut [f64], yqz: &mut [f64], ypx: &mut [f64], ypy: &mut [f64], ypz: &mut [f64],
) -> f64 => fused_final_body);
