//! The sums of a tile of [`TILE`] agents over a block of other agents (the pairwise kernels on
//! the sphere, [`super::Model::pairwise_sphere_agents`]), written for each vector unit: the
//! tile's agents side by side in one 512-bit vector (two 256-bit ones), every lane's sums in
//! index order, with the operations of the scalar form one by one (no FMA), so the same bits on
//! every unit. LLVM does not find this vectorisation itself: from the scalar form it kept the
//! sums in scalar registers and on the stack (6.5 cycles a pair at N = 10³). The Cucker–Smale
//! weights can be computed in the same loop ([`add_block_cucker_smale`]), so that the divider
//! works beside the sums (the square root's way; the power's long chains run better in loops
//! of their own, used for an agent's own tile only). Two tiles' pairs at once, each weight
//! computed once, are [`add_tile_pair`]'s ([`super::pairs`]).

use crate::det_math;
use crate::simd::{CheckedUnit, VectorUnit};

/// Agents whose pairwise sums are taken side by side.
pub(crate) const TILE: usize = 8;

/// The tile's positions, component by component (`[x, y, z]`, lane `t` agent `t`).
pub(crate) type TilePositions = [[f64; TILE]; 3];

/// The tile's sums over the other agents: `Σ w q_j` per component and `Σ w <q_i, q_j>`.
pub(crate) type TileSums = [[f64; TILE]; 4];

/// Adds a block of other agents `j` (positions `x`, `y`, `z`) with weights `w` (`w[k·TILE + t]`:
/// agent `k` of the block and lane `t`) to `sums`: `s += q_j · w`, then `s += w · (<q_i, q_j>)`
/// with `<q_i, q_j> = (q_i.x·x + q_i.y·y) + q_i.z·z`.
#[inline(always)]
pub(crate) fn add_block(unit: CheckedUnit, w: &[f64], [x, y, z]: [&[f64]; 3], q: &TilePositions, sums: &mut TileSums) {
    let n = x.len();
    assert!(y.len() == n && z.len() == n && w.len() == n * TILE, "a block and its weights");
    match unit.unit() {
        // SAFETY: a `CheckedUnit` is built only by `CheckedUnit::new`, which found the unit on
        // this CPU; the lengths were checked above.
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx512 => unsafe { x86::add_block_avx512(w, [x, y, z], q, sums) },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx2 => unsafe { x86::add_block_avx2(w, [x, y, z], q, sums) },
        _ => add_block_scalar(w, [x, y, z], q, sums),
    }
}

/// The lanes of a tile whose own agent lies in a block: lane `t`'s is the block's agent
/// `t + shift` (`shift` = the tile's first agent less the block's, wrapping), for `t < lanes`.
#[derive(Clone, Copy)]
pub(crate) struct Own {
    pub(crate) shift: usize,
    pub(crate) lanes: usize,
}

impl Own {
    /// The lane whose own agent is the block's agent `k`, if any.
    #[inline(always)]
    fn lane(self, k: usize) -> Option<usize> {
        let t = k.wrapping_sub(self.shift);
        (t < self.lanes).then_some(t)
    }
}

/// Whether [`add_block_cucker_smale`] is the faster way on `unit`: on the baseline unit, whose
/// loop is scalar, the weights' own loops run two lanes a vector and win (whole runs, N = 10³,
/// β = ½: fused 1.14× the time of the build before the tile, split 0.96×).
pub(crate) fn fuses_weights(unit: CheckedUnit) -> bool {
    matches!(unit.unit(), VectorUnit::Avx2 | VectorUnit::Avx512)
}

