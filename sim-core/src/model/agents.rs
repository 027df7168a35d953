//! The right-hand side of one agent: every force term and control law of the paper on S²
//! (MODEL.md §1–§2) and of the flat comparison model (§3), given a stage's shared quantities
//! ([`Stage`]: the target's motion, w_γ, w_γ', the means), and the derivatives of the few
//! non-agent variables ([`Small`]). The mean field on the sphere has a second, vectorised form
//! for a block of agents ([`Model::local_block`]); both forms share [`Model::sphere_terms`], so
//! they give the same bits.

use super::pairs::{cooperation_of, PairSums};
use super::tile::{self, TILE};
use super::{ControlLaw, Cooperation, Geometry, Kernel, Model};
use crate::det_math;
use crate::geometry::{cross, dot, rotate_p, rotate_rodrigues};
use crate::parallel::Exec;
use crate::simd::{multiversion, CheckedUnit};
use crate::state::{Body, State};
use crate::vectors::{Slices, Vectors};
use crate::Vec3;

/// One RK4 stage's shared quantities: [`Model::stage_frame`], then the means once summed.
pub(crate) struct Stage {
    f: Shared,
    target_accel: Vec3,
    sphere: bool,
}

impl Stage {
    /// Sets the mean field from the sum of the stage's positions: `σ q̄` on the sphere, `q̄` on
    /// the flat model.
    pub(crate) fn set_mean_of_sum(&mut self, model: &Model, sum: Vec3) {
        let mean = sum / model.n() as f64;
        self.f.mean = if self.sphere { mean * model.spec.sigma } else { mean };
    }

    /// Sets the mean velocity (flocking on the flat model) from the sum of the stage's velocities.
    pub(crate) fn set_mean_velocity_of_sum(&mut self, model: &Model, sum: Vec3) {
        self.f.mean_p = sum / model.n() as f64;
    }
}

/// Where [`Model::local_block`] writes, for each agent of a block: the acceleration's
/// components and the kinetic term.
pub(crate) struct BlockOut<'a> {
    /// a_x, a_y, a_z.
    pub(crate) a: [&'a mut [f64]; 3],
    /// The agent's `|v|²` in the moving frame.
    pub(crate) e: &'a mut [f64],
}

/// The derivatives of the few non-agent variables.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Small {
    pub(crate) target: Body,
    pub(crate) frame: [Vec3; 3],
    pub(crate) dissipated: f64,
}

/// The target-dependent quantities every agent of one stage uses.
struct Shared {
    qg: Vec3,
    pg: Vec3,
    w: Vec3,
    w_dot: Vec3,
    /// σ q̄ for the mean field, q̄ on the flat model.
    mean: Vec3,
    mean_p: Vec3,
    u: Vec3,
    /// The moving frame S of the stage (for the kinetic term `Sᵀ v`).
    moving_frame: [Vec3; 3],
}

/// The control law and the radial feedback of an agent's acceleration on the sphere: constants
/// at compile time in the vectorised loop ([`local_sphere`]), so that it has no branches.
#[derive(Clone, Copy)]
struct Steering {
    law: ControlLaw,
    k0: Option<f64>,
}

/// The terms of an agent's acceleration that sum over the other agents.
struct Coupling {
    cooperation: Vec3,
    flocking: Option<Vec3>,
}

impl Model {
    /// A stage's shared quantities from the non-agent variables of `y` only (target, frame); the
    /// means are left at zero for [`Stage::set_mean_of_sum`].
    pub(crate) fn stage_frame(&self, u: &Vec3, y: &State) -> Stage {
        let s = &self.spec;
        let (qg, pg) = (y.target.q, y.target.p);
        let sphere = s.geometry == Geometry::Sphere;
        let (ag, w, w_dot) = if sphere {
            let qg2 = dot(&qg, &qg);
            let ug = *u * qg2 - qg * dot(u, &qg);
            let ag = ug - qg * (dot(&pg, &pg) / qg2);
            // w_γ' from the target's actual acceleration: (q × p)' = p × p + q × p' = q × p'.
            (ag, cross(&qg, &pg), cross(&qg, &ag))
        } else {
            (*u, Vec3::zeros(), Vec3::zeros())
        };
        let (mean, mean_p) = (Vec3::zeros(), Vec3::zeros());
        Stage { f: Shared { qg, pg, w, w_dot, mean, mean_p, u: *u, moving_frame: y.frame }, target_accel: ag, sphere }
    }

