//! Scenario files (TOML, `deny_unknown_fields`) and `--set key=value` overrides, turned into a
//! validated model, initial state and run settings in one direction.

use crate::geometry::Vec3;
use crate::init::SplitMix64;
use crate::model::{ControlLaw, Cooperation, Geometry, Kernel, Model, ModelSpec, ParamsError, TargetLaw};
use crate::state::{Body, InitialMode, State, StateError};
use crate::world::{StepConfig, World, WorldError};
use serde::Deserialize;
use thiserror::Error;

/// A scenario as written in its TOML file. Keys use the paper's names where it has one.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// A short name (the file stem of the built-in ones).
    pub name: String,
    /// What the scenario reproduces.
    #[serde(default)]
    pub description: String,
    /// `sphere` (default) or `flat`.
    #[serde(default = "default_model")]
    pub(crate) model: GeometryKey,
    /// `none`, `paper`, `exact` (sphere) or `none`, `target` (flat).
    pub(crate) law: LawKey,
    /// The cooperative coupling σ (κ of a kernel).
    #[serde(default = "one")]
    pub sigma: f64,
    /// `mean-field` (default, O(N)), `constant` (pairwise, O(N²)) or `cucker-smale`.
    #[serde(default = "default_kernel")]
    pub(crate) kernel: KernelKey,
    /// The Cucker–Smale exponent β.
    #[serde(default)]
    pub beta: f64,
    /// Bonding to the target.
    pub c_q: f64,
    /// Velocity alignment with the target.
    pub c_p: f64,
    /// Flocking strength ψ (0: off).
    #[serde(default)]
    pub psi: f64,
    /// Radial feedback k0 (0: off).
    #[serde(default)]
    pub k0: f64,
    /// `periodic` (`a (cos t, sin t, 1)`, default), `constant` (`u`) or `external`.
    #[serde(default = "default_target_law")]
    pub(crate) target_law: TargetLawKey,
    /// The amplitude of the periodic target law.
    #[serde(default = "half")]
    pub a: f64,
    /// The constant target input.
    #[serde(default)]
    pub u: Option<[f64; 3]>,
    /// The fixed step.
    pub dt: f64,
    /// The end time of a headless run.
    pub until: f64,
    /// The output interval of metrics and states.
    pub every: f64,
    /// Project onto the sphere after each step (default: plain RK4).
    #[serde(default)]
    pub projection: bool,
    /// `projected` or `raw`; default `projected` for the file's data, `raw` for a states CSV.
    #[serde(default)]
    pub(crate) initial: Option<InitialKey>,
    /// The window of the decay-rate fit, `[t0, t1]` (default `[0.2, 0.75] · until`).
    #[serde(default)]
    pub fit_window: Option<[f64; 2]>,
    /// Explicit initial data.
    #[serde(default)]
    pub data: Option<Data>,
    /// Seeded random initial data.
    #[serde(default)]
    pub random: Option<RandomData>,
}

/// Explicit initial data.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Data {
    /// q_γ(0).
    pub target_q: [f64; 3],
    /// p_γ(0).
    pub target_p: [f64; 3],
    /// q_i(0).
    pub q: Vec<[f64; 3]>,
    /// p_i(0).
    pub p: Vec<[f64; 3]>,
}

/// Random admissible initial data.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomData {
    /// The number of agents.
    pub n: usize,
    /// The generator's seed.
    pub seed: u64,
    /// The scale of the tangent velocities.
    pub spread: f64,
}

/// `model = ...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum GeometryKey {
    /// The unit sphere.
    Sphere,
    /// Flat R³.
    Flat,
}

/// `law = ...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum LawKey {
    /// U = 0.
    None,
    /// U1 as printed.
    Paper,
    /// U1 corrected (E1).
    Exact,
    /// Flat: u_i = u_γ.
    Target,
}

/// `kernel = ...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum KernelKey {
    /// Constant σ through the mean (O(N)).
    MeanField,
    /// Constant σ pair by pair (O(N²)).
    Constant,
    /// `σ / (1 + r²)^β` pair by pair.
    CuckerSmale,
}

/// `target_law = ...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum TargetLawKey {
    /// `a (cos t, sin t, 1)`.
    Periodic,
    /// The constant `u`.
    Constant,
    /// From commands, held over each step.
    External,
}

/// `initial = ...`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum InitialKey {
    /// Normalise q, then remove p's normal part.
    Projected,
    /// Verbatim.
    Raw,
}

