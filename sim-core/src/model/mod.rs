//! The model of MODEL.md: its parameters and their validation (here), and the right-hand side
//! of one agent, every force term and control law on S² (§1–§2) and on the flat R³ comparison
//! model (§3), in the crate-private `agents`. How the agents are stepped, in which blocks and in
//! which summation order, is the crate-private `integration`'s; the model knows nothing of it.

mod agents;
mod pairs;
mod tile;

pub(crate) use agents::{BlockOut, LocalAgent, LocalLoop, Small, Stage};
pub(crate) use pairs::PairSums;

use crate::det_math;
use crate::Vec3;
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
    pub(crate) fn chunk(&self) -> usize {
        chunk_for(self.spec.n, self.spec.cooperation, self.spec.psi)
    }

    /// Whether a part of a run split across processes holds only the agents it integrates
    /// ([`crate::Part::held`]): its agents couple only through sums over all of them, in chunks
    /// of 1024; the others' agents each sum over all the others.
    pub(crate) fn holds_part(&self) -> bool {
        self.chunk() == crate::parallel::CHUNK
    }

    /// Whether the agents' accelerations depend only on each agent and the stage's shared
    /// quantities (the mean field on the sphere without flocking), see
    /// [`crate::integration::streaming`].
    pub(crate) fn is_local_sphere(&self) -> bool {
        let s = &self.spec;
        s.geometry == Geometry::Sphere && s.cooperation == Cooperation::MeanField && s.psi == 0.0
    }
}

/// [`Model::chunk`] of a model of `n` agents with this cooperation and flocking weight `psi`
/// (for a scenario that is not yet a model).
pub(crate) fn chunk_for(n: usize, cooperation: Cooperation, psi: f64) -> usize {
    let quadratic = psi != 0.0 || matches!(cooperation, Cooperation::Pairwise(_));
    if quadratic {
        (n / 64).clamp(4, crate::parallel::PAIRWISE_CHUNK)
    } else {
        crate::parallel::CHUNK
    }
}
