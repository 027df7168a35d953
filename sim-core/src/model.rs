//! Parameters, force terms and control laws of the model on S² (MODEL.md §1–§2) and of the flat
//! R³ comparison model (§3), as one right-hand side `f(t, y)`.

use crate::det_math;
use crate::geometry::{cross, dot, rotate_p, rotate_rodrigues, Vec3};
use crate::parallel::{n_chunks, Exec};
use crate::simd::{multiversion, CheckedUnit};
use crate::state::State;
use crate::vectors::{Slices, Vectors};
use std::ops::Range;
use thiserror::Error;

/// Which space the bodies live in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Geometry {
    /// The unit sphere S² with the paper's projected forces (main1).
    Sphere,
    /// The flat R³ comparison model of Section 2.3.
    Flat,
}

/// The extra control `U_i` (sphere) or `u_i` (flat) of every agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlLaw {
    /// `U_i = 0` (U2): practical rendezvous; on the flat model `u_i = 0`.
    None,
    /// U1 exactly as printed: `2<w_γ,q_i>(q_i × p_i) + w_γ' × q_i`.
    Paper,
    /// U1 corrected by erratum E1: the printed law minus `<w_γ,q_i>(w_γ - <w_γ,q_i> q_i/|q_i|²)`.
    Exact,
    /// Flat model only: `u_i = u_γ`, the agents know the target's acceleration.
    MatchTarget,
}

/// How the cooperative control weights the pairs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cooperation {
    /// Constant σ through the mean position `q̄`: O(N), the form the theorems use.
    MeanField,
    /// A distance kernel `σ_ij = σ(|q_i - q_j|²)` summed over all pairs: O(N²).
    Pairwise(Kernel),
}

/// A distance kernel `σ(r²)`, scaled by the model's `sigma` (κ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kernel {
    /// `σ(r²) = κ`, evaluated pair by pair (the reference for the kernel path).
    Constant,
    /// Cucker–Smale: `σ(r²) = κ / (1 + r²)^β`.
    CuckerSmale {
        /// The decay exponent β ≥ 0.
        beta: f64,
    },
}

/// The target's control input `u_γ(t)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetLaw {
    /// The paper's `u_γ(t) = a (cos t, sin t, 1)`, evaluated at every RK4 stage time.
    Periodic {
        /// The amplitude a.
        a: f64,
    },
    /// A constant `u_γ`.
    Constant(Vec3),
    /// Taken from outside (commands) and held constant over each step (zero-order hold).
    External,
}

/// The model's parameters as given, before validation.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Sphere or flat comparison model.
    pub geometry: Geometry,
    /// The number of agents N.
    pub n: usize,
    /// The cooperative coupling σ (κ for a kernel).
    pub sigma: f64,
    /// Mean-field constant σ or a pairwise kernel.
    pub cooperation: Cooperation,
    /// Bonding to the target, c_q.
    pub c_q: f64,
    /// Velocity alignment with the target, c_p.
    pub c_p: f64,
    /// Flocking strength ψ (0 switches the O(N²) term off).
    pub psi: f64,
    /// Radial feedback k0 (0 switches it off; sphere only).
    pub k0: f64,
    /// The agents' extra control law.
    pub law: ControlLaw,
    /// The target's input.
    pub target_law: TargetLaw,
}

/// A parameter that cannot be used, naming the field to fix.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ParamsError {
    /// N = 0.
    #[error("n must be at least 1 (the model needs agents)")]
    NoAgents,
    /// A NaN or infinite parameter.
    #[error("{field} must be a finite number, got {value}")]
    NonFinite {
        /// The parameter's scenario key.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A parameter that must not be negative.
    #[error("{field} must be ≥ 0, got {value}")]
    Negative {
        /// The parameter's scenario key.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A control law that does not exist for the geometry.
    #[error("law `{law}` is not defined for model `{geometry}` (use {allowed})")]
    LawNotForGeometry {
        /// The law's name.
        law: &'static str,
        /// The geometry's name.
        geometry: &'static str,
        /// The laws that are allowed.
        allowed: &'static str,
    },
    /// The radial feedback only makes sense on the sphere.
    #[error("k0 (radial feedback) applies only to model = \"sphere\", got k0 = {k0}")]
    FeedbackOnFlat {
        /// The offending value.
        k0: f64,
    },
}

impl Geometry {
    /// The scenario name of the geometry.
    pub fn name(self) -> &'static str {
        match self {
            Geometry::Sphere => "sphere",
            Geometry::Flat => "flat",
        }
    }
}

