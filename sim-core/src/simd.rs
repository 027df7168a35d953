//! The vector instructions the agent loops run on, chosen once per run.
//!
//! The agents' right-hand side is compiled several times, for the baseline x86-64 instruction
//! set (SSE2: 2 agents per instruction) and with AVX2 (4) and AVX-512 (8) enabled, and the
//! best one the CPU has is used. The choice never changes the bits: the loops use only IEEE-754
//! additions, multiplications, divisions and square roots, which round the same way in every
//! width, and never fused multiply-adds (FMA is not enabled, and Rust does not contract `a*b+c`).
//! `sim-core/tests/threads.rs` checks this on every unit the machine has.

use std::fmt;
use std::str::FromStr;

/// An instruction set the agent loops are compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum VectorUnit {
    /// The target's baseline (SSE2 on x86-64): runs everywhere.
    Baseline,
    /// x86-64 AVX2 (256-bit vectors).
    Avx2,
    /// x86-64 AVX-512 F and DQ (512-bit vectors; DQ's 64-bit multiplies serve the state hash).
    Avx512,
}

/// A [`VectorUnit`] found on this CPU: the only thing the multiversioned loops accept.
///
/// Its field is private to this module and its only constructors ask the CPU
/// ([`VectorUnit::is_available`]), so holding one is the proof the `unsafe` call in
/// `multiversion!` relies on: no caller can hand a loop a unit the CPU lacks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct CheckedUnit(VectorUnit);

impl CheckedUnit {
    /// `unit` if this CPU has it.
    pub(crate) fn new(unit: VectorUnit) -> Result<Self, VectorUnitError> {
        if unit.is_available() {
            Ok(CheckedUnit(unit))
        } else {
            let names: Vec<&str> = VectorUnit::available().map(|u| u.name()).collect();
            Err(VectorUnitError::Unavailable(unit, names.join(", ")))
        }
    }

    /// The widest unit this CPU has.
    pub(crate) fn best() -> Self {
        // `VectorUnit::best` returns an available unit (the baseline at worst).
        CheckedUnit::new(VectorUnit::best()).unwrap_or(CheckedUnit(VectorUnit::Baseline))
    }

    /// The unit it holds.
    pub(crate) fn unit(self) -> VectorUnit {
        self.0
    }
}

/// A vector unit that does not exist or that this CPU lacks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum VectorUnitError {
    /// Not a known name.
    #[error("unknown vector unit `{0}` (use auto, baseline, avx2 or avx512)")]
    Unknown(String),
    /// The CPU lacks it.
    #[error("this CPU has no {0} (available: {1})")]
    Unavailable(VectorUnit, String),
}

impl VectorUnit {
    /// Every unit, narrowest first.
    pub const ALL: [VectorUnit; 3] = [VectorUnit::Baseline, VectorUnit::Avx2, VectorUnit::Avx512];

    /// The widest unit this CPU has.
    pub fn best() -> Self {
        Self::ALL.into_iter().rev().find(|u| u.is_available()).unwrap_or(VectorUnit::Baseline)
    }

    /// Whether this CPU can run it.
    pub fn is_available(self) -> bool {
        match self {
            VectorUnit::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            VectorUnit::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            VectorUnit::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512dq")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The units this CPU has, narrowest first.
    pub fn available() -> impl Iterator<Item = VectorUnit> {
        Self::ALL.into_iter().filter(|u| u.is_available())
    }

    /// `self` if the CPU has it.
    pub fn check(self) -> Result<Self, VectorUnitError> {
        CheckedUnit::new(self).map(CheckedUnit::unit)
    }

    /// The name used on command lines.
    pub fn name(self) -> &'static str {
        match self {
            VectorUnit::Baseline => "baseline",
            VectorUnit::Avx2 => "avx2",
            VectorUnit::Avx512 => "avx512",
        }
    }

    /// `auto` (None: the best unit) or a unit's name.
    pub fn parse_choice(s: &str) -> Result<Option<Self>, VectorUnitError> {
        if s == "auto" {
            Ok(None)
        } else {
            s.parse().map(Some)
        }
    }
}

impl fmt::Display for VectorUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for VectorUnit {
    type Err = VectorUnitError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL.into_iter().find(|u| u.name() == s).ok_or_else(|| VectorUnitError::Unknown(s.to_string()))
    }
}

/// Defines `$name(unit: CheckedUnit, args…)`, which runs the `#[inline(always)]` function `$body(args…)`
/// compiled for `unit` (one copy per unit, with the unit's target features enabled).
macro_rules! multiversion {
    ($vis:vis fn $name:ident<$(const $c:ident: $ct:ty),*>($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
        => $body:ident) => {
        // The unit is one argument more than the body's.
        #[allow(clippy::too_many_arguments)]
        $vis fn $name<$(const $c: $ct),*>(unit: $crate::simd::CheckedUnit, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2<$(const $c: $ct),*>($($arg: $ty),*) $(-> $ret)? {
                $body::<$($c),*>($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512dq")]
            fn avx512<$(const $c: $ct),*>($($arg: $ty),*) $(-> $ret)? {
                $body::<$($c),*>($($arg),*)
            }
            match unit.unit() {
                // SAFETY: a `CheckedUnit` is only ever built by `CheckedUnit::new`, which found
                // the unit on this CPU (AVX2, or AVX-512 F and DQ: the features enabled above).
                #[cfg(target_arch = "x86_64")]
                $crate::simd::VectorUnit::Avx2 => unsafe { avx2::<$($c),*>($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                $crate::simd::VectorUnit::Avx512 => unsafe { avx512::<$($c),*>($($arg),*) },
                _ => $body::<$($c),*>($($arg),*),
            }
        }
    };
}
pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_the_baseline_is_always_there() {
        for u in VectorUnit::ALL {
            assert_eq!(u.name().parse::<VectorUnit>(), Ok(u));
        }
        assert_eq!(VectorUnit::parse_choice("auto"), Ok(None));
        assert!(matches!(VectorUnit::parse_choice("sse9"), Err(VectorUnitError::Unknown(_))));
        assert!(VectorUnit::Baseline.is_available());
        assert!(VectorUnit::best().is_available());
    }
}
