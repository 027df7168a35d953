//! Scenario files (TOML, `deny_unknown_fields`) and `--set key=value` overrides, turned into a
//! validated model, initial state and run settings in one direction.

use crate::init::{SplitMix64, DRAWS_PER_BODY};
use crate::integration::Schedule;
use crate::model::{chunk_for, ControlLaw, Cooperation, Geometry, Kernel, Model, ModelSpec, ParamsError, TargetLaw};
use crate::records::RecordedStep;
use crate::simd::VectorUnit;
use crate::split::Part;
use crate::state::{Body, InitialMode, State, StateError};
use crate::world::{check_config, StepConfig, World, WorldError};
use crate::Vec3;
use serde::Deserialize;
use std::ops::Range;
use thiserror::Error;

mod keys;
pub(crate) mod parsed;

use parsed::ScenarioError;

/// A scenario as written in its TOML file. Keys use the paper's names where it has one.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ScenarioFile {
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
pub(crate) struct Data {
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
pub(crate) struct RandomData {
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

/// Which agents a parsed scenario holds.
#[derive(Debug, Clone, Copy)]
enum Holding {
    Whole,
    Part { parts: usize, index: usize },
}

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// Bytes per agent at a run's peak, as measured with the stage schedule at N = 10⁶ (245 B: the
/// scenario's initial state, the world's state, the RK4 buffers and scratch), rounded up.
const BYTES_PER_AGENT: u64 = 256;
/// What a part that holds the whole state needs beyond [`memory_estimate`], per agent: the
/// exchange's buffer of every part's agents (48 B) and the general stage passes' larger buffers
/// (about 264 B an agent against the 245 measured), rounded up.
const REPLICA_BYTES_PER_AGENT: u64 = 64;
/// What a run needs beside its agents (code, threads, buffers of fixed size), rounded up.
const BYTES_BESIDE_AGENTS: u64 = 64 << 20;

/// The memory a run of `n` agents needs at its peak, about, in bytes; what
/// [`Scenario::parse_within`](crate::Scenario::parse_within) checks before it allocates anything per agent.
pub fn memory_estimate(n: u64) -> u64 {
    n.saturating_mul(BYTES_PER_AGENT).saturating_add(BYTES_BESIDE_AGENTS)
}

/// Bytes per agent that part 0 of a split run holds at the peak of [`World::gather_state`]: the
/// words received (48 B), the positions and velocities unpacked (48 B) and the state built (48 B).
const GATHER_BYTES_PER_AGENT: u64 = 144;

/// The memory part 0 of a split run takes, beside its own part, while it gathers the whole state
/// of `n` agents ([`World::gather_state`], for a states file), about, in bytes.
pub fn gather_estimate(n: u64) -> u64 {
    n.saturating_mul(GATHER_BYTES_PER_AGENT)
}

/// How far |q| of a body read from a states file may be from 1 before the data are refused
/// (unless `initial` says what to do). A recorded run's positions are plain RK4's, not
/// projected: |q| - 1 takes RK4's local error, O(dt⁵), every step and grows about linearly with
/// t. Measured to t = 200 at dt = 0.01, the built-in scenarios end between 4e-9
/// (`paper-no-alignment-feedback`) and 1.1e-3 (`paper-no-alignment`, about 6e-6 per unit of
/// time); 3e-5 for `paper-complete-exact`. So 1e-6 would refuse real recordings; 1e-2 accepts
/// runs ten times as long and still refuses data that were never on the sphere (|q| = 3, a
/// change of units).
pub const OFF_SPHERE_TOLERANCE: f64 = 1e-2;

/// Applies `key=value` overrides to a TOML table. Values are TOML expressions (`8`, `[1,0,0]`,
/// `"exact"`); a bare word that is not one is taken as a string, so `--set law=exact` works.
/// Each is checked on its own first: a known key (else the nearest known one is offered), one
/// line, and a value of the key's kind (a finite number for every number).
pub(crate) fn apply_overrides(table: &mut toml::Table, overrides: &[String]) -> Result<(), ScenarioError> {
    for arg in overrides {
        let shown = arg.escape_debug().to_string();
        let bad = |reason: &str| ScenarioError::Override { arg: shown.clone(), reason: reason.to_string() };
        if arg.contains(['\n', '\r']) {
            return Err(bad("a line break in the value: give one key=value per --set"));
        }
        let (key, value) = arg.split_once('=').ok_or_else(|| bad("expected key=value"))?;
        let parts: Vec<&str> = key.split('.').map(str::trim).collect();
        if parts.iter().any(|k| k.is_empty()) {
            return Err(bad("the key is empty"));
        }
        let path = parts.join(".");
        let kind = keys::kind(&path).ok_or_else(|| {
            let hint = keys::nearest(&path).map(|k| format!("; did you mean `{k}`?")).unwrap_or_default();
            bad(&format!("unknown key `{path}`{hint}"))
        })?;
        let value = value.trim();
        let parsed = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(t) if t.len() == 1 => t.into_iter().next().map(|(_, v)| v),
            _ => None,
        };
        let parsed = keys::check(kind, parsed, value).map_err(|wants| bad(&format!("`{path}` {wants}")))?;
        if let toml::Value::Table(entries) = &parsed {
            for (k, v) in entries {
                let sub = format!("{path}.{k}");
                let kind = keys::kind(&sub).ok_or_else(|| bad(&format!("unknown key `{sub}`")))?;
                keys::check(kind, Some(v.clone()), &v.to_string()).map_err(|wants| bad(&format!("`{sub}` {wants}")))?;
            }
        }
        let mut node = &mut *table;
        let (last, tables) = parts.split_last().ok_or_else(|| bad("the key is empty"))?;
        for part in tables {
            let entry = node.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            node = entry.as_table_mut().ok_or_else(|| bad(&format!("`{part}` is not a table")))?;
        }
        node.insert(last.to_string(), parsed);
    }
    Ok(())
}

/// Refuses a NaN or infinite value of any number key, whether or not the model uses it.
fn check_finite(file: &ScenarioFile) -> Result<(), ScenarioError> {
    let mut numbers: Vec<(&'static str, f64)> = vec![
        ("sigma", file.sigma),
        ("beta", file.beta),
        ("c_q", file.c_q),
        ("c_p", file.c_p),
        ("psi", file.psi),
        ("k0", file.k0),
        ("a", file.a),
        ("dt", file.dt),
        ("until", file.until),
        ("every", file.every),
    ];
    numbers.extend(file.u.iter().flatten().map(|x| ("u", *x)));
    numbers.extend(file.fit_window.iter().flatten().map(|x| ("fit_window", *x)));
    numbers.extend(file.random.iter().map(|r| ("random.spread", r.spread)));
    if let Some(d) = &file.data {
        numbers.extend(d.target_q.iter().map(|x| ("data.target_q", *x)));
        numbers.extend(d.target_p.iter().map(|x| ("data.target_p", *x)));
        numbers.extend(d.q.iter().flatten().map(|x| ("data.q", *x)));
        numbers.extend(d.p.iter().flatten().map(|x| ("data.p", *x)));
    }
    match numbers.into_iter().find(|(_, x)| !x.is_finite()) {
        Some((key, x)) => Err(ScenarioError::Invalid { key, reason: format!("must be a finite number, got {x}") }),
        None => Ok(()),
    }
}

/// Refuses bodies of a states file off the unit sphere by more than [`OFF_SPHERE_TOLERANCE`].
fn check_on_sphere(target: &Body, agents: &[Body]) -> Result<(), ScenarioError> {
    let bodies = std::iter::once(("target".to_string(), target))
        .chain(agents.iter().enumerate().map(|(i, b)| (format!("agent {i}"), b)));
    for (body, b) in bodies {
        let norm = b.q.norm();
        // A NaN is left to `State::new`, which names it as non-finite.
        if (norm - 1.0).abs() > OFF_SPHERE_TOLERANCE {
            return Err(ScenarioError::OffSphere { body, norm });
        }
    }
    Ok(())
}

/// The most steps `until` and `every` may span.
const MAX_STEPS: u64 = 1 << 53;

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
    if !zero_ok && steps < 1.0 {
        return Err(bad(format!("{value} is less than one step of dt = {dt}")));
    }
    // Beyond 2^53 steps, t = step · dt is no longer exact (and no run gets there).
    if steps > MAX_STEPS as f64 {
        return Err(bad(format!("{value:e} is more than 2^53 steps of dt = {dt}")));
    }
    Ok(steps as u64)
}

