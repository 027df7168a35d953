//! Save files: the exact bits of a world (step, held input, state, moving frame), so a restored
//! run continues bit-identically to an uninterrupted one.
//!
//! Layout (little-endian): magic `STSAVE01`, `step: u64`, `n: u64`, then f64 bits of the held
//! input (3), target q, p (6), agents' q, p (6 n), frame columns (9), dissipated, anchor (3).

use anyhow::{bail, ensure, Context, Result};
use sim_core::{Body, State, Vec3, World};
use std::path::Path;

const MAGIC: &[u8; 8] = b"STSAVE01";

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
    let mut buf = Vec::with_capacity(8 * (16 + 6 * s.n() + 22));
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&world.step_index().to_le_bytes());
    buf.extend_from_slice(&(s.n() as u64).to_le_bytes());
    let mut put = |v: &Vec3| {
        for x in v.iter() {
            buf.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    };
    put(&world.held_input());
    put(&s.target.q);
    put(&s.target.p);
    for (q, p) in s.q.iter().zip(s.p.iter()) {
        put(&q);
        put(&p);
    }
    for c in &s.frame {
        put(c);
    }
    put(&Vec3::new(s.dissipated, 0.0, 0.0));
    put(&s.anchor);
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, &buf).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move the save file into {}", path.display()))
}

/// Reads a save file for a model of `n` agents.
pub fn load(path: &Path, n: usize) -> Result<Saved> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    ensure!(bytes.len() >= 24 && &bytes[..8] == MAGIC, "{} is not a spheretrack save file", path.display());
    let word = |i: usize| u64::from_le_bytes(bytes[8 * i..8 * i + 8].try_into().expect("8 bytes"));
    let (step, saved_n) = (word(1), word(2) as usize);
    if saved_n != n {
        bail!("{} holds {saved_n} agents, the running scenario has {n}", path.display());
    }
    let words = 3 + 3 + 3 + 2 * 3 * n + 3 * 3 + 3 + 3;
    ensure!(bytes.len() == 8 * (3 + words), "{} is truncated or too long", path.display());
    let mut at = 3;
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
    let mut state = State::new(target, q, p, sim_core::InitialMode::Raw)
        .with_context(|| format!("{} holds an unusable state", path.display()))?;
    ensure!(held.iter().all(|x| x.is_finite()), "{} holds a non-finite input", path.display());
    state.frame = frame;
    state.dissipated = dissipated;
    state.anchor = anchor;
    Ok(Saved { step, held, state })
}
