//! The sums of a tile of [`TILE`] agents over a block of other agents (the pairwise kernels on
//! the sphere, [`super::Model::pairwise_sphere_agents`]), written for each vector unit: the
//! tile's agents side by side in one 512-bit vector (two 256-bit ones), every lane's sums in
//! index order, with the operations of the scalar form one by one (no FMA), so the same bits on
//! every unit. LLVM does not find this vectorisation itself: from the scalar form it kept the
//! sums in scalar registers and on the stack (6.5 cycles a pair at N = 10³, where the lanes as
//! vectors take the divider's ~1.4).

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

/// [`add_block`] lane by lane.
#[inline(always)]
fn add_block_scalar(w: &[f64], [x, y, z]: [&[f64]; 3], q: &TilePositions, sums: &mut TileSums) {
    let [qx, qy, qz] = q;
    let [sx, sy, sz, sp] = sums;
    for (k, row) in w.chunks_exact(TILE).enumerate() {
        let (xk, yk, zk) = (x[k], y[k], z[k]);
        for t in 0..TILE {
            let wk = row[t];
            sx[t] += xk * wk;
            sy[t] += yk * wk;
            sz[t] += zk * wk;
            sp[t] += wk * (qx[t] * xk + qy[t] * yk + qz[t] * zk);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{TilePositions, TileSums, TILE};
    use std::arch::x86_64::*;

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
                s[0] = _mm512_add_pd(s[0], _mm512_mul_pd(xk, wk));
                s[1] = _mm512_add_pd(s[1], _mm512_mul_pd(yk, wk));
                s[2] = _mm512_add_pd(s[2], _mm512_mul_pd(zk, wk));
                let qq =
                    _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(qx, xk), _mm512_mul_pd(qy, yk)), _mm512_mul_pd(qz, zk));
                s[3] = _mm512_add_pd(s[3], _mm512_mul_pd(wk, qq));
            }
            for (l, v) in sums.iter_mut().zip(s) {
                _mm512_storeu_pd(l.as_mut_ptr(), v);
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
                    s[0] = _mm256_add_pd(s[0], _mm256_mul_pd(xk, wk));
                    s[1] = _mm256_add_pd(s[1], _mm256_mul_pd(yk, wk));
                    s[2] = _mm256_add_pd(s[2], _mm256_mul_pd(zk, wk));
                    let qq = _mm256_add_pd(
                        _mm256_add_pd(_mm256_mul_pd(qx, xk), _mm256_mul_pd(qy, yk)),
                        _mm256_mul_pd(qz, zk),
                    );
                    s[3] = _mm256_add_pd(s[3], _mm256_mul_pd(wk, qq));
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
}