impl ControlLaw {
    /// The law as a const generic parameter of the vectorised agent loop.
    const fn code(self) -> u8 {
        match self {
            ControlLaw::None => 0,
            ControlLaw::Paper => 1,
            ControlLaw::Exact => 2,
            ControlLaw::MatchTarget => 3,
        }
    }

    const fn from_code(code: u8) -> Self {
        match code {
            0 => ControlLaw::None,
            1 => ControlLaw::Paper,
            2 => ControlLaw::Exact,
            _ => ControlLaw::MatchTarget,
        }
    }

    /// The scenario name of the law.
    pub fn name(self) -> &'static str {
        match self {
            ControlLaw::None => "none",
            ControlLaw::Paper => "paper",
            ControlLaw::Exact => "exact",
            ControlLaw::MatchTarget => "target",
        }
    }
}

impl TargetLaw {
    /// `u_γ(t)`; `held` is the input in force for [`TargetLaw::External`].
    #[inline]
    pub fn input(&self, t: f64, held: &Vec3) -> Vec3 {
        match *self {
            TargetLaw::Periodic { a } => Vec3::new(a * det_math::cos(t), a * det_math::sin(t), a),
            TargetLaw::Constant(u) => u,
            TargetLaw::External => *held,
        }
    }
}

/// Validated parameters and the right-hand side of the ODE.
#[derive(Debug, Clone)]
pub struct Model {
    spec: ModelSpec,
    inv_n: f64,
}

/// Per-stage working memory of the right-hand side: the directions `q/|q|` for the flocking term and
/// the per-chunk partials of every reduction (see [`crate::parallel`]).
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    pub(crate) directions: Vec<Vec3>,
    sums: Vec<Vec3>,
    pub(crate) kinetic: Vec<f64>,
}

impl Scratch {
    /// Scratch for `n` agents in chunks of `chunk` (see [`Model::chunk`]).
    pub(crate) fn new(n: usize, chunk: usize) -> Self {
        let k = n_chunks(n, chunk);
        Scratch { directions: vec![Vec3::zeros(); n], sums: vec![Vec3::zeros(); k], kinetic: vec![0.0; k] }
    }
}

/// One RK4 stage's shared quantities (see [`Model::prepare`]).
pub(crate) struct Stage {
    f: Shared,
    target_accel: Vec3,
    sphere: bool,
}

impl Stage {
    /// Sets the mean field from the sum of the stage's positions ([`combine_chunk_sums`]):
    /// `σ q̄` on the sphere, `q̄` on the flat model.
    pub(crate) fn set_mean_of_sum(&mut self, model: &Model, sum: Vec3) {
        let mean = sum / model.n() as f64;
        self.f.mean = if self.sphere { mean * model.spec.sigma } else { mean };
    }
}

/// Agents per [`Block`] (a multiple of [`KINETIC_LANES`]): long enough for the vector loop,
/// short enough that zeroing a block (once per chunk) costs little when N is small.
pub(crate) const BLOCK: usize = 64;

/// Independent partial sums of the kinetic term (see [`KineticLanes`]).
const KINETIC_LANES: usize = 8;

/// The kinetic sum of a chunk's blocks in [`KINETIC_LANES`] lanes: agent `j` of the chunk adds to
/// lane `j mod 8`, and the lanes are combined pairwise. A fixed order (the bits depend neither on
/// the threads nor on the vector unit) that vectorises, where one running sum would be a chain
/// of dependent additions.
#[derive(Default)]
pub(crate) struct KineticLanes([f64; KINETIC_LANES]);

