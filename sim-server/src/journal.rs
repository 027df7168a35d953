//! The journal: everything needed to re-run a served session bit for bit, as text.
//!
//! ```text
//! spheretrack-journal 1
//! build 0.1.0 protocol 1c2f...
//! hash-every 1
//! scenario-begin
//! <the scenario's canonical TOML, overrides applied>
//! scenario-end
//! init <step>                         (initial state: the scenario's own data)
//! init-file <step> <path> <hash>      (or a states CSV given with --init)
//! input <step> <client> <seq> <ux> <uy> <uz>   (f64 bits in hex; held from <step> on)
//! reset <step>
//! restore <step> <path> <new step> <hash>
//! hash <step> <hash>
//! note <step> <free text>             (pause, resume, evictions, ...: not needed to replay)
//! ```
//!
//! Lines are in the order the server did things; every state-changing line names the step at
//! which it happened.

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The first line of every journal.
pub const MAGIC: &str = "spheretrack-journal 1";

/// A journal being written.
pub struct JournalWriter {
    out: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl JournalWriter {
    /// Creates `path` and writes the header.
    pub fn create(path: &Path, scenario_toml: &str, hash_every: u64) -> Result<Self> {
        let file =
            std::fs::File::create(path).with_context(|| format!("--journal: cannot create {}", path.display()))?;
        let mut w = JournalWriter { out: std::io::BufWriter::new(file), path: path.to_path_buf() };
        w.line(format_args!("{MAGIC}"))?;
        w.line(format_args!("build {} protocol {:016x}", env!("CARGO_PKG_VERSION"), sim_protocol::protocol_hash()))?;
        w.line(format_args!("hash-every {hash_every}"))?;
        w.line(format_args!("scenario-begin"))?;
        for l in scenario_toml.lines() {
            w.line(format_args!("{l}"))?;
        }
        w.line(format_args!("scenario-end"))?;
        Ok(w)
    }

    /// Appends one line.
    pub fn line(&mut self, args: std::fmt::Arguments<'_>) -> Result<()> {
        self.out.write_fmt(args).and_then(|_| self.out.write_all(b"\n")).with_context(|| self.context())
    }

    /// Flushes to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().with_context(|| self.context())
    }

    fn context(&self) -> String {
        format!("writing the journal {}", self.path.display())
    }
}

/// One state-relevant event of a journal.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// The run starts from the scenario's data at this step.
    Init { step: u64 },
    /// The run starts from a states CSV.
    InitFile { step: u64, path: PathBuf, hash: u64 },
    /// From `step` on, the target input is `u`.
    Input { step: u64, client: u64, seq: u64, u: [f64; 3] },
    /// Reset to the scenario's start at `step`.
    Reset { step: u64 },
    /// Restored from a save file at `step`, continuing at `new_step`.
    Restore { step: u64, path: PathBuf, new_step: u64, hash: u64 },
    /// The state at `step` has this hash.
    Hash { step: u64, hash: u64 },
}

impl std::fmt::Display for Entry {
    /// The entry as its journal line (what [`Journal::parse`] reads back).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Entry::Init { step } => write!(f, "init {step}"),
            Entry::InitFile { step, path, hash } => write!(f, "init-file {step} {} {hash:016x}", path.display()),
            Entry::Input { step, client, seq, u } => {
                write!(f, "input {step} {client} {seq} {} {} {}", bits(u[0]), bits(u[1]), bits(u[2]))
            }
            Entry::Reset { step } => write!(f, "reset {step}"),
            Entry::Restore { step, path, new_step, hash } => {
                write!(f, "restore {step} {} {new_step} {hash:016x}", path.display())
            }
            Entry::Hash { step, hash } => write!(f, "hash {step} {hash:016x}"),
        }
    }
}

/// A parsed journal.
#[derive(Debug, Clone)]
pub struct Journal {
    /// The scenario's canonical TOML.
    pub scenario: String,
    /// The build that wrote it.
    pub build: String,
    /// The events, in order.
    pub entries: Vec<Entry>,
    /// Whether the text ended in the middle of a line (its server was killed while writing);
    /// that line is left out.
    pub cut: bool,
}

fn hex(s: &str, line: usize) -> Result<u64> {
    u64::from_str_radix(s, 16).with_context(|| format!("journal line {line}: `{s}` is not a hex number"))
}

