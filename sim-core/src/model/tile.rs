//! The sums of a tile of [`TILE`] agents over a block of other agents (the pairwise kernels on
//! the sphere, [`super::Model::pairwise_sphere_agents`]), written for each vector unit: the
//! tile's agents side by side in one 512-bit vector (two 256-bit ones), every lane's sums in
//! index order, with the operations of the scalar form one by one (no FMA), so the same bits on
//! every unit. LLVM does not find this vectorisation itself: from the scalar form it kept the
//! sums in scalar registers and on the stack (6.5 cycles a pair at N = 10³). At β = ½ the
//! weights are computed in the same loop ([`add_block_half`]), so that the divider, which bounds
//! it, works beside the sums.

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

/// Whether [`add_block_half`] is the faster way on `unit`: on the baseline unit, whose loop is
/// scalar, the weights' own loop runs two lanes a vector and wins (whole runs, N = 10³: fused
/// 1.14× the time of the build before the tile, split 0.96×).
pub(crate) fn fuses_half(unit: CheckedUnit) -> bool {
    matches!(unit.unit(), VectorUnit::Avx2 | VectorUnit::Avx512)
}

/// [`add_block`] with the Cucker–Smale weights at β = ½ computed in the same loop,
/// `w = σ / sqrt(1 + ((dx·dx + dy·dy) + dz·dz))` of `d = q_i - q_j`, and 0 for an agent's own
/// ([`Own`]): one loop, so that the square roots and divisions, which bound it, run
/// beside the sums (in loops of their own they took half the time, the divider idle in the other).
#[inline(always)]
pub(crate) fn add_block_half(
    unit: CheckedUnit,
    sigma: f64,
    [x, y, z]: [&[f64]; 3],
    own: Own,
    q: &TilePositions,
    sums: &mut TileSums,
) {
    let n = x.len();
    assert!(y.len() == n && z.len() == n, "a block");
    match unit.unit() {
        // SAFETY: as in `add_block`.
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx512 => unsafe { x86::add_block_half_avx512(sigma, [x, y, z], own, q, sums) },
        #[cfg(target_arch = "x86_64")]
        VectorUnit::Avx2 => unsafe { x86::add_block_half_avx2(sigma, [x, y, z], own, q, sums) },
        _ => add_block_half_scalar(sigma, [x, y, z], own, q, sums),
    }
}

/// [`add_block_half`] lane by lane.
#[inline(always)]
fn add_block_half_scalar(sigma: f64, [x, y, z]: [&[f64]; 3], own: Own, q: &TilePositions, sums: &mut TileSums) {
    let [qx, qy, qz] = q;
    for k in 0..x.len() {
        let (xk, yk, zk) = (x[k], y[k], z[k]);
        let own = own.lane(k);
        for t in 0..TILE {
            let (dx, dy, dz) = (qx[t] - xk, qy[t] - yk, qz[t] - zk);
            let wk = if own == Some(t) { 0.0 } else { sigma / (1.0 + (dx * dx + dy * dy + dz * dz)).sqrt() };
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

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Own, TilePositions, TileSums, TILE};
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

    /// [`super::add_block_half`] on one 512-bit vector of lanes.
    ///
    /// # Safety
    ///
    /// The CPU has AVX-512 F; `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn add_block_half_avx512(
        sigma: f64,
        [x, y, z]: [&[f64]; 3],
        own: Own,
        q: &TilePositions,
        sums: &mut TileSums,
    ) {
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
                let mut wk = _mm512_div_pd(s8, _mm512_sqrt_pd(_mm512_add_pd(one, dd)));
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

    /// [`super::add_block_half`] on two 256-bit vectors of lanes.
    ///
    /// # Safety
    ///
    /// The CPU has AVX2; `y`, `z` are as long as `x`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn add_block_half_avx2(
        sigma: f64,
        [x, y, z]: [&[f64]; 3],
        own: Own,
        q: &TilePositions,
        sums: &mut TileSums,
    ) {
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
                    let mut wk = _mm256_div_pd(s4, _mm256_sqrt_pd(_mm256_add_pd(one, dd)));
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
        /// The same of the fused weights at β = ½, an agent's own lane anywhere or nowhere.
        #[test]
        fn every_unit_adds_a_block_with_its_weights_with_the_scalar_bits(
            n in 0usize..70,
            shift in 0usize..80,
            lanes in 0usize..=TILE,
            sigma in 0.1f64..10.0,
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
            add_block_half_scalar(sigma, [x, y, z], own, &q, &mut scalar);
            for unit in VectorUnit::ALL.into_iter().filter(|u| u.is_available()) {
                let mut sums = start;
                add_block_half(CheckedUnit::new(unit).unwrap(), sigma, [x, y, z], own, &q, &mut sums);
                let bits = |s: &TileSums| s.map(|l| l.map(f64::to_bits));
                prop_assert_eq!(bits(&sums), bits(&scalar), "{:?}, n = {}", unit, n);
            }
        }
    }
}
