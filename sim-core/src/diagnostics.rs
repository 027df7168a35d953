//! What a run is measured by (MODEL.md §6): rendezvous distances, invariant drift, the
//! moving-frame energy, the theory's predictions and a least-squares decay-rate fit.

use crate::geometry::{cross, dot};
use crate::model::{Geometry, ModelSpec};
use crate::parallel::{chunk_range, n_chunks, Exec, CHUNK};
use crate::split::Words;
use crate::state::State;
use crate::Vec3;

/// The per-sample measurements of a state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// `d = max_i |q_i - q_γ|`.
    pub d: f64,
    /// `d_p = max_i |p_i - p_γ|`.
    pub d_p: f64,
    /// The energy E of Section 5.1,
    /// `E = (1/2N) Σ|v_i|² + σ/(4N²) Σ_ij |x_i - x_j|² + c_q/(2N) Σ_i |x_γ - x_i|²`: on the sphere
    /// `x_i = Sᵀ q_i`, `v_i = Sᵀ (p_i - w_γ × q_i)`, `x_γ = q_γ(0)`; on the flat model the same
    /// functional of `x_i = q_i - q_γ`, `v_i = p_i - p_γ`, `x_γ = 0`, which with `u_i = u_γ` obeys
    /// the same identity `E' = -2 c_p E_k`.
    pub energy: f64,
    /// `max_i ||q_i| - 1|` over the agents.
    pub norm_drift: f64,
    /// `max_i |<q_i, p_i>|` over the agents.
    pub tangent_drift: f64,
    /// `||q_γ| - 1|`.
    pub target_norm_drift: f64,
    /// `|<q_γ, p_γ>|`.
    pub target_tangent_drift: f64,
    /// `∫ 2 c_p E_k dt` since the start.
    pub dissipated: f64,
}

impl Metrics {
    /// The CSV column names, in the order of [`Metrics::values`].
    pub const COLUMNS: [&'static str; 8] = [
        "d",
        "d_p",
        "energy",
        "norm_drift",
        "tangent_drift",
        "target_norm_drift",
        "target_tangent_drift",
        "dissipated",
    ];

    /// Measures `state` under the model `spec`.
    pub fn of(spec: &ModelSpec, state: &State) -> Self {
        Self::on(spec, state, &Exec::serial())
    }

    /// [`Metrics::of`] on `exec`: of the whole run when it is split (every part gets the same).
    /// Each chunk of agents is measured on its own ([`ChunkMeasures`]) and the chunks are
    /// combined by the integrator's tree, so that a split run measures what the whole one does.
    pub(crate) fn on(spec: &ModelSpec, state: &State, exec: &Exec) -> Self {
        let (qg, pg) = (state.target.q, state.target.p);
        let n = state.n();
        let held = n_chunks(n, CHUNK);
        let all = exec.tree_over(held, |c| ChunkMeasures::of(spec, state, chunk_range(c, n, CHUNK)));
        let [d, d_p, norm_drift, tangent_drift] = all.maxima;
        Metrics {
            d,
            d_p,
            energy: all.energy(spec, exec.split().map_or(n, |s| s.n())),
            norm_drift,
            tangent_drift,
            target_norm_drift: (qg.norm() - 1.0).abs(),
            target_tangent_drift: dot(&qg, &pg).abs(),
            dissipated: state.dissipated,
        }
    }

    /// The values in the order of [`Metrics::COLUMNS`].
    pub fn values(&self) -> [f64; 8] {
        [
            self.d,
            self.d_p,
            self.energy,
            self.norm_drift,
            self.tangent_drift,
            self.target_norm_drift,
            self.target_tangent_drift,
            self.dissipated,
        ]
    }
}

/// One chunk's share of [`Metrics`]: its maxima and the energy's sums over its agents (in agent
/// order). Chunks combine by taking the larger maxima and adding the sums.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChunkMeasures {
    /// d, d_p, the norm drift and the tangent drift.
    maxima: [f64; 4],
    /// Σ|v_i|², Σ|x_γ - x_i|², Σ|x_i|² and Σ x_i.
    sums: [f64; 6],
}

impl ChunkMeasures {
    fn of(spec: &ModelSpec, state: &State, agents: std::ops::Range<usize>) -> Self {
        let (qg, pg) = (state.target.q, state.target.p);
        let w = cross(&qg, &pg);
        let [mut d, mut d_p, mut norm_drift, mut tangent_drift] = [0.0f64; 4];
        let (mut kinetic, mut bonding, mut sum_x2, mut sum_x) = (0.0, 0.0, 0.0, Vec3::zeros());
        for i in agents {
            let (q, p) = (state.q.get(i), state.p.get(i));
            d = d.max((q - qg).norm());
            d_p = d_p.max((p - pg).norm());
            norm_drift = norm_drift.max((q.norm() - 1.0).abs());
            tangent_drift = tangent_drift.max(dot(&q, &p).abs());
            let (x, v, xg) = match spec.geometry {
                Geometry::Sphere => {
                    (state.frame_transpose_mul(&q), state.frame_transpose_mul(&(p - cross(&w, &q))), state.anchor)
                }
                Geometry::Flat => (q - qg, p - pg, Vec3::zeros()),
            };
            kinetic += dot(&v, &v);
            bonding += (xg - x).norm_squared();
            sum_x += x;
            sum_x2 += dot(&x, &x);
        }
        ChunkMeasures {
            maxima: [d, d_p, norm_drift, tangent_drift],
            sums: [kinetic, bonding, sum_x2, sum_x.x, sum_x.y, sum_x.z],
        }
    }

