//! `sim-mpi golden`: the golden manifest's state hashes from runs split across the job's ranks,
//! the check that a split run keeps the contract of one process (ARCHITECTURE.md, Invariants).

use anyhow::{bail, Context, Result};
use sim_core::golden::{Manifest, RunOn};
use sim_core::Peers;
use std::path::PathBuf;
use std::sync::Arc;

/// The manifest this build was made with.
const BUILT_WITH: &str = include_str!("../../sim-core/tests/golden.toml");

/// Flags of `sim-mpi golden`.
#[derive(Debug, clap::Args)]
pub struct GoldenArgs {
    /// The manifest to check [default: the one this build was made with,
    /// sim-core/tests/golden.toml].
    #[arg(long, value_name = "FILE.toml")]
    manifest: Option<PathBuf>,
    /// Worker threads per rank (the hashes are the same for any count).
    #[arg(long, default_value_t = 1, value_name = "N")]
    threads: usize,
}

/// What the check found.
pub struct Checked {
    /// Entries whose every hash matched.
    pub matched: usize,
    /// Entries with a hash that differs.
    pub differ: usize,
}

/// Runs every entry of the manifest split across `peers` (every rank calls it with the same
/// flags) and prints, on rank 0, a line per entry: `ok` or the first step whose hash differs.
/// Every rank gets the same [`Checked`].
pub fn run(args: &GoldenArgs, peers: Arc<dyn Peers>) -> Result<Checked> {
    if args.threads == 0 {
        bail!("--threads must be at least 1");
    }
    let text = match &args.manifest {
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("--manifest: cannot read {}", path.display()))?
        }
        None => BUILT_WITH.to_string(),
    };
    let manifest = Manifest::parse(&text)?;
    if !manifest.is_current() {
        bail!(
            "the manifest is of hash version {} and bits version {}; this build's are {} and {}",
            manifest.hash_version,
            manifest.bits_version,
            sim_core::hash::HASH_VERSION,
            sim_core::hash::BITS_VERSION
        );
    }
    let first = peers.part() == 0;
    let on = RunOn { threads: args.threads, unit: None, hash_in_step: false };
    let mut checked = Checked { matched: 0, differ: 0 };
    // Printed after the last collective call, so a reader that closes the output strands no rank.
    let mut lines = Vec::with_capacity(manifest.entries.len() + 1);
    for entry in &manifest.entries {
        if entry.hashes.len() != entry.steps.len() {
            bail!("golden manifest entry `{}` has no hashes: bless it first", entry.name);
        }
        let hashes = entry.run_part(on, peers.clone())?;
        let line = match entry.steps.iter().zip(hashes.iter().zip(&entry.hashes)).find(|(_, (g, w))| g != w) {
            None => {
                checked.matched += 1;
                format!("ok ({} hashes, to step {})", hashes.len(), entry.steps.last().copied().unwrap_or(0))
            }
            Some((step, (got, want))) => {
                checked.differ += 1;
                format!("DIFFERS at step {step}: {got:#018x}, the manifest says {want:#018x}")
            }
        };
        lines.push(format!("{:28} {line}", entry.name));
    }
    if first {
        let Checked { matched, differ } = checked;
        lines.push(format!(
            "golden          {matched} entries match on {} ranks × {} thread(s), {differ} differ",
            peers.parts(),
            args.threads
        ));
        for line in lines {
            sim_protocol::outln!("{line}")?;
        }
    }
    Ok(checked)
}
