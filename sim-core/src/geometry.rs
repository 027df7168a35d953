//! Vectors on S² and the two rotation operators of the paper.
//!
//! Positions are plain [`Vec3`]s, not unit vectors: plain RK4 drifts off the sphere by O(dt⁴) and
//! the paper's raw data start off it, so the norm is a diagnostic, not an invariant of the type.

use crate::Vec3;

/// Below this norm of `x_k × x_i` the Rodrigues axis is undefined (MODEL.md §2).
pub const RODRIGUES_SINGULAR: f64 = 1e-12;

/// Dot product with a fixed summation order (x, then y, then z) and no fused multiply-add.
#[inline(always)]
pub fn dot(a: &Vec3, b: &Vec3) -> f64 {
    a.x * b.x + a.y * b.y + a.z * b.z
}

/// Cross product `a × b`.
#[inline(always)]
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    Vec3::new(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x)
}

/// The regularized rotation operator applied literally (eqn:hrot):
/// `P_{z1→z2}(v) = <z1,z2> v + <z1,v> z2 - <z2,v> z1`.
///
/// For unit `z1`, `z2`: `P z1 = z2`, `Pᵀ = P_{z2→z1}`, and P maps `T_{z1}S²` into `T_{z2}S²`.
#[inline(always)]
pub fn rotate_p(z1: &Vec3, z2: &Vec3, v: &Vec3) -> Vec3 {
    v * dot(z1, z2) + z2 * dot(z1, v) - z1 * dot(z2, v)
}

/// Rodrigues' rotation `R(x_k, x_i)` applied to `v`, taking `x_k` to `x_i` (appendix).
///
/// `R = P_{x_k→x_i} + (1 - <x_k,x_i>) n nᵀ` with `n = x_k × x_i / |x_k × x_i|`. Where the axis is
/// undefined (coincident or antipodal points) the rank-one term is dropped, so R becomes P: the
/// identity for coincident points and `-I` for antipodal ones. Inputs should be unit vectors.
#[inline(always)]
pub fn rotate_rodrigues(xk: &Vec3, xi: &Vec3, v: &Vec3) -> Vec3 {
    let base = rotate_p(xk, xi, v);
    let axis = cross(xk, xi);
    let axis_norm = dot(&axis, &axis).sqrt();
    if axis_norm <= RODRIGUES_SINGULAR {
        return base;
    }
    let n = axis / axis_norm;
    base + n * ((1.0 - dot(xk, xi)) * dot(&n, v))
}

/// Puts a pair on the tangent bundle in the canonical order: `q ← q/|q|`, then `p ← p - <p,q> q`.
pub fn project_pair(q: &mut Vec3, p: &mut Vec3) {
    *q /= dot(q, q).sqrt();
    *p -= *q * dot(p, q);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(x: f64, y: f64, z: f64) -> Vec3 {
        Vec3::new(x, y, z).normalize()
    }

    fn close(a: &Vec3, b: &Vec3, tol: f64) -> bool {
        (a - b).norm() <= tol
    }

    const POINTS: [(f64, f64, f64); 5] =
        [(0.8, 0.5, -0.3), (-0.6, 0.66, -0.38), (0.0, 0.0, 1.0), (0.1, -0.9, 0.2), (1.0, 1e-3, 0.0)];

    #[test]
    fn p_maps_z1_to_z2_and_its_transpose_is_the_reverse_operator() {
        for a in POINTS {
            for b in POINTS {
                let (z1, z2) = (unit(a.0, a.1, a.2), unit(b.0, b.1, b.2));
                assert!(close(&rotate_p(&z1, &z2, &z1), &z2, 1e-14));
                // <P_{z1→z2} u, v> = <u, P_{z2→z1} v> for arbitrary u, v.
                let (u, v) = (Vec3::new(0.3, -1.2, 0.7), Vec3::new(-0.5, 0.25, 2.0));
                let lhs = dot(&rotate_p(&z1, &z2, &u), &v);
                let rhs = dot(&u, &rotate_p(&z2, &z1, &v));
                assert!((lhs - rhs).abs() < 1e-13, "{lhs} vs {rhs}");
            }
        }
    }

    #[test]
    fn p_maps_tangent_vectors_to_tangent_vectors() {
        for a in POINTS {
            for b in POINTS {
                let (z1, z2) = (unit(a.0, a.1, a.2), unit(b.0, b.1, b.2));
                let mut t = Vec3::new(0.4, 0.9, -0.2);
                t -= z1 * dot(&t, &z1);
                assert!(dot(&rotate_p(&z1, &z2, &t), &z2).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn rodrigues_is_a_rotation_taking_xk_to_xi() {
        for a in POINTS {
            for b in POINTS {
                let (xk, xi) = (unit(a.0, a.1, a.2), unit(b.0, b.1, b.2));
                assert!(close(&rotate_rodrigues(&xk, &xi, &xk), &xi, 1e-13));
                let v = Vec3::new(0.3, -1.2, 0.7);
                let rv = rotate_rodrigues(&xk, &xi, &v);
                assert!((rv.norm() - v.norm()).abs() < 1e-13, "not norm-preserving");
                // The rotation axis is fixed.
                let axis = cross(&xk, &xi);
                if axis.norm() > 1e-9 {
                    assert!(close(&rotate_rodrigues(&xk, &xi, &axis), &axis, 1e-13));
                }
            }
        }
    }

    #[test]
    fn rodrigues_singular_cases_fall_back_to_p() {
        let x = unit(0.1, -0.9, 0.2);
        let v = Vec3::new(0.3, -1.2, 0.7);
        assert_eq!(rotate_rodrigues(&x, &x, &v), rotate_p(&x, &x, &v));
        assert!(close(&rotate_rodrigues(&x, &x, &v), &v, 1e-14), "coincident points: identity");
        assert!(close(&rotate_rodrigues(&x, &(-x), &v), &(-v), 1e-14), "antipodal points: -I");
    }

    #[test]
    fn projection_makes_the_pair_admissible() {
        let mut q = Vec3::new(0.8132, 0.4989, -0.2993);
        let mut p = Vec3::new(0.1028, -0.1884, -0.0347);
        project_pair(&mut q, &mut p);
        assert!((q.norm() - 1.0).abs() < 1e-15);
        assert!(dot(&q, &p).abs() < 1e-16);
    }
}
