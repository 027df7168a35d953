//! The state of a run: the target and the agents (by component, see [`Vectors`]), plus the moving frame of Section 5.1 that
//! is integrated alongside as a diagnostic. Scratch memory lives elsewhere (the integrator's `Rk4`).

use crate::geometry::{dot, project_pair};
use crate::vectors::Vectors;
use crate::Vec3;
use thiserror::Error;

/// Position and velocity of one body.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Body {
    /// Position q.
    pub q: Vec3,
    /// Velocity p.
    pub p: Vec3,
}

/// Everything RK4 integrates. The same type holds a derivative `dy` in the integrator's buffers.
///
/// Its fields are read through accessors and written only by validated constructors
/// ([`State::new`], [`State::from_parts`]) and by the integrator, so a `State` a user holds has
/// one velocity per position and finite values. To change one, take its [`State::to_parts`],
/// edit them and build it again.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// The target (γ-agent).
    pub(crate) target: Body,
    /// Agent positions q_i.
    pub(crate) q: Vectors,
    /// Agent velocities p_i.
    pub(crate) p: Vectors,
    /// The columns of the moving frame S (`S' = W S`, `S(0) = I`); a diagnostic only.
    pub(crate) frame: [Vec3; 3],
    /// `∫ 2 c_p E_k dt`, the energy dissipated by velocity alignment; a diagnostic only.
    pub(crate) dissipated: f64,
    /// The target's position in the moving frame, `x_γ = q_γ(0)`. Not integrated.
    pub(crate) anchor: Vec3,
}

/// Every part of a [`State`], for [`State::from_parts`]: a state saved or received whole (a save
/// file, a snapshot), moving frame and dissipated energy included.
#[derive(Debug, Clone, PartialEq)]
pub struct StateParts {
    /// The target (γ-agent).
    pub target: Body,
    /// Agent positions q_i.
    pub q: Vec<Vec3>,
    /// Agent velocities p_i, one per position.
    pub p: Vec<Vec3>,
    /// The columns of the moving frame S.
    pub frame: [Vec3; 3],
    /// The energy dissipated by velocity alignment so far.
    pub dissipated: f64,
    /// The target's position in the moving frame.
    pub anchor: Vec3,
}

/// How initial data are put on the tangent bundle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitialMode {
    /// `q ← q/|q|`, then `p ← p - <p,q> q`, for the target and every agent (MODEL.md §5).
    Projected,
    /// Verbatim.
    Raw,
}

/// Initial data that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum StateError {
    /// No agents.
    #[error("the initial data has no agents")]
    NoAgents,
    /// Positions and velocities of different counts.
    #[error("{positions} agent positions but {velocities} velocities: give one p per q")]
    LengthMismatch {
        /// The number of positions.
        positions: usize,
        /// The number of velocities.
        velocities: usize,
    },
    /// A NaN or infinite component.
    #[error("{body} {field} has a non-finite component")]
    NonFinite {
        /// `target` or `agent <i>`.
        body: String,
        /// `q` or `p`.
        field: &'static str,
    },
    /// A zero position, which has no direction on the sphere.
    #[error("{body} q is the zero vector (a position must have a direction)")]
    ZeroPosition {
        /// `target` or `agent <i>`.
        body: String,
    },
}

impl State {
    /// A state from initial data, validated and treated according to `mode`.
    pub fn new(target: Body, q: Vec<Vec3>, p: Vec<Vec3>, mode: InitialMode) -> Result<Self, StateError> {
        if q.is_empty() {
            return Err(StateError::NoAgents);
        }
        Self::of_part(target, q, p, mode)
    }

    /// [`State::new`] for one part of a split run's agents, which may hold none (more parts
    /// than chunks). Each body is checked and projected on its own, so a part's agents are
    /// those of the whole state's.
    pub(crate) fn of_part(target: Body, q: Vec<Vec3>, p: Vec<Vec3>, mode: InitialMode) -> Result<Self, StateError> {
        if q.len() != p.len() {
            return Err(StateError::LengthMismatch { positions: q.len(), velocities: p.len() });
        }
        let mut state = State {
            target,
            q: Vectors::from(&q[..]),
            p: Vectors::from(&p[..]),
            frame: [Vec3::x(), Vec3::y(), Vec3::z()],
            dissipated: 0.0,
            anchor: Vec3::zeros(),
        };
        // Projection divides by |q|, so it needs a direction; the sphere model needs one anyway
        // and checks it in `World::new`.
        let projected = mode == InitialMode::Projected;
        state.for_each_body(|name, body_q, body_p| check_body(name, body_q, body_p, projected))?;
        if projected {
            state.project();
        }
        state.anchor = state.target.q;
        Ok(state)
    }

    /// A state from all of its parts, validated like [`State::new`] (agents, one p per q, finite
    /// values, and with [`InitialMode::Projected`] a direction for every position, which is then
    /// projected); the moving frame, the dissipated energy and the anchor must be finite and are
    /// kept verbatim. [`InitialMode::Raw`] keeps off-sphere data as they are.
    pub fn from_parts(parts: StateParts, mode: InitialMode) -> Result<Self, StateError> {
        let StateParts { target, q, p, frame, dissipated, anchor } = parts;
        let mut state = State::new(target, q, p, mode)?;
        let finite = |v: &Vec3| v.iter().all(|x| x.is_finite());
        if !frame.iter().all(finite) {
            return Err(StateError::NonFinite { body: "moving frame".to_string(), field: "S" });
        }
        if !dissipated.is_finite() {
            return Err(StateError::NonFinite { body: "dissipated energy".to_string(), field: "value" });
        }
        if !finite(&anchor) {
            return Err(StateError::NonFinite { body: "anchor".to_string(), field: "x_γ" });
        }
        state.frame = frame;
        state.dissipated = dissipated;
        state.anchor = anchor;
        Ok(state)
    }

