//! # sim-core: target tracking on the unit sphere
//!
//! The model of Choi, Kwon and Seo, *Multi-agent system for target tracking on a sphere and its
//! asymptotic behavior*, as a library with no IO and no clock (the spec is `MODEL.md`).
//!
//! - [`ModelSpec`] → [`Model::new`] validates the parameters once; [`Model::derivative`] is the
//!   right-hand side: target on S² (or R³) driven by `u_γ`, and every agent term (centripetal,
//!   cooperative control through the mean field or a distance [`Kernel`], bonding `c_q`, velocity
//!   alignment `c_p` through the operator P, flocking ψ through Rodrigues' R, feedback `k0`, and the
//!   [`ControlLaw`]s `none`, `paper` and `exact`).
//! - [`State`] holds the target and the agents (by component: [`Vectors`]) and the moving frame of Section 5.1; the RK4
//!   stage buffers live apart, in the [`World`]'s integrator (one of two [`Schedule`]s).
//! - [`World`] is a run: `t = step · dt` from an integer step counter; [`World::step`] cannot fail.
//! - [`Scenario`] turns a TOML scenario plus `--set` overrides into a world, [`scenario::BUILTIN`]
//!   holds the paper's Section 6.
//! - [`Metrics`], [`Prediction`] and [`fit_decay_rate`] measure a run against the theory.
//! - The bits of a run are the same on any number of threads, any [`VectorUnit`] and any x86-64
//!   CPU: [`det_math`] holds the transcendental functions, [`golden`] the manifest that pins them.
//!
//! ```
//! use sim_core::{scenario, Metrics, Scenario};
//! let text = scenario::builtin("paper-complete-exact").unwrap();
//! let sc = Scenario::parse(text, &["c_p=0.5".to_string()], None)?;
//! let mut world = sc.world()?;
//! world.step_n(100);
//! let m = Metrics::of(world.model().spec(), world.state());
//! assert!(m.d.is_finite() && world.time() == 1.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod det_math;
mod diagnostics;
#[cfg(test)]
mod fuzz;
pub mod geometry;
pub mod golden;
pub mod hash;
pub mod init;
mod integration;
mod model;
mod parallel;
pub mod records;
pub mod scenario;
mod simd;
mod split;
mod state;
mod vectors;
mod world;

pub use diagnostics::{fit_decay_rate, DecayFit, Eigenvalue, Metrics, Prediction};
pub use integration::{Schedule, UnknownSchedule, STREAMING_FROM};
pub use model::{ControlLaw, Cooperation, Geometry, Kernel, Model, ModelSpec, ParamsError, TargetLaw};
pub use parallel::ExecError;
pub use scenario::parsed::{Scenario, ScenarioError};
pub use simd::{VectorUnit, VectorUnitError};
pub use split::{Part, Peers};
pub use state::{Body, InitialMode, State, StateError, StateParts};
pub use vectors::Vectors;
pub use world::{StepConfig, World, WorldError};

/// A vector of R³ (position, velocity, angular velocity or control); [`geometry`] holds the
/// operators on it.
pub type Vec3 = nalgebra::Vector3<f64>;
