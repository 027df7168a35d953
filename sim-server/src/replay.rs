//! `sim-server replay`: re-runs a journal without any clock and checks every recorded hash.

use crate::journal::{self, Entry, Journal};
use crate::progress::Progress;
use crate::savefile;
use anyhow::{bail, ensure, Context, Result};
use sim_core::{records, Scenario, World};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Flags of `sim-server replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The journal written by `sim-server serve --journal` (its restored states are read from
    /// `FILE.states/`, beside it).
    #[arg(long, value_name = "FILE")]
    journal: PathBuf,
    /// Exit with code 1 at the first hash that differs (otherwise report it and go on).
    #[arg(long)]
    verify: bool,
    /// Replay at most N steps, and accept jumps of up to N steps between two lines (default:
    /// 10⁹ steps in all, jumps of at most max(hash-every, 10⁶)).
    #[arg(long, value_name = "N")]
    max_steps: Option<u64>,
}

/// The outcome of a replay.
#[derive(Debug, PartialEq)]
pub enum Verdict {
    /// Every recorded hash matched; `closed` is the end line's reason, if the journal has one.
    Identical { hashes: usize, final_step: u64, closed: Option<String> },
    /// The first step whose hash differs.
    Differs { step: u64, recorded: u64, replayed: u64 },
}

/// Steps a world forward, showing progress on a terminal.
struct Stepper {
    done: u64,
    progress: Progress,
}

impl Stepper {
    fn advance(&mut self, world: &mut World, step: u64) -> Result<()> {
        let now = world.step_index();
        ensure!(step >= now, "journal out of order: an entry for step {step} after step {now}");
        let mut left = step - now;
        while left > 0 {
            let k = left.min(4096);
            world.step_n(k);
            left -= k;
            self.done += k;
            self.progress.update(self.done);
        }
        Ok(())
    }
}

/// Re-runs `journal`, whose restored states are kept in `states` ([`journal::states_dir`]),
/// and compares its hashes; refuses a journal of other state bits, and one whose steps cannot
/// be its server's (before any step: [`Journal::steps_to_replay`]).
pub fn replay_journal(journal: &Journal, states: &Path, max_steps: Option<u64>) -> Result<Verdict> {
    journal.check_bits()?;
    let total = journal.steps_to_replay(max_steps)?;
    let mut entries = journal.entries.iter().zip(&journal.lines);
    let init = match entries.next() {
        Some((Entry::Init { .. }, _)) => None,
        Some((Entry::InitFile { step, file, hash }, no)) => {
            let path = journal::kept_init(states, file.digest);
            let what = || format!("journal line {no}: the kept --init file {}", path.display());
            let bytes = std::fs::read(&path).with_context(what)?;
            ensure!(
                savefile::fnv1a64(&bytes) == file.digest,
                "{}: its bytes do not have the digest it is kept under: the file was replaced",
                what()
            );
            let text = String::from_utf8(bytes).map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", what()))?;
            let rec = records::read_step(&text, Some(*step)).with_context(what)?;
            Some((rec, *hash))
        }
        _ => bail!("journal: the first entry must be `init` or `init-file`"),
    };
    let expected_init_hash = init.as_ref().map(|(_, h)| *h);
    let sc = Scenario::parse(&journal.scenario, &[], init.map(|(e, _)| e)).context("the journal's scenario")?;
    let mut world = sc.world()?;
    // The step checks counted from the init line's step: the world must start there.
    let init_step = journal.entries.first().map_or(0, Entry::step);
    ensure!(
        world.step_index() == init_step,
        "journal: the init line says step {init_step}, its scenario starts at step {}",
        world.step_index()
    );
    if let Some(h) = expected_init_hash {
        if world.state_hash() != h {
            bail!("the init file's state no longer has the journaled hash {h:016x}");
        }
    }
    let mut stepper = Stepper { done: 0, progress: Progress::new(total, world.model().n(), false) };
    let mut hashes = 0;
    let mut closed = None;
    for (entry, no) in entries {
        match entry {
            Entry::Init { .. } | Entry::InitFile { .. } => bail!("journal line {no}: a second init entry"),
            Entry::Input { step, u, .. } => {
                stepper.advance(&mut world, *step)?;
                world
                    .hold_input(sim_core::Vec3::new(u[0], u[1], u[2]))
                    .with_context(|| format!("journal line {no}"))?;
            }
            Entry::Reset { step } => {
                stepper.advance(&mut world, *step)?;
                world = sc.world()?;
            }
            Entry::Restore { step, state, new_step, hash } => {
                stepper.advance(&mut world, *step)?;
                let path = journal::kept_state(states, state.digest);
                let what = || format!("journal line {no}: the restored state {}", path.display());
                let bytes = savefile::read(&path).with_context(what)?;
                let saved = savefile::decode(&bytes, &world).with_context(what)?;
                ensure!(
                    saved.checksum == state.digest,
                    "{}: its checksum is {:016x}, not the digest it is kept under: the file was replaced",
                    what(),
                    saved.checksum
                );
                ensure!(
                    saved.step == *new_step,
                    "{}: it is at step {}, the journal says {new_step}",
                    what(),
                    saved.step
                );
                world.restore(saved.state, saved.step, saved.held)?;
                if world.state_hash() != *hash {
                    return Ok(Verdict::Differs { step: *new_step, recorded: *hash, replayed: world.state_hash() });
                }
            }
            Entry::Hash { step, hash } => {
                stepper.advance(&mut world, *step)?;
                hashes += 1;
                let replayed = world.state_hash();
                if replayed != *hash {
                    return Ok(Verdict::Differs { step: *step, recorded: *hash, replayed });
                }
            }
            Entry::End { step, hash, reason } => {
                stepper.advance(&mut world, *step)?;
                let replayed = world.state_hash();
                if replayed != *hash {
                    return Ok(Verdict::Differs { step: *step, recorded: *hash, replayed });
                }
                closed = Some(reason.clone());
            }
        }
    }
    stepper.progress.finish();
    Ok(Verdict::Identical { hashes, final_step: world.step_index(), closed })
}

/// What `replay` prints for `verdict`: for an identical replay, how the journal ends, saying
/// only what the journal shows.
pub fn report(journal: &Journal, verdict: &Verdict) -> String {
    match verdict {
        Verdict::Identical { hashes, final_step, closed: Some(reason) } => {
            format!("identical: {hashes} hashes checked, final step {final_step} (closed cleanly at step {final_step}: {reason})")
        }
        Verdict::Identical { hashes, final_step, closed: None } => {
            let end = if journal.format < 3 {
                format!("; journal format {} has no end line, so whether it is complete cannot be told", journal.format)
            } else {
                let cut = if journal.cut { " ends in the middle of a line (left out) and" } else { "" };
                format!(
                    "; the journal{cut} has no end line: its server was killed or could not write it (for example a \
                     full disk); the server's log says which"
                )
            };
            format!("identical: {hashes} hashes checked through step {final_step}{end}")
        }
        Verdict::Differs { step, recorded, replayed } => {
            format!("differs at step {step}: journal {recorded:016x}, replay {replayed:016x}")
        }
    }
}

/// Runs `sim-server replay`.
pub fn run(args: &ReplayArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.journal)
        .with_context(|| format!("--journal: cannot read {}", args.journal.display()))?;
    let journal = Journal::parse(&text).with_context(|| format!("--journal {}", args.journal.display()))?;
    journal.check_bits().with_context(|| format!("--journal {}", args.journal.display()))?;
    let this_build = format!("{} protocol {:016x}", env!("CARGO_PKG_VERSION"), sim_protocol::protocol_hash());
    if journal.build != this_build {
        eprintln!(
            "warning: the journal was written by build `{}`, this is `{this_build}`; both compute state bits v{}, so \
             the hashes should match",
            journal.build,
            sim_core::hash::BITS_VERSION
        );
    }
    let states = journal::states_dir(&args.journal);
    let verdict = replay_journal(&journal, &states, args.max_steps)
        .with_context(|| format!("--journal {}", args.journal.display()))?;
    sim_protocol::outln!("{}", report(&journal, &verdict))?;
    Ok(match verdict {
        Verdict::Differs { .. } if args.verify => ExitCode::from(1),
        _ => ExitCode::SUCCESS,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::{JournalWriter, Restored};
    use proptest::prelude::*;
    use std::time::{Duration, Instant};

    const SCENARIO: &str = "paper-complete-exact";

    fn dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("spheretrack-replay-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn scenario() -> Scenario {
        Scenario::parse(sim_core::scenario::builtin(SCENARIO).unwrap(), &[], None).unwrap()
    }

    /// A journal of 30 steps, hashed every step, closed with `end` unless `close` is false.
    fn journal_text(dir: &Path, close: bool) -> String {
        let sc = scenario();
        let path = dir.join("j");
        let mut w = JournalWriter::create(&path, sc.toml(), 1).unwrap();
        let mut world = sc.world().unwrap();
        w.entry(&Entry::Init { step: 0 }).unwrap();
        w.entry(&Entry::Hash { step: 0, hash: world.state_hash() }).unwrap();
        for _ in 0..30 {
            world.step();
            w.entry(&Entry::Hash { step: world.step_index(), hash: world.state_hash() }).unwrap();
        }
        w.line(format_args!("note 30 exit: shutdown request")).unwrap();
        if close {
            w.finish(30, world.state_hash(), "shutdown request").unwrap();
        } else {
            w.flush().unwrap();
        }
        std::fs::read_to_string(&path).unwrap()
    }

    fn replayed(text: &str, dir: &Path) -> String {
        let j = Journal::parse(text).unwrap();
        let verdict = replay_journal(&j, &journal::states_dir(&dir.join("j")), None).unwrap();
        report(&j, &verdict)
    }

    #[test]
    fn a_closed_journal_says_how_it_ended_and_a_cut_one_says_that_its_end_is_missing() {
        let d = dir("ends");
        let closed = journal_text(&d, true);
        assert_eq!(
            replayed(&closed, &d),
            "identical: 31 hashes checked, final step 30 (closed cleanly at step 30: shutdown request)"
        );
        // Cut at a line boundary: before the end line, and within the hashes.
        let without_end = &closed[..closed.rfind("end ").unwrap()];
        let said = replayed(without_end, &d);
        assert!(
            said.starts_with("identical: 31 hashes checked through step 30; the journal has no end line"),
            "{said}"
        );
        assert!(said.contains("killed or could not write it (for example a full disk); the server's log says which"));
        let early = &closed[..closed.find("hash 20 ").unwrap()];
        assert!(replayed(early, &d).starts_with("identical: 20 hashes checked through step 19; the journal has no end"));
        let mid_line = &closed[..closed.find("hash 20 ").unwrap() + 4];
        assert!(replayed(mid_line, &d).contains("the journal ends in the middle of a line (left out) and has no end"));
        // An unclosed writer's journal is the same.
        let open = journal_text(&d, false);
        assert!(replayed(&open, &d).contains("through step 30; the journal has no end line"));
        // An end line whose hash is not the state's is a difference.
        let end = closed.rfind("end 30 ").unwrap();
        let forged = format!("{}end 30 0000000000000000 shutdown request\n", &closed[..end]);
        let j = Journal::parse(&forged).unwrap();
        assert!(matches!(replay_journal(&j, &d, None).unwrap(), Verdict::Differs { step: 30, recorded: 0, .. }));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn an_absurd_step_is_refused_at_once() {
        let d = dir("absurd");
        let closed = journal_text(&d, true);
        let start = Instant::now();
        for huge in ["18446744073709551615", "1000000000000"] {
            for (line, needle) in [
                (format!("hash {huge} 0000000000000000"), "cannot belong to its journal"),
                (format!("input {huge} 1 1 0 0 0"), "cannot belong to its journal"),
            ] {
                let text = closed.replace("hash 12 ", &format!("{line}\nhash 12 "));
                let j = Journal::parse(&text).unwrap();
                let err = format!("{:#}", replay_journal(&j, &d, None).unwrap_err());
                assert!(err.contains(needle), "{err}");
            }
            let forged = closed.replace("hash-every 1", "hash-every 18446744073709551615");
            let text = forged.replace("hash 12 ", &format!("hash {huge} 00\nhash 12 "));
            let err = format!("{:#}", replay_journal(&Journal::parse(&text).unwrap(), &d, None).unwrap_err());
            assert!(err.contains("more than the limit without --max-steps"), "{err}");
        }
        // An init line whose step is not the scenario's start would shift every count.
        let init = closed.find("\ninit 0\n").unwrap();
        let shifted = format!("{}\ninit 1000000000000\nhash 1000000000001 00\n", &closed[..init]);
        let err = format!("{:#}", replay_journal(&Journal::parse(&shifted).unwrap(), &d, None).unwrap_err());
        assert!(err.contains("the init line says step 1000000000000, its scenario starts at step 0"), "{err}");
        assert!(start.elapsed() < Duration::from_secs(1), "refused before stepping: {:?}", start.elapsed());
        let _ = std::fs::remove_dir_all(&d);
    }

    /// A journal of 10 steps, a restore to step 5 (kept twice: written once) and 3 more steps;
    /// returns its text, the world at its end and the restored digest.
    fn restored_journal(d: &Path) -> (String, World, u64) {
        let sc = scenario();
        let path = d.join("j");
        let mut w = JournalWriter::create(&path, sc.toml(), 1).unwrap();
        let mut world = sc.world().unwrap();
        w.entry(&Entry::Init { step: 0 }).unwrap();
        world.step_n(5);
        let bytes = savefile::encode(&world);
        let digest = savefile::decode(&bytes, &world).unwrap().checksum;
        world.step_n(5);
        w.entry(&Entry::Hash { step: 10, hash: world.state_hash() }).unwrap();
        let saved = savefile::decode(&bytes, &world).unwrap();
        world.restore(saved.state, saved.step, saved.held).unwrap();
        let state = Restored::new(digest, bytes);
        let entry = Entry::Restore { step: 10, state, new_step: 5, hash: world.state_hash() };
        w.entry(&entry).unwrap();
        w.entry(&entry).unwrap();
        world.step_n(3);
        w.finish(8, world.state_hash(), "shutdown request").unwrap();
        (std::fs::read_to_string(&path).unwrap(), world, digest)
    }

    #[test]
    fn a_restore_replays_from_the_kept_state_and_refuses_a_replaced_one() {
        let d = dir("kept");
        let path = d.join("j");
        let (text, mut world, digest) = restored_journal(&d);
        let bytes = std::fs::read(journal::kept_state(&journal::states_dir(&path), digest)).unwrap();
        assert_eq!(savefile::decode(&bytes, &world).unwrap().step, 5);
        let kept = journal::kept_state(&journal::states_dir(&path), digest);
        assert_eq!(std::fs::read_dir(journal::states_dir(&path)).unwrap().count(), 1, "kept once");
        assert!(text.contains(&format!("\nrestore 10 {digest:016x} 5 ")), "{text}");
        assert!(replayed(&text, &d).starts_with("identical: 1 hashes checked, final step 8 (closed cleanly"));
        // A kept state replaced by another valid save file is refused, by its digest.
        world.step_n(1);
        savefile::save(&world, &kept).unwrap();
        let j = Journal::parse(&text).unwrap();
        let err = format!("{:#}", replay_journal(&j, &journal::states_dir(&path), None).unwrap_err());
        assert!(err.contains("not the digest it is kept under: the file was replaced"), "{err}");
        std::fs::remove_file(&kept).unwrap();
        let err = format!("{:#}", replay_journal(&j, &journal::states_dir(&path), None).unwrap_err());
        assert!(err.contains("journal line ") && err.contains("cannot read"), "{err}");
        let _ = std::fs::remove_dir_all(&d);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        /// Never a panic: a journal with a line changed, inserted, deleted or repeated (the
        /// scenario kept, so that a replay stays cheap) replays, differs or is refused with a
        /// reason.
        #[test]
        fn mutated_journals_replay_or_are_refused(at in 0usize..40, op in 0..4u8, line in prop_oneof![
            "(init|hash|input|reset|restore|end|note)( [0-9a-f]{1,6}){0,7}",
            Just("hash 18446744073709551615 00".to_string()),
            Just("input 1000000000000 1 1 0 0 0".to_string()),
            Just("restore 3 0a 0 00".to_string()),
            Just("end 30 00 why".to_string()),
        ]) {
            let d = dir("prop");
            let text = if at % 2 == 0 { journal_text(&d, true) } else { restored_journal(&d).0 };
            let mut lines: Vec<&str> = text.lines().collect();
            let first = lines.iter().position(|l| l.starts_with("init")).unwrap();
            let at = first + at % (lines.len() - first);
            match op {
                0 => lines[at] = &line,
                1 => lines.insert(at, &line),
                2 => drop(lines.remove(at)),
                _ => lines.insert(at, lines[at]),
            }
            if let Ok(j) = Journal::parse(&(lines.join("\n") + "\n")) {
                let _ = replay_journal(&j, &journal::states_dir(&d.join("j")), Some(5000)).map(|v| report(&j, &v));
            }
            let _ = std::fs::remove_dir_all(&d);
        }
    }
}
