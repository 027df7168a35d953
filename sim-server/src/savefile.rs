//! Save files: the exact bits of a world (step, held input, state, moving frame), so a restored
//! run continues bit-identically to an uninterrupted one, checked before they are trusted.
//!
//! Layout (little-endian, 8-byte words):
//!
//! ```text
//! magic        `STSAVE03`
//! versions     hash_version: u32, bits_version: u32   (sim_core::diagnostics of the saving build)
//! step         u64
//! n            u64
//! fingerprint  u64    FNV-1a-64 of the model text below
//! model_len    u64    bytes of the model text
//! model        the model's canonical parameters (`key = value` lines, UTF-8), zero-padded to 8 bytes
//! data         f64 bits: held input (3), target q, p (6), agents' q, p (6 n), frame columns (9),
//!              dissipated, anchor (3)
//! checksum     u64    FNV-1a-64 of every byte before it
//! ```
//!
//! [`decode`] refuses, naming the field: a checksum that does not match ("damaged"), other state
//! bits (by version; `STSAVE01` and `STSAVE02`, written before the checksum, are refused by
//! name: save again with this build), another N, and another model (naming its first differing
//! parameter). The model text is what a state evolves under ([`model_text`]): geometry, N, law,
//! cooperation, every coefficient, the target's law, dt and projection; not the initial data,
//! the scenario's name or its run length, which a restore replaces or does not use.

use anyhow::{bail, ensure, Context, Result};
use sim_core::hash::{BITS_VERSION, HASH_VERSION};
use sim_core::{Body, State, StateParts, Vec3, World};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

const MAGIC: &[u8; 8] = b"STSAVE03";

/// The magics of earlier formats, refused by name.
const MAGIC_V1: &[u8; 8] = b"STSAVE01";
const MAGIC_V2: &[u8; 8] = b"STSAVE02";

/// Words before the model text: magic, versions, step, n, fingerprint, model_len.
const HEADER_WORDS: usize = 6;

/// The longest model text a file may declare (the real one is a few hundred bytes).
const MAX_MODEL_TEXT: u64 = 1 << 16;

/// A world's step, held input and state as saved.
#[derive(Debug)]
pub struct Saved {
    /// The step counter.
    pub step: u64,
    /// The external input in force.
    pub held: Vec3,
    /// The state.
    pub state: State,
    /// The file's checksum: the digest that names its bytes (a journal keeps a restored state
    /// under it).
    pub checksum: u64,
}

/// FNV-1a, 64 bits, over every byte. Why this and not a CRC or a cryptographic hash: a save file
/// is checked against damage (a flipped bit, a cut, a stray write), not against an adversary
/// (whoever can write the file can write a valid one); FNV-1a detects every change of a single
/// byte with certainty (each step is a bijection of the running value) and any other change
/// with probability 1 − 2⁻⁶⁴ or so, needs no dependency, and is the hash the state hash is
/// built from.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The canonical text of what `world`'s state evolves under: one `key = value` line per
/// parameter of the validated model (f64 in Rust's shortest round-trip form, so equal text is
/// equal bits), whatever spelling the scenario and its overrides used.
pub fn model_text(world: &World) -> String {
    use sim_core::{Cooperation, Kernel, TargetLaw};
    use std::fmt::Write;
    let spec = world.model().spec();
    let config = world.config();
    let mut t = String::new();
    let mut line = |k: &str, v: &dyn std::fmt::Debug| {
        let _ = writeln!(t, "{k} = {v:?}");
    };
    line("model", &spec.geometry.name());
    line("n", &spec.n);
    line("law", &spec.law.name());
    match spec.cooperation {
        Cooperation::MeanField => line("kernel", &"mean-field"),
        Cooperation::Pairwise(Kernel::Constant) => line("kernel", &"constant"),
        Cooperation::Pairwise(Kernel::CuckerSmale { beta }) => {
            line("kernel", &"cucker-smale");
            line("beta", &beta);
        }
    }
    line("sigma", &spec.sigma);
    line("c_q", &spec.c_q);
    line("c_p", &spec.c_p);
    line("psi", &spec.psi);
    line("k0", &spec.k0);
    match spec.target_law {
        TargetLaw::Periodic { a } => {
            line("target_law", &"periodic");
            line("a", &a);
        }
        TargetLaw::Constant(u) => {
            line("target_law", &"constant");
            line("u", &[u.x, u.y, u.z]);
        }
        TargetLaw::External => line("target_law", &"external"),
    }
    line("dt", &config.dt);
    line("projection", &config.projection);
    t.replace('"', "")
}

