//! [`super::pow`] of a vector of lanes, with [`super::pow`]'s bits in every lane, for the vector
//! units that compute the kernel's weights inside the pairwise sums' loop (`model::tile`).
//!
//! The lanes take the operations of [`super::log2_common`] and [`super::exp2_common`] one by
//! one: the same IEEE additions, multiplications and divisions (no FMA), the same integer
//! operations on the bits, done in 64-bit lanes, and the table read lane by lane. A vector with
//! any lane off that common path (zero, negative, subnormal, infinite or NaN `x`, or
//! `|y · log2 x| ≥ 1022`) is computed lane by lane by [`super::pow`] itself. The tests check
//! every lane's bits against [`super::pow`].

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{pow_avx2, pow_avx512, pow_each_avx2, pow_each_avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::super::{
        pow, EXP2_TBL, IVLN2HI, IVLN2LO, LG1, LG2, LG3, LG4, LG5, LG6, LG7, P1, P2, P3, P4, P5, REDUX, TBLSIZE,
    };
    use std::arch::x86_64::*;

    /// The double whose bits are `0x4338…`, `2^52 + 2^51`: an integer `k` with `|k| < 2^51`
    /// added to its bits is the double `2^52 + 2^51 + k`, exactly (AVX2 has no conversion of
    /// 64-bit integers).
    const MAGIC: f64 = f64::from_bits(0x4338_0000_0000_0000);

    /// [`pow`] of 8 lanes.
    #[inline]
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(crate) fn pow_avx512(x: __m512d, y: f64) -> __m512d {
        if y == 0.5 {
            return _mm512_sqrt_pd(x);
        }
        let (l, log_ok) = log2_avx512(x);
        let (r, exp_ok) = exp2_avx512(_mm512_mul_pd(_mm512_set1_pd(y), l));
        if log_ok & exp_ok == 0xff {
            return r;
        }
        let mut lanes = [0.0; 8];
        // SAFETY: `lanes` holds 8 doubles, and the CPU has the feature (this function's).
        unsafe { _mm512_storeu_pd(lanes.as_mut_ptr(), x) };
        let lanes = lanes.map(|x| pow(x, y));
        // SAFETY: as above.
        unsafe { _mm512_loadu_pd(lanes.as_ptr()) }
    }

    /// [`super::super::pow_each`] on AVX-512: its blocks of 64 and its two loops, 8 lanes a
    /// vector (a block whose length is no multiple of 8, the last, is the scalar form's).
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(crate) fn pow_each_avx512(xs: &mut [f64], y: f64) {
        if y == 0.0 || y == 0.5 {
            return super::super::pow_each(xs, y);
        }
        for block in xs.chunks_mut(64) {
            if block.len() % 8 != 0 {
                super::super::pow_each(block, y);
                continue;
            }
            let mut out = [_mm512_setzero_pd(); 8];
            let mut common = 0xff;
            for (o, x) in out.iter_mut().zip(block.chunks_exact(8)) {
                // SAFETY: `x` holds 8 doubles, and the CPU has the feature (this function's).
                let (l, ok) = log2_avx512(unsafe { _mm512_loadu_pd(x.as_ptr()) });
                *o = _mm512_mul_pd(_mm512_set1_pd(y), l);
                common &= ok;
            }
            for o in out.iter_mut() {
                let (r, ok) = exp2_avx512(*o);
                *o = r;
                common &= ok;
            }
            if common == 0xff {
                for (o, x) in out.iter().zip(block.chunks_exact_mut(8)) {
                    // SAFETY: as above.
                    unsafe { _mm512_storeu_pd(x.as_mut_ptr(), *o) };
                }
            } else {
                block.iter_mut().for_each(|x| *x = pow(*x, y));
            }
        }
    }

    /// [`super::super::log2_common`] of 8 lanes: the values, and the lanes on its path.
    #[inline]
    #[target_feature(enable = "avx512f,avx512dq")]
    fn log2_avx512(x: __m512d) -> (__m512d, __mmask8) {
        let c = |b: u64| _mm512_set1_epi64(b as i64);
        let d = _mm512_set1_pd;
        let ui = _mm512_castpd_si512(x);
        let hx = _mm512_srli_epi64::<32>(ui);
        // 0x0010_0000 ≤ hx < 0x7ff0_0000, as one unsigned comparison.
        let ok = _mm512_cmplt_epu64_mask(_mm512_sub_epi64(hx, c(0x0010_0000)), c(0x7ff0_0000 - 0x0010_0000));
        // On the path, hx + (0x3ff0_0000 - 0x3fe6_a09e) < 2^32: the 32-bit sum, not wrapped.
        let hx = _mm512_add_epi64(hx, c(0x3ff0_0000 - 0x3fe6_a09e));
        let k = _mm512_sub_epi64(_mm512_srli_epi64::<20>(hx), c(0x3ff));
        let hx = _mm512_add_epi64(_mm512_and_si512(hx, c(0x000f_ffff)), c(0x3fe6_a09e));
        let x = _mm512_castsi512_pd(_mm512_or_si512(_mm512_slli_epi64::<32>(hx), _mm512_and_si512(ui, c(0xffff_ffff))));
        let f = _mm512_sub_pd(x, d(1.0));
        let hfsq = _mm512_mul_pd(_mm512_mul_pd(d(0.5), f), f);
        let s = _mm512_div_pd(f, _mm512_add_pd(d(2.0), f));
        let z = _mm512_mul_pd(s, s);
        let w = _mm512_mul_pd(z, z);
        let (add, mul) = (_mm512_add_pd, _mm512_mul_pd);
        let t1 = mul(w, add(d(LG2), mul(w, add(d(LG4), mul(w, d(LG6))))));
        let t2 = mul(z, add(d(LG1), mul(w, add(d(LG3), mul(w, add(d(LG5), mul(w, d(LG7))))))));
        let r = add(t2, t1);
        let hi =
            _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(_mm512_sub_pd(f, hfsq)), c((-1i64 as u64) << 32)));
        let lo = add(_mm512_sub_pd(_mm512_sub_pd(f, hi), hfsq), mul(s, add(hfsq, r)));
        let val_hi = mul(hi, d(IVLN2HI));
        let val_lo = add(mul(add(lo, hi), d(IVLN2LO)), mul(lo, d(IVLN2HI)));
        let y = _mm512_cvtepi64_pd(k);
        let w = add(y, val_hi);
        let val_lo = add(val_lo, add(_mm512_sub_pd(y, w), val_hi));
        (add(val_lo, w), ok)
    }

    /// [`super::super::exp2_common`] of 8 lanes: the values, and the lanes on its path.
    #[inline]
    #[target_feature(enable = "avx512f,avx512dq")]
    fn exp2_avx512(t: __m512d) -> (__m512d, __mmask8) {
        let c = |b: u64| _mm512_set1_epi64(b as i64);
        let d = _mm512_set1_pd;
        let (add, mul) = (_mm512_add_pd, _mm512_mul_pd);
        let ix = _mm512_and_si512(_mm512_srli_epi64::<32>(_mm512_castpd_si512(t)), c(0x7fff_ffff));
        let ok = _mm512_cmplt_epu64_mask(ix, c(0x408f_f000));
        let tiny = _mm512_cmplt_epu64_mask(ix, c(0x3c90_0000));
        let u = add(t, d(REDUX));
        // i0 = (ui as u32) + TBLSIZE/2 in the low 32 bits; only its bits 0–18 are read below, which
        // a carry out of bit 31 cannot change.
        let i0 = _mm512_add_epi64(_mm512_castpd_si512(u), c((TBLSIZE / 2).into()));
        let index = _mm512_slli_epi64::<1>(_mm512_and_si512(i0, c((TBLSIZE - 1).into())));
        // ((0x3ff + ki) & 0x7ff) << 52 of ki = (ku as i32) / TBLSIZE: ki's low 11 bits are i0's
        // bits 8–18, and the sum's low 11 bits depend on no higher ones.
        let scale =
            _mm512_slli_epi64::<52>(_mm512_and_si512(_mm512_add_epi64(_mm512_srli_epi64::<8>(i0), c(0x3ff)), c(0x7ff)));
        let uf = _mm512_sub_pd(u, d(REDUX));
        let z = _mm512_sub_pd(t, uf);
        let table = EXP2_TBL.as_ptr().cast::<f64>();
        // The table's pairs (value, eps) by 128-bit loads, regrouped by two permutes. Whole runs
        // (N = 10³, β = 0.3, split loops, `farm-bench`, 8 pairs each) against LLVM's `pow_each`:
        // 0.93× the time this way, 0.98× with two gathers.
        let mut at = [0u64; 8];
        // SAFETY: `at` holds 8 integers; every index is 2·i with i < TBLSIZE, so the pair it
        // starts is in EXP2_TBL (2·TBLSIZE doubles); the CPU has the feature (this function's).
        let (e, eps) = unsafe {
            _mm512_storeu_si512(at.as_mut_ptr().cast(), index);
            let pair = |j: usize| _mm_loadu_pd(table.add(at[j] as usize));
            let quad = |j: usize| _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(pair(j)), pair(j + 1));
            let lo = _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(quad(0)), quad(2));
            let hi = _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(quad(4)), quad(6));
            (
                _mm512_permutex2var_pd(lo, _mm512_set_epi64(14, 12, 10, 8, 6, 4, 2, 0), hi),
                _mm512_permutex2var_pd(lo, _mm512_set_epi64(15, 13, 11, 9, 7, 5, 3, 1), hi),
            )
        };
        let z = _mm512_sub_pd(z, eps);
        let poly = add(d(P1), mul(z, add(d(P2), mul(z, add(d(P3), mul(z, add(d(P4), mul(z, d(P5)))))))));
        let r = add(e, mul(mul(e, z), poly));
        let scaled = mul(r, _mm512_castsi512_pd(scale));
        (_mm512_mask_blend_pd(tiny, scaled, add(d(1.0), t)), ok)
    }

    /// [`pow`] of 4 lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn pow_avx2(x: __m256d, y: f64) -> __m256d {
        if y == 0.5 {
            return _mm256_sqrt_pd(x);
        }
        let (l, log_ok) = log2_avx2(x);
        let (r, exp_ok) = exp2_avx2(_mm256_mul_pd(_mm256_set1_pd(y), l));
        if _mm256_movemask_pd(_mm256_castsi256_pd(_mm256_and_si256(log_ok, exp_ok))) == 0xf {
            return r;
        }
        let mut lanes = [0.0; 4];
        // SAFETY: `lanes` holds 4 doubles, and the CPU has the feature (this function's).
        unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), x) };
        let lanes = lanes.map(|x| pow(x, y));
        // SAFETY: as above.
        unsafe { _mm256_loadu_pd(lanes.as_ptr()) }
    }

    /// [`pow_each_avx512`] on AVX2, 4 lanes a vector.
    #[target_feature(enable = "avx2")]
    pub(crate) fn pow_each_avx2(xs: &mut [f64], y: f64) {
        if y == 0.0 || y == 0.5 {
            return super::super::pow_each(xs, y);
        }
        for block in xs.chunks_mut(64) {
            if block.len() % 4 != 0 {
                super::super::pow_each(block, y);
                continue;
            }
            let mut out = [_mm256_setzero_pd(); 16];
            let mut common = _mm256_set1_epi64x(-1);
            for (o, x) in out.iter_mut().zip(block.chunks_exact(4)) {
                // SAFETY: `x` holds 4 doubles, and the CPU has the feature (this function's).
                let (l, ok) = log2_avx2(unsafe { _mm256_loadu_pd(x.as_ptr()) });
                *o = _mm256_mul_pd(_mm256_set1_pd(y), l);
                common = _mm256_and_si256(common, ok);
            }
            for o in out.iter_mut() {
                let (r, ok) = exp2_avx2(*o);
                *o = r;
                common = _mm256_and_si256(common, ok);
            }
            if _mm256_movemask_pd(_mm256_castsi256_pd(common)) == 0xf {
                for (o, x) in out.iter().zip(block.chunks_exact_mut(4)) {
                    // SAFETY: as above.
                    unsafe { _mm256_storeu_pd(x.as_mut_ptr(), *o) };
                }
            } else {
                block.iter_mut().for_each(|x| *x = pow(*x, y));
            }
        }
    }

    /// [`log2_avx512`] on 4 lanes; the lanes on the path are all ones.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn log2_avx2(x: __m256d) -> (__m256d, __m256i) {
        let c = |b: u64| _mm256_set1_epi64x(b as i64);
        let d = _mm256_set1_pd;
        let ui = _mm256_castpd_si256(x);
        // hx < 2^32: signed 64-bit comparisons order it as unsigned.
        let hx = _mm256_srli_epi64::<32>(ui);
        let ok = _mm256_and_si256(_mm256_cmpgt_epi64(hx, c(0x000f_ffff)), _mm256_cmpgt_epi64(c(0x7ff0_0000), hx));
        let hx = _mm256_add_epi64(hx, c(0x3ff0_0000 - 0x3fe6_a09e));
        let k = _mm256_sub_epi64(_mm256_srli_epi64::<20>(hx), c(0x3ff));
        let hx = _mm256_add_epi64(_mm256_and_si256(hx, c(0x000f_ffff)), c(0x3fe6_a09e));
        let x = _mm256_castsi256_pd(_mm256_or_si256(_mm256_slli_epi64::<32>(hx), _mm256_and_si256(ui, c(0xffff_ffff))));
        let f = _mm256_sub_pd(x, d(1.0));
        let hfsq = _mm256_mul_pd(_mm256_mul_pd(d(0.5), f), f);
        let s = _mm256_div_pd(f, _mm256_add_pd(d(2.0), f));
        let z = _mm256_mul_pd(s, s);
        let w = _mm256_mul_pd(z, z);
        let (add, mul) = (_mm256_add_pd, _mm256_mul_pd);
        let t1 = mul(w, add(d(LG2), mul(w, add(d(LG4), mul(w, d(LG6))))));
        let t2 = mul(z, add(d(LG1), mul(w, add(d(LG3), mul(w, add(d(LG5), mul(w, d(LG7))))))));
        let r = add(t2, t1);
        let hi =
            _mm256_castsi256_pd(_mm256_and_si256(_mm256_castpd_si256(_mm256_sub_pd(f, hfsq)), c((-1i64 as u64) << 32)));
        let lo = add(_mm256_sub_pd(_mm256_sub_pd(f, hi), hfsq), mul(s, add(hfsq, r)));
        let val_hi = mul(hi, d(IVLN2HI));
        let val_lo = add(mul(add(lo, hi), d(IVLN2LO)), mul(lo, d(IVLN2HI)));
        // k as f64 (on the path, |k| ≤ 1024).
        let y = _mm256_sub_pd(_mm256_castsi256_pd(_mm256_add_epi64(k, c(MAGIC.to_bits()))), d(MAGIC));
        let w = add(y, val_hi);
        let val_lo = add(val_lo, add(_mm256_sub_pd(y, w), val_hi));
        (add(val_lo, w), ok)
    }

    /// [`exp2_avx512`] on 4 lanes; the lanes on the path are all ones.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn exp2_avx2(t: __m256d) -> (__m256d, __m256i) {
        let c = |b: u64| _mm256_set1_epi64x(b as i64);
        let d = _mm256_set1_pd;
        let (add, mul) = (_mm256_add_pd, _mm256_mul_pd);
        let ix = _mm256_and_si256(_mm256_srli_epi64::<32>(_mm256_castpd_si256(t)), c(0x7fff_ffff));
        let ok = _mm256_cmpgt_epi64(c(0x408f_f000), ix);
        let tiny = _mm256_cmpgt_epi64(c(0x3c90_0000), ix);
        let u = add(t, d(REDUX));
        // As in exp2_avx512.
        let i0 = _mm256_add_epi64(_mm256_castpd_si256(u), c((TBLSIZE / 2).into()));
        let index = _mm256_slli_epi64::<1>(_mm256_and_si256(i0, c((TBLSIZE - 1).into())));
        let scale =
            _mm256_slli_epi64::<52>(_mm256_and_si256(_mm256_add_epi64(_mm256_srli_epi64::<8>(i0), c(0x3ff)), c(0x7ff)));
        let uf = _mm256_sub_pd(u, d(REDUX));
        let z = _mm256_sub_pd(t, uf);
        let table = EXP2_TBL.as_ptr().cast::<f64>();
        // SAFETY: as in exp2_avx512.
        let (e, eps) =
            unsafe { (_mm256_i64gather_pd::<8>(table, index), _mm256_i64gather_pd::<8>(table.add(1), index)) };
        let z = _mm256_sub_pd(z, eps);
        let poly = add(d(P1), mul(z, add(d(P2), mul(z, add(d(P3), mul(z, add(d(P4), mul(z, d(P5)))))))));
        let r = add(e, mul(mul(e, z), poly));
        let scaled = mul(r, _mm256_castsi256_pd(scale));
        (_mm256_blendv_pd(scaled, add(d(1.0), t), _mm256_castsi256_pd(tiny)), ok)
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use crate::simd::VectorUnit;
        use proptest::prelude::*;

        /// The bits of every lane of `pow_avx512` (or `pow_avx2`) of `xs` (padded with 2.0),
        /// `None` without the unit; NaNs as one (see `det_math`'s tests).
        fn lanes_of(unit: VectorUnit, xs: &[f64], y: f64) -> Option<Vec<u64>> {
            let bits = |x: f64| if x.is_nan() { f64::NAN.to_bits() } else { x.to_bits() };
            let mut out = Vec::new();
            for chunk in xs.chunks(8) {
                let mut lanes = [2.0; 8];
                lanes[..chunk.len()].copy_from_slice(chunk);
                match unit {
                    // SAFETY: the unit is on this CPU (checked), and the arrays hold 8 doubles.
                    VectorUnit::Avx512 if unit.is_available() => unsafe {
                        _mm512_storeu_pd(lanes.as_mut_ptr(), pow_avx512(_mm512_loadu_pd(lanes.as_ptr()), y));
                    },
                    // SAFETY: as above, two vectors of 4.
                    VectorUnit::Avx2 if unit.is_available() => unsafe {
                        for half in [0, 4] {
                            let v = pow_avx2(_mm256_loadu_pd(lanes.as_ptr().add(half)), y);
                            _mm256_storeu_pd(lanes.as_mut_ptr().add(half), v);
                        }
                    },
                    _ => return None,
                }
                out.extend(lanes[..chunk.len()].iter().map(|&x| bits(x)));
            }
            Some(out)
        }

        fn pow_of(xs: &[f64], y: f64) -> Vec<u64> {
            xs.iter().map(|&x| pow(x, y)).map(|x| if x.is_nan() { f64::NAN.to_bits() } else { x.to_bits() }).collect()
        }

        #[test]
        fn every_lane_has_pows_bits_on_the_kernels_range_and_off_it() {
            // As det_math's test of pow_each: the kernel's range, and what leaves the path.
            let mut xs: Vec<f64> = (0..=4000).map(|i| 1.0 + i as f64 * 1e-3).collect();
            xs.extend([1.0, 1.0 + f64::EPSILON, 1.0 + 1e-17, 7.5e3, 1e200, f64::MAX, 0.25, 0.7]);
            xs.extend([f64::MIN_POSITIVE / 4.0, 0.0, -0.0, -1.0, f64::INFINITY, f64::NAN, f64::MIN_POSITIVE]);
            for y in [0.3, 0.5, 0.7, 1.5, 2.5, -0.4, 0.0, 1e-20, 300.0, 1e300, f64::NAN] {
                for unit in [VectorUnit::Avx512, VectorUnit::Avx2] {
                    if let Some(lanes) = lanes_of(unit, &xs, y) {
                        assert_eq!(lanes, pow_of(&xs, y), "{unit:?}, y = {y}");
                    }
                }
            }
        }

        proptest! {
            /// `pow_each_avx512` and `pow_each_avx2` give `pow_each`'s bits (so `pow`'s) for any
            /// slice: blocks of 64 with an element off the common path, and a short last block.
            #[test]
            fn the_vector_pow_each_gives_pows_bits(
                xs in proptest::collection::vec(prop_oneof![
                    8 => 1.0f64..5.0, 1 => proptest::num::f64::ANY, 1 => Just(0.0)], 0..200),
                y in prop_oneof![0.01f64..3.0, Just(0.5), Just(0.0), proptest::num::f64::ANY],
            ) {
                let bits = |v: &[f64]| v.iter().map(|x| if x.is_nan() { f64::NAN.to_bits() } else { x.to_bits() }).collect::<Vec<_>>();
                let mut want = xs.clone();
                super::super::super::pow_each(&mut want, y);
                for unit in [VectorUnit::Avx512, VectorUnit::Avx2].into_iter().filter(|u| u.is_available()) {
                    let mut got = xs.clone();
                    // SAFETY: the unit is on this CPU (filtered).
                    unsafe {
                        match unit {
                            VectorUnit::Avx512 => pow_each_avx512(&mut got, y),
                            _ => pow_each_avx2(&mut got, y),
                        }
                    }
                    prop_assert_eq!(bits(&got), bits(&want), "{:?}", unit);
                }
            }

            #[test]
            fn every_lane_has_pows_bits_for_any_x_and_y(
                xs in proptest::collection::vec(prop_oneof![1.0f64..5.0, 1.0f64..1e6, proptest::num::f64::ANY], 0..40),
                y in prop_oneof![0.01f64..3.0, proptest::num::f64::ANY],
            ) {
                for unit in [VectorUnit::Avx512, VectorUnit::Avx2] {
                    if let Some(lanes) = lanes_of(unit, &xs, y) {
                        prop_assert_eq!(lanes, pow_of(&xs, y), "{:?}", unit);
                    }
                }
            }
        }
    }
}