    /// Whether a stage's means need the agents' velocities summed (flocking on the flat model).
    pub(crate) fn needs_mean_velocity(&self) -> bool {
        self.spec.psi != 0.0 && self.spec.geometry == Geometry::Flat
    }

    /// Whether a stage needs the directions `q/|q|` of [`Model::directions`] (flocking on the
    /// sphere).
    pub(crate) fn needs_directions(&self) -> bool {
        self.spec.psi != 0.0 && self.spec.geometry == Geometry::Sphere
    }

    /// The directions `q_i/|q_i|` for the flocking term.
    pub(crate) fn directions(&self, q: &Vectors, out: &mut [Vec3]) {
        for (x, q) in out.iter_mut().zip(q.iter()) {
            *x = q / dot(&q, &q).sqrt();
        }
    }

    /// The accelerations and kinetic terms of one block of agents at positions `q` and
    /// velocities `p` on a local-sphere stage ([`Model::is_local_sphere`]): one branch-free loop
    /// per law and radial feedback, on `vector_unit`.
    #[inline(always)]
    pub(crate) fn local_block(
        &self,
        stage: &Stage,
        q: Slices<'_>,
        p: Slices<'_>,
        vector_unit: CheckedUnit,
        out: BlockOut<'_>,
    ) {
        /// [`local_sphere`] as a [`LocalLoop`].
        struct Block<'a> {
            q: Slices<'a>,
            p: Slices<'a>,
            unit: CheckedUnit,
            out: BlockOut<'a>,
        }
        impl LocalLoop for Block<'_> {
            type Output = ();
            #[inline(always)]
            fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) {
                local_sphere::<LAW, K0>(self.unit, agent, self.q, self.p, self.out)
            }
        }
        self.local_loop(stage, Block { q, p, unit: vector_unit, out })
    }

    /// Runs `l` with the [`LocalAgent`] of this model's law and radial feedback on `stage` (a
    /// local-sphere stage, [`Model::is_local_sphere`]).
    #[inline(always)]
    pub(crate) fn local_loop<L: LocalLoop>(&self, stage: &Stage, l: L) -> L::Output {
        debug_assert!(self.is_local_sphere());
        const NONE: u8 = ControlLaw::None.code();
        const PAPER: u8 = ControlLaw::Paper.code();
        const EXACT: u8 = ControlLaw::Exact.code();
        let f = &stage.f;
        match (self.spec.law, self.spec.k0 != 0.0) {
            (ControlLaw::None | ControlLaw::MatchTarget, false) => l.run(LocalAgent::<NONE, false> { model: self, f }),
            (ControlLaw::None | ControlLaw::MatchTarget, true) => l.run(LocalAgent::<NONE, true> { model: self, f }),
            (ControlLaw::Paper, false) => l.run(LocalAgent::<PAPER, false> { model: self, f }),
            (ControlLaw::Paper, true) => l.run(LocalAgent::<PAPER, true> { model: self, f }),
            (ControlLaw::Exact, false) => l.run(LocalAgent::<EXACT, false> { model: self, f }),
            (ControlLaw::Exact, true) => l.run(LocalAgent::<EXACT, true> { model: self, f }),
        }
    }

    /// The acceleration of agent `i` and its contribution to `2N E_k`.
    #[inline(always)]
    pub(crate) fn agent(&self, i: usize, y: &State, stage: &Stage, directions: &[Vec3]) -> (Vec3, f64) {
        if stage.sphere {
            self.sphere_agent(i, y, &stage.f, directions)
        } else {
            self.flat_agent(i, y, &stage.f)
        }
    }

    /// The derivatives of the target, the moving frame and the dissipated energy, from the
    /// stage's kinetic sum `Σ |v_i|²`.
    pub(crate) fn small_derivative(&self, y: &State, stage: &Stage, kinetic_total: f64) -> Small {
        let w = stage.f.w;
        Small {
            target: Body { q: y.target.p, p: stage.target_accel },
            frame: [cross(&w, &y.frame[0]), cross(&w, &y.frame[1]), cross(&w, &y.frame[2])],
            dissipated: self.dissipation_rate(kinetic_total),
        }
    }

    /// `2 c_p E_k` with `E_k = (1/2N) Σ |v_i|²`, from the kinetic sum `Σ |v_i|²`.
    pub(crate) fn dissipation_rate(&self, kinetic_total: f64) -> f64 {
        self.spec.c_p * kinetic_total * self.inv_n
    }

    /// The acceleration of agent `i` on the sphere and its `|v_i|²` in the moving frame.
    #[inline(always)]
    fn sphere_agent(&self, i: usize, y: &State, f: &Shared, directions: &[Vec3]) -> (Vec3, f64) {
        let cooperation = match self.spec.cooperation {
            Cooperation::MeanField => mean_field_sphere(&y.q.get(i), f),
            Cooperation::Pairwise(kernel) => self.pairwise_sphere(kernel, i, &y.q),
        };
        self.sphere_agent_with(i, y, f, directions, cooperation)
    }

    /// [`Model::agent`] on the sphere with a pairwise kernel, for the agents `range` at once: their
    /// pairwise sums over every other agent taken side by side ([`Model::pairwise_sphere_tile`]),
    /// each in its own index order, so with the bits of [`Model::agent`]; or read from `pairs`
    /// when it holds the stage's (the same bits).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn pairwise_sphere_agents(
        &self,
        unit: CheckedUnit,
        kernel: Kernel,
        range: std::ops::Range<usize>,
        y: &State,
        stage: &Stage,
        directions: &[Vec3],
        pairs: &PairSums,
        mut out: impl FnMut(usize, Vec3, f64),
    ) {
        debug_assert!(stage.sphere);
        if pairs.is_fresh() {
            for i in range.clone() {
                let cooperation = pairs.cooperation(self, i);
                let (a, e) = self.sphere_agent_with(i, y, &stage.f, directions, cooperation);
                out(i - range.start, a, e);
            }
            return;
        }
        for start in range.clone().step_by(TILE) {
            let tile = start..(start + TILE).min(range.end);
            let cooperation = self.pairwise_sphere_tile(unit, kernel, tile.clone(), &y.q);
            for (t, i) in tile.enumerate() {
                let (a, e) = self.sphere_agent_with(i, y, &stage.f, directions, cooperation[t]);
                out(i - range.start, a, e);
            }
        }
    }

    /// The β of a Cucker–Smale kernel on the sphere whose sums [`PairSums::compute`] takes for
    /// all agents at once on `exec`: on the units whose tile pairs are written for them
    /// ([`tile::pairs_at_once`]), and not in a run split across processes (each of which
    /// computes only its own agents).
    pub(crate) fn pairs_at_once(&self, exec: &Exec) -> Option<f64> {
        match self.pairwise_sphere_kernel() {
            Some(Kernel::CuckerSmale { beta })
                if tile::pairs_at_once(exec.checked_unit(), beta) && exec.split().is_none() =>
            {
                Some(beta)
            }
            _ => None,
        }
    }

    /// Whether the agents' cooperation is a pairwise kernel on the sphere (what
    /// [`Model::pairwise_sphere_agents`] computes), and which.
    pub(crate) fn pairwise_sphere_kernel(&self) -> Option<Kernel> {
        match (self.spec.geometry, self.spec.cooperation) {
            (Geometry::Sphere, Cooperation::Pairwise(kernel)) => Some(kernel),
            _ => None,
        }
    }

    /// The rest of [`Model::sphere_agent`], given agent `i`'s cooperation term.
    #[inline(always)]
    fn sphere_agent_with(
        &self,
        i: usize,
        y: &State,
        f: &Shared,
        directions: &[Vec3],
        cooperation: Vec3,
    ) -> (Vec3, f64) {
        let s = &self.spec;
        let (q, p) = (y.q.get(i), y.p.get(i));
        let flocking = (s.psi != 0.0).then(|| flocking_sphere(i, directions, &y.p) * (s.psi * self.inv_n));
        let steering = Steering { law: s.law, k0: (s.k0 != 0.0).then_some(s.k0) };
        self.sphere_terms(steering, &q, &p, f, Coupling { cooperation, flocking })
    }

    /// Every term of an agent's acceleration on the sphere, given the terms that sum over the
    /// other agents, and its `|v|²` in the moving frame.
    #[inline(always)]
    fn sphere_terms(&self, steering: Steering, q: &Vec3, p: &Vec3, f: &Shared, coupling: Coupling) -> (Vec3, f64) {
        let s = &self.spec;
        let (q, p) = (*q, *p);
        let qq = dot(&q, &q);
        let mut a = q * (-dot(&p, &p) / qq);
        a += coupling.cooperation;
        a += (f.qg * qq - q * dot(&q, &f.qg)) * s.c_q;
        a += (rotate_p(&f.qg, &q, &f.pg) - p) * s.c_p;
        match steering.law {
            ControlLaw::None | ControlLaw::MatchTarget => {}
            ControlLaw::Paper => a += u1(&f.w, &f.w_dot, &q, &p),
            ControlLaw::Exact => {
                let wq = dot(&f.w, &q);
                a += u1(&f.w, &f.w_dot, &q, &p) - (f.w - q * (wq / qq)) * wq;
            }
        }
        if let Some(flocking) = coupling.flocking {
            a += flocking;
        }
        if let Some(k0) = steering.k0 {
            a -= (q - q / qq.sqrt()) * k0;
        }
        let v = frame_transpose_mul(&f.moving_frame, &(p - cross(&f.w, &q)));
        (a, dot(&v, &v))
    }

    /// The acceleration of agent `i` on the flat model and its `|p_i - p_γ|²`.
    #[inline(always)]
    fn flat_agent(&self, i: usize, y: &State, f: &Shared) -> (Vec3, f64) {
        let s = &self.spec;
        let (q, p) = (y.q.get(i), y.p.get(i));
        let mut a = match s.cooperation {
            Cooperation::MeanField => (f.mean - q) * s.sigma,
            Cooperation::Pairwise(kernel) => self.pairwise_flat(kernel, i, &y.q),
        };
        a += (f.qg - q) * s.c_q;
        a += (f.pg - p) * s.c_p;
        if s.law == ControlLaw::MatchTarget {
            a += f.u;
        }
        if s.psi != 0.0 {
            a += (f.mean_p - p) * s.psi;
        }
        let v = p - f.pg;
        (a, dot(&v, &v))
    }

    /// `(1/N) Σ_j σ_ij (|q_i|² q_j - <q_i,q_j> q_i)`, the j = i term being zero.
    #[inline(always)]
    pub(super) fn pairwise_sphere(&self, kernel: Kernel, i: usize, q: &Vectors) -> Vec3 {
        let qi = q.get(i);
        let qq = dot(&qi, &qi);
        let mut weighted = Vec3::zeros();
        let mut projection = 0.0;
        self.for_pair_blocks(kernel, i, q, |j, qj, w| {
            if j != i {
                weighted += qj * w;
                projection += w * dot(&qi, &qj);
            }
        });
        (weighted * qq - qi * projection) * self.inv_n
    }

    /// [`Model::pairwise_sphere`] of the agents `tile` (at most [`TILE`]) side by side: one pass
    /// over the other agents, each agent's sums in their own lane, in index order, with the
    /// expressions of [`Model::pairwise_sphere`] and [`Model::for_pair_blocks`] (the same bits),
    /// so that the lanes run as one vector where one agent's sums are chains of dependent
    /// additions. The tile's positions are held component by component and a block's weights
    /// agent j by agent j (`w[k·TILE + t]`), so that the weights' loop takes the lanes as one
    /// vector and [`tile::add_block`] adds them as one.
    #[inline(always)]
    fn pairwise_sphere_tile(
        &self,
        unit: CheckedUnit,
        kernel: Kernel,
        tile: std::ops::Range<usize>,
        q: &Vectors,
    ) -> [Vec3; TILE] {
        let lanes = tile.len();
        debug_assert!(lanes <= TILE);
        // Lanes beyond the tile hold the origin (finite weights) and add nothing (`index`).
        let (mut qx, mut qy, mut qz) = ([0.0; TILE], [0.0; TILE], [0.0; TILE]);
        for (t, i) in tile.clone().enumerate() {
            let qi = q.get(i);
            (qx[t], qy[t], qz[t]) = (qi.x, qi.y, qi.z);
        }
        let index: [usize; TILE] = std::array::from_fn(|t| if t < lanes { tile.start + t } else { usize::MAX });
        let (all, sigma) = (q.slices(), self.spec.sigma);
        let mut sums = [[0.0; TILE]; 4];
        let mut w = [0.0; PAIR_BLOCK * TILE];
        for start in (0..q.len()).step_by(PAIR_BLOCK) {
            let b = all.range(start..(start + PAIR_BLOCK).min(q.len()));
            let n = b.len();
            // The power's long chains of dependent operations run better in loops of their own
            // (fused, β = 0.3 took 1.6× the time, one run each): only the square root is fused.
            if kernel == (Kernel::CuckerSmale { beta: 0.5 }) && tile::fuses_weights(unit) {
                let own = tile::Own { shift: tile.start.wrapping_sub(start), lanes };
                tile::add_block_cucker_smale(unit, sigma, 0.5, [b.x, b.y, b.z], own, &[qx, qy, qz], &mut sums);
                continue;
            }
            let w = &mut w[..n * TILE];
            match kernel {
                Kernel::Constant => w.fill(sigma),
                Kernel::CuckerSmale { beta } => {
                    for (k, row) in w.chunks_exact_mut(TILE).enumerate() {
                        let (x, y, z) = (b.x[k], b.y[k], b.z[k]);
                        for t in 0..TILE {
                            // `1 + dot(d, d)` of `d = q_i - q_j`, component by component.
                            let (dx, dy, dz) = (qx[t] - x, qy[t] - y, qz[t] - z);
                            row[t] = 1.0 + (dx * dx + dy * dy + dz * dz);
                        }
                    }
                    if beta == 0.5 {
                        for x in w.iter_mut() {
                            *x = sigma / x.sqrt();
                        }
                    } else {
                        det_math::pow_each_on(unit, w, beta);
                        for x in w.iter_mut() {
                            *x = sigma / *x;
                        }
                    }
                }
            }
            // j = i adds nothing: its weight is made 0, and adding x·0 = ±0 leaves every sum as
            // it was (a sum that starts at +0 is never -0, and s + ±0 = s for any other s; the
            // positions are finite). The select is on the weights, in a loop of its own, so that
            // `tile::add_block` adds whole vectors.
            if tile.start < start + n && start < tile.end {
                for (k, row) in w.chunks_exact_mut(TILE).enumerate() {
                    for t in 0..TILE {
                        row[t] = if start + k != index[t] { row[t] } else { 0.0 };
                    }
                }
            }
            tile::add_block(unit, w, [b.x, b.y, b.z], &[qx, qy, qz], &mut sums);
        }
        std::array::from_fn(|t| cooperation_of(self, Vec3::new(qx[t], qy[t], qz[t]), sums.map(|s| s[t])))
    }

    /// `(1/N) Σ_j σ_ij (q_j - q_i)`.
    #[inline(always)]
    fn pairwise_flat(&self, kernel: Kernel, i: usize, q: &Vectors) -> Vec3 {
        let qi = q.get(i);
        let mut acc = Vec3::zeros();
        self.for_pair_blocks(kernel, i, q, |j, qj, w| {
            if j != i {
                acc += (qj - qi) * w;
            }
        });
        acc * self.inv_n
    }

    /// Calls `visit(j, q_j, σ_ij)` for every agent j in index order (j = i included: callers
    /// skip it). The weights are computed [`PAIR_BLOCK`] agents at a time, the distances in one
    /// loop and the kernel in a second (the power for the whole block, [`det_math::pow_each`]),
    /// so that both vectorise; the sums are the callers', in the order they always were, so the
    /// blocks change no bit.
    #[inline(always)]
    fn for_pair_blocks(&self, kernel: Kernel, i: usize, q: &Vectors, mut visit: impl FnMut(usize, Vec3, f64)) {
        let qi = q.get(i);
        let (all, sigma) = (q.slices(), self.spec.sigma);
        let mut w = [0.0; PAIR_BLOCK];
        for start in (0..q.len()).step_by(PAIR_BLOCK) {
            let b = all.range(start..(start + PAIR_BLOCK).min(q.len()));
            let w = &mut w[..b.len()];
            match kernel {
                Kernel::Constant => w.fill(sigma),
                Kernel::CuckerSmale { beta } => {
                    // |q_i - q_j|² = |q_j - q_i|² bit for bit (negation is exact).
                    for (k, x) in w.iter_mut().enumerate() {
                        let d = qi - b.get(k);
                        *x = 1.0 + dot(&d, &d);
                    }
                    // pow(x, β) for the block at once (det_math::pow's bits), so that it
                    // vectorises.
                    det_math::pow_each(w, beta);
                    for x in w.iter_mut() {
                        *x = sigma / *x;
                    }
                }
            }
            for (k, &wk) in w.iter().enumerate() {
                visit(start + k, b.get(k), wk);
            }
        }
    }
}