impl KineticLanes {
    /// Adds the kinetic terms of a block (every block but a chunk's last is full).
    #[inline(always)]
    pub(crate) fn add(&mut self, block: &Block) {
        let mut e = block.e[..block.len].chunks_exact(KINETIC_LANES);
        for c in &mut e {
            for (lane, x) in self.0.iter_mut().zip(c) {
                *lane += x;
            }
        }
        for (lane, x) in self.0.iter_mut().zip(e.remainder()) {
            *lane += x;
        }
    }

    /// The lanes combined: `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`.
    pub(crate) fn total(&self) -> f64 {
        let [a, b, c, d, e, f, g, h] = self.0;
        ((a + b) + (c + d)) + ((e + f) + (g + h))
    }
}

/// The accelerations and kinetic terms of up to [`BLOCK`] consecutive agents: the stage's
/// derivative, short-lived and small enough to stay in L1.
pub(crate) struct Block {
    ax: [f64; BLOCK],
    ay: [f64; BLOCK],
    az: [f64; BLOCK],
    e: [f64; BLOCK],
    /// The number of agents in it.
    len: usize,
}

impl Block {
    pub(crate) fn new() -> Self {
        Block { ax: [0.0; BLOCK], ay: [0.0; BLOCK], az: [0.0; BLOCK], e: [0.0; BLOCK], len: 0 }
    }

    /// The accelerations' components.
    pub(crate) fn a(&self) -> [&[f64]; 3] {
        [&self.ax[..self.len], &self.ay[..self.len], &self.az[..self.len]]
    }

    fn set(&mut self, j: usize, a: Vec3, e: f64) {
        self.ax[j] = a.x;
        self.ay[j] = a.y;
        self.az[j] = a.z;
        self.e[j] = e;
    }

    pub(crate) fn get(&self, j: usize) -> Vec3 {
        Vec3::new(self.ax[j], self.ay[j], self.az[j])
    }
}

/// The derivatives of the few non-agent variables.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Small {
    pub(crate) target: crate::state::Body,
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

fn finite(field: &'static str, value: f64) -> Result<f64, ParamsError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ParamsError::NonFinite { field, value })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<f64, ParamsError> {
    finite(field, value)?;
    if value < 0.0 {
        Err(ParamsError::Negative { field, value })
    } else {
        Ok(value)
    }
}

impl Model {
    /// Validates every parameter once, so that [`Model::derivative`] cannot fail.
    pub fn new(spec: ModelSpec) -> Result<Self, ParamsError> {
        if spec.n == 0 {
            return Err(ParamsError::NoAgents);
        }
        non_negative("sigma", spec.sigma)?;
        non_negative("c_q", spec.c_q)?;
        non_negative("c_p", spec.c_p)?;
        non_negative("psi", spec.psi)?;
        non_negative("k0", spec.k0)?;
        if let Cooperation::Pairwise(Kernel::CuckerSmale { beta }) = spec.cooperation {
            non_negative("beta", beta)?;
        }
        match spec.target_law {
            TargetLaw::Periodic { a } => {
                finite("a", a)?;
            }
            TargetLaw::Constant(u) => {
                for x in u.iter() {
                    finite("u", *x)?;
                }
            }
            TargetLaw::External => {}
        }
        let law_ok = match spec.geometry {
            Geometry::Sphere => spec.law != ControlLaw::MatchTarget,
            Geometry::Flat => matches!(spec.law, ControlLaw::None | ControlLaw::MatchTarget),
        };
        if !law_ok {
            return Err(ParamsError::LawNotForGeometry {
                law: spec.law.name(),
                geometry: spec.geometry.name(),
                allowed: match spec.geometry {
                    Geometry::Sphere => "\"none\", \"paper\" or \"exact\"",
                    Geometry::Flat => "\"none\" or \"target\"",
                },
            });
        }
        if spec.geometry == Geometry::Flat && spec.k0 != 0.0 {
            return Err(ParamsError::FeedbackOnFlat { k0: spec.k0 });
        }
        let inv_n = 1.0 / spec.n as f64;
        Ok(Model { spec, inv_n })
    }

    /// The validated parameters.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// The number of agents N.
    pub fn n(&self) -> usize {
        self.spec.n
    }