    /// The energy of `n` agents whose sums these are.
    fn energy(&self, spec: &ModelSpec, n: usize) -> f64 {
        let n = n as f64;
        let [kinetic, bonding, sum_x2, x, y, z] = self.sums;
        let sum_x = Vec3::new(x, y, z);
        // Σ_ij |x_i - x_j|² = 2N Σ|x_i|² - 2|Σ x_i|², an O(N) form of the double sum.
        let spread = 2.0 * n * sum_x2 - 2.0 * dot(&sum_x, &sum_x);
        kinetic / (2.0 * n) + spec.sigma * spread / (4.0 * n * n) + spec.c_q * bonding / (2.0 * n)
    }
}

impl std::ops::Add for ChunkMeasures {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        ChunkMeasures {
            maxima: std::array::from_fn(|i| self.maxima[i].max(o.maxima[i])),
            sums: std::array::from_fn(|i| self.sums[i] + o.sums[i]),
        }
    }
}

impl Words for ChunkMeasures {
    const W: usize = 10;
    fn put(self, out: &mut Vec<u64>) {
        self.maxima.put(out);
        self.sums.put(out);
    }
    fn take(w: &[u64]) -> Self {
        ChunkMeasures { maxima: <[f64; 4]>::take(&w[..4]), sums: <[f64; 6]>::take(&w[4..]) }
    }
}

/// A complex eigenvalue (re, im).
pub type Eigenvalue = (f64, f64);

/// What the theory predicts for a parameter set (MODEL.md §6).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Eigenvalues of M (Prop 4.1, with erratum E5), in closed form: M is block triangular, its
    /// spectrum that of M_∞ with bonding `c_q` and with `c_q + σ`.
    pub eigenvalues_m: Vec<Eigenvalue>,
    /// Eigenvalues of M_∞ (Prop 4.3), in closed form.
    pub eigenvalues_m_inf: Vec<Eigenvalue>,
    /// `μ = -max Re λ(M)`: the decay rate of the quadratic functionals.
    pub mu: f64,
    /// `μ/2`: the predicted decay rate of the distance d(t) (Theorem 1 with the exact law).
    pub distance_rate: f64,
    /// Theorem 1's sufficient condition `c_q > σ` or `2E(0) < σ (1 + c_q/σ)²`.
    pub theorem1_holds: bool,
    /// `2E(0)`, the left side of Theorem 1's energy condition.
    pub theorem1_lhs: f64,
    /// `σ (1 + c_q/σ)²`, its right side.
    pub theorem1_rhs: f64,
    /// Theorem 2's rate constant D (erratum E6).
    pub theorem2_d: f64,
    /// The paper's empirical practical bound `2/√c_p` (Fig 3/4).
    pub practical_bound: f64,
}

fn sorted(mut ev: Vec<Eigenvalue>) -> Vec<Eigenvalue> {
    ev.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.total_cmp(&a.1)));
    ev
}

/// The eigenvalues of M_∞ with bonding `c`: `-c_p` and `-c_p ± sqrt(c_p² - 4c)` (closed form;
/// a test checks it against a numerical eigen-decomposition).
pub(crate) fn eigenvalues_m_inf(c: f64, c_p: f64) -> [Eigenvalue; 3] {
    let disc = c_p * c_p - 4.0 * c;
    let (re, im) = if disc >= 0.0 { (disc.sqrt(), 0.0) } else { (0.0, (-disc).sqrt()) };
    [(-c_p + re, im), (-c_p, 0.0), (-c_p - re, -im)]
}

impl Prediction {
    /// The predictions for `spec`, with `initial_energy = E(0)` of the run.
    ///
    /// M is block upper triangular with the diagonal blocks M_∞(c_q) and M_∞(c_q + σ), so its
    /// spectrum is the union of theirs.
    pub fn new(spec: &ModelSpec, initial_energy: f64) -> Self {
        let (c_q, c_p, sigma) = (spec.c_q, spec.c_p, spec.sigma);
        let ev_inf = eigenvalues_m_inf(c_q, c_p).to_vec();
        let mut ev_m = ev_inf.clone();
        ev_m.extend_from_slice(&eigenvalues_m_inf(c_q + sigma, c_p));
        let mu = -ev_m.iter().map(|z| z.0).fold(f64::NEG_INFINITY, f64::max);
        let lhs = 2.0 * initial_energy;
        let rhs = if sigma > 0.0 { sigma * (1.0 + c_q / sigma) * (1.0 + c_q / sigma) } else { f64::INFINITY };
        let disc = c_p * c_p - 4.0 * c_q;
        Prediction {
            eigenvalues_m: sorted(ev_m),
            eigenvalues_m_inf: sorted(ev_inf),
            mu,
            distance_rate: mu / 2.0,
            theorem1_holds: c_q > sigma || lhs < rhs,
            theorem1_lhs: lhs,
            theorem1_rhs: rhs,
            theorem2_d: if disc >= 0.0 { c_p - disc.sqrt() } else { c_p },
            practical_bound: 2.0 / c_p.sqrt(),
        }
    }
}