/// Agents per block of kernel weights ([`Model::for_pair_blocks`]): on the stack, in L1.
const PAIR_BLOCK: usize = 64;

/// The mean-field cooperation `σ(|q|² q̄ - <q, q̄> q)` (`f.mean` holds `σ q̄`).
#[inline(always)]
fn mean_field_sphere(q: &Vec3, f: &Shared) -> Vec3 {
    f.mean * dot(q, q) - q * dot(q, &f.mean)
}

/// `Sᵀ x` for the frame columns `s`.
#[inline(always)]
fn frame_transpose_mul(s: &[Vec3; 3], x: &Vec3) -> Vec3 {
    Vec3::new(dot(&s[0], x), dot(&s[1], x), dot(&s[2], x))
}

/// The right-hand side of one agent in the mean field on the sphere, for the law
/// `ControlLaw::from_code(LAW)`, with the radial feedback if `K0`: constants at compile time, so
/// that the vectorised loops built on it ([`local_sphere`], and the fused stage passes of the
/// integration) have no branches.
#[derive(Clone, Copy)]
pub(crate) struct LocalAgent<'a, const LAW: u8, const K0: bool> {
    model: &'a Model,
    f: &'a Shared,
}

impl<const LAW: u8, const K0: bool> LocalAgent<'_, LAW, K0> {
    /// The acceleration of the agent at `q` with velocity `p`, and its `|v|²` in the moving frame.
    #[inline(always)]
    pub(crate) fn at(&self, q: Vec3, p: Vec3) -> (Vec3, f64) {
        let (model, f) = (self.model, self.f);
        let steering = Steering { law: ControlLaw::from_code(LAW), k0: if K0 { Some(model.spec.k0) } else { None } };
        let coupling = Coupling { cooperation: mean_field_sphere(&q, f), flocking: None };
        model.sphere_terms(steering, &q, &p, f, coupling)
    }
}