fn default_model() -> GeometryKey {
    GeometryKey::Sphere
}
fn default_kernel() -> KernelKey {
    KernelKey::MeanField
}
fn default_target_law() -> TargetLawKey {
    TargetLawKey::Periodic
}
fn one() -> f64 {
    1.0
}
fn half() -> f64 {
    0.5
}

/// A scenario that cannot be used; every message names the key or flag to fix.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The TOML does not parse or does not fit the schema (unknown key, wrong type).
    #[error("{0}")]
    Syntax(String),
    /// A `--set` argument that is not `key=value`.
    #[error("--set {arg}: {reason}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        reason: String,
    },
    /// A key whose value is not allowed.
    #[error("{key}: {reason}")]
    Invalid {
        /// The scenario key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A bad model parameter.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// Bad initial data (its message is part of this one, so it is not also a `source`).
    #[error("initial data: {0}")]
    State(StateError),
    /// Bad run settings.
    #[error(transparent)]
    World(#[from] WorldError),
    /// More agents than the memory the caller allows can hold.
    #[error("{n} agents need about {} of memory, and {} is available: use fewer agents (random.n or [data])", gib(*needed), gib(*available))]
    TooLarge {
        /// The number of agents.
        n: u64,
        /// The estimate of [`memory_estimate`].
        needed: u64,
        /// The caller's budget.
        available: u64,
    },
}

impl From<StateError> for ScenarioError {
    fn from(e: StateError) -> Self {
        ScenarioError::State(e)
    }
}

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// Bytes per agent at a run's peak, as measured with the stage schedule at N = 10⁶ (245 B: the
/// scenario's initial state, the world's state, the RK4 buffers and scratch), rounded up.
const BYTES_PER_AGENT: u64 = 256;
/// What a run needs beside its agents (code, threads, buffers of fixed size), rounded up.
const BYTES_BESIDE_AGENTS: u64 = 64 << 20;

/// The memory a run of `n` agents needs at its peak, about, in bytes; what
/// [`Scenario::parse_within`] checks before it allocates anything per agent.
pub fn memory_estimate(n: u64) -> u64 {
    n.saturating_mul(BYTES_PER_AGENT).saturating_add(BYTES_BESIDE_AGENTS)
}

/// A validated scenario: everything a run needs, nothing read from raw keys afterwards.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The file after overrides, for the record.
    pub file: ScenarioFile,
    /// The canonical TOML text of `file` (journals store it).
    pub toml: String,
    /// The validated model.
    pub model: Model,
    /// The initial state (treated per `initial`).
    pub initial: State,
    /// The step at which the run starts (non-zero when resumed from a states CSV).
    pub start_step: u64,
    /// Integration settings.
    pub step: StepConfig,
    /// The last step of a headless run.
    pub until_step: u64,
    /// Steps between output rows.
    pub every_steps: u64,
    /// The decay-fit window.
    pub fit_window: [f64; 2],
}

/// Initial data from elsewhere (a states CSV) that replace the scenario's own.
#[derive(Debug, Clone, PartialEq)]
pub struct ExternalInit {
    /// The step the data were recorded at; the run resumes there.
    pub step: u64,
    /// The target.
    pub target: Body,
    /// The agents.
    pub agents: Vec<Body>,
}

/// Applies `key=value` overrides to a TOML table. Values are TOML expressions (`8`, `[1,0,0]`,
/// `"exact"`); a bare word that is not one is taken as a string, so `--set law=exact` works.
pub fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<(), ScenarioError> {
    for arg in overrides {
        let bad = |reason: &str| ScenarioError::Override { arg: arg.clone(), reason: reason.to_string() };
        let (key, value) = arg.split_once('=').ok_or_else(|| bad("expected key=value"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|k| k.trim().is_empty()) {
            return Err(bad("the key is empty"));
        }
        let value = value.trim();
        let parsed = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut t) => t.remove("v").expect("the key just parsed"),
            Err(_) => toml::Value::String(value.to_string()),
        };
        let mut node = &mut *table;
        let mut parts = key.split('.').map(str::trim).peekable();
        while let Some(part) = parts.next() {
            if parts.peek().is_none() {
                node.insert(part.to_string(), parsed.clone());
                break;
            }
            let entry = node.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            node = entry.as_table_mut().ok_or_else(|| bad(&format!("`{part}` is not a table")))?;
        }
    }
    Ok(())
}

