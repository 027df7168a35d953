//! The journal: everything needed to re-run a served session bit for bit, as text.
//!
//! ```text
//! spheretrack-journal 2
//! build 0.1.0 protocol 1c2f...
//! state hash-v2 bits-v2               (sim_core::diagnostics::{HASH_VERSION, BITS_VERSION})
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
//! which it happened. The `state` line names the hash algorithm and the version of the state's
//! bits that the recorded hashes belong to: a journal of other bits (or of format 1, written
//! before the line existed, with bits v1) is refused by name ([`Journal::check_bits`]) rather
//! than replayed into "differs at step 0".

use anyhow::{bail, Context, Result};
use sim_core::diagnostics::{BITS_VERSION, HASH_VERSION};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The first line of every journal this build writes.
pub const MAGIC: &str = "spheretrack-journal 2";

/// The first line of journals written before the `state` line (their bits are v1).
const MAGIC_V1: &str = "spheretrack-journal 1";

/// What the recorded hashes are hashes of: the `state` line of the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateFormat {
    /// `sim_core::diagnostics::HASH_VERSION` of the writing build.
    pub hash: u32,
    /// `sim_core::diagnostics::BITS_VERSION` of the writing build.
    pub bits: u32,
}

impl StateFormat {
    /// This build's.
    pub const CURRENT: StateFormat = StateFormat { hash: HASH_VERSION, bits: BITS_VERSION };

    fn line(self) -> String {
        format!("state hash-v{} bits-v{}", self.hash, self.bits)
    }

    fn parse(fields: &[&str], line: usize) -> Result<Self> {
        let version = |field: &str, prefix: &str| {
            field.strip_prefix(prefix).and_then(|v| v.parse().ok()).with_context(|| {
                format!("journal line {line}: `{field}` is not `{prefix}<n>` (expected `state hash-v<n> bits-v<n>`)")
            })
        };
        match fields {
            [hash, bits] => Ok(StateFormat { hash: version(hash, "hash-v")?, bits: version(bits, "bits-v")? }),
            _ => bail!("journal line {line}: expected `state hash-v<n> bits-v<n>`"),
        }
    }
}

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
        w.line(format_args!("{}", StateFormat::CURRENT.line()))?;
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
    /// What its hashes are hashes of; `None` for a journal of format 1 (state bits v1).
    pub state: Option<StateFormat>,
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
        let versioned = match lines.next() {
            Some((_, MAGIC)) => true,
            Some((_, MAGIC_V1)) => false,
            _ => bail!("not a spheretrack journal (the first line must be `{MAGIC}`)"),
        };
        let mut state = None;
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
                Some("state") => state = Some(StateFormat::parse(&f[1..], no)?),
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
        if versioned && state.is_none() {
            bail!("journal: no `state hash-v<n> bits-v<n>` line in the header");
        }
        Ok(Journal { scenario, build, state, entries, cut })
    }

    /// Refuses a journal whose hashes were computed over other state bits or by another hash:
    /// a replay could only differ (at step 0 already), so say why instead.
    pub fn check_bits(&self) -> Result<()> {
        let this = StateFormat::CURRENT;
        let written = match self.state {
            Some(f) if f == this => return Ok(()),
            Some(f) => format!("hash v{} over state bits v{}", f.hash, f.bits),
            None => "over state bits v1 (journal format 1, written before the `state` line: sin, cos and pow \
                     from the system libm)"
                .to_string(),
        };
        bail!(
            "the journal's hashes are {written}, this build computes hash v{} over state bits v{}: they cannot \
             match. Replay it with the build that wrote it (`build {}`), or record the session again with this one",
            this.hash,
            this.bits,
            self.build
        )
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
        let mut text =
            format!("{MAGIC}\n{}\nscenario-begin\nname = \"x\"\nscenario-end\n", StateFormat::CURRENT.line());
        for e in &entries {
            text.push_str(&format!("{e}\n"));
        }
        let whole = Journal::parse(&text).unwrap();
        assert_eq!((whole.entries.as_slice(), whole.cut), (&entries[..], false));
        text.push_str("input 6 7 10 3fe0");
        let cut = Journal::parse(&text).unwrap();
        assert_eq!((cut.entries.as_slice(), cut.cut), (&entries[..], true));
    }

    fn journal(header: &str) -> String {
        format!("{header}\nhash-every 1\nscenario-begin\nname = \"x\"\nscenario-end\ninit 0\nhash 0 00000000000000ff\n")
    }

    #[test]
    fn this_builds_header_parses_and_passes_the_check() {
        let text = journal(&format!("{MAGIC}\nbuild 0.1.0 protocol 00\n{}", StateFormat::CURRENT.line()));
        let j = Journal::parse(&text).unwrap();
        assert_eq!(j.state, Some(StateFormat::CURRENT));
        assert_eq!(j.entries, vec![Entry::Init { step: 0 }, Entry::Hash { step: 0, hash: 0xff }]);
        j.check_bits().unwrap();
    }

    #[test]
    fn a_journal_of_older_bits_is_refused_by_name() {
        // Format 1: what every build before the `state` line wrote.
        let old = Journal::parse(&journal("spheretrack-journal 1\nbuild 0.1.0 protocol 1c2f")).unwrap();
        assert_eq!(old.state, None);
        let err = old.check_bits().unwrap_err().to_string();
        assert!(err.contains("state bits v1"), "{err}");
        assert!(err.contains(&format!("this build computes hash v{HASH_VERSION} over state bits v{BITS_VERSION}")));
        assert!(err.contains("build 0.1.0 protocol 1c2f") && err.contains("record the session again"), "{err}");

        let other = StateFormat { hash: HASH_VERSION, bits: BITS_VERSION - 1 };
        let text = journal(&format!("{MAGIC}\nbuild 0.0.9 protocol 00\n{}", other.line()));
        let err = Journal::parse(&text).unwrap().check_bits().unwrap_err().to_string();
        assert!(err.contains(&format!("hash v{HASH_VERSION} over state bits v{}", BITS_VERSION - 1)), "{err}");
    }

    #[test]
    fn a_versioned_journal_must_say_its_bits() {
        let err = Journal::parse(&journal(&format!("{MAGIC}\nbuild 0.1.0 protocol 00"))).unwrap_err().to_string();
        assert!(err.contains("no `state hash-v<n> bits-v<n>` line"), "{err}");
        let bad = journal(&format!("{MAGIC}\nbuild 0.1.0 protocol 00\nstate hash-2 bits-v2"));
        let err = Journal::parse(&bad).unwrap_err().to_string();
        assert!(err.contains("line 3: `hash-2` is not `hash-v<n>`"), "{err}");
        let err = Journal::parse("spheretrack-journal 3\n").unwrap_err().to_string();
        assert!(err.contains("not a spheretrack journal"), "{err}");
    }
}
