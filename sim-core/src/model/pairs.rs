//! The Cucker–Smale sums on the sphere of every agent at once, each pair's weight computed once
//! ([`PairSums::compute`]): the power (or square root) and the division of a weight are most of
//! a pair's cost, and `w_ij = w_ji` bit for bit.
//!
//! Agent i's sums must still take j = 0, 1, …, N-1 in that order (the bits of
//! [`super::Model::pairwise_sphere_agents`] computing each agent on its own). Tiles of [`TILE`]
//! agents are grouped in super-tiles of [`SUPER`] tiles; the super-pair `(P, Q)`, `P ≤ Q`, adds
//! its tiles' pairs to both super-tiles' sums, tile `a` of P before tile `a + 1`, and in each
//! the tiles of Q in order. Run by anti-diagonals `d = P + Q`, `d = 0, 1, …`, every super-tile X
//! then meets `0, 1, …, X` (as Q of the pairs `(P, X)`) and then `X + 1, …` (as P), so every
//! agent meets the others in index order. A super-tile is in one pair of each anti-diagonal, so
//! a diagonal's pairs are independent and run in parallel: the same bits on any thread count.

use super::tile::{self, TilePositions, TileSums, TILE};
use super::Model;
use crate::geometry::dot;
use crate::parallel::Exec;
use crate::vectors::Vectors;
use crate::Vec3;

/// Tiles per super-tile: a super-pair is one task, `SUPER² · TILE²` pairs (1 024).
const SUPER: usize = 4;

/// The pairwise sums of every agent of one stage, by tile, if [`PairSums::compute`] computed
/// them for it.
#[derive(Debug, Clone, Default)]
pub(crate) struct PairSums {
    positions: Vec<TilePositions>,
    sums: Vec<TileSums>,
    fresh: bool,
}

impl PairSums {
    /// Computes the sums of the positions `q` with the Cucker–Smale weight `σ/(1 + r²)^β`.
    /// Allocates only when `q` has more agents than ever before.
    pub(crate) fn compute(&mut self, model: &Model, beta: f64, q: &Vectors, exec: &Exec) {
        let n = q.len();
        let tiles = n.div_ceil(TILE);
        self.positions.resize(tiles, [[0.0; TILE]; 3]);
        self.sums.resize(tiles, [[0.0; TILE]; 4]);
        for (a, tile) in self.positions.iter_mut().enumerate() {
            // Lanes beyond the last agent: the origin (finite weights, never added).
            *tile = [[0.0; TILE]; 3];
            for (t, i) in (a * TILE..((a + 1) * TILE).min(n)).enumerate() {
                let qi = q.get(i);
                (tile[0][t], tile[1][t], tile[2][t]) = (qi.x, qi.y, qi.z);
            }
        }
        self.sums.iter_mut().for_each(|s| *s = [[0.0; TILE]; 4]);
        let (unit, sigma) = (exec.checked_unit(), model.spec.sigma);
        let supers = tiles.div_ceil(SUPER);
        let positions = &self.positions[..tiles];
        let sums = Shared(self.sums.as_mut_ptr());
        let lanes = |a: usize| (n - a * TILE).min(TILE);
        let span = |p: usize| p * SUPER..((p + 1) * SUPER).min(tiles);
        for d in 0..(2 * supers).saturating_sub(1) {
            let first = d.saturating_sub(supers - 1);
            exec.run_tasks(d / 2 + 1 - first, |i| {
                let (p, q) = (first + i, d - first - i);
                for a in span(p) {
                    // SAFETY: the tasks of one diagonal touch disjoint super-tiles (see the
                    // module's text), each tile's sums are borrowed once at a time here, and
                    // every index is below `tiles`.
                    let sa = unsafe { &mut *sums.tile(a) };
                    let others = if p == q {
                        tile::add_tile_self(unit, sigma, beta, &positions[a], lanes(a), sa);
                        a + 1..span(p).end
                    } else {
                        span(q)
                    };
                    for b in others {
                        // SAFETY: as above; b ≠ a.
                        let sb = unsafe { &mut *sums.tile(b) };
                        let pair = [&positions[a], &positions[b]];
                        tile::add_tile_pair(unit, sigma, beta, pair, [lanes(a), lanes(b)], sa, sb);
                    }
                }
            });
        }
        self.fresh = true;
    }

    /// Marks the sums as not of the coming stage.
    pub(crate) fn forget(&mut self) {
        self.fresh = false;
    }

    /// Agent `i`'s cooperation term, `(1/N) Σ_j σ_ij (|q_i|² q_j - <q_i,q_j> q_i)`, if the sums
    /// are the stage's.
    #[inline(always)]
    pub(crate) fn cooperation(&self, model: &Model, i: usize) -> Option<Vec3> {
        self.fresh.then(|| {
            let (p, s, t) = (&self.positions[i / TILE], &self.sums[i / TILE], i % TILE);
            cooperation_of(model, Vec3::new(p[0][t], p[1][t], p[2][t]), [s[0][t], s[1][t], s[2][t], s[3][t]])
        })
    }
}

/// The cooperation term of an agent at `qi` from its sums `Σ w q_j` and `Σ w <q_i, q_j>`.
#[inline(always)]
pub(crate) fn cooperation_of(model: &Model, qi: Vec3, [wx, wy, wz, projection]: [f64; 4]) -> Vec3 {
    let qq = dot(&qi, &qi);
    (Vec3::new(wx, wy, wz) * qq - qi * projection) * model.inv_n
}

/// The tiles' sums, shared by the tasks of one anti-diagonal.
#[derive(Clone, Copy)]
struct Shared(*mut TileSums);

impl Shared {
    /// Tile `a`'s sums.
    ///
    /// # Safety
    ///
    /// `a` is below the number of tiles.
    unsafe fn tile(self, a: usize) -> *mut TileSums {
        // SAFETY: the caller's.
        unsafe { self.0.add(a) }
    }
}

// SAFETY: the tasks that share it write disjoint tiles (see `PairSums::compute`).
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}