impl Scenario {
    /// Parses a scenario, applies `--set` overrides, and validates everything.
    pub fn parse(text: &str, overrides: &[String], init: Option<ExternalInit>) -> Result<Self, ScenarioError> {
        Self::parse_within(text, overrides, init, u64::MAX)
    }

    /// [`Scenario::parse`], refusing with [`ScenarioError::TooLarge`] (before allocating the
    /// agents) a scenario whose [`memory_estimate`] exceeds `memory` bytes.
    pub fn parse_within(
        text: &str,
        overrides: &[String],
        init: Option<ExternalInit>,
        memory: u64,
    ) -> Result<Self, ScenarioError> {
        let syntax = |e: toml::de::Error| ScenarioError::Syntax(e.to_string());
        let mut table: toml::Table = toml::from_str(text).map_err(syntax)?;
        apply_overrides(&mut table, overrides)?;
        let toml = toml::to_string(&table).map_err(|e| ScenarioError::Syntax(e.to_string()))?;
        // Schema errors point at a line and key: of the file as written when nothing was
        // overridden, else of the overridden text (which the message then shows).
        let file: ScenarioFile = if overrides.is_empty() {
            toml::from_str(text).map_err(syntax)?
        } else {
            toml::from_str(&toml).map_err(|e| ScenarioError::Syntax(format!("after --set: {e}")))?
        };
        let n = match (&init, &file.data, &file.random) {
            (Some(ext), _, _) => ext.agents.len() as u64,
            (None, Some(d), _) => d.q.len() as u64,
            (None, None, Some(r)) => r.n as u64,
            (None, None, None) => 0,
        };
        let needed = memory_estimate(n);
        if needed > memory {
            return Err(ScenarioError::TooLarge { n, needed, available: memory });
        }
        Self::from_file(file, toml, init)
    }

    fn from_file(file: ScenarioFile, toml: String, init: Option<ExternalInit>) -> Result<Self, ScenarioError> {
        let dt = file.dt;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ScenarioError::Invalid { key: "dt", reason: format!("must be a finite number > 0, got {dt}") });
        }
        let until_step = steps_of("until", file.until, dt, true)?;
        let every_steps = steps_of("every", file.every, dt, false)?;

        let (mode, start_step, target, agents) = match init {
            Some(ext) => {
                let mode = file.initial.unwrap_or(InitialKey::Raw);
                (mode, ext.step, ext.target, ext.agents)
            }
            None => {
                let (target, agents) = scenario_data(&file)?;
                (file.initial.unwrap_or(InitialKey::Projected), 0, target, agents)
            }
        };
        let mode = match mode {
            InitialKey::Projected => InitialMode::Projected,
            InitialKey::Raw => InitialMode::Raw,
        };
        let (q, p) = agents.iter().map(|b| (b.q, b.p)).unzip();
        let initial = State::new(target, q, p, mode)?;

        let model = Model::new(model_spec(&file, initial.n())?)?;
        let step =
            StepConfig { dt, projection: file.projection, threads: 1, vector_unit: None, schedule: Default::default() };
        let fit_window = match file.fit_window {
            Some(w) if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) => {
                return Err(ScenarioError::Invalid {
                    key: "fit_window",
                    reason: format!("must be [t0, t1] with t0 < t1, got {w:?}"),
                })
            }
            Some(w) => w,
            // Empty for a run of length 0: the fit then reports that it has no samples.
            None => [0.2 * file.until, 0.75 * file.until],
        };
        let scenario = Scenario { file, toml, model, initial, start_step, step, until_step, every_steps, fit_window };
        // Check the run settings against the model once, here, rather than at first use.
        scenario.world()?;
        Ok(scenario)
    }

    /// A fresh world at the scenario's start.
    pub fn world(&self) -> Result<World, WorldError> {
        World::at_step(self.model.clone(), self.initial.clone(), self.step, self.start_step)
    }
}

/// `value / dt` as a whole number of steps, or an error naming `key`.
fn steps_of(key: &'static str, value: f64, dt: f64, zero_ok: bool) -> Result<u64, ScenarioError> {
    let bad = |reason: String| ScenarioError::Invalid { key, reason };
    if !value.is_finite() || value < 0.0 || (!zero_ok && value == 0.0) {
        return Err(bad(format!("must be a finite number {} 0, got {value}", if zero_ok { "≥" } else { ">" })));
    }
    let steps = (value / dt).round();
    if (steps * dt - value).abs() > 1e-9 * value.max(dt) {
        return Err(bad(format!("{value} is not a whole number of steps of dt = {dt}")));
    }
    Ok(steps as u64)
}

