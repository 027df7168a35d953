//! From command-line flags to a validated [`Scenario`], in one direction.

use anyhow::{bail, Context, Result};
use sim_core::records::RecordedStep;
use sim_core::scenario;
use sim_core::{records, Scenario, Schedule, VectorUnit};
use std::path::{Path, PathBuf};

/// Where the scenario comes from and what overrides it.
#[derive(Debug, Clone, clap::Args)]
pub struct ScenarioArgs {
    /// A built-in scenario name (see `sim-server list`) or a path to a TOML file.
    #[arg(long, value_name = "NAME|PATH")]
    pub scenario: String,
    /// Override a scenario key, validated like the file (e.g. `--set c_p=8`, `--set law=exact`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The fixed step (same as `--set dt=DT`).
    #[arg(long, value_name = "DT")]
    pub dt: Option<f64>,
    /// The end time (same as `--set until=T`).
    #[arg(long, value_name = "T")]
    pub until: Option<f64>,
    /// Initial data from a states CSV (its first step, or `--init-step`); the run resumes there.
    #[arg(long, value_name = "FILE.csv")]
    pub init: Option<PathBuf>,
    /// The step of `--init` to start from (default: the first step in the file).
    #[arg(long, value_name = "STEP", requires = "init")]
    pub init_step: Option<u64>,
    /// Worker threads for the agents (the results are bit-identical for any count).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub threads: usize,
    /// The vector instructions of the agent loops: auto (the widest the CPU has), baseline,
    /// avx2 or avx512 (the results are bit-identical for any choice).
    #[arg(long, default_value = "auto", value_name = "UNIT")]
    pub vector_unit: String,
    /// How RK4 runs over the agents: auto, stages (one pass per stage) or streaming (the mean
    /// field on the sphere: all four stages per block of agents; faster beyond the caches). The
    /// results are bit-identical.
    #[arg(long, default_value = "auto", value_name = "SCHEDULE")]
    pub schedule: Schedule,
}

impl ScenarioArgs {
    /// Reads, overrides and validates the scenario; `extra` are further `key=value` overrides.
    pub fn load(&self, extra: &[String]) -> Result<Scenario> {
        Ok(self.load_with_init(extra)?.0)
    }

    /// [`ScenarioArgs::load`], and the bytes of the `--init` file the world is built from (read
    /// once: a journal keeps exactly those).
    pub fn load_with_init(&self, extra: &[String]) -> Result<(Scenario, Option<Vec<u8>>)> {
        self.load_by(extra, |text, overrides, init| {
            Scenario::parse_within(text, overrides, init, crate::memory::available())
        })
    }

    /// [`ScenarioArgs::load`], refused beyond `memory` bytes instead of the memory available.
    pub fn load_within(&self, extra: &[String], memory: u64) -> Result<Scenario> {
        let (sc, _) =
            self.load_by(extra, |text, overrides, init| Scenario::parse_within(text, overrides, init, memory))?;
        Ok(sc)
    }

    /// [`ScenarioArgs::load`] for part `index` of a run split into `parts` (`sim-mpi`, a part per
    /// rank), whose share of this host's memory is `memory` bytes: the scenario holds that
    /// part's agents only ([`Scenario::parse_part`]).
    pub fn load_part(&self, extra: &[String], parts: usize, index: usize, memory: u64) -> Result<Scenario> {
        let (sc, _) = self.load_by(extra, |text, overrides, init| {
            Scenario::parse_part(text, overrides, init, memory, parts, index)
        })?;
        Ok(sc)
    }

    fn load_by(
        &self,
        extra: &[String],
        parse: impl FnOnce(&str, &[String], Option<RecordedStep>) -> Result<Scenario, sim_core::ScenarioError>,
    ) -> Result<(Scenario, Option<Vec<u8>>)> {
        let text = scenario_text(&self.scenario)?;
        let mut overrides = self.set.clone();
        for (flag, key, value) in [("--dt", "dt", self.dt), ("--until", "until", self.until)] {
            match value {
                Some(x) if !x.is_finite() => bail!("{flag} must be a finite number, got {x}"),
                Some(x) => overrides.push(format!("{key}={x:?}")),
                None => {}
            }
        }
        overrides.extend_from_slice(extra);
        let (init, init_bytes) = match &self.init {
            Some(path) => {
                let (init, bytes) = read_init(path, self.init_step)?;
                (Some(init), Some(bytes))
            }
            None => (None, None),
        };
        if self.threads == 0 {
            anyhow::bail!("--threads must be at least 1");
        }
        let sc = parse(&text, &overrides, init).with_context(|| format!("scenario `{}`", self.scenario))?;
        let unit = VectorUnit::parse_choice(&self.vector_unit)
            .and_then(|u| u.map(VectorUnit::check).transpose())
            .context("--vector-unit")?;
        let sc = sc
            .with_execution(self.threads, unit, self.schedule)
            .with_context(|| format!("scenario `{}` with --threads, --vector-unit, --schedule", self.scenario))?;
        Ok((sc, init_bytes))
    }
}

/// The TOML text of a built-in name or a file path.
pub fn scenario_text(name_or_path: &str) -> Result<String> {
    if let Some(text) = scenario::builtin(name_or_path) {
        return Ok(text.to_string());
    }
    let path = Path::new(name_or_path);
    if path.extension().is_some_and(|e| e == "toml") || path.exists() {
        return std::fs::read_to_string(path).with_context(|| format!("--scenario: cannot read {}", path.display()));
    }
    let names: Vec<&str> = scenario::BUILTIN.iter().map(|(n, _)| *n).collect();
    bail!("--scenario: `{name_or_path}` is neither a built-in scenario ({}) nor a .toml file", names.join(", "))
}

fn read_init(path: &Path, step: Option<u64>) -> Result<(RecordedStep, Vec<u8>)> {
    let bytes = std::fs::read(path).with_context(|| format!("--init: cannot read {}", path.display()))?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| anyhow::anyhow!("--init {}: not UTF-8 text (byte {} is not)", path.display(), e.valid_up_to()))?;
    let rec = records::read_step(text, step).with_context(|| format!("--init {}", path.display()))?;
    Ok((rec, bytes))
}
