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
/// them for it: `fresh` says so, and holds because a stage's `prepare` either computes them or
/// [`PairSums::forget`]s them (they are not tied to the positions otherwise).
#[derive(Debug, Clone, Default)]
pub(crate) struct PairSums {
    positions: Vec<TilePositions>,
    sums: Vec<TileSums>,
    fresh: bool,
}

impl PairSums {
    /// Room for `n` agents, so that [`PairSums::compute`] allocates nothing (called when the
    /// integrator is built).
    pub(crate) fn reserve(&mut self, n: usize) {
        let tiles = n.div_ceil(TILE);
        self.positions.resize(tiles, [[0.0; TILE]; 3]);
        self.sums.resize(tiles, [[0.0; TILE]; 4]);
    }

    /// Computes the sums of the positions `q` with the Cucker–Smale weight `σ/(1 + r²)^β`.
    /// Allocates only for more agents than [`PairSums::reserve`] made room for.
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

    /// Whether the sums are the coming stage's.
    pub(crate) fn is_fresh(&self) -> bool {
        self.fresh
    }

    /// Agent `i`'s cooperation term, `(1/N) Σ_j σ_ij (|q_i|² q_j - <q_i,q_j> q_i)`, from the
    /// sums (the stage's when [`PairSums::is_fresh`]).
    #[inline(always)]
    pub(crate) fn cooperation(&self, model: &Model, i: usize) -> Vec3 {
        let (p, s, t) = (&self.positions[i / TILE], &self.sums[i / TILE], i % TILE);
        cooperation_of(model, Vec3::new(p[0][t], p[1][t], p[2][t]), [s[0][t], s[1][t], s[2][t], s[3][t]])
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::init::SplitMix64;
    use crate::model::{ControlLaw, Cooperation, Geometry, Kernel, ModelSpec, TargetLaw};
    use crate::simd::VectorUnit;

    fn model(n: usize, beta: f64) -> Model {
        Model::new(ModelSpec {
            geometry: Geometry::Sphere,
            n,
            sigma: 1.3,
            cooperation: Cooperation::Pairwise(Kernel::CuckerSmale { beta }),
            c_q: 5.0,
            c_p: 1.0,
            psi: 0.0,
            k0: 0.0,
            law: ControlLaw::Exact,
            target_law: TargetLaw::Periodic { a: 0.5 },
        })
        .unwrap()
    }

    /// Every agent's cooperation term from the pairs at once has the bits of the agent's own sum
    /// over the others (`Model::pairwise_sphere`), on every unit and thread count: one
    /// super-tile or many, a last tile or super-tile short or full, the square root and powers.
    #[test]
    fn the_pairs_at_once_give_every_agent_the_bits_of_its_own_sums() {
        let mut rng = SplitMix64::new(25);
        let execs: Vec<(Exec, usize)> = VectorUnit::available()
            .flat_map(|u| [1, 2].map(|t| (Exec::with_threads(t).unwrap().with_unit(u).unwrap(), t)))
            .collect();
        for n in [1, 2, 7, 8, 9, 31, 32, 33, 63, 64, 65, 129, 257] {
            // Off the unit sphere too (the integrator's stages are), so that no weight is special.
            let q: Vectors = (0..n).map(|_| rng.on_sphere() * (0.9 + 0.2 * rng.next_f64())).collect();
            for beta in [0.5, 0.3, 1.5, 0.0] {
                let model = model(n, beta);
                let kernel = Kernel::CuckerSmale { beta };
                let want: Vec<[u64; 3]> =
                    (0..n).map(|i| model.pairwise_sphere(kernel, i, &q).map(f64::to_bits).into()).collect();
                for (exec, threads) in &execs {
                    let mut pairs = PairSums::default();
                    pairs.compute(&model, beta, &q, exec);
                    let got: Vec<[u64; 3]> =
                        (0..n).map(|i| pairs.cooperation(&model, i).map(f64::to_bits).into()).collect();
                    assert_eq!(got, want, "N = {n}, β = {beta}, {:?}, {} threads", exec.unit(), threads);
                }
            }
        }
    }
}