fn scenario_data(file: &ScenarioFile) -> Result<(Body, Vec<Body>), ScenarioError> {
    let v = |a: &[f64; 3]| Vec3::new(a[0], a[1], a[2]);
    match (&file.data, &file.random) {
        (Some(_), Some(_)) => Err(ScenarioError::Invalid {
            key: "data",
            reason: "give either [data] or [random] initial data, not both".into(),
        }),
        (None, None) => Err(ScenarioError::Invalid {
            key: "data",
            reason: "the scenario needs [data] or [random] initial data".into(),
        }),
        (Some(d), None) => {
            if d.q.len() != d.p.len() {
                return Err(ScenarioError::Invalid {
                    key: "data.p",
                    reason: format!("has {} velocities for {} positions in data.q", d.p.len(), d.q.len()),
                });
            }
            let agents = d.q.iter().zip(&d.p).map(|(q, p)| Body { q: v(q), p: v(p) }).collect();
            Ok((Body { q: v(&d.target_q), p: v(&d.target_p) }, agents))
        }
        (None, Some(r)) => {
            if r.n == 0 {
                return Err(ScenarioError::Invalid { key: "random.n", reason: "must be at least 1".into() });
            }
            if !(r.spread.is_finite() && r.spread >= 0.0) {
                return Err(ScenarioError::Invalid {
                    key: "random.spread",
                    reason: format!("must be a finite number ≥ 0, got {}", r.spread),
                });
            }
            let mut rng = SplitMix64::new(r.seed);
            let target = rng.body(r.spread);
            let agents = (0..r.n).map(|_| rng.body(r.spread)).collect();
            Ok((target, agents))
        }
    }
}

fn model_spec(file: &ScenarioFile, n: usize) -> Result<ModelSpec, ScenarioError> {
    let cooperation = match file.kernel {
        KernelKey::MeanField => Cooperation::MeanField,
        KernelKey::Constant => Cooperation::Pairwise(Kernel::Constant),
        KernelKey::CuckerSmale => Cooperation::Pairwise(Kernel::CuckerSmale { beta: file.beta }),
    };
    let target_law = match file.target_law {
        TargetLawKey::Periodic => TargetLaw::Periodic { a: file.a },
        TargetLawKey::Constant => {
            let u = file.u.ok_or(ScenarioError::Invalid {
                key: "u",
                reason: "target_law = \"constant\" needs u = [ux, uy, uz]".into(),
            })?;
            TargetLaw::Constant(Vec3::new(u[0], u[1], u[2]))
        }
        TargetLawKey::External => TargetLaw::External,
    };
    Ok(ModelSpec {
        geometry: match file.model {
            GeometryKey::Sphere => Geometry::Sphere,
            GeometryKey::Flat => Geometry::Flat,
        },
        n,
        sigma: file.sigma,
        cooperation,
        c_q: file.c_q,
        c_p: file.c_p,
        psi: file.psi,
        k0: file.k0,
        law: match file.law {
            LawKey::None => ControlLaw::None,
            LawKey::Paper => ControlLaw::Paper,
            LawKey::Exact => ControlLaw::Exact,
            LawKey::Target => ControlLaw::MatchTarget,
        },
        target_law,
    })
}

/// The built-in scenarios (the files of `scenarios/`, compiled in so a name works anywhere).
pub const BUILTIN: &[(&str, &str)] = &[
    ("paper-complete", include_str!("../../scenarios/paper-complete.toml")),
    ("paper-complete-exact", include_str!("../../scenarios/paper-complete-exact.toml")),
    ("paper-practical", include_str!("../../scenarios/paper-practical.toml")),
    ("paper-no-alignment", include_str!("../../scenarios/paper-no-alignment.toml")),
    ("paper-no-alignment-feedback", include_str!("../../scenarios/paper-no-alignment-feedback.toml")),
    ("paper-flocking-complete", include_str!("../../scenarios/paper-flocking-complete.toml")),
    ("paper-flocking-practical", include_str!("../../scenarios/paper-flocking-practical.toml")),
    ("flat-complete", include_str!("../../scenarios/flat-complete.toml")),
    ("flat-practical", include_str!("../../scenarios/flat-practical.toml")),
    ("large-random", include_str!("../../scenarios/large-random.toml")),
];

/// The text of a built-in scenario.
pub fn builtin(name: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, text)| *text)
}
