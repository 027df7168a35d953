//! Save files: the exact bits of a world (step, held input, state, moving frame), so a restored
//! run continues bit-identically to an uninterrupted one.
//!
//! Layout (little-endian): magic `STSAVE02`, `hash_version: u32`, `bits_version: u32`
//! (`sim_core::diagnostics::{HASH_VERSION, BITS_VERSION}` of the saving build), `step: u64`,
//! `n: u64`, then f64 bits of the held input (3), target q, p (6), agents' q, p (6 n), frame
//! columns (9), dissipated, anchor (3).
//!
//! A file of other state bits (or `STSAVE01`, written before the versions, with bits v1) is
//! refused by name: its state would load, but the run would not continue as the saving one did.

use anyhow::{bail, ensure, Context, Result};
use sim_core::diagnostics::{BITS_VERSION, HASH_VERSION};
use sim_core::{Body, State, StateParts, Vec3, World};
use std::path::Path;

const MAGIC: &[u8; 8] = b"STSAVE02";

/// The magic of save files written before the versions were recorded (state bits v1).
const MAGIC_V1: &[u8; 8] = b"STSAVE01";

/// Words before the f64 data: magic, versions, step, n.
const HEADER_WORDS: usize = 4;

/// A world's step, held input and state as saved.
pub struct Saved {
    /// The step counter.
    pub step: u64,
    /// The external input in force.
    pub held: Vec3,
    /// The state.
    pub state: State,
}

/// Writes the world to `path` (through a temporary file, so a crash never leaves half a file).
pub fn save(world: &World, path: &Path) -> Result<()> {
    let s = world.state();
    let mut buf = Vec::with_capacity(8 * (HEADER_WORDS + 6 * s.n() + 24));
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&HASH_VERSION.to_le_bytes());
    buf.extend_from_slice(&BITS_VERSION.to_le_bytes());
    buf.extend_from_slice(&world.step_index().to_le_bytes());
    buf.extend_from_slice(&(s.n() as u64).to_le_bytes());
    let mut put = |v: &Vec3| {
        for x in v.iter() {
            buf.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    };
    put(&world.held_input());
    put(&s.target().q);
    put(&s.target().p);
    for (q, p) in s.q().iter().zip(s.p().iter()) {
        put(&q);
        put(&p);
    }
    for c in s.frame() {
        put(c);
    }
    put(&Vec3::new(s.dissipated(), 0.0, 0.0));
    put(&s.anchor());
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, &buf).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move the save file into {}", path.display()))
}

/// Reads a save file for a model of `n` agents.
pub fn load(path: &Path, n: usize) -> Result<Saved> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let refuse = |saved: &str| {
        anyhow::anyhow!(
            "{} was saved with {saved}, this build computes state bits v{BITS_VERSION}: the state would load, but \
             the run would not continue as the saving run did. Restore it with the build that saved it, or save \
             again with this one",
            path.display()
        )
    };
    if bytes.len() >= 8 && &bytes[..8] == MAGIC_V1 {
        return Err(refuse("state bits v1 (STSAVE01, before save files recorded their bits)"));
    }
    ensure!(
        bytes.len() >= 8 * HEADER_WORDS && &bytes[..8] == MAGIC,
        "{} is not a spheretrack save file",
        path.display()
    );
    let word = |i: usize| u64::from_le_bytes(bytes[8 * i..8 * i + 8].try_into().expect("8 bytes"));
    let (hash_version, bits_version) = (word(1) as u32, (word(1) >> 32) as u32);
    if bits_version != BITS_VERSION {
        return Err(refuse(&format!("state bits v{bits_version} (hash v{hash_version})")));
    }
    let (step, saved_n) = (word(2), word(3) as usize);
    if saved_n != n {
        bail!("{} holds {saved_n} agents, the running scenario has {n}", path.display());
    }
    let words = 3 + 3 + 3 + 2 * 3 * n + 3 * 3 + 3 + 3;
    ensure!(bytes.len() == 8 * (HEADER_WORDS + words), "{} is truncated or too long", path.display());
    let mut at = HEADER_WORDS;
    let mut vec3 = || {
        let v = Vec3::new(f64::from_bits(word(at)), f64::from_bits(word(at + 1)), f64::from_bits(word(at + 2)));
        at += 3;
        v
    };
    let held = vec3();
    let target = Body { q: vec3(), p: vec3() };
    let mut q = Vec::with_capacity(n);
    let mut p = Vec::with_capacity(n);
    for _ in 0..n {
        q.push(vec3());
        p.push(vec3());
    }
    let frame = [vec3(), vec3(), vec3()];
    let dissipated = vec3().x;
    let anchor = vec3();
    let parts = StateParts { target, q, p, frame, dissipated, anchor };
    let state = State::from_parts(parts, sim_core::InitialMode::Raw)
        .with_context(|| format!("{} holds an unusable state", path.display()))?;
    ensure!(held.iter().all(|x| x.is_finite()), "{} holds a non-finite input", path.display());
    Ok(Saved { step, held, state })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> World {
        let text = sim_core::scenario::builtin("paper-complete-exact").expect("built-in");
        let mut world = sim_core::Scenario::parse(text, &[], None).unwrap().world().unwrap();
        world.step_n(7);
        world
    }

    fn temp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("spheretrack-savefile-{name}-{}", std::process::id()))
    }

    #[test]
    fn a_saved_world_loads_with_the_same_bits() {
        let (world, path) = (world(), temp("roundtrip"));
        save(&world, &path).unwrap();
        let saved = load(&path, 6).unwrap();
        let _ = std::fs::remove_file(&path);
        assert_eq!((saved.step, saved.held), (7, world.held_input()));
        assert_eq!(&saved.state, world.state());
    }

    #[test]
    fn a_save_file_of_other_bits_is_refused_by_name() {
        let (world, path) = (world(), temp("old"));
        save(&world, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // What a build before the versions wrote: STSAVE01, then step, n and the same data.
        let mut v1 = b"STSAVE01".to_vec();
        v1.extend_from_slice(&bytes[16..]);
        std::fs::write(&path, &v1).unwrap();
        let err = format!("{:#}", load(&path, 6).err().expect("refused"));
        assert!(err.contains("saved with state bits v1 (STSAVE01"), "{err}");
        assert!(err.contains(&format!("this build computes state bits v{BITS_VERSION}")), "{err}");
        let mut other = bytes.clone();
        other[12..16].copy_from_slice(&(BITS_VERSION + 1).to_le_bytes());
        std::fs::write(&path, &other).unwrap();
        let err = format!("{:#}", load(&path, 6).err().expect("refused"));
        let _ = std::fs::remove_file(&path);
        assert!(err.contains(&format!("saved with state bits v{} (hash v{HASH_VERSION})", BITS_VERSION + 1)), "{err}");
    }
}