    /// Agents per chunk of parallel work: small when every agent sums over all the others, and
    /// smaller still for few agents, so that even N = 100 makes enough chunks (25) to share
    /// evenly between threads. It depends on the model only, never on the threads.
    pub fn chunk(&self) -> usize {
        let quadratic = self.spec.psi != 0.0 || matches!(self.spec.cooperation, Cooperation::Pairwise(_));
        if quadratic {
            (self.spec.n / 64).clamp(4, crate::parallel::PAIRWISE_CHUNK)
        } else {
            crate::parallel::CHUNK
        }
    }

    /// The right-hand side `f(y)` for the input `u = u_γ(t)`, on the calling thread (for tests
    /// and analysis: it allocates its result and working memory; the integrator never calls it).
    ///
    /// The result also holds the moving frame's `S' = W S` and the dissipation rate `2 c_p E_k`
    /// (MODEL.md §6); these are diagnostics and never feed back into the motion. The integrator
    /// fuses the same per-agent code with its stage updates (see [`crate::integrator`]), so the bits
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
        let stage = self.prepare(u, y, scratch, exec);
        let Scratch { directions, kinetic, .. } = scratch;
        let directions: &[Vec3] = directions;
        let chunk = self.chunk();
        exec.map_chunks(chunk, (&mut dy.q, &mut dy.p), kinetic, |c, (mut dq, mut dp)| {
            let base = c * chunk;
            self.for_blocks(&stage, y, base..base + dq.len(), directions, exec.checked_unit(), |start, block, len| {
                for j in 0..len {
                    dq.set(start + j, y.p.get(base + start + j));
                    dp.set(start + j, block.get(j));
                }
            })
        });
        let small = self.small_derivative(y, &stage, kinetic);
        dy.target = small.target;
        dy.frame = small.frame;
        dy.dissipated = small.dissipated;
    }

    /// What every agent of one stage needs: the target's motion, w_γ, w_γ', the means (computed
    /// here, in chunks) and, for flocking, the directions `q/|q|` (in `scratch`).
    pub(crate) fn prepare(&self, u: &Vec3, y: &State, scratch: &mut Scratch, exec: &Exec) -> Stage {
        debug_assert_eq!(y.n(), self.spec.n);
        let mut stage = self.stage_frame(u, y);
        let s = &self.spec;
        let sphere = stage.sphere;
        let Scratch { directions, sums, .. } = scratch;
        if s.cooperation == Cooperation::MeanField {
            stage.set_mean_of_sum(self, chunked_sum(exec, self.chunk(), &y.q, sums));
        }
        if s.psi != 0.0 && !sphere {
            stage.f.mean_p = chunked_sum(exec, self.chunk(), &y.p, sums) / y.n() as f64;
        }
        if s.psi != 0.0 && sphere {
            // O(N) against the O(N²) flocking sum it serves: serial is fine.
            for (x, q) in directions.iter_mut().zip(y.q.iter()) {
                *x = q / dot(&q, &q).sqrt();
            }
        }
        stage
    }

    /// Whether the agents' accelerations depend only on each agent and the stage's shared
    /// quantities (the mean field on the sphere without flocking), see [`crate::streaming`].
    pub(crate) fn is_local_sphere(&self) -> bool {
        let s = &self.spec;
        s.geometry == Geometry::Sphere && s.cooperation == Cooperation::MeanField && s.psi == 0.0
    }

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

    /// The accelerations of one block of agents at positions `q` and velocities `p` on a
    /// local-sphere stage ([`Model::is_local_sphere`]): one branch-free loop per law and radial
    /// feedback, on `vector_unit`.
    #[inline(always)]
    pub(crate) fn local_block(
        &self,
        stage: &Stage,
        q: Slices<'_>,
        p: Slices<'_>,
        vector_unit: CheckedUnit,
        out: &mut Block,
    ) {
        debug_assert!(self.is_local_sphere());
        const NONE: u8 = ControlLaw::None.code();
        const PAPER: u8 = ControlLaw::Paper.code();
        const EXACT: u8 = ControlLaw::Exact.code();
        let (f, u) = (&stage.f, vector_unit);
        match (self.spec.law, self.spec.k0 != 0.0) {
            (ControlLaw::None | ControlLaw::MatchTarget, false) => local_sphere::<NONE, false>(u, self, f, q, p, out),
            (ControlLaw::None | ControlLaw::MatchTarget, true) => local_sphere::<NONE, true>(u, self, f, q, p, out),
            (ControlLaw::Paper, false) => local_sphere::<PAPER, false>(u, self, f, q, p, out),
            (ControlLaw::Paper, true) => local_sphere::<PAPER, true>(u, self, f, q, p, out),
            (ControlLaw::Exact, false) => local_sphere::<EXACT, false>(u, self, f, q, p, out),
            (ControlLaw::Exact, true) => local_sphere::<EXACT, true>(u, self, f, q, p, out),
        }
    }

    /// Computes the accelerations of the agents `range` of `y`, [`BLOCK`] at a time, hands each
    /// block to `visit(offset in range, block, length)`, and returns the kinetic sum over the
    /// range, in the one summation order of [`KineticLanes`].
    #[inline(always)]
    pub(crate) fn for_blocks(
        &self,
        stage: &Stage,
        y: &State,
        range: Range<usize>,
        directions: &[Vec3],
        vector_unit: CheckedUnit,
        mut visit: impl FnMut(usize, &Block, usize),
    ) -> f64 {
        let mut block = Block::new();
        let mut kinetic = KineticLanes::default();
        for start in range.clone().step_by(BLOCK) {
            let end = (start + BLOCK).min(range.end);
            let len = end - start;
            // Each agent depends only on itself and `stage.f`: one branch-free, vectorised loop.
            if self.is_local_sphere() {
                let (q, p) = (y.q.slices().range(start..end), y.p.slices().range(start..end));
                self.local_block(stage, q, p, vector_unit, &mut block);
            } else {
                block.len = len;
                for (j, i) in (start..end).enumerate() {
                    let (a, e) = self.agent(i, y, stage, directions);
                    block.set(j, a, e);
                }
            }
            visit(start - range.start, &block, len);
            kinetic.add(&block);
        }
        kinetic.total()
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
    /// chunk partials of the kinetic sum (combined in chunk order).
    pub(crate) fn small_derivative(&self, y: &State, stage: &Stage, kinetic: &[f64]) -> Small {
        let mut total = 0.0;
        for k in kinetic {
            total += k;
        }
        let w = stage.f.w;
        Small {
            target: crate::state::Body { q: y.target.p, p: stage.target_accel },
            frame: [cross(&w, &y.frame[0]), cross(&w, &y.frame[1]), cross(&w, &y.frame[2])],
            dissipated: self.dissipation_rate(total),
        }
    }

    /// `2 c_p E_k` with `E_k = (1/2N) Σ |v_i|²`, from the kinetic sum `Σ |v_i|²`.
    pub(crate) fn dissipation_rate(&self, kinetic_total: f64) -> f64 {
        self.spec.c_p * kinetic_total * self.inv_n
    }

    /// The acceleration of agent `i` on the sphere and its `|v_i|²` in the moving frame.
    #[inline(always)]
    fn sphere_agent(&self, i: usize, y: &State, f: &Shared, directions: &[Vec3]) -> (Vec3, f64) {
        let s = &self.spec;
        let (q, p) = (y.q.get(i), y.p.get(i));
        let cooperation = match s.cooperation {
            Cooperation::MeanField => mean_field_sphere(&q, f),
            Cooperation::Pairwise(kernel) => self.pairwise_sphere(kernel, i, &y.q),
        };
        let flocking = (s.psi != 0.0).then(|| flocking_sphere(i, directions, &y.p) * (s.psi * self.inv_n));
        self.sphere_terms(s.law, (s.k0 != 0.0).then_some(s.k0), &q, &p, f, cooperation, flocking)
    }

    /// Every term of an agent's acceleration on the sphere, given the terms that sum over the
    /// other agents, and its `|v|²` in the moving frame. `law` and `k0` are compile-time
    /// constants in the vectorised loop ([`local_sphere`]), so that it has no branches.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn sphere_terms(
        &self,
        law: ControlLaw,
        k0: Option<f64>,
        q: &Vec3,
        p: &Vec3,
        f: &Shared,
        cooperation: Vec3,
        flocking: Option<Vec3>,
    ) -> (Vec3, f64) {
        let s = &self.spec;
        let (q, p) = (*q, *p);
        let qq = dot(&q, &q);
        let mut a = q * (-dot(&p, &p) / qq);
        a += cooperation;
        a += (f.qg * qq - q * dot(&q, &f.qg)) * s.c_q;
        a += (rotate_p(&f.qg, &q, &f.pg) - p) * s.c_p;
        match law {
            ControlLaw::None | ControlLaw::MatchTarget => {}
            ControlLaw::Paper => a += u1(&f.w, &f.w_dot, &q, &p),
            ControlLaw::Exact => {
                let wq = dot(&f.w, &q);
                a += u1(&f.w, &f.w_dot, &q, &p) - (f.w - q * (wq / qq)) * wq;
            }
        }
        if let Some(flocking) = flocking {
            a += flocking;
        }
        if let Some(k0) = k0 {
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
    fn pairwise_sphere(&self, kernel: Kernel, i: usize, q: &Vectors) -> Vec3 {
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

    /// `(1/N) Σ_j σ_ij (q_j - q_i)`.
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
    /// loop and the kernel in a second, so that the distances vectorise and the power's libm
    /// calls run with nothing else live; the sums are the callers', in the order they always
    /// were, so the blocks change no bit.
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
                    for x in w.iter_mut() {
                        *x = sigma / det_math::pow(*x, beta);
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

/// The accelerations of a block of agents in the mean field on the sphere (`q`, `p`: the
/// block's positions and velocities), for the law `ControlLaw::from_code(LAW)`, with the
/// radial feedback if `K0`: a loop without branches, compiled for each [`crate::VectorUnit`].
#[inline(always)]
fn local_sphere_block<const LAW: u8, const K0: bool>(
    model: &Model,
    f: &Shared,
    q: Slices<'_>,
    p: Slices<'_>,
    out: &mut Block,
) {
    let n = q.len();
    out.len = n;
    // Both slices cut to n: with equal known lengths the loop is vectorised whole, without a
    // scalar tail for the bounds of q.y and q.z (measured: 16–45 % of the kernel, 1 thread).
    let (q, p) = (q.range(0..n), p.range(0..n));
    let (ax, ay, az, e) = (&mut out.ax[..n], &mut out.ay[..n], &mut out.az[..n], &mut out.e[..n]);
    let law = ControlLaw::from_code(LAW);
    let k0 = if K0 { Some(model.spec.k0) } else { None };
    for j in 0..n {
        let (qj, pj) = (q.get(j), p.get(j));
        let (a, k) = model.sphere_terms(law, k0, &qj, &pj, f, mean_field_sphere(&qj, f), None);
        ax[j] = a.x;
        ay[j] = a.y;
        az[j] = a.z;
        e[j] = k;
    }
}

multiversion!(fn local_sphere<const LAW: u8, const K0: bool>(
    model: &Model,
    f: &Shared,
    q: Slices<'_>,
    p: Slices<'_>,
    out: &mut Block,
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

/// The sum of the vectors: chunk sums in index order, combined in chunk order.
fn chunked_sum(exec: &Exec, chunk: usize, v: &Vectors, sums: &mut [Vec3]) -> Vec3 {
    let v = v.slices();
    exec.map_ranges(chunk, v.len(), sums, |range| {
        let v = v.range(range);
        let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
        for j in 0..v.len() {
            x += v.x[j];
            y += v.y[j];
            z += v.z[j];
        }
        Vec3::new(x, y, z)
    });
    combine_chunk_sums(&*sums)
}

/// Chunk sums combined in chunk order.
pub(crate) fn combine_chunk_sums<'a>(sums: impl IntoIterator<Item = &'a Vec3>) -> Vec3 {
    let mut total = Vec3::zeros();
    for s in sums {
        total += s;
    }
    total
}