/// A least-squares fit of `log d(t) ≈ c - rate · t` over a time window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayFit {
    /// The fitted decay rate (positive when d decays).
    pub rate: f64,
    /// The window start.
    pub t0: f64,
    /// The window end.
    pub t1: f64,
    /// The number of samples used.
    pub samples: usize,
}

/// Fits `log y` against t over the samples with `t0 ≤ t ≤ t1` and `y > 0`; `None` with fewer than
/// two such samples.
pub fn fit_decay_rate(samples: impl IntoIterator<Item = (f64, f64)>, t0: f64, t1: f64) -> Option<DecayFit> {
    let (mut n, mut st, mut sy, mut stt, mut sty) = (0usize, 0.0, 0.0, 0.0, 0.0);
    for (t, y) in samples {
        if t >= t0 && t <= t1 && y > 0.0 && y.is_finite() {
            let ly = crate::det_math::ln(y);
            n += 1;
            st += t;
            sy += ly;
            stt += t * t;
            sty += t * ly;
        }
    }
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    let denom = nf * stt - st * st;
    if denom == 0.0 {
        return None;
    }
    let slope = (nf * sty - st * sy) / denom;
    Some(DecayFit { rate: -slope, t0, t1, samples: n })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix6};

    /// The matrix M of Prop 4.1, with erratum E5 (`M(3,5) = -σ`).
    fn matrix_m(c_q: f64, c_p: f64, sigma: f64) -> Matrix6<f64> {
        let cs = c_q + sigma;
        #[rustfmt::skip]
        let m = Matrix6::new(
            0.0,       2.0,        0.0,       0.0,        0.0,        0.0,
            -c_q,      -c_p,       1.0,       -sigma / 2.0, 0.0,      0.0,
            0.0,       -2.0 * c_q, -2.0 * c_p, 0.0,       -sigma,     0.0,
            0.0,       0.0,        0.0,       0.0,        2.0,        0.0,
            0.0,       0.0,        0.0,       -cs,        -c_p,       1.0,
            0.0,       0.0,        0.0,       0.0,        -2.0 * cs,  -2.0 * c_p,
        );
        m
    }

    /// The matrix M_∞ of Prop 4.3.
    fn matrix_m_inf(c_q: f64, c_p: f64) -> Matrix3<f64> {
        #[rustfmt::skip]
        let m = Matrix3::new(
            0.0,  2.0,        0.0,
            -c_q, -c_p,       1.0,
            0.0,  -2.0 * c_q, -2.0 * c_p,
        );
        m
    }

    #[test]
    fn closed_form_eigenvalues_match_a_numerical_decomposition() {
        for (c_q, c_p, sigma) in [(5.0, 0.1, 1.0), (4.0, 4.0, 1.0), (1.0, 8.0, 2.0), (0.5, 1.0, 0.25)] {
            let mut spec = crate::Scenario::parse(crate::scenario::builtin("paper-complete-exact").unwrap(), &[], None)
                .unwrap()
                .model()
                .spec()
                .clone();
            (spec.c_q, spec.c_p, spec.sigma) = (c_q, c_p, sigma);
            let p = Prediction::new(&spec, 0.0);
            for (matrix, closed) in [
                (matrix_m(c_q, c_p, sigma), &p.eigenvalues_m),
                (matrix_m_inf(c_q, c_p).fixed_resize::<6, 6>(0.0), &p.eigenvalues_m_inf),
            ] {
                let schur =
                    nalgebra::linalg::Schur::try_new(matrix, 1e-14, 100_000).expect("Schur converges for damped M");
                let mut numeric: Vec<(f64, f64)> = schur.complex_eigenvalues().iter().map(|z| (z.re, z.im)).collect();
                // Match as multisets: equal real parts make any sort order arbitrary. The
                // tolerance allows for the defective triple root at c_p² = 4c_q (error ~ eps^(1/3)).
                for a in closed {
                    let k = numeric
                        .iter()
                        .position(|b| (a.0 - b.0).abs() < 1e-4 && (a.1 - b.1).abs() < 1e-4)
                        .unwrap_or_else(|| panic!("{a:?} not among {numeric:?} for {:?}", (c_q, c_p, sigma)));
                    numeric.swap_remove(k);
                }
            }
        }
    }
}