/// [`add_block`] with the Cucker–Smale weights computed in the same loop,
/// `w = σ / pow(1 + ((dx·dx + dy·dy) + dz·dz), β)` of `d = q_i - q_j` ([`det_math::pow`]'s bits:
/// a square root at β = ½), and 0 for an agent's own ([`Own`]): one loop, so that the powers
/// and divisions, which bound it, run beside the sums (at β = ½, in loops of their own, they
/// took half the time, the divider idle in the other).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn add_block_cucker_smale(
    unit: CheckedUnit,
    sigma: f64,
    beta: f64,
    [x, y, z]: [&[f64]; 3],
    own: Own,
    q: &TilePositions,
    sums: &mut TileSums,
) {
    let n = x.len();
    assert!(y.len() == n && z.len() == n, "a block");
    // One instance for the square root and one for the power, so that the square root's loop
    // holds none of the power's code (one for both cost spills: 1.34× the instructions on AVX2).
    // SAFETY (every arm): as in `add_block`.
    match unit.unit() {
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx512 if beta == 0.5 => unsafe {
            x86::cucker_smale_avx512::<true>(sigma, beta, [x, y, z], own, q, sums)
        },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx512 => unsafe { x86::cucker_smale_avx512::<false>(sigma, beta, [x, y, z], own, q, sums) },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx2 if beta == 0.5 => unsafe {
            x86::cucker_smale_avx2::<true>(sigma, beta, [x, y, z], own, q, sums)
        },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx2 => unsafe { x86::cucker_smale_avx2::<false>(sigma, beta, [x, y, z], own, q, sums) },
        _ => add_block_cucker_smale_scalar(sigma, beta, [x, y, z], own, q, sums),
    }
}

/// [`add_block_cucker_smale`] lane by lane.
#[inline(always)]
fn add_block_cucker_smale_scalar(
    sigma: f64,
    beta: f64,
    [x, y, z]: [&[f64]; 3],
    own: Own,
    q: &TilePositions,
    sums: &mut TileSums,
) {
    let [qx, qy, qz] = q;
    for k in 0..x.len() {
        let (xk, yk, zk) = (x[k], y[k], z[k]);
        let own = own.lane(k);
        for t in 0..TILE {
            let (dx, dy, dz) = (qx[t] - xk, qy[t] - yk, qz[t] - zk);
            let wk =
                if own == Some(t) { 0.0 } else { sigma / det_math::pow(1.0 + (dx * dx + dy * dy + dz * dz), beta) };
            add_pair(sums, q, t, [xk, yk, zk], wk);
        }
    }
}

/// Lane `t`'s sums plus agent j's (at `[xk, yk, zk]`) with weight `wk`, as [`add_block`] says.
#[inline(always)]
fn add_pair(sums: &mut TileSums, [qx, qy, qz]: &TilePositions, t: usize, [xk, yk, zk]: [f64; 3], wk: f64) {
    let [sx, sy, sz, sp] = sums;
    sx[t] += xk * wk;
    sy[t] += yk * wk;
    sz[t] += zk * wk;
    sp[t] += wk * (qx[t] * xk + qy[t] * yk + qz[t] * zk);
}

/// [`add_block`] lane by lane.
#[inline(always)]
fn add_block_scalar(w: &[f64], [x, y, z]: [&[f64]; 3], q: &TilePositions, sums: &mut TileSums) {
    for (k, row) in w.chunks_exact(TILE).enumerate() {
        let (xk, yk, zk) = (x[k], y[k], z[k]);
        for (t, &wk) in row.iter().enumerate() {
            add_pair(sums, q, t, [xk, yk, zk], wk);
        }
    }
}

/// Whether [`add_tile_pair`] is the faster way at `beta` on `unit`, measured in whole runs
/// (N = 10³, 1 thread, against the tiles of [`add_block`], `farm-bench`): on AVX-512 at β = ½ and 0.3
/// (0.72× and 0.44× the time), on AVX2 at β = 0.3 (0.60×) but not at β = ½ (1.41×: the
/// fused square roots of [`add_block_cucker_smale`] win there); its scalar form would lose to
/// the baseline unit's vectorised loops of the weights.
pub(crate) fn pairs_at_once(unit: CheckedUnit, beta: f64) -> bool {
    match unit.unit() {
        VectorUnit::Avx512 => true,
        VectorUnit::Avx2 => beta != 0.5,
        _ => false,
    }
}