fn num(s: &str, line: usize) -> Result<u64> {
    s.parse().with_context(|| format!("journal line {line}: `{s}` is not a step number"))
}

/// Formats f64 bits for the journal.
pub fn bits(x: f64) -> String {
    format!("{:016x}", x.to_bits())
}

impl Journal {
    /// Parses a journal's text.
    pub fn parse(text: &str) -> Result<Self> {
        // A killed server leaves its last line unfinished: everything before it still counts.
        let cut = !text.is_empty() && !text.ends_with('\n');
        let text = if cut { &text[..text.rfind('\n').map_or(0, |i| i + 1)] } else { text };
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
        match lines.next() {
            Some((_, MAGIC)) => {}
            _ => bail!("not a spheretrack journal (the first line must be `{MAGIC}`)"),
        }
        let mut scenario = String::new();
        let mut build = String::new();
        let mut entries = Vec::new();
        let mut in_scenario = false;
        for (no, line) in lines {
            if in_scenario {
                if line == "scenario-end" {
                    in_scenario = false;
                } else {
                    scenario.push_str(line);
                    scenario.push('\n');
                }
                continue;
            }
            let f: Vec<&str> = line.split_whitespace().collect();
            let arity = |n: usize| -> Result<()> {
                if f.len() == n {
                    Ok(())
                } else {
                    bail!("journal line {no}: `{}` takes {} fields, found {}", f[0], n - 1, f.len() - 1)
                }
            };
            match f.first().copied() {
                None => {}
                Some("build") => build = f[1..].join(" "),
                Some("hash-every") | Some("note") => {}
                Some("scenario-begin") => in_scenario = true,
                Some("init") => {
                    arity(2)?;
                    entries.push(Entry::Init { step: num(f[1], no)? });
                }
                Some("init-file") => {
                    arity(4)?;
                    entries.push(Entry::InitFile { step: num(f[1], no)?, path: f[2].into(), hash: hex(f[3], no)? });
                }
                Some("input") => {
                    arity(7)?;
                    let u = [
                        f64::from_bits(hex(f[4], no)?),
                        f64::from_bits(hex(f[5], no)?),
                        f64::from_bits(hex(f[6], no)?),
                    ];
                    entries.push(Entry::Input { step: num(f[1], no)?, client: num(f[2], no)?, seq: num(f[3], no)?, u });
                }
                Some("reset") => {
                    arity(2)?;
                    entries.push(Entry::Reset { step: num(f[1], no)? });
                }
                Some("restore") => {
                    arity(5)?;
                    entries.push(Entry::Restore {
                        step: num(f[1], no)?,
                        path: f[2].into(),
                        new_step: num(f[3], no)?,
                        hash: hex(f[4], no)?,
                    });
                }
                Some("hash") => {
                    arity(3)?;
                    entries.push(Entry::Hash { step: num(f[1], no)?, hash: hex(f[2], no)? });
                }
                Some(other) => bail!("journal line {no}: unknown entry `{other}`"),
            }
        }
        if in_scenario {
            bail!("journal: `scenario-begin` without `scenario-end`");
        }
        if scenario.is_empty() {
            bail!("journal: no scenario");
        }
        Ok(Journal { scenario, build, entries, cut })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_round_trip_and_a_cut_last_line_is_left_out() {
        let entries = [
            Entry::Init { step: 0 },
            Entry::Hash { step: 0, hash: 0xabc },
            Entry::Input { step: 3, client: 7, seq: 9, u: [0.5, -0.0, f64::MIN_POSITIVE] },
            Entry::Restore { step: 4, path: "/tmp/s.bin".into(), new_step: 2, hash: 0xdef },
            Entry::Reset { step: 5 },
        ];
        let mut text = format!("{MAGIC}\nscenario-begin\nname = \"x\"\nscenario-end\n");
        for e in &entries {
            text.push_str(&format!("{e}\n"));
        }
        let whole = Journal::parse(&text).unwrap();
        assert_eq!((whole.entries.as_slice(), whole.cut), (&entries[..], false));
        text.push_str("input 6 7 10 3fe0");
        let cut = Journal::parse(&text).unwrap();
        assert_eq!((cut.entries.as_slice(), cut.cut), (&entries[..], true));
    }
}
