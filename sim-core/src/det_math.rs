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
//! library. Not correctly rounded (errors below 1 ulp): the same bits everywhere is the point.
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

/// `x^y`, bit for bit `libm::pow(x, y)`.
///
/// For `y = 0.5` and `x ≥ +0` libm's pow returns its own square root of x (a special case of
/// its algorithm), which is correctly rounded; `f64::sqrt` (the hardware instruction) is
/// correctly rounded too, so it gives the same bits several times faster. That is the
/// Cucker–Smale kernel with β = 1/2, evaluated once per pair. (`tests::pow_one_half_is_libm`
/// checks the equality, edge cases included.)
#[inline]
pub fn pow(x: f64, y: f64) -> f64 {
    // `x.is_sign_positive()` is libm's `hx >= 0` (+0, positive numbers, +inf, NaNs with the
    // sign bit clear); a NaN is returned by libm as `x + y` before its special cases, which is
    // the same quiet NaN that the square root returns.
    if y == 0.5 && x.is_sign_positive() {
        x.sqrt()
    } else {
        libm::pow(x, y)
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

    #[test]
    fn pow_one_half_is_libm() {
        let mut x = 0x1234_5678_9abc_def0_u64;
        let mut inputs = vec![
            0.0,
            -0.0,
            1.0,
            2.0,
            4.0,
            f64::MIN_POSITIVE,
            f64::MIN_POSITIVE / 3.0,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
            -1.0,
            -1e-300,
        ];
        for _ in 0..200_000 {
            // Random bit patterns (every exponent) and values near 1 + r² ∈ [1, 5].
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            inputs.push(f64::from_bits(x));
            inputs.push(1.0 + 4.0 * ((x >> 11) as f64 / (1u64 << 53) as f64));
        }
        for x in inputs {
            let (ours, theirs) = (pow(x, 0.5), libm::pow(x, 0.5));
            assert_eq!(ours.to_bits(), theirs.to_bits(), "pow({x:e}, 0.5): {ours:e} vs libm {theirs:e}");
        }
    }

    #[test]
    fn pow_elsewhere_is_libm() {
        for (x, y) in [(2.0, 0.3), (1.7, 1.5), (3.0, 0.0), (0.0, 0.5), (-0.0, 0.5), (-2.0, 2.0), (5.0, -0.5)] {
            assert_eq!(pow(x, y).to_bits(), libm::pow(x, y).to_bits(), "pow({x}, {y})");
        }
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