/// Adds the pairs of two tiles `a` and `b` (agents `a < b` in index order, `la` and `lb` of
/// their lanes real) to both tiles' sums, each pair's Cucker–Smale weight computed once: `sa`
/// (lane `t`, agent `a_t`) gets `b_0, …, b_{lb-1}` in order, `sb` gets `a_0, …, a_{la-1}`, with
/// the weight and the expressions of [`add_block_cucker_smale`] (`|q_a - q_b|² = |q_b - q_a|²`
/// bit for bit), so the bits of computing every agent's sums on its own. Lanes beyond `la`
/// (`lb`) get meaningless sums.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn add_tile_pair(
    unit: CheckedUnit,
    sigma: f64,
    beta: f64,
    [a, b]: [&TilePositions; 2],
    [la, lb]: [usize; 2],
    sa: &mut TileSums,
    sb: &mut TileSums,
) {
    assert!(la <= TILE && lb <= TILE, "lanes of a tile");
    match unit.unit() {
        // SAFETY: a `CheckedUnit` is built only by `CheckedUnit::new`, which found the unit on
        // this CPU.
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx512 => unsafe { x86::add_tile_pair_avx512(sigma, beta, [a, b], [la, lb], sa, sb) },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx2 => unsafe { x86::add_tile_pair_avx2(sigma, beta, [a, b], [la, lb], sa, sb) },
        _ => add_tile_pair_scalar(sigma, beta, [a, b], [la, lb], sa, sb),
    }
}

/// The pairs within one tile (`la` lanes real) added to its sums: lane `t` gets every other
/// agent of the tile in order, as [`add_tile_pair`] does for two.
#[inline(always)]
pub(crate) fn add_tile_self(unit: CheckedUnit, sigma: f64, beta: f64, a: &TilePositions, la: usize, sa: &mut TileSums) {
    assert!(la <= TILE, "lanes of a tile");
    let [x, y, z] = a;
    let own = Own { shift: 0, lanes: la };
    add_block_cucker_smale(unit, sigma, beta, [&x[..la], &y[..la], &z[..la]], own, a, sa);
}

/// The weights of two tiles, `w[k][t]` for agents `b_k` and `a_t`.
#[inline(always)]
fn tile_weights_scalar(sigma: f64, beta: f64, [a, b]: [&TilePositions; 2]) -> [[f64; TILE]; TILE] {
    std::array::from_fn(|k| {
        std::array::from_fn(|t| {
            let (dx, dy, dz) = (a[0][t] - b[0][k], a[1][t] - b[1][k], a[2][t] - b[2][k]);
            sigma / det_math::pow(1.0 + (dx * dx + dy * dy + dz * dz), beta)
        })
    })
}