/// The world's bytes as a save file.
pub fn encode(world: &World) -> Vec<u8> {
    let s = world.state();
    let model = model_text(world);
    let padded = model.len().div_ceil(8) * 8;
    let mut buf = Vec::with_capacity(8 * (HEADER_WORDS + 6 * s.n() + 25) + padded);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&HASH_VERSION.to_le_bytes());
    buf.extend_from_slice(&BITS_VERSION.to_le_bytes());
    buf.extend_from_slice(&world.step_index().to_le_bytes());
    buf.extend_from_slice(&(s.n() as u64).to_le_bytes());
    buf.extend_from_slice(&fnv1a64(model.as_bytes()).to_le_bytes());
    buf.extend_from_slice(&(model.len() as u64).to_le_bytes());
    buf.extend_from_slice(model.as_bytes());
    buf.resize(buf.len() + padded - model.len(), 0);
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
    let checksum = fnv1a64(&buf);
    buf.extend_from_slice(&checksum.to_le_bytes());
    buf
}

/// Writes the world to `path` (through a temporary file of its own, so a crash never leaves
/// half a file). The server's machine encodes and its IO side writes; this is both, for tests.
#[cfg(test)]
pub fn save(world: &World, path: &Path) -> Result<()> {
    write_atomic(path, &encode(world))
}

/// Distinguishes the temporary files of one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporary file a write of `path` goes through: `.<name>.<pid>.<counter>.partial` in the
/// same directory (a rename within one file system), unique per write, so that two saves (to
/// `a.save` and `a.bak`, or twice to one path) never share one.
fn temp_path(path: &Path) -> Result<PathBuf> {
    let name = path.file_name().with_context(|| format!("{} names no file", path.display()))?;
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let temp = format!(".{}.{}.{n}.partial", name.to_string_lossy(), std::process::id());
    Ok(path.with_file_name(temp))
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, synced to the
/// disk, then a rename, then the directory synced, so that after a kill, a power loss or an OS
/// crash `path` holds its old content or the whole new one (never an empty renamed file). On
/// every error the temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let temp = temp_path(path)?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&temp)
        .with_context(|| format!("cannot write {} (through {})", path.display(), temp.display()))?;
    let written = file
        .write_all(bytes)
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot write {} (through {})", path.display(), temp.display()))
        .and_then(|()| {
            drop(file);
            std::fs::rename(&temp, path).with_context(|| format!("cannot move the save file into {}", path.display()))
        })
        .map(|()| {
            // The rename reaches the disk with the directory; a failure to sync it leaves the
            // file in place (the rename is done) and is not a failed save.
            let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        });
    if written.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    written
}

/// Reads a save file's bytes (once: what is decoded is what a journal keeps).
pub fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

/// Reads and decodes the save file at `path` for `world`.
#[cfg(test)]
pub fn load(path: &Path, world: &World) -> Result<Saved> {
    decode(&read(path)?, world).with_context(|| path.display().to_string())
}

