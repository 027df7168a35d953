//! Classical RK4 with a fixed step on the whole state (target, agents, moving frame).
//!
//! All stage buffers are allocated once in [`Rk4::new`]; a step allocates nothing. The update is
//! written out term by term so the floating-point operations happen in one fixed order.

use crate::geometry::Vec3;
use crate::model::{Model, Scratch};
use crate::parallel::{Exec, CHUNK};
use crate::state::State;

/// The RK4 stage buffers (working memory only; the state lives in [`State`]).
#[derive(Debug, Clone)]
pub struct Rk4 {
    k1: State,
    k2: State,
    k3: State,
    k4: State,
    stage: State,
    scratch: Scratch,
}

/// How `u_γ` is supplied to a step.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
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
    /// Buffers for `n` agents.
    pub fn new(n: usize) -> Self {
        Rk4 {
            k1: State::zeros_like(n),
            k2: State::zeros_like(n),
            k3: State::zeros_like(n),
            k4: State::zeros_like(n),
            stage: State::zeros_like(n),
            scratch: Scratch::new(n),
        }
    }

    /// Advances `y` from time `t` to `t + dt`; the bits do not depend on `exec`'s threads.
    pub fn step(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State, exec: &Exec) {
        let half = 0.5 * dt;
        let t_half = t + half;
        let Rk4 { k1, k2, k3, k4, stage, scratch } = self;
        model.derivative(&input.at(t), y, k1, scratch, exec);
        axpy(stage, y, half, k1, exec, &mut scratch.unit_slots);
        model.derivative(&input.at(t_half), stage, k2, scratch, exec);
        axpy(stage, y, half, k2, exec, &mut scratch.unit_slots);
        model.derivative(&input.at(t_half), stage, k3, scratch, exec);
        axpy(stage, y, dt, k3, exec, &mut scratch.unit_slots);
        model.derivative(&input.at(t + dt), stage, k4, scratch, exec);
        combine(y, dt / 6.0, [&*k1, &*k2, &*k3, &*k4], exec, &mut scratch.unit_slots);
    }
}

/// `out = y + h k` on every integrated field.
fn axpy(out: &mut State, y: &State, h: f64, k: &State, exec: &Exec, slots: &mut [()]) {
    let f = |y: &Vec3, k: &Vec3| y + k * h;
    out.target.q = f(&y.target.q, &k.target.q);
    out.target.p = f(&y.target.p, &k.target.p);
    exec.zip_chunks(&mut out.q, &mut out.p, slots, |c, oq, op| {
        let base = c * CHUNK;
        for (j, (oq, op)) in oq.iter_mut().zip(op.iter_mut()).enumerate() {
            *oq = f(&y.q[base + j], &k.q[base + j]);
            *op = f(&y.p[base + j], &k.p[base + j]);
        }
    });
    for ((o, y), k) in out.frame.iter_mut().zip(&y.frame).zip(&k.frame) {
        *o = f(y, k);
    }
    out.dissipated = y.dissipated + h * k.dissipated;
}

/// `y += h (k1 + 2 k2 + 2 k3 + k4)` with h = dt/6.
fn combine(y: &mut State, h: f64, k: [&State; 4], exec: &Exec, slots: &mut [()]) {
    let f = |y: &mut Vec3, a: &Vec3, b: &Vec3, c: &Vec3, d: &Vec3| {
        *y += (a + b * 2.0 + c * 2.0 + d) * h;
    };
    f(&mut y.target.q, &k[0].target.q, &k[1].target.q, &k[2].target.q, &k[3].target.q);
    f(&mut y.target.p, &k[0].target.p, &k[1].target.p, &k[2].target.p, &k[3].target.p);
    exec.zip_chunks(&mut y.q, &mut y.p, slots, |c, yq, yp| {
        let base = c * CHUNK;
        for (j, (yq, yp)) in yq.iter_mut().zip(yp.iter_mut()).enumerate() {
            let i = base + j;
            f(yq, &k[0].q[i], &k[1].q[i], &k[2].q[i], &k[3].q[i]);
            f(yp, &k[0].p[i], &k[1].p[i], &k[2].p[i], &k[3].p[i]);
        }
    });
    for c in 0..3 {
        f(&mut y.frame[c], &k[0].frame[c], &k[1].frame[c], &k[2].frame[c], &k[3].frame[c]);
    }
    y.dissipated += (k[0].dissipated + 2.0 * k[1].dissipated + 2.0 * k[2].dissipated + k[3].dissipated) * h;
}
