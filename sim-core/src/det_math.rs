//! The transcendental functions of sim-core, from one place and the same on every CPU.
//!
//! The system's C library chooses its `sin`, `cos` and `pow` by CPU at run time (glibc has
//! FMA/AVX2 variants such as `__sin_fma` and `__pow_fma`, selected by `cpu_features`), and the
//! variants differ in the last bits, so one binary gave different states on different x86-64
//! CPUs (`GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA,...` showed it on one machine). Every
//! transcendental function sim-core evaluates comes from here instead, and here from the
//! pure-Rust `libm` crate (musl's and FreeBSD msun's algorithms), built without its `arch`
//! feature: no inline assembly and no CPU detection, only IEEE-754 additions, multiplications,
//! divisions and integer bit operations, which give the same bits on every CPU and with every C
//! library. Not correctly rounded (errors of an ulp or so, see [`pow`]): the same bits everywhere
//! is the point.
//!
//! The rule is held by tooling: `sim-core/clippy.toml` disallows `f64::sin`, `f64::powf`, … and
//! `sim-core/tests/purity.rs` fails on any `.sin(`, `.powf(`, `.ln(`, `mul_add`, … or `libm::`
//! in sim-core's sources outside this file. Everything else in the motion is `+ − × ÷` and
//! `sqrt`, correctly rounded IEEE operations that need no wrapper (`f64::sqrt` is the `sqrtsd`
//! instruction, never a library call).

/// `sin x` (radians).
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// `cos x` (radians).
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// `x^y` for `x ≥ 0` (the Cucker–Smale kernel's `(1 + r²)^β`, once per pair): `1` for `y = 0`,
/// the correctly rounded `sqrt x` for `y = 1/2`, otherwise `2^(y · log2 x)`.
///
/// Not `libm::pow`: that is msun's exact-to-1-ulp algorithm, ≈ 3× the system's pow per kernel
/// pair, while libm's table-driven `exp2` and its `log2` cost ≈ 1.2× (`BENCHMARKS.md`, § 6;
/// `exp(y · ln x)` ≈ 1.5×). The price is accuracy: the error of `2^(y · log2 x)` grows with
/// `|y log2 x|` (`tests` checks 1e-15 relative, ≈ 4 ulp, in the kernel's range and 4e-15 up to
/// `|y log2 x| ≈ 30`), far below the model's and RK4's errors. The same bits everywhere all the
/// same, which is what counts here.
#[inline]
pub fn pow(x: f64, y: f64) -> f64 {
    if y == 0.0 {
        1.0
    } else if y == 0.5 {
        x.sqrt()
    } else {
        libm::exp2(y * libm::log2(x))
    }
}

/// The natural logarithm (used by the decay-rate fit, a diagnostic: routed here all the same,
/// so that a fitted rate is also the same on every CPU).
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The relative error of [`pow`] against libm's exact-to-1-ulp pow.
    fn pow_error(x: f64, y: f64) -> f64 {
        let exact = libm::pow(x, y);
        ((pow(x, y) - exact) / exact).abs()
    }

    #[test]
    fn pow_is_accurate_where_the_kernel_uses_it() {
        let mut worst: f64 = 0.0;
        for i in 0..=4000 {
            // 1 + r² for |q_i - q_j| ≤ 2 on the sphere, and β over a wide range.
            let x = 1.0 + i as f64 * 1e-3;
            for y in [0.1, 0.3, 0.7, 1.0, 1.5, 2.5] {
                worst = worst.max(pow_error(x, y));
            }
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        // Far out (flat model, large β): the error grows with |y ln x|, as documented.
        for (x, y) in [(1e3, 2.5), (1e6, 1.4), (5.0, 12.0)] {
            assert!(pow_error(x, y) < 4e-15, "pow({x}, {y}): {:e}", pow_error(x, y));
        }
    }

    #[test]
    fn pow_special_cases_are_exact() {
        for x in [1.0, 1.5, 2.0, 4.0, 5.0, 1e300, f64::MIN_POSITIVE, 0.0, f64::INFINITY] {
            assert_eq!(pow(x, 0.0), 1.0, "x^0 = 1 for x = {x}");
            assert_eq!(pow(x, 0.5).to_bits(), libm::pow(x, 0.5).to_bits(), "sqrt for x = {x}");
        }
        assert_eq!(pow(0.0, 1.5), 0.0);
    }

    #[test]
    fn the_functions_are_accurate() {
        // Determinism is the point, but the values must still be the functions.
        for k in 0..1000 {
            let t = k as f64 * 0.0137 - 5.0;
            assert!((sin(t) * sin(t) + cos(t) * cos(t) - 1.0).abs() < 4e-16, "t = {t}");
            assert!((pow(1.0 + t * t, 1.5) - (1.0 + t * t) * (1.0 + t * t).sqrt()).abs() < 1e-13 * (1.0 + t * t));
            assert!((ln(1.0 + t * t) - 2.0 * ln((1.0 + t * t).sqrt())).abs() < 1e-15 * (1.0 + t * t));
        }
        assert_eq!(sin(0.0), 0.0);
        assert_eq!(cos(0.0), 1.0);
        assert_eq!(ln(1.0), 0.0);
    }
}
