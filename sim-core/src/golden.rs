//! The golden manifest: named runs and their state hashes at fixed steps, the pinned bits of
//! this source (`sim-core/tests/golden.toml`; text in, text out, callers do the file IO).
//!
//! ```toml
//! hash_version = 2        # hash::HASH_VERSION the hashes were computed with
//! bits_version = 3        # hash::BITS_VERSION
//!
//! [[entry]]
//! name = "cucker-smale"                  # unique
//! scenario = "paper-complete-exact"      # a built-in scenario
//! set = ["kernel=cucker-smale", "beta=0.5"]
//! inputs = [{ step = 10, u = [0.5, 0.0, 0.5] }]   # optional: held from `step` on (external law)
//! steps = [0, 100, 1000]
//! hashes = ["0x...", "0x...", "0x..."]  # state_hash at each step; empty until blessed
//! ```
//!
//! `sim-core/tests/golden.rs` recomputes every entry on every vector unit and thread count,
//! and the end-to-end test `cross_cpu` runs the same entries through the `sim-server` binary.

use crate::hash::{BITS_VERSION, HASH_VERSION};
use crate::model::TargetLaw;
use crate::scenario;
use crate::simd::VectorUnit;
use crate::world::WorldError;
use crate::Vec3;
use crate::{Scenario, ScenarioError};
use serde::Deserialize;
use std::fmt::Write as _;
use thiserror::Error;

/// A parsed manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// The comment block at the top of the file, kept verbatim when the file is rewritten.
    pub header: String,
    /// The [`HASH_VERSION`] the hashes were computed with.
    pub hash_version: u32,
    /// The [`BITS_VERSION`] the hashes were computed with.
    pub bits_version: u32,
    /// The runs, in file order.
    pub entries: Vec<Entry>,
}

/// One named run and its hashes.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// A unique name.
    pub name: String,
    /// The built-in scenario it runs.
    pub scenario: String,
    /// `key=value` overrides, as `--set` takes them.
    pub set: Vec<String>,
    /// External inputs, each held from its step on (the scenario's law must be `external`).
    pub inputs: Vec<HeldInput>,
    /// The steps at which the state is hashed, increasing.
    pub steps: Vec<u64>,
    /// The state hash at each of `steps`; empty for an entry that was never blessed.
    pub hashes: Vec<u64>,
}

/// An input `u_γ` held from `step` on.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeldInput {
    /// The first step it is applied to.
    pub step: u64,
    /// The input.
    pub u: [f64; 3],
}

/// How an entry is run; none of it may change a bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOn {
    /// Worker threads (≥ 1).
    pub threads: usize,
    /// The vector unit (`None`: the CPU's best).
    pub unit: Option<VectorUnit>,
    /// Hash inside the step's last pass ([`crate::World::hash_every_step`]), as the server does.
    pub hash_in_step: bool,
}

