//! The RK4 update formulas, shared by both schedules: the agents' (vectorised per component)
//! and the few non-agent variables'.

use crate::model::Small;
use crate::simd::multiversion;
use crate::state::State;
use crate::Vec3;

/// `y ← y + (k1 + 2 k2 + 2 k3 + k4)·h6` for the non-agent variables.
pub(super) fn small_final(y: &mut State, k: [&Small; 4], h6: f64) {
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
pub(super) fn small_stage(out: &mut State, y: &State, h: f64, k: &Small) {
    out.target.q = y.target.q + k.target.q * h;
    out.target.p = y.target.p + k.target.p * h;
    for c in 0..3 {
        out.frame[c] = y.frame[c] + k.frame[c] * h;
    }
    out.dissipated = y.dissipated + h * k.dissipated;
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

multiversion!(pub(super) fn stage_update<>(next: &mut [f64], acc: &mut [f64], y: &[f64], d: &[f64], h: f64, first: bool)
    => stage_update_body);
multiversion!(pub(super) fn final_update<>(y: &mut [f64], acc: &[f64], d: &[f64], h6: f64) => final_update_body);