/// A loop over local-sphere agents, run by [`Model::local_loop`] with the model's
/// [`LocalAgent`] (a trait with a generic method, which a closure cannot be).
pub(crate) trait LocalLoop {
    /// What the loop returns.
    type Output;
    /// Runs the loop.
    fn run<const LAW: u8, const K0: bool>(self, agent: LocalAgent<'_, LAW, K0>) -> Self::Output;
}

/// The accelerations of a block of agents in the mean field on the sphere (`q`, `p`: the
/// block's positions and velocities): a loop without branches, compiled for each
/// [`crate::VectorUnit`].
#[inline(always)]
fn local_sphere_block<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    q: Slices<'_>,
    p: Slices<'_>,
    out: BlockOut<'_>,
) {
    let n = q.len();
    // Both slices cut to n: with equal known lengths the loop is vectorised whole, without a
    // scalar tail for the bounds of q.y and q.z (measured: 16–45 % of the kernel, 1 thread).
    let (q, p) = (q.range(0..n), p.range(0..n));
    let BlockOut { a: [ax, ay, az], e } = out;
    let (ax, ay, az, e) = (&mut ax[..n], &mut ay[..n], &mut az[..n], &mut e[..n]);
    for j in 0..n {
        let (a, k) = agent.at(q.get(j), p.get(j));
        ax[j] = a.x;
        ay[j] = a.y;
        az[j] = a.z;
        e[j] = k;
    }
}

multiversion!(fn local_sphere<const LAW: u8, const K0: bool>(
    agent: LocalAgent<'_, LAW, K0>,
    q: Slices<'_>,
    p: Slices<'_>,
    out: BlockOut<'_>,
) => local_sphere_block);

/// The printed law U1: `2<w,q>(q × p) + w' × q`.
#[inline(always)]
fn u1(w: &Vec3, w_dot: &Vec3, q: &Vec3, p: &Vec3) -> Vec3 {
    cross(q, p) * (2.0 * dot(w, q)) + cross(w_dot, q)
}

/// `Σ_{j≠i} (R_{x_j→x_i}(p_j) - p_i)` on the directions `x = q/|q|`.
fn flocking_sphere(i: usize, x: &[Vec3], p: &Vectors) -> Vec3 {
    let (xi, pi) = (x[i], p.get(i));
    let mut acc = Vec3::zeros();
    for (j, (xj, pj)) in x.iter().zip(p.iter()).enumerate() {
        if j != i {
            acc += rotate_rodrigues(xj, &xi, &pj) - pi;
        }
    }
    acc
}