/// The target and the agents of the file's data; of random data, only the agents `drawn_for` when
/// it is given.
fn scenario_data(file: &ScenarioFile, drawn_for: Option<Range<usize>>) -> Result<(Body, Vec<Body>), ScenarioError> {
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
            // The target's draws come first, then each agent's in order.
            let target = rng.body(r.spread);
            let agents = drawn_for.unwrap_or(0..r.n);
            rng.skip(DRAWS_PER_BODY.wrapping_mul(agents.start as u64));
            let agents = agents.map(|_| rng.body(r.spread)).collect();
            Ok((target, agents))
        }
    }
}

/// The cooperation a scenario's `kernel` (and `beta`) names.
fn cooperation(kernel: KernelKey, beta: f64) -> Cooperation {
    match kernel {
        KernelKey::MeanField => Cooperation::MeanField,
        KernelKey::Constant => Cooperation::Pairwise(Kernel::Constant),
        KernelKey::CuckerSmale => Cooperation::Pairwise(Kernel::CuckerSmale { beta }),
    }
}

fn model_spec(file: &ScenarioFile, n: usize) -> Result<ModelSpec, ScenarioError> {
    let cooperation = cooperation(file.kernel, file.beta);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuzz;
    use crate::Scenario;
    use proptest::prelude::*;

    fn parse(text: &str, overrides: &[&str], init: Option<RecordedStep>) -> Result<Scenario, ScenarioError> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Scenario::parse(text, &overrides, init)
    }

    fn exact() -> &'static str {
        builtin("paper-complete-exact").unwrap()
    }

    fn refusal(overrides: &[&str]) -> String {
        parse(exact(), overrides, None).unwrap_err().to_string()
    }

    #[test]
    fn an_unknown_key_is_named_with_the_nearest_known_one() {
        assert_eq!(refusal(&["cp=8"]), "--set cp=8: unknown key `cp`; did you mean `c_p`?");
        assert_eq!(
            refusal(&["random.sead=1"]),
            "--set random.sead=1: unknown key `random.sead`; did you mean `random.seed`?"
        );
        assert_eq!(refusal(&["temperature=1"]), "--set temperature=1: unknown key `temperature`");
        assert!(refusal(&["c_p.x=1"]).contains("unknown key `c_p.x`"));
    }

    #[test]
    fn a_value_of_the_wrong_kind_names_the_key_and_the_kind_without_toml_noise() {
        assert_eq!(refusal(&["c_p=abc"]), "--set c_p=abc: `c_p` takes a finite number (e.g. 8 or 0.5)");
        assert_eq!(refusal(&["projection=yes"]), "--set projection=yes: `projection` takes true or false");
        assert_eq!(
            refusal(&["law=exac"]),
            "--set law=exac: `law` takes one of none, paper, exact, target (did you mean `exact`?)"
        );
        assert!(refusal(&["random.n=-3"]).contains("`random.n` takes a whole number ≥ 0"));
        assert!(refusal(&["random.n=99999999999999999999"]).contains("`random.n` takes a whole number"));
        assert!(refusal(&["u=[1, 2]"]).contains("`u` takes a vector [x, y, z]"));
        assert!(refusal(&["random={n = 1, seed = \"x\"}"]).contains("`random.seed` takes a whole number"));
        for e in [refusal(&["c_p=abc"]), refusal(&["fit_window=[1, \"x\"]"])] {
            assert!(!e.contains("TOML") && !e.contains('|') && !e.contains('\n'), "{e}");
        }
        // What used to work still does.
        assert!(parse(exact(), &["c_p=8", "law=paper", "name=run 2", "projection=true", "u=[1, 0, 0]"], None).is_ok());
    }

    #[test]
    fn a_line_break_in_a_set_value_is_refused_and_nothing_of_it_applied() {
        for arg in ["c_p=8\nc_q=1", "c_p=8\r\nc_q=1", "name=a\nb"] {
            let e = refusal(&[arg]);
            assert!(e.contains("a line break in the value") && !e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn non_finite_numbers_are_refused_for_every_key_whether_the_model_uses_it_or_not() {
        // The mean field ignores beta, psi is 0 here: a NaN is refused all the same.
        for key in ["beta", "psi", "k0", "c_p", "a", "sigma"] {
            for bad in ["nan", "inf", "-inf"] {
                let e = refusal(&[&format!("{key}={bad}")]);
                assert_eq!(e, format!("--set {key}={bad}: `{key}` takes a finite number (e.g. 8 or 0.5)"));
            }
        }
        // In the file itself.
        for line in ["beta = nan", "psi = inf", "k0 = -inf", "u = [0.0, nan, 0.0]", "fit_window = [0.0, inf]"] {
            let text = exact().replace("fit_window = [40.0, 150.0]", "");
            let e = parse(&format!("{line}\n{text}"), &[], None).unwrap_err().to_string();
            let key = line.split(' ').next().unwrap();
            assert!(e.starts_with(&format!("{key}: must be a finite number")), "{line}: {e}");
        }
        let e = parse(&exact().replace("p = [\n  [0.1028", "p = [\n  [nan"), &[], None).unwrap_err().to_string();
        assert!(e.starts_with("data.p: must be a finite number"), "{e}");
    }

    #[test]
    fn schema_errors_point_at_the_file_line_with_or_without_overrides() {
        let text = exact().replace("c_p = 0.1", "c_p = \"x\"");
        let line = text.lines().position(|l| l.starts_with("c_p")).unwrap() + 1;
        // `--until 20` becomes the override `until=20.0`: the error is still the file's line.
        for overrides in [&[][..], &["until=20.0"][..], &["c_q=4"][..]] {
            let e = parse(&text, overrides, None).unwrap_err().to_string();
            assert!(e.contains(&format!("line {line}")) && e.contains("c_p = \"x\""), "{overrides:?}: {e}");
            assert!(!e.contains("after --set") && !e.contains("overrides applied"), "{e}");
        }
        // An override can supply what the file lacks, or replace what it gets wrong.
        let no_until: String = exact().lines().filter(|l| !l.starts_with("until")).map(|l| format!("{l}\n")).collect();
        assert!(parse(&no_until, &[], None).unwrap_err().to_string().contains("missing field `until`"));
        assert!(parse(&no_until, &["until=20.0"], None).is_ok());
        assert!(parse(&text, &["c_p=0.1"], None).is_ok());
    }

    #[test]
    fn less_than_one_step_of_every_and_more_than_2_pow_53_steps_are_refused() {
        assert!(refusal(&["every=1e-12"]).starts_with("every: 0.000000000001 is less than one step"));
        let e = refusal(&["until=1e300"]);
        assert!(e.starts_with("until: 1e300 is"), "{e}");
        assert!(e.ends_with("is more than 2^53 steps of dt = 0.01"), "{e}");
    }

    #[test]
    fn a_change_of_execution_is_checked_again_and_a_refused_one_is_not_made() {
        let sc = parse(exact(), &[], None).unwrap();
        assert_eq!(sc.clone().with_execution(0, None, Schedule::Auto).unwrap_err(), ScenarioError::Threads);
        let flat = parse(builtin("flat-complete").unwrap(), &[], None).unwrap();
        let e = flat.with_execution(1, None, Schedule::Streaming).unwrap_err();
        assert_eq!(e, ScenarioError::World(WorldError::ScheduleNotForModel));
        let sc = sc.with_execution(3, Some(VectorUnit::Baseline), Schedule::Stages).unwrap();
        let c = sc.step_config();
        assert_eq!((c.threads, c.vector_unit, c.schedule), (3, Some(VectorUnit::Baseline), Schedule::Stages));
        assert_eq!(sc.world().unwrap().schedule(), Schedule::Stages);
    }

    fn recorded(q0: Vec3) -> RecordedStep {
        let s = Scenario::parse(exact(), &[], None).unwrap().initial().clone();
        let mut agents: Vec<Body> = s.q().iter().zip(s.p()).map(|(q, p)| Body { q, p }).collect();
        agents[0].q = q0;
        RecordedStep { step: 100, target: *s.target(), agents }
    }

    #[test]
    fn init_data_off_the_sphere_are_refused_with_the_figure_and_the_fix() {
        let e = parse(exact(), &[], Some(recorded(Vec3::new(3.0, 0.0, 0.0)))).unwrap_err().to_string();
        assert!(e.contains("agent 0 has |q| = 3,") && e.contains("--set initial=projected"), "{e}");
        // A real recording's drift passes (paper-no-alignment's is 1.1e-3 at t = 200), twice the
        // tolerance does not; projecting or keeping them raw on purpose is allowed.
        assert!(parse(exact(), &[], Some(recorded(Vec3::new(1.0 + 5e-3, 0.0, 0.0)))).is_ok());
        assert!(parse(exact(), &[], Some(recorded(Vec3::new(0.0, 1.0 - 2e-2, 0.0)))).is_err());
        let off = Vec3::new(3.0, 0.0, 0.0);
        let projected = parse(exact(), &["initial=projected"], Some(recorded(off))).unwrap();
        assert_eq!(projected.initial().q().get(0), Vec3::x());
        assert!(parse(exact(), &["initial=raw"], Some(recorded(off))).is_ok());
        // The flat model has no sphere to be on.
        let flat = builtin("flat-complete").unwrap();
        let s = Scenario::parse(flat, &[], None).unwrap().initial().clone();
        let mut agents: Vec<Body> = s.q().iter().zip(s.p()).map(|(q, p)| Body { q, p }).collect();
        agents[0].q = off;
        assert!(Scenario::parse(flat, &[], Some(RecordedStep { step: 0, target: *s.target(), agents })).is_ok());
    }

    /// `--set` arguments: keys known, near and random; values valid, bad and random.
    fn override_arg() -> impl Strategy<Value = String> {
        let key = prop_oneof![
            prop::sample::select(keys::KEYS.iter().map(|(k, _)| k.to_string()).collect::<Vec<_>>()),
            "[a-z_.]{0,12}",
        ];
        let value = prop_oneof![
            prop::sample::select(fuzz::BAD_NUMBERS).prop_map(str::to_string),
            Just("[1, 0, 0]".to_string()),
            Just("[[1, 0, 0]]".to_string()),
            Just("{n = 2, seed = 1, spread = 0.1}".to_string()),
            Just("exact".to_string()),
            Just("true".to_string()),
            (-1e3..1e3f64).prop_map(|x| x.to_string()),
            any::<String>(),
        ];
        prop_oneof![(key, value).prop_map(|(k, v)| format!("{k}={v}")), any::<String>()]
    }

    /// Built-in scenario texts, mutated.
    fn scenario_text() -> impl Strategy<Value = String> {
        let names = vec!["paper-complete-exact", "paper-flocking-complete", "flat-practical", "large-random"];
        (prop::sample::select(names), prop::collection::vec(fuzz::mutation(), 0..5))
            .prop_map(|(name, m)| fuzz::apply(builtin(name).unwrap(), &m))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn any_text_and_overrides_give_a_scenario_or_a_typed_refusal(
            text in scenario_text(),
            overrides in prop::collection::vec(override_arg(), 0..4),
        ) {
            // large-random's 10⁴ agents fit; a mutated count far beyond is refused before allocating.
            match Scenario::parse_within(&text, &overrides, None, memory_estimate(20_000)) {
                Ok(sc) => {
                    prop_assert!(sc.step_config().dt.is_finite() && sc.step_config().dt > 0.0);
                    prop_assert!(sc.every_steps() >= 1);
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }

        /// The same inputs parsed for one part of a split run, of any count of parts.
        #[test]
        fn any_text_and_overrides_give_a_part_or_a_typed_refusal(
            text in scenario_text(),
            overrides in prop::collection::vec(override_arg(), 0..4),
            (parts, index) in (1usize..200_000).prop_flat_map(|p| (Just(p), 0..p)),
        ) {
            match Scenario::parse_part(&text, &overrides, None, memory_estimate(20_000), parts, index) {
                Ok(sc) => {
                    let part = sc.part().cloned().expect("a part scenario names its part");
                    prop_assert_eq!(sc.initial().n(), part.held.len());
                    prop_assert_eq!(part, crate::Part::of_model(sc.model(), parts, index));
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }

        #[test]
        fn any_set_argument_is_applied_whole_or_refused_with_its_text(arg in override_arg()) {
            let mut table: toml::Table = toml::from_str(exact()).unwrap();
            let before = table.clone();
            match apply_overrides(&mut table, std::slice::from_ref(&arg)) {
                Ok(()) => prop_assert!(!arg.contains('\n')),
                Err(e) => {
                    prop_assert_eq!(&table, &before, "a refused --set changes nothing");
                    let shown = arg.escape_debug().to_string();
                    prop_assert!(e.to_string().starts_with(&format!("--set {shown}:")), "{}", e);
                }
            }
        }
    }
}