    /// Checks a state built elsewhere as [`State::from_parts`] would (one p per q, every value
    /// finite; `need_direction`: no zero position).
    pub(crate) fn validate(&self, need_direction: bool) -> Result<(), StateError> {
        if self.q.len() != self.p.len() {
            return Err(StateError::LengthMismatch { positions: self.q.len(), velocities: self.p.len() });
        }
        self.for_each_body(|name, q, p| check_body(name, q, p, need_direction))?;
        let finite = |v: &Vec3| v.iter().all(|x| x.is_finite());
        if !self.frame.iter().all(finite) || !self.dissipated.is_finite() || !finite(&self.anchor) {
            return Err(StateError::NonFinite {
                body: "the moving frame".to_string(),
                field: "S, dissipated or anchor",
            });
        }
        Ok(())
    }

    /// The target (γ-agent).
    pub fn target(&self) -> &Body {
        &self.target
    }

    /// The agents' positions q_i.
    pub fn q(&self) -> &Vectors {
        &self.q
    }

    /// The agents' velocities p_i.
    pub fn p(&self) -> &Vectors {
        &self.p
    }

    /// The columns of the moving frame S (`S' = W S`, `S(0) = I`), integrated as a diagnostic.
    pub fn frame(&self) -> &[Vec3; 3] {
        &self.frame
    }

    /// `∫ 2 c_p E_k dt`, the energy dissipated by velocity alignment so far (a diagnostic).
    pub fn dissipated(&self) -> f64 {
        self.dissipated
    }

    /// The target's position in the moving frame, `x_γ = q_γ(0)`.
    pub fn anchor(&self) -> Vec3 {
        self.anchor
    }

    /// Every part, copied out (for a save file, or to build an edited state with
    /// [`State::from_parts`]).
    pub fn to_parts(&self) -> StateParts {
        StateParts {
            target: self.target,
            q: self.q.iter().collect(),
            p: self.p.iter().collect(),
            frame: self.frame,
            dissipated: self.dissipated,
            anchor: self.anchor,
        }
    }

    /// The same target, frame and dissipated energy with no agents (to put agents in).
    pub(crate) fn clone_without_agents(&self) -> Self {
        self.with_agents(0..0)
    }

    /// The same target, frame and dissipated energy with the agents `agents` only (a part's).
    pub(crate) fn with_agents(&self, agents: std::ops::Range<usize>) -> Self {
        let cut = |v: &Vectors| Vectors::from(&v.to_vec()[agents.clone()]);
        State {
            target: self.target,
            q: cut(&self.q),
            p: cut(&self.p),
            frame: self.frame,
            dissipated: self.dissipated,
            anchor: self.anchor,
        }
    }

    /// A zeroed buffer of `n` agents (for derivatives and RK4 stages).
    pub(crate) fn zeros_like(n: usize) -> Self {
        State {
            target: Body::default(),
            q: Vectors::zeros(n),
            p: Vectors::zeros(n),
            frame: [Vec3::zeros(); 3],
            dissipated: 0.0,
            anchor: Vec3::zeros(),
        }
    }

    /// The number of agents.
    pub fn n(&self) -> usize {
        self.q.len()
    }

    /// `Sᵀ x`.
    #[inline(always)]
    pub fn frame_transpose_mul(&self, x: &Vec3) -> Vec3 {
        Vec3::new(dot(&self.frame[0], x), dot(&self.frame[1], x), dot(&self.frame[2], x))
    }

    /// Projects the target and every agent back onto the sphere (the integrator's option).
    pub(crate) fn project(&mut self) {
        project_pair(&mut self.target.q, &mut self.target.p);
        for i in 0..self.n() {
            let (mut q, mut p) = (self.q.get(i), self.p.get(i));
            project_pair(&mut q, &mut p);
            self.q.set(i, q);
            self.p.set(i, p);
        }
    }

    /// Whether every component of the motion is finite.
    pub fn is_finite(&self) -> bool {
        let ok = |v: &Vec3| v.iter().all(|x| x.is_finite());
        ok(&self.target.q) && ok(&self.target.p) && self.q.iter().all(|q| ok(&q)) && self.p.iter().all(|p| ok(&p))
    }

    /// Visits the target, then every agent in index order, stopping at the first error.
    fn for_each_body<E>(&self, mut f: impl FnMut(&dyn Fn() -> String, &Vec3, &Vec3) -> Result<(), E>) -> Result<(), E> {
        f(&|| "target".to_string(), &self.target.q, &self.target.p)?;
        for (i, (q, p)) in self.q.iter().zip(self.p.iter()).enumerate() {
            f(&|| format!("agent {i}"), &q, &p)?;
        }
        Ok(())
    }
}

fn check_body(name: &dyn Fn() -> String, q: &Vec3, p: &Vec3, need_direction: bool) -> Result<(), StateError> {
    if !q.iter().all(|x| x.is_finite()) {
        return Err(StateError::NonFinite { body: name(), field: "q" });
    }
    if !p.iter().all(|x| x.is_finite()) {
        return Err(StateError::NonFinite { body: name(), field: "p" });
    }
    if need_direction && dot(q, q) == 0.0 {
        return Err(StateError::ZeroPosition { body: name() });
    }
    Ok(())
}
