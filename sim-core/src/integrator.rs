//! Classical RK4 with a fixed step on the whole state (target, agents, moving frame).
//!
//! All stage buffers are allocated once in [`Rk4::new`]; a step allocates nothing. The update is
//! written out term by term so the floating-point operations happen in one fixed order.

use crate::geometry::Vec3;
use crate::model::{Model, Scratch};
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

    /// Advances `y` from time `t` to `t + dt`.
    pub fn step(&mut self, model: &Model, input: Input<'_>, t: f64, dt: f64, y: &mut State) {
        let half = 0.5 * dt;
        let t_half = t + half;
        let Rk4 { k1, k2, k3, k4, stage, scratch } = self;
        model.derivative(&input.at(t), y, k1, scratch);
        axpy(stage, y, half, k1);
        model.derivative(&input.at(t_half), stage, k2, scratch);
        axpy(stage, y, half, k2);
        model.derivative(&input.at(t_half), stage, k3, scratch);
        axpy(stage, y, dt, k3);
        model.derivative(&input.at(t + dt), stage, k4, scratch);
        combine(y, dt / 6.0, k1, k2, k3, k4);
    }
}

/// `out = y + h k` on every integrated field.
fn axpy(out: &mut State, y: &State, h: f64, k: &State) {
    let f = |y: &Vec3, k: &Vec3| y + k * h;
    out.target.q = f(&y.target.q, &k.target.q);
    out.target.p = f(&y.target.p, &k.target.p);
    for ((o, y), k) in out.q.iter_mut().zip(&y.q).zip(&k.q) {
        *o = f(y, k);
    }
    for ((o, y), k) in out.p.iter_mut().zip(&y.p).zip(&k.p) {
        *o = f(y, k);
    }
    for ((o, y), k) in out.frame.iter_mut().zip(&y.frame).zip(&k.frame) {
        *o = f(y, k);
    }
    out.dissipated = y.dissipated + h * k.dissipated;
}

/// `y += h (k1 + 2 k2 + 2 k3 + k4)` with h = dt/6.
fn combine(y: &mut State, h: f64, k1: &State, k2: &State, k3: &State, k4: &State) {
    let f = |y: &mut Vec3, a: &Vec3, b: &Vec3, c: &Vec3, d: &Vec3| {
        *y += (a + b * 2.0 + c * 2.0 + d) * h;
    };
    f(&mut y.target.q, &k1.target.q, &k2.target.q, &k3.target.q, &k4.target.q);
    f(&mut y.target.p, &k1.target.p, &k2.target.p, &k3.target.p, &k4.target.p);
    for i in 0..y.q.len() {
        f(&mut y.q[i], &k1.q[i], &k2.q[i], &k3.q[i], &k4.q[i]);
        f(&mut y.p[i], &k1.p[i], &k2.p[i], &k3.p[i], &k4.p[i]);
    }
    for c in 0..3 {
        f(&mut y.frame[c], &k1.frame[c], &k2.frame[c], &k3.frame[c], &k4.frame[c]);
    }
    y.dissipated += (k1.dissipated + 2.0 * k2.dissipated + 2.0 * k3.dissipated + k4.dissipated) * h;
}
