//! Save, restore and the journal, through the machine and a journal writer as the IO loop
//! drives them: no ports, no processes.

use super::machine::{Effect, Event, Machine, Settings};
use crate::journal::{self, Entry, Journal, JournalWriter};
use crate::pace::Pace;
use crate::replay::{replay_journal, report};
use sim_protocol::{ControlKind, ControlRequest, ControlResponse, Limits};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A served `paper-complete-exact` journaling to `<dir>/j`, and its writer.
struct Served {
    m: Machine,
    writer: Option<JournalWriter>,
    /// The journal's path, where a save is refused.
    journal_path: PathBuf,
    dir: PathBuf,
}

impl Served {
    fn start(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("spheretrack-serve-journal-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let sc = sim_core::Scenario::parse(sim_core::scenario::builtin("paper-complete-exact").unwrap(), &[], None)
            .expect("valid scenario");
        let world = super::machine::fresh_world(&sc).unwrap();
        let mut writer = JournalWriter::create(&dir.join("j"), sc.toml(), 1).unwrap();
        // What `serve::run` writes before the machine starts.
        writer.entry(&Entry::Init { step: 0 }).unwrap();
        writer.entry(&Entry::Hash { step: 0, hash: world.state_hash() }).unwrap();
        let settings = Settings {
            external: false,
            max_u: 10.0,
            paused: false,
            exit_at_until: false,
            min_participants: 1,
            hash_every: 1,
            journal: true,
            when_empty: sim_protocol::WhenEmpty::Wait,
            limits: Limits::default(),
        };
        let m = Machine::new(sc, world, settings, Pace::Fast, Instant::now());
        let journal_path = writer.path().to_path_buf();
        let mut s = Served { m, writer: Some(writer), journal_path, dir };
        s.carry_out();
        s
    }

    /// What `Io::carry_out` does with the journal's and the files' effects; the response, if
    /// a request was answered.
    fn carry_out(&mut self) -> Option<ControlResponse> {
        let mut response = None;
        let mut effects = Vec::new();
        loop {
            self.m.swap_effects(&mut effects);
            if effects.is_empty() {
                return response;
            }
            for effect in effects.drain(..) {
                if let Some(done) = super::files::carry_out(&effect, Some(&self.journal_path)) {
                    self.m.handle(Event::File(done), Instant::now());
                    continue;
                }
                let w = self.writer.as_mut().expect("journaling");
                match effect {
                    Effect::Journal(entry) => w.entry(&entry).unwrap(),
                    Effect::Note { step, text } => w.line(format_args!("note {step} {text}")).unwrap(),
                    Effect::Respond(r) => response = Some(*r),
                    _ => {}
                }
            }
        }
    }

    /// Takes `n` steps, one a tick (the run is fast).
    fn steps(&mut self, n: u64) {
        for _ in 0..n {
            let before = self.m.world().step_index();
            self.m.handle(Event::Tick, Instant::now());
            self.carry_out();
            assert_eq!(self.m.world().step_index(), before + 1, "a fast run steps at every tick");
        }
    }

    fn request(&mut self, kind: ControlKind, path: &Path) -> Result<String, String> {
        let req = ControlRequest::new(kind).with_text(path.to_str().unwrap()).unwrap();
        self.m.handle(Event::Request(&req), Instant::now());
        let r = self.carry_out().expect("answered");
        if r.ok == 1 {
            Ok(r.message())
        } else {
            Err(r.message())
        }
    }

    /// Closes the journal as `serve::run` does and replays it.
    fn replayed(mut self) -> String {
        let w = self.writer.take().unwrap();
        let path = w.path().to_path_buf();
        w.finish(self.m.world().step_index(), self.m.world().state_hash(), "shutdown request").unwrap();
        let j = Journal::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let verdict = replay_journal(&j, &journal::states_dir(&path), None).unwrap();
        report(&j, &verdict)
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn a_save_onto_the_live_journal_or_its_kept_states_is_refused() {
    let mut s = Served::start("onto");
    s.steps(3);
    let d = s.dir.clone();
    std::os::unix::fs::symlink(d.join("j"), d.join("link")).unwrap();
    for target in [d.join("j"), d.join("./j"), d.join("link"), d.join("j.states/0000000000000001.save")] {
        let err = s.request(ControlKind::SaveState, &target).expect_err("refused");
        assert!(err.starts_with("save-state: "), "{err}");
        assert!(err.contains("choose another file"), "{err}");
    }
    s.request(ControlKind::SaveState, &d.join("fine.save")).unwrap();
    let said = s.replayed();
    assert!(said.starts_with("identical: 4 hashes checked, final step 3 (closed cleanly"), "{said}");
}

#[test]
fn save_restore_step_and_save_again_replays_identical_from_the_kept_state() {
    let mut s = Served::start("kept");
    let f = s.dir.join("f.save");
    s.steps(20);
    s.request(ControlKind::SaveState, &f).unwrap();
    s.request(ControlKind::RestoreState, &f).unwrap();
    s.steps(40);
    // The user's file now holds step 60; the journal restored step 20.
    s.request(ControlKind::SaveState, &f).unwrap();
    assert_eq!(crate::savefile::load(&f, s.m.world()).unwrap().step, 60);
    let kept: Vec<_> = std::fs::read_dir(journal::states_dir(&s.dir.join("j"))).unwrap().collect();
    assert_eq!(kept.len(), 1, "one restore, one kept state");
    let said = s.replayed();
    assert!(said.starts_with("identical: 61 hashes checked, final step 60 (closed cleanly at step 60"), "{said}");
}

#[test]
fn a_damaged_or_foreign_save_file_is_refused_by_restore_and_changes_nothing() {
    let mut s = Served::start("damaged");
    let f = s.dir.join("f.save");
    s.steps(5);
    s.request(ControlKind::SaveState, &f).unwrap();
    let mut bytes = std::fs::read(&f).unwrap();
    bytes[100] ^= 4;
    std::fs::write(&f, &bytes).unwrap();
    s.steps(2);
    let before = s.m.world().state_hash();
    let err = s.request(ControlKind::RestoreState, &f).expect_err("refused");
    assert!(err.contains("f.save: the file is damaged"), "{err}");
    let other = sim_core::Scenario::parse(sim_core::scenario::builtin("paper-practical").unwrap(), &[], None).unwrap();
    let other = other.world().unwrap();
    crate::savefile::save(&other, &f).unwrap();
    let err = s.request(ControlKind::RestoreState, &f).expect_err("refused");
    assert!(err.contains("saved from a model with"), "{err}");
    assert_eq!(s.m.world().state_hash(), before);
    assert!(!journal::states_dir(&s.dir.join("j")).exists(), "nothing kept");
}