/// Decodes a save file's bytes for `world`'s model, refusing what does not belong to it (the
/// messages name the field; the caller names the file).
pub fn decode(bytes: &[u8], world: &World) -> Result<Saved> {
    let refuse = |saved: &str| {
        anyhow::anyhow!(
            "saved with {saved}, this build computes state bits v{BITS_VERSION}: the state would load, but the run \
             would not continue as the saving run did. Restore it with the build that saved it, or save again with \
             this one"
        )
    };
    let magic = bytes.get(..8);
    if magic == Some(MAGIC_V1) {
        return Err(refuse("state bits v1 (STSAVE01, before save files recorded their bits)"));
    }
    if magic == Some(MAGIC_V2) {
        bail!(
            "an STSAVE02 file, written before save files carried a checksum and their model's fingerprint, so it \
             cannot be checked: restore it with the build that wrote it"
        );
    }
    ensure!(magic == Some(MAGIC), "not a spheretrack save file");
    ensure!(
        bytes.len() >= 8 * (HEADER_WORDS + 1) && bytes.len().is_multiple_of(8),
        "the file is damaged: cut or padded"
    );
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let checksum = u64::from_le_bytes(tail.try_into().expect("8 bytes"));
    let computed = fnv1a64(body);
    ensure!(
        computed == checksum,
        "the file is damaged: its checksum is {checksum:016x}, its bytes hash to {computed:016x}"
    );
    let word = |i: usize| -> Result<u64> {
        let b = body.get(8 * i..8 * i + 8).context("the file is damaged: cut short")?;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    };
    let versions = word(1)?;
    let (hash_version, bits_version) = (versions as u32, (versions >> 32) as u32);
    if bits_version != BITS_VERSION {
        return Err(refuse(&format!("state bits v{bits_version} (hash v{hash_version})")));
    }
    let (step, saved_n, fingerprint, model_len) = (word(2)?, word(3)?, word(4)?, word(5)?);
    let n = world.model().n();
    if saved_n != n as u64 {
        bail!("it holds {saved_n} agents, this server runs {n}");
    }
    ensure!(model_len <= MAX_MODEL_TEXT, "the file is damaged: a model text of {model_len} bytes");
    let model_len = model_len as usize;
    let start = 8 * HEADER_WORDS;
    let saved_model = body
        .get(start..start + model_len)
        .and_then(|b| std::str::from_utf8(b).ok())
        .context("the file is damaged: its model text is cut or not UTF-8")?;
    ensure!(
        fnv1a64(saved_model.as_bytes()) == fingerprint,
        "the file is damaged: its model text is not its fingerprint"
    );
    let ours = model_text(world);
    if saved_model != ours {
        let differs = saved_model.lines().zip(ours.lines()).find(|(a, b)| a != b);
        match differs {
            Some((theirs, ours)) => {
                bail!("saved from a model with {theirs}, this server runs {ours}")
            }
            None => bail!(
                "saved from another model (fingerprint {fingerprint:016x}), this server runs {:016x}",
                fnv1a64(ours.as_bytes())
            ),
        }
    }
    let mut at = HEADER_WORDS + model_len.div_ceil(8);
    let words = 3 + 3 + 3 + 2 * 3 * n + 3 * 3 + 3 + 3;
    ensure!(
        body.len() == 8 * (at + words),
        "the file is damaged: {} bytes, a state of {n} agents takes {}",
        bytes.len(),
        8 * (at + words + 1)
    );
    let mut vec3 = || {
        let w = |i: usize| f64::from_bits(u64::from_le_bytes(body[8 * i..8 * i + 8].try_into().expect("8 bytes")));
        let v = Vec3::new(w(at), w(at + 1), w(at + 2));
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
    let state = State::from_parts(parts, sim_core::InitialMode::Raw).context("it holds an unusable state")?;
    ensure!(held.iter().all(|x| x.is_finite()), "it holds a non-finite input");
    Ok(Saved { step, held, state, checksum })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn world_of(name: &str, overrides: &[&str]) -> World {
        let text = sim_core::scenario::builtin(name).expect("built-in");
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        sim_core::Scenario::parse(text, &o, None).unwrap().world().unwrap()
    }

    fn world() -> World {
        let mut world = world_of("paper-complete-exact", &[]);
        world.step_n(7);
        world
    }

    /// A fresh directory of this test's own.
    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("spheretrack-savefile-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn refusal(bytes: &[u8], world: &World) -> String {
        format!("{:#}", decode(bytes, world).expect_err("refused"))
    }

    #[test]
    fn a_saved_world_loads_with_the_same_bits() {
        let (world, dir) = (world(), temp("roundtrip"));
        let path = dir.join("a.save");
        save(&world, &path).unwrap();
        let saved = load(&path, &world).unwrap();
        assert_eq!((saved.step, saved.held), (7, world.held_input()));
        assert_eq!(&saved.state, world.state());
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(saved.checksum, fnv1a64(&bytes[..bytes.len() - 8]));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_save_file_of_other_bits_or_an_older_format_is_refused_by_name() {
        let world = world();
        let bytes = encode(&world);
        let mut v1 = b"STSAVE01".to_vec();
        v1.extend_from_slice(&bytes[16..]);
        let err = refusal(&v1, &world);
        assert!(err.contains("saved with state bits v1 (STSAVE01"), "{err}");
        assert!(err.contains(&format!("this build computes state bits v{BITS_VERSION}")), "{err}");
        let mut v2 = b"STSAVE02".to_vec();
        v2.extend_from_slice(&bytes[8..]);
        assert!(refusal(&v2, &world).contains("an STSAVE02 file, written before save files carried a checksum"));
        // Other bits, with a valid checksum (what another build writes).
        let mut other = bytes[..bytes.len() - 8].to_vec();
        other[12..16].copy_from_slice(&(BITS_VERSION + 1).to_le_bytes());
        let sum = fnv1a64(&other);
        other.extend_from_slice(&sum.to_le_bytes());
        let err = refusal(&other, &world);
        assert!(err.contains(&format!("saved with state bits v{} (hash v{HASH_VERSION})", BITS_VERSION + 1)), "{err}");
    }

    #[test]
    fn a_flipped_bit_anywhere_is_refused_as_damage() {
        let world = world();
        let bytes = encode(&world);
        for at in (8..bytes.len()).step_by(7) {
            let mut bad = bytes.clone();
            bad[at] ^= 1 << (at % 8);
            let err = refusal(&bad, &world);
            assert!(err.contains("the file is damaged"), "byte {at}: {err}");
        }
        assert!(refusal(&bytes[..bytes.len() - 8], &world).contains("the file is damaged"));
    }

    #[test]
    fn a_save_of_another_model_with_the_same_n_is_refused_naming_the_parameter() {
        let mut world = world();
        let other = world_of("paper-complete-exact", &["c_p=2"]);
        assert_eq!(other.model().n(), world.model().n());
        let err = refusal(&encode(&other), &world);
        assert!(err.contains("saved from a model with c_p = 2.0, this server runs c_p = 0.1"), "{err}");
        let paper = world_of("paper-complete", &[]);
        assert_eq!(paper.model().n(), world.model().n());
        let err = refusal(&encode(&paper), &world);
        assert!(err.contains("saved from a model with law = paper, this server runs law = exact"), "{err}");
        // Same N, other geometry is refused too; another N is refused by its count.
        let large = world_of("large-random", &["random.n=7"]);
        let err = refusal(&encode(&large), &world);
        assert!(err.contains("it holds 7 agents, this server runs 6"), "{err}");
        // Restoring its own save into the same world works.
        let bytes = encode(&world);
        world.step_n(3);
        assert_eq!(decode(&bytes, &world).unwrap().step, 7);
    }

    #[test]
    fn the_fingerprint_is_the_models_whatever_the_spelling_of_the_overrides() {
        let a = world_of("paper-complete-exact", &["c_p=8", "dt=0.01"]);
        let b = world_of("paper-complete-exact", &["c_p = 8.0", "dt=1e-2", "until=50"]);
        assert_eq!(model_text(&a), model_text(&b));
        let c = world_of("paper-complete-exact", &["c_p=8.000000001"]);
        assert_ne!(model_text(&a), model_text(&c));
        assert!(decode(&encode(&a), &b).is_ok());
    }

    #[test]
    fn a_failed_save_leaves_no_partial_file() {
        let (world, dir) = (world(), temp("failed"));
        // The rename fails: the target is a directory that is not empty.
        std::fs::create_dir_all(dir.join("a.save").join("inside")).unwrap();
        assert!(save(&world, &dir.join("a.save")).is_err());
        // The folder does not exist.
        assert!(save(&world, &dir.join("missing").join("a.save")).is_err());
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("a.save")], "only the directory remains");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn saves_to_names_that_differ_in_their_extension_do_not_share_a_temporary_file() {
        let dir = temp("extensions");
        let (a, b) = (dir.join("a.save"), dir.join("a.bak"));
        let (ta, tb) = (temp_path(&a).unwrap(), temp_path(&b).unwrap());
        assert_ne!(ta, tb);
        assert_ne!(temp_path(&a).unwrap(), ta, "two writes of one path do not share one either");
        assert_eq!(ta.parent(), Some(dir.as_path()));
        // Concurrent saves of two worlds to both: each file holds its own world.
        let (w7, mut w9) = (world(), world());
        w9.step_n(2);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| save(&w7, &a).unwrap());
                s.spawn(|| save(&w9, &b).unwrap());
            }
        });
        assert_eq!((load(&a, &w7).unwrap().step, load(&b, &w7).unwrap().step), (7, 9));
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary file is left: {names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Valid files with a byte changed, cut, extended or with a header word replaced, resealed
    /// (a valid checksum) or not, and random bytes.
    fn mutated() -> impl Strategy<Value = Vec<u8>> {
        let valid = encode(&world());
        let len = valid.len();
        prop_oneof![
            proptest::collection::vec(any::<u8>(), 0..600),
            (0..len, any::<u8>(), any::<bool>()).prop_map({
                let v = valid.clone();
                move |(at, x, reseal)| {
                    let mut b = v.clone();
                    b[at] ^= x | 1;
                    if reseal {
                        let sum = fnv1a64(&b[..len - 8]);
                        b[len - 8..].copy_from_slice(&sum.to_le_bytes());
                    }
                    b
                }
            }),
            (0..len).prop_map({
                let v = valid.clone();
                move |cut| v[..cut].to_vec()
            }),
            (1..6usize, prop_oneof![Just(u64::MAX), Just(1 << 40), any::<u64>(), 0..100u64], any::<bool>()).prop_map({
                let v = valid.clone();
                move |(word, value, extend)| {
                    let mut b = v[..len - 8].to_vec();
                    b[8 * word..8 * word + 8].copy_from_slice(&value.to_le_bytes());
                    if extend {
                        b.extend_from_slice(&[0; 24]);
                    }
                    let sum = fnv1a64(&b);
                    b.extend_from_slice(&sum.to_le_bytes());
                    b
                }
            }),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// Never a panic: a save file's bytes decode or are refused with a reason.
        #[test]
        fn any_bytes_decode_or_are_refused(bytes in mutated()) {
            let world = world();
            match decode(&bytes, &world) {
                Ok(saved) => prop_assert_eq!(saved.state.n(), 6),
                Err(e) => { let text = format!("{e:#}"); prop_assert!(!text.is_empty()) }
            }
        }
    }
}