/// [`add_tile_pair`] lane by lane.
#[inline(always)]
fn add_tile_pair_scalar(
    sigma: f64,
    beta: f64,
    [a, b]: [&TilePositions; 2],
    [la, lb]: [usize; 2],
    sa: &mut TileSums,
    sb: &mut TileSums,
) {
    let w = tile_weights_scalar(sigma, beta, [a, b]);
    for (k, row) in w.iter().enumerate().take(lb) {
        for (t, &wk) in row.iter().enumerate() {
            add_pair(sa, a, t, [b[0][k], b[1][k], b[2][k]], wk);
        }
    }
    for t in 0..la {
        for (k, row) in w.iter().enumerate() {
            add_pair(sb, b, k, [a[0][t], a[1][t], a[2][t]], row[t]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Own, TilePositions, TileSums, TILE};
    use crate::det_math::vector::{pow_avx2, pow_avx512, pow_each_avx2, pow_each_avx512};
    use std::arch::x86_64::*;

    /// [`super::add_pair`] for the lanes of one 512-bit vector.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn add_pair_avx512(s: &mut [__m512d; 4], [qx, qy, qz]: [__m512d; 3], [xk, yk, zk]: [__m512d; 3], wk: __m512d) {
        s[0] = _mm512_add_pd(s[0], _mm512_mul_pd(xk, wk));
        s[1] = _mm512_add_pd(s[1], _mm512_mul_pd(yk, wk));
        s[2] = _mm512_add_pd(s[2], _mm512_mul_pd(zk, wk));
        let qq = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(qx, xk), _mm512_mul_pd(qy, yk)), _mm512_mul_pd(qz, zk));
        s[3] = _mm512_add_pd(s[3], _mm512_mul_pd(wk, qq));
    }

    /// [`super::add_pair`] for the lanes of one 256-bit vector.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn add_pair_avx2(s: &mut [__m256d; 4], [qx, qy, qz]: [__m256d; 3], [xk, yk, zk]: [__m256d; 3], wk: __m256d) {
        s[0] = _mm256_add_pd(s[0], _mm256_mul_pd(xk, wk));
        s[1] = _mm256_add_pd(s[1], _mm256_mul_pd(yk, wk));
        s[2] = _mm256_add_pd(s[2], _mm256_mul_pd(zk, wk));
        let qq = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(qx, xk), _mm256_mul_pd(qy, yk)), _mm256_mul_pd(qz, zk));
        s[3] = _mm256_add_pd(s[3], _mm256_mul_pd(wk, qq));
    }

    /// [`super::add_block`] on one 512-bit vector of lanes.
    ///
    /// # Safety
    ///
    /// The CPU has AVX-512 F; `w.len() = TILE · x.len()`, and `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn add_block_avx512(w: &[f64], [x, y, z]: [&[f64]; 3], q: &TilePositions, sums: &mut TileSums) {
        // SAFETY: every pointer is in bounds of its array (TILE lanes; k < x.len(), and w holds
        // TILE per k), and the CPU has the feature (the caller's contract).
        unsafe {
            let [qx, qy, qz] = q.map(|l| _mm512_loadu_pd(l.as_ptr()));
            let mut s = sums.map(|l| _mm512_loadu_pd(l.as_ptr()));
            for k in 0..x.len() {
                let wk = _mm512_loadu_pd(w.as_ptr().add(k * TILE));
                let (xk, yk, zk) = (_mm512_set1_pd(x[k]), _mm512_set1_pd(y[k]), _mm512_set1_pd(z[k]));
                add_pair_avx512(&mut s, [qx, qy, qz], [xk, yk, zk], wk);
            }
            for (l, v) in sums.iter_mut().zip(s) {
                _mm512_storeu_pd(l.as_mut_ptr(), v);
            }
        }
    }

    /// [`super::add_block_cucker_smale`] on one 512-bit vector of lanes, with the square root
    /// (`HALF`, for β = ½) or the power.
    ///
    /// # Safety
    ///
    /// The CPU has AVX-512 F and DQ; `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(super) unsafe fn cucker_smale_avx512<const HALF: bool>(
        sigma: f64,
        beta: f64,
        [x, y, z]: [&[f64]; 3],
        own: Own,
        q: &TilePositions,
        sums: &mut TileSums,
    ) {
        let power = |x| if HALF { _mm512_sqrt_pd(x) } else { pow_avx512(x, beta) };
        // SAFETY: as in `add_block_avx512`.
        unsafe {
            let [qx, qy, qz] = q.map(|l| _mm512_loadu_pd(l.as_ptr()));
            let (one, s8) = (_mm512_set1_pd(1.0), _mm512_set1_pd(sigma));
            let mut s = sums.map(|l| _mm512_loadu_pd(l.as_ptr()));
            for k in 0..x.len() {
                let (xk, yk, zk) = (_mm512_set1_pd(x[k]), _mm512_set1_pd(y[k]), _mm512_set1_pd(z[k]));
                let (dx, dy, dz) = (_mm512_sub_pd(qx, xk), _mm512_sub_pd(qy, yk), _mm512_sub_pd(qz, zk));
                let dd =
                    _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz));
                let mut wk = _mm512_div_pd(s8, power(_mm512_add_pd(one, dd)));
                if let Some(t) = own.lane(k) {
                    wk = _mm512_mask_mov_pd(wk, 1 << t, _mm512_setzero_pd());
                }
                add_pair_avx512(&mut s, [qx, qy, qz], [xk, yk, zk], wk);
            }
            for (l, v) in sums.iter_mut().zip(s) {
                _mm512_storeu_pd(l.as_mut_ptr(), v);
            }
        }
    }

    /// [`super::add_block_cucker_smale`] on two 256-bit vectors of lanes, with the square root
    /// (`HALF`, for β = ½) or the power.
    ///
    /// # Safety
    ///
    /// The CPU has AVX2; `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn cucker_smale_avx2<const HALF: bool>(
        sigma: f64,
        beta: f64,
        [x, y, z]: [&[f64]; 3],
        own: Own,
        q: &TilePositions,
        sums: &mut TileSums,
    ) {
        let power = |x| if HALF { _mm256_sqrt_pd(x) } else { pow_avx2(x, beta) };
        // SAFETY: as in `add_block_avx2`.
        unsafe {
            let (one, s4, zero) = (_mm256_set1_pd(1.0), _mm256_set1_pd(sigma), _mm256_setzero_pd());
            for half in [0, TILE / 2] {
                let [qx, qy, qz] = q.map(|l| _mm256_loadu_pd(l.as_ptr().add(half)));
                let mut s = sums.map(|l| _mm256_loadu_pd(l.as_ptr().add(half)));
                for k in 0..x.len() {
                    let (xk, yk, zk) = (_mm256_set1_pd(x[k]), _mm256_set1_pd(y[k]), _mm256_set1_pd(z[k]));
                    let (dx, dy, dz) = (_mm256_sub_pd(qx, xk), _mm256_sub_pd(qy, yk), _mm256_sub_pd(qz, zk));
                    let dd = _mm256_add_pd(
                        _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                        _mm256_mul_pd(dz, dz),
                    );
                    let mut wk = _mm256_div_pd(s4, power(_mm256_add_pd(one, dd)));
                    if let Some(t) = own.lane(k) {
                        if (half..half + TILE / 2).contains(&t) {
                            // The lane's mask: all ones in lane t - half.
                            let lanes = _mm256_castsi256_pd(_mm256_cmpeq_epi64(
                                _mm256_set1_epi64x((t - half) as i64),
                                _mm256_set_epi64x(3, 2, 1, 0),
                            ));
                            wk = _mm256_blendv_pd(wk, zero, lanes);
                        }
                    }
                    add_pair_avx2(&mut s, [qx, qy, qz], [xk, yk, zk], wk);
                }
                for (l, v) in sums.iter_mut().zip(s) {
                    _mm256_storeu_pd(l.as_mut_ptr().add(half), v);
                }
            }
        }
    }

    /// [`super::add_tile_pair`] on 512-bit vectors: the 8 × 8 weights once (the powers of all
    /// of them in [`pow_each_avx512`]'s two loops), `a`'s sums with them, then `b`'s with their
    /// transpose.
    ///
    /// # Safety
    ///
    /// The CPU has AVX-512 F and DQ; `la, lb ≤ TILE`.
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(super) unsafe fn add_tile_pair_avx512(
        sigma: f64,
        beta: f64,
        [a, b]: [&TilePositions; 2],
        [la, lb]: [usize; 2],
        sa: &mut TileSums,
        sb: &mut TileSums,
    ) {
        // SAFETY: every pointer is to TILE doubles (a row of positions or sums, a row of `w`),
        // and the CPU has the feature (the caller's contract).
        unsafe {
            let qa = a.map(|l| _mm512_loadu_pd(l.as_ptr()));
            let qb = b.map(|l| _mm512_loadu_pd(l.as_ptr()));
            let mut w = [[0.0; TILE]; TILE];
            for (k, row) in w.iter_mut().enumerate() {
                let [dx, dy, dz] = [0, 1, 2].map(|c| _mm512_sub_pd(qa[c], _mm512_set1_pd(b[c][k])));
                let dd =
                    _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz));
                _mm512_storeu_pd(row.as_mut_ptr(), _mm512_add_pd(_mm512_set1_pd(1.0), dd));
            }
            if beta == 0.5 {
                for row in w.iter_mut() {
                    _mm512_storeu_pd(row.as_mut_ptr(), _mm512_sqrt_pd(_mm512_loadu_pd(row.as_ptr())));
                }
            } else {
                pow_each_avx512(w.as_flattened_mut(), beta);
            }
            let s8 = _mm512_set1_pd(sigma);
            let w = w.map(|row| _mm512_div_pd(s8, _mm512_loadu_pd(row.as_ptr())));
            let mut s = sa.map(|l| _mm512_loadu_pd(l.as_ptr()));
            for (k, &wk) in w.iter().enumerate().take(lb) {
                let qk = [0, 1, 2].map(|c| _mm512_set1_pd(b[c][k]));
                add_pair_avx512(&mut s, qa, qk, wk);
            }
            for (l, v) in sa.iter_mut().zip(s) {
                _mm512_storeu_pd(l.as_mut_ptr(), v);
            }
            let v = transpose_avx512(w);
            let mut s = sb.map(|l| _mm512_loadu_pd(l.as_ptr()));
            for (t, &vt) in v.iter().enumerate().take(la) {
                let qt = [0, 1, 2].map(|c| _mm512_set1_pd(a[c][t]));
                add_pair_avx512(&mut s, qb, qt, vt);
            }
            for (l, v) in sb.iter_mut().zip(s) {
                _mm512_storeu_pd(l.as_mut_ptr(), v);
            }
        }
    }

    /// The transpose of 8 × 8 doubles, rows in vectors: 2 × 2 blocks (unpack), then 4 × 4 of
    /// pairs, then the halves.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn transpose_avx512(r: [__m512d; 8]) -> [__m512d; 8] {
        let lo = |i: usize| _mm512_unpacklo_pd(r[i], r[i + 1]);
        let hi = |i: usize| _mm512_unpackhi_pd(r[i], r[i + 1]);
        // t[2i] = [r_{2i,0} r_{2i+1,0} r_{2i,2} r_{2i+1,2} …], t[2i+1] the odd columns.
        let t = [lo(0), hi(0), lo(2), hi(2), lo(4), hi(4), lo(6), hi(6)];
        let pick = |x, idx: [i64; 8], y| {
            _mm512_permutex2var_pd(
                x,
                _mm512_set_epi64(idx[7], idx[6], idx[5], idx[4], idx[3], idx[2], idx[1], idx[0]),
                y,
            )
        };
        let (even, odd) = ([0, 1, 8, 9, 4, 5, 12, 13], [2, 3, 10, 11, 6, 7, 14, 15]);
        // u[..]: rows 0–3 (then 4–7) of columns (0, 4), (2, 6), (1, 5), (3, 7).
        let u = [
            pick(t[0], even, t[2]),
            pick(t[0], odd, t[2]),
            pick(t[1], even, t[3]),
            pick(t[1], odd, t[3]),
            pick(t[4], even, t[6]),
            pick(t[4], odd, t[6]),
            pick(t[5], even, t[7]),
            pick(t[5], odd, t[7]),
        ];
        let (first, second) = ([0, 1, 2, 3, 8, 9, 10, 11], [4, 5, 6, 7, 12, 13, 14, 15]);
        [
            pick(u[0], first, u[4]),
            pick(u[2], first, u[6]),
            pick(u[1], first, u[5]),
            pick(u[3], first, u[7]),
            pick(u[0], second, u[4]),
            pick(u[2], second, u[6]),
            pick(u[1], second, u[5]),
            pick(u[3], second, u[7]),
        ]
    }

    /// [`add_tile_pair_avx512`] on two 256-bit vectors of lanes a row.
    ///
    /// # Safety
    ///
    /// The CPU has AVX2; `la, lb ≤ TILE`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn add_tile_pair_avx2(
        sigma: f64,
        beta: f64,
        [a, b]: [&TilePositions; 2],
        [la, lb]: [usize; 2],
        sa: &mut TileSums,
        sb: &mut TileSums,
    ) {
        const H: usize = TILE / 2;
        // SAFETY: every pointer is to H doubles inside a row of TILE (positions, sums, `w`),
        // and the CPU has the feature (the caller's contract).
        unsafe {
            let half = |l: &[f64; TILE], h: usize| _mm256_loadu_pd(l.as_ptr().add(h * H));
            let qa = [0, 1].map(|h| a.map(|l| half(&l, h)));
            let qb = [0, 1].map(|h| b.map(|l| half(&l, h)));
            let mut w = [[0.0; TILE]; TILE];
            for (k, row) in w.iter_mut().enumerate() {
                for (h, qa) in qa.iter().enumerate() {
                    let [dx, dy, dz] = [0, 1, 2].map(|c| _mm256_sub_pd(qa[c], _mm256_set1_pd(b[c][k])));
                    let dd = _mm256_add_pd(
                        _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                        _mm256_mul_pd(dz, dz),
                    );
                    _mm256_storeu_pd(row.as_mut_ptr().add(h * H), _mm256_add_pd(_mm256_set1_pd(1.0), dd));
                }
            }
            if beta == 0.5 {
                for x in w.as_flattened_mut().chunks_exact_mut(H) {
                    _mm256_storeu_pd(x.as_mut_ptr(), _mm256_sqrt_pd(_mm256_loadu_pd(x.as_ptr())));
                }
            } else {
                pow_each_avx2(w.as_flattened_mut(), beta);
            }
            let s4 = _mm256_set1_pd(sigma);
            // w[k][h]: agent b_k's weights with a's lanes h·H ..
            let w = w.map(|row| [0, 1].map(|h| _mm256_div_pd(s4, half(&row, h))));
            for (h, qa) in qa.iter().enumerate() {
                let mut s = sa.map(|l| half(&l, h));
                for (k, wk) in w.iter().enumerate().take(lb) {
                    let qk = [0, 1, 2].map(|c| _mm256_set1_pd(b[c][k]));
                    add_pair_avx2(&mut s, *qa, qk, wk[h]);
                }
                for (l, v) in sa.iter_mut().zip(s) {
                    _mm256_storeu_pd(l.as_mut_ptr().add(h * H), v);
                }
            }
            // v[t][h]: agent a_t's weights with b's lanes h·H .., by 4 × 4 transposes.
            let mut v = [[_mm256_setzero_pd(); 2]; TILE];
            for kh in 0..2 {
                for th in 0..2 {
                    let c = transpose_avx2([0, 1, 2, 3].map(|r| w[kh * H + r][th]));
                    for (r, c) in c.into_iter().enumerate() {
                        v[th * H + r][kh] = c;
                    }
                }
            }
            for (h, qb) in qb.iter().enumerate() {
                let mut s = sb.map(|l| half(&l, h));
                for (t, vt) in v.iter().enumerate().take(la) {
                    let qt = [0, 1, 2].map(|c| _mm256_set1_pd(a[c][t]));
                    add_pair_avx2(&mut s, *qb, qt, vt[h]);
                }
                for (l, v) in sb.iter_mut().zip(s) {
                    _mm256_storeu_pd(l.as_mut_ptr().add(h * H), v);
                }
            }
        }
    }

    /// The transpose of 4 × 4 doubles, rows in vectors.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn transpose_avx2([r0, r1, r2, r3]: [__m256d; 4]) -> [__m256d; 4] {
        let (t0, t1) = (_mm256_unpacklo_pd(r0, r1), _mm256_unpackhi_pd(r0, r1));
        let (t2, t3) = (_mm256_unpacklo_pd(r2, r3), _mm256_unpackhi_pd(r2, r3));
        [
            _mm256_permute2f128_pd::<0x20>(t0, t2),
            _mm256_permute2f128_pd::<0x20>(t1, t3),
            _mm256_permute2f128_pd::<0x31>(t0, t2),
            _mm256_permute2f128_pd::<0x31>(t1, t3),
        ]
    }

    /// [`super::add_block`] on two 256-bit vectors of lanes.
    ///
    /// # Safety
    ///
    /// The CPU has AVX2; `w.len() = TILE · x.len()`, and `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn add_block_avx2(w: &[f64], [x, y, z]: [&[f64]; 3], q: &TilePositions, sums: &mut TileSums) {
        // SAFETY: as in `add_block_avx512`, for the two halves of TILE lanes.
        unsafe {
            for half in [0, TILE / 2] {
                let [qx, qy, qz] = q.map(|l| _mm256_loadu_pd(l.as_ptr().add(half)));
                let mut s = sums.map(|l| _mm256_loadu_pd(l.as_ptr().add(half)));
                for k in 0..x.len() {
                    let wk = _mm256_loadu_pd(w.as_ptr().add(k * TILE + half));
                    let (xk, yk, zk) = (_mm256_set1_pd(x[k]), _mm256_set1_pd(y[k]), _mm256_set1_pd(z[k]));
                    add_pair_avx2(&mut s, [qx, qy, qz], [xk, yk, zk], wk);
                }
                for (l, v) in sums.iter_mut().zip(s) {
                    _mm256_storeu_pd(l.as_mut_ptr().add(half), v);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn finite() -> impl Strategy<Value = f64> {
        prop_oneof![-2.0..2.0, Just(0.0), Just(-0.0), -1e300..1e300, Just(f64::MIN_POSITIVE)]
    }

    proptest! {
        /// Every vector unit of this CPU adds a block with the scalar form's bits, for any block
        /// length (a block's last agents included) and any finite sums so far.
        #[test]
        fn every_unit_adds_a_block_with_the_scalar_bits(
            n in 0usize..70,
            data in proptest::collection::vec(finite(), 70 * (TILE + 3) + 7 * TILE),
        ) {
            let (w, rest) = data.split_at(n * TILE);
            let (x, rest) = rest.split_at(n);
            let (y, rest) = rest.split_at(n);
            let (z, rest) = rest.split_at(n);
            let q: TilePositions = std::array::from_fn(|c| std::array::from_fn(|t| rest[c * TILE + t]));
            let start: TileSums = std::array::from_fn(|c| std::array::from_fn(|t| rest[(3 + c) * TILE + t]));
            let mut scalar = start;
            add_block_scalar(w, [x, y, z], &q, &mut scalar);
            for unit in VectorUnit::ALL.into_iter().filter(|u| u.is_available()) {
                let mut sums = start;
                add_block(CheckedUnit::new(unit).unwrap(), w, [x, y, z], &q, &mut sums);
                let bits = |s: &TileSums| s.map(|l| l.map(f64::to_bits));
                prop_assert_eq!(bits(&sums), bits(&scalar), "{:?}, n = {}", unit, n);
            }
        }
    }

    proptest! {
        /// Two tiles' pairs, each weight computed once, give both tiles' real lanes the bits of
        /// adding the other tile as a block of agents, lane by lane, on every unit.
        #[test]
        fn a_tile_pair_gives_each_tile_the_bits_of_its_own_sums(
            la in 0usize..=TILE,
            lb in 0usize..=TILE,
            sigma in 0.1f64..10.0,
            beta in prop_oneof![Just(0.5), Just(0.3), 0.0f64..3.0],
            data in proptest::collection::vec(finite(), 14 * TILE),
        ) {
            let tile = |o: usize| -> TilePositions { std::array::from_fn(|c| std::array::from_fn(|t| data[o + c * TILE + t])) };
            let sums = |o: usize| -> TileSums { std::array::from_fn(|c| std::array::from_fn(|t| data[o + c * TILE + t])) };
            let (a, b, start_a, start_b) = (tile(0), tile(3 * TILE), sums(6 * TILE), sums(10 * TILE));
            let no_own = Own { shift: 0, lanes: 0 };
            let (mut want_a, mut want_b) = (start_a, start_b);
            add_block_cucker_smale_scalar(sigma, beta, [&b[0][..lb], &b[1][..lb], &b[2][..lb]], no_own, &a, &mut want_a);
            add_block_cucker_smale_scalar(sigma, beta, [&a[0][..la], &a[1][..la], &a[2][..la]], no_own, &b, &mut want_b);
            let real = |s: &TileSums, l: usize| s.map(|c| c[..l].iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            for unit in VectorUnit::ALL.into_iter().filter(|u| u.is_available()) {
                let (mut sa, mut sb) = (start_a, start_b);
                add_tile_pair(CheckedUnit::new(unit).unwrap(), sigma, beta, [&a, &b], [la, lb], &mut sa, &mut sb);
                prop_assert_eq!(real(&sa, la), real(&want_a, la), "{:?}: a", unit);
                prop_assert_eq!(real(&sb, lb), real(&want_b, lb), "{:?}: b", unit);
            }
        }
    }

    proptest! {
        /// The same of the fused weights (β = ½, the square root, or any other β, the power),
        /// an agent's own lane anywhere or nowhere.
        #[test]
        fn every_unit_adds_a_block_with_its_weights_with_the_scalar_bits(
            n in 0usize..70,
            shift in 0usize..80,
            lanes in 0usize..=TILE,
            sigma in 0.1f64..10.0,
            beta in prop_oneof![Just(0.5), Just(0.3), 0.0f64..3.0],
            data in proptest::collection::vec(finite(), 70 * 3 + 7 * TILE),
        ) {
            let (x, rest) = data.split_at(n);
            let (y, rest) = rest.split_at(n);
            let (z, rest) = rest.split_at(n);
            let q: TilePositions = std::array::from_fn(|c| std::array::from_fn(|t| rest[c * TILE + t]));
            let start: TileSums = std::array::from_fn(|c| std::array::from_fn(|t| rest[(3 + c) * TILE + t]));
            // `shift` past 70 puts the tile beyond the block; wrapped, before it.
            let own = Own { shift: shift.wrapping_sub(8), lanes };
            let mut scalar = start;
            add_block_cucker_smale_scalar(sigma, beta, [x, y, z], own, &q, &mut scalar);
            for unit in VectorUnit::ALL.into_iter().filter(|u| u.is_available()) {
                let mut sums = start;
                let unit = CheckedUnit::new(unit).unwrap();
                add_block_cucker_smale(unit, sigma, beta, [x, y, z], own, &q, &mut sums);
                let bits = |s: &TileSums| s.map(|l| l.map(f64::to_bits));
                prop_assert_eq!(bits(&sums), bits(&scalar), "{:?}, n = {}", unit, n);
            }
        }
    }
}
