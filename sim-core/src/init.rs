//! Seeded random initial data: admissible for any N (positions uniform on S², tangent velocities).
//!
//! The generator is SplitMix64, written out here so that a seed means the same data forever,
//! whatever version of a random-number crate is around.

use crate::det_math;
use crate::geometry::dot;
use crate::state::Body;
use crate::Vec3;

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, and good enough to place agents. Its state
/// is a counter, so it jumps ahead any number of draws at once ([`SplitMix64::skip`]): a part of
/// a split run draws its own agents only.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64(u64);

/// The draws [`SplitMix64::body`] takes: two for the position, three for the velocity.
pub const DRAWS_PER_BODY: u64 = 5;

/// SplitMix64's increment (the golden ratio's 64 fractional bits).
const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Jumps over `draws` draws of [`SplitMix64::next_u64`] at once.
    pub fn skip(&mut self, draws: u64) {
        self.0 = self.0.wrapping_add(GAMMA.wrapping_mul(draws));
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GAMMA);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A point uniform on S² (Archimedes: z uniform in [-1, 1], longitude uniform).
    pub fn on_sphere(&mut self) -> Vec3 {
        let z = 2.0 * self.next_f64() - 1.0;
        let phi = std::f64::consts::TAU * self.next_f64();
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * det_math::cos(phi), r * det_math::sin(phi), z)
    }

    /// A tangent vector at unit `q`: a cube-uniform vector in `[-spread, spread]³` with its normal
    /// part removed.
    pub fn tangent(&mut self, q: &Vec3, spread: f64) -> Vec3 {
        let v = Vec3::new(self.next_f64(), self.next_f64(), self.next_f64()) * 2.0 - Vec3::repeat(1.0);
        (v - q * dot(&v, q)) * spread
    }

    /// An admissible body: `|q| = 1`, `<q, p> = 0` up to rounding.
    pub fn body(&mut self, spread: f64) -> Body {
        let q = self.on_sphere();
        let p = self.tangent(&q, spread);
        Body { q, p }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn a_skip_is_that_many_draws(seed: u64, draws in 0u64..300) {
            let (mut drawn, mut skipped) = (SplitMix64::new(seed), SplitMix64::new(seed));
            for _ in 0..draws {
                drawn.next_u64();
            }
            skipped.skip(draws);
            prop_assert_eq!(&drawn, &skipped);
            prop_assert_eq!(drawn.next_u64(), skipped.next_u64());
        }

        #[test]
        fn a_body_takes_its_count_of_draws(seed: u64, spread in 0.0f64..10.0) {
            let (mut drawn, mut skipped) = (SplitMix64::new(seed), SplitMix64::new(seed));
            drawn.body(spread);
            skipped.skip(DRAWS_PER_BODY);
            prop_assert_eq!(drawn, skipped);
        }
    }
}
