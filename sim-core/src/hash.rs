//! The state's fingerprint and the versions of its bits: what journals, save files and the
//! golden manifest pin, and what the integrator computes while a chunk is in cache. Apart from
//! the diagnostics ([`crate::Metrics`]), which measure a run, because the integration depends on it.

use crate::simd::{multiversion, CheckedUnit};
use crate::split::Both;
use crate::state::State;
use crate::vectors::Slices;

/// The version of [`state_hash`]'s algorithm, written into journals and save files so that a
/// file hashed otherwise is refused by name. 1: the first release's four FNV lanes; 2: the
/// 64 lanes per chunk combined as a polynomial (this one).
pub const HASH_VERSION: u32 = 2;

/// The version of the state's bits: bumped by every change that gives the same scenario and
/// inputs different bits at some step (an operation reordered, a function computed otherwise),
/// so that a journal or save file of other bits is refused by name instead of "differing at
/// step k". 1: `sin`, `cos` and `pow` from the system's libm (whose bits depended on the CPU);
/// 2: from the pure-Rust libm ([`crate::det_math`]); 3: every sum over a chunk's agents in 8
/// lanes and the chunks' partials combined by a fixed pairwise tree instead of a left fold
/// (so that a run split into ranges of chunks can combine its parts with the same bits). The
/// golden manifest (`sim-core/tests/golden.toml`) pins the bits of this version.
pub const BITS_VERSION: u32 = 3;

/// A 64-bit fingerprint of the motion's exact bits (target, then agents' q and p), the same for
/// any number of threads and any vector unit.
///
/// Not FNV-1a itself: each chunk of 1024 agents is hashed by 64 interleaved lanes of FNV-1a's
/// step (`h = (h ^ word) · P` with FNV's offset and prime, a bijection in h for every word, so
/// any changed word changes the result) that take the chunk's q.x array, then q.y, …, p.z,
/// agent `j` of the chunk going to lane `j mod 64`; the lanes are folded the same way in lane
/// order, then mixed by MurmurHash3's 64-bit finaliser.
/// The lanes are independent chains, so the loop runs on vector multiplies (AVX-512DQ) where
/// one chain would wait on each multiply. The target and the chunk hashes are then combined as a
/// polynomial `H = Σ h_c B^(k-c)` mod 2^64, which is exactly associative, so threads may combine
/// neighbouring chunks in any grouping.
pub fn state_hash(state: &State) -> u64 {
    state_hash_on(state, &crate::parallel::Exec::serial())
}

/// [`state_hash`] with the chunks on `exec`'s threads and vector unit (the same value); of the
/// whole run when it is split.
pub(crate) fn state_hash_on(state: &State, exec: &crate::parallel::Exec) -> u64 {
    let (q, p) = (state.q.slices(), state.p.slices());
    let agents = if state.n() == 0 {
        (0, 1) // a part that holds no chunk
    } else {
        exec.reduce_chunks(
            crate::parallel::CHUNK,
            state.n(),
            (0u64, 1u64),
            |range| (chunk_hash(exec.checked_unit(), q.range(range.clone()), p.range(range)), HASH_PRIME),
            combine_hashes,
        )
    };
    finish(exec, state, agents)
}

/// [`state_hash`] from the hashes of the agents' chunks ([`chunk_hash`] of every
/// [`crate::parallel::CHUNK`] agents held, in order), as the integrator computes them while the
/// agents are in cache.
pub(crate) fn state_hash_of_chunks(exec: &crate::parallel::Exec, state: &State, chunks: &[u64]) -> u64 {
    let held = exec.split().map_or(chunks.len(), |s| s.part().chunks.len());
    let agents = chunks[..held].iter().fold((0u64, 1u64), |a, &h| combine_hashes(a, (h, HASH_PRIME)));
    finish(exec, state, agents)
}

/// The target's hash and the agents' (every part's, in part order, when the run is split).
fn finish(exec: &crate::parallel::Exec, state: &State, agents: (u64, u64)) -> u64 {
    let agents = match exec.split() {
        Some(split) => split
            .each_part(Both(agents.0, agents.1))
            .into_iter()
            .fold((0, 1), |a, Both(h, p)| combine_hashes(a, (h, p))),
        None => agents,
    };
    combine_hashes((target_hash(exec.checked_unit(), state), HASH_PRIME), agents).0
}

/// `(value, B^chunks)` pairs: `combine((a, pa), (b, pb)) = (a·pb + b, pa·pb)`, exactly associative.
fn combine_hashes((a, pa): (u64, u64), (b, pb): (u64, u64)) -> (u64, u64) {
    (a.wrapping_mul(pb).wrapping_add(b), pa.wrapping_mul(pb))
}

fn target_hash(unit: CheckedUnit, state: &State) -> u64 {
    let (tq, tp) = (state.target.q, state.target.p);
    let t = [[tq.x], [tq.y], [tq.z], [tp.x], [tp.y], [tp.z]];
    hash_words(unit, [&t[0], &t[1], &t[2], &t[3], &t[4], &t[5]])
}

/// The hash of one chunk of agents (positions `q`, velocities `p`).
pub(crate) fn chunk_hash(unit: CheckedUnit, q: Slices<'_>, p: Slices<'_>) -> u64 {
    hash_words(unit, [q.x, q.y, q.z, p.x, p.y, p.z])
}

const HASH_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const HASH_PRIME: u64 = 0x0000_0100_0000_01b3;

/// Lanes of the state hash: enough independent chains to cover the latency of a vector 64-bit
/// multiply (8 lanes per AVX-512 instruction, ≈ 15 cycles).
const HASH_LANES: usize = 64;

/// The lanes' hash of six word arrays of one length, folded and mixed to one word.
#[inline(always)]
fn hash_words_body(arrays: [&[f64]; 6]) -> u64 {
    let mut h: [u64; HASH_LANES] = std::array::from_fn(|k| HASH_OFFSET ^ k as u64);
    for words in arrays {
        let mut chunks = words.chunks_exact(HASH_LANES);
        for c in &mut chunks {
            for k in 0..HASH_LANES {
                h[k] = (h[k] ^ c[k].to_bits()).wrapping_mul(HASH_PRIME);
            }
        }
        for (h, w) in h.iter_mut().zip(chunks.remainder()) {
            *h = (*h ^ w.to_bits()).wrapping_mul(HASH_PRIME);
        }
    }
    let mut x = HASH_OFFSET;
    for lane in h {
        x = (x ^ lane).wrapping_mul(HASH_PRIME);
    }
    // The finaliser of MurmurHash3: spreads every input bit over the output.
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

multiversion!(fn hash_words<>(arrays: [&[f64]; 6]) -> u64 => hash_words_body);
