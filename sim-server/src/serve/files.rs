//! The machine's file effects carried out: a save file written or read, the outcome handed back
//! as the event the machine waits for.

use super::machine::{Effect, FileDone, FileFault};
use crate::{journal, savefile};
use std::path::Path;

/// Carries out a file effect (the journal at `journal` is not to be replaced), and hands back
/// what became of it for the machine's [`super::machine::Event::File`]; `None` for any other effect.
pub(super) fn carry_out(effect: &Effect, journal: Option<&Path>) -> Option<FileDone> {
    match effect {
        Effect::WriteSave { path, bytes } => Some(write_save(path, bytes, journal)),
        Effect::ReadSave { path } => Some(read_save(path)),
        _ => None,
    }
}

/// Writes a save file atomically, unless `path` is the live `journal` or where it keeps states.
fn write_save(path: &Path, bytes: &[u8], journal: Option<&Path>) -> FileDone {
    if let Some(journal) = journal {
        if let Err(e) = journal::refuse_save_onto(path, journal) {
            return FileDone::Written(Err(FileFault::Forbidden(format!("save-state: {e:#}"))));
        }
    }
    // Whatever went wrong, the file could not be written.
    FileDone::Written(savefile::write_atomic(path, bytes).map_err(|e| FileFault::Io(format!("{e:#}"))))
}

/// Reads the save file to restore.
fn read_save(path: &Path) -> FileDone {
    FileDone::Read(savefile::read(path).map_err(|e| FileFault::Io(format!("{e:#}"))))
}