/// A manifest that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum GoldenError {
    /// The TOML does not parse or does not fit the schema.
    #[error("golden manifest: {0}")]
    Syntax(String),
    /// An entry that is inconsistent.
    #[error("golden manifest entry `{entry}`: {reason}")]
    Invalid {
        /// The entry's name.
        entry: String,
        /// What is wrong.
        reason: String,
    },
    /// An entry whose scenario does not validate.
    #[error("golden manifest entry `{entry}`: {source}")]
    Scenario {
        /// The entry's name.
        entry: String,
        /// Why.
        source: ScenarioError,
    },
    /// An entry whose run cannot be set up (e.g. a vector unit this CPU lacks).
    #[error("golden manifest entry `{entry}`: {source}")]
    World {
        /// The entry's name.
        entry: String,
        /// Why.
        source: WorldError,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    hash_version: u32,
    bits_version: u32,
    #[serde(default)]
    entry: Vec<FileEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEntry {
    name: String,
    scenario: String,
    #[serde(default)]
    set: Vec<String>,
    #[serde(default)]
    inputs: Vec<HeldInput>,
    steps: Vec<u64>,
    #[serde(default)]
    hashes: Vec<String>,
}

impl Manifest {
    /// Parses and checks a manifest (names unique, steps increasing, one hash per step or none).
    pub fn parse(text: &str) -> Result<Self, GoldenError> {
        let file: File = toml::from_str(text).map_err(|e| GoldenError::Syntax(e.to_string()))?;
        let header = text.lines().take_while(|l| l.starts_with('#')).fold(String::new(), |mut h, l| {
            h.push_str(l);
            h.push('\n');
            h
        });
        let mut entries: Vec<Entry> = Vec::with_capacity(file.entry.len());
        for e in file.entry {
            let bad = |reason: String| GoldenError::Invalid { entry: e.name.clone(), reason };
            if entries.iter().any(|other| other.name == e.name) {
                return Err(bad("a second entry of this name".into()));
            }
            if e.steps.is_empty() || e.steps.windows(2).any(|w| w[0] >= w[1]) {
                return Err(bad(format!("steps must be non-empty and increasing, got {:?}", e.steps)));
            }
            if e.inputs.windows(2).any(|w| w[0].step > w[1].step) {
                return Err(bad("inputs must be in step order".into()));
            }
            if !e.hashes.is_empty() && e.hashes.len() != e.steps.len() {
                return Err(bad(format!("{} hashes for {} steps", e.hashes.len(), e.steps.len())));
            }
            let hashes = e
                .hashes
                .iter()
                .map(|h| {
                    h.strip_prefix("0x")
                        .and_then(|x| u64::from_str_radix(x, 16).ok())
                        .ok_or_else(|| bad(format!("`{h}` is not a hash (0x and 16 hex digits)")))
                })
                .collect::<Result<_, _>>()?;
            entries.push(Entry {
                name: e.name,
                scenario: e.scenario,
                set: e.set,
                inputs: e.inputs,
                steps: e.steps,
                hashes,
            });
        }
        Ok(Manifest { header, hash_version: file.hash_version, bits_version: file.bits_version, entries })
    }

    /// Whether the hashes were computed by this build's hash and bits versions.
    pub fn is_current(&self) -> bool {
        (self.hash_version, self.bits_version) == (HASH_VERSION, BITS_VERSION)
    }

    /// The manifest as text (the header comment, then every entry), as [`Manifest::parse`] reads it.
    pub fn to_text(&self) -> String {
        let quoted = |v: &[String]| v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ");
        let mut s = self.header.clone();
        if !s.is_empty() {
            s.push('\n');
        }
        let _ = writeln!(s, "hash_version = {}", self.hash_version);
        let _ = writeln!(s, "bits_version = {}", self.bits_version);
        for e in &self.entries {
            let _ = writeln!(s, "\n[[entry]]");
            let _ = writeln!(s, "name = {:?}", e.name);
            let _ = writeln!(s, "scenario = {:?}", e.scenario);
            if !e.set.is_empty() {
                let _ = writeln!(s, "set = [{}]", quoted(&e.set));
            }
            if !e.inputs.is_empty() {
                let inputs: Vec<String> = e
                    .inputs
                    .iter()
                    .map(|i| format!("{{ step = {}, u = [{:?}, {:?}, {:?}] }}", i.step, i.u[0], i.u[1], i.u[2]))
                    .collect();
                let _ = writeln!(s, "inputs = [{}]", inputs.join(", "));
            }
            let steps: Vec<String> = e.steps.iter().map(u64::to_string).collect();
            let _ = writeln!(s, "steps = [{}]", steps.join(", "));
            let hashes: Vec<String> = e.hashes.iter().map(|h| format!("0x{h:016x}")).collect();
            let _ = writeln!(s, "hashes = [{}]", quoted(&hashes));
        }
        s
    }
}

impl Entry {
    /// The entry's validated scenario.
    pub fn scenario(&self) -> Result<Scenario, GoldenError> {
        let text = scenario::builtin(&self.scenario).ok_or_else(|| GoldenError::Invalid {
            entry: self.name.clone(),
            reason: format!("`{}` is not a built-in scenario", self.scenario),
        })?;
        let sc = Scenario::parse(text, &self.set, None)
            .map_err(|source| GoldenError::Scenario { entry: self.name.clone(), source })?;
        if !self.inputs.is_empty() && sc.model().spec().target_law != TargetLaw::External {
            return Err(GoldenError::Invalid {
                entry: self.name.clone(),
                reason: "inputs need `target_law=external` in set".into(),
            });
        }
        Ok(sc)
    }

    /// The state hash at each of [`Entry::steps`], the inputs held from their steps on.
    pub fn run(&self, on: RunOn) -> Result<Vec<u64>, GoldenError> {
        self.run_with(on, None)
    }

    /// [`Entry::run`] as the part `peers` stands for of a run split across processes
    /// ([`World::part`](crate::World::part)): the whole run's hashes, on every part.
    pub fn run_part(&self, on: RunOn, peers: std::sync::Arc<dyn crate::Peers>) -> Result<Vec<u64>, GoldenError> {
        self.run_with(on, Some(peers))
    }

    fn run_with(&self, on: RunOn, peers: Option<std::sync::Arc<dyn crate::Peers>>) -> Result<Vec<u64>, GoldenError> {
        let sc = self.scenario()?;
        let schedule = sc.step_config().schedule;
        let sc = sc
            .with_execution(on.threads, on.unit, schedule)
            .map_err(|source| GoldenError::Scenario { entry: self.name.clone(), source })?;
        let world = match peers {
            Some(peers) => sc.world_part(peers),
            None => sc.world(),
        };
        let mut world = world.map_err(|source| GoldenError::World { entry: self.name.clone(), source })?;
        world.hash_every_step(on.hash_in_step);
        let last = *self.steps.last().expect("parse checks that steps are not empty");
        let mut inputs = self.inputs.iter().peekable();
        let mut wanted = self.steps.iter().peekable();
        let mut hashes = Vec::with_capacity(self.steps.len());
        loop {
            let k = world.step_index();
            while let Some(i) = inputs.next_if(|i| i.step <= k) {
                let world_error = |source| GoldenError::World { entry: self.name.clone(), source };
                world.hold_input(Vec3::from(i.u)).map_err(world_error)?;
            }
            if wanted.next_if(|&&s| s == k).is_some() {
                hashes.push(world.state_hash());
            }
            if k >= last {
                return Ok(hashes);
            }
            world.step();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "# A header.\n# Two lines.\nhash_version = 2\nbits_version = 2\n\n[[entry]]\nname = \"a\"\n\
        scenario = \"paper-complete-exact\"\nset = [\"target_law=external\"]\n\
        inputs = [{ step = 3, u = [0.5, 0.0, 0.1] }]\nsteps = [0, 5]\nhashes = []\n";

    #[test]
    fn a_manifest_round_trips_through_its_text() {
        let mut m = Manifest::parse(TEXT).unwrap();
        assert_eq!(m.header, "# A header.\n# Two lines.\n");
        assert_eq!(Manifest::parse(&m.to_text()).unwrap(), m);
        m.entries[0].hashes = vec![1, u64::MAX];
        let again = Manifest::parse(&m.to_text()).unwrap();
        assert_eq!(again, m);
        assert!(m.to_text().contains("hashes = [\"0x0000000000000001\", \"0xffffffffffffffff\"]"));
    }

    #[test]
    fn inputs_are_held_from_their_step() {
        let m = Manifest::parse(TEXT).unwrap();
        let on = RunOn { threads: 1, unit: None, hash_in_step: false };
        let hashes = m.entries[0].run(on).unwrap();
        let mut world = m.entries[0].scenario().unwrap().world().unwrap();
        assert_eq!(hashes[0], world.state_hash());
        world.step_n(3);
        world.hold_input(Vec3::new(0.5, 0.0, 0.1)).unwrap();
        world.step_n(2);
        assert_eq!(hashes[1], world.state_hash());
    }

    #[test]
    fn bad_entries_are_named() {
        let bad = |from: &str, to: &str| Manifest::parse(&TEXT.replace(from, to)).unwrap_err().to_string();
        assert!(bad("steps = [0, 5]", "steps = [5, 0]").contains("entry `a`: steps must be"));
        assert!(bad("hashes = []", "hashes = [\"0x1\"]").contains("1 hashes for 2 steps"));
        assert!(bad("hashes = []", "hashes = [\"12\", \"0x1\"]").contains("`12` is not a hash"));
        assert!(bad("name = ", "nom = ").contains("unknown field `nom`"));
        let m = Manifest::parse(&TEXT.replace("set = [\"target_law=external\"]\n", "")).unwrap();
        assert!(m.entries[0].scenario().unwrap_err().to_string().contains("inputs need `target_law=external`"));
    }
}
