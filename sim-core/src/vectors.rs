//! N vectors of R³ stored by component: one array of x, one of y, one of z.
//!
//! This is the agents' layout in [`crate::State`] and in the integrator's buffers. With the
//! components apart, the loop over agents runs the same arithmetic on consecutive elements of
//! each array, which the compiler turns into vector instructions (4 or 8 agents at a time, see
//! [`crate::VectorUnit`]); with `[x, y, z]` records it cannot.

use crate::Vec3;
use std::sync::atomic::{AtomicUsize, Ordering};

/// N vectors of R³, by component. The three arrays always have the same length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Vectors {
    x: Component,
    y: Component,
    z: Component,
}

/// The placements [`Component`] staggers its arrays over, [`PLACEMENT_STEP`] bytes apart.
const PLACEMENTS: usize = 32;
/// Bytes between two placements: 32 of them span the 4 KiB that 4K aliasing compares.
const PLACEMENT_STEP: usize = 4096 / PLACEMENTS;
/// The next placement: a counter of arrays made, for their addresses only (no value depends on
/// it, so the bits of a run do not).
static NEXT_PLACEMENT: AtomicUsize = AtomicUsize::new(0);

/// One component of N vectors, placed in its allocation so that the arrays one loop streams
/// through start at different addresses modulo 4 KiB. Where two of them share that offset, an
/// x86 core takes a load from one for a load of the store just made to the other (4K aliasing)
/// and waits: a part of a split run, always whole chunks of 8 KiB arrays, and any N that is a
/// multiple of 512, ran 25 % slower for it (BENCHMARKS.md). Each array starts at the next of 32
/// placements 128 bytes apart (aligned for 512-bit loads), a few KiB of padding per array.
#[derive(Default)]
struct Component {
    buf: Vec<f64>,
    start: usize,
    len: usize,
}

impl Component {
    /// An array of `values`, at the next placement.
    fn from_iter(len: usize, values: impl Iterator<Item = f64>) -> Self {
        if len == 0 {
            return Component::default();
        }
        let pad = 4096 / std::mem::size_of::<f64>();
        let mut buf: Vec<f64> = Vec::with_capacity(len + pad);
        let placement = NEXT_PLACEMENT.fetch_add(1, Ordering::Relaxed) % PLACEMENTS * PLACEMENT_STEP;
        let at = buf.as_ptr() as usize % 4096;
        // f64 allocations are 8-byte aligned, so the distance is a whole number of elements.
        let start = (placement + 4096 - at) % 4096 / std::mem::size_of::<f64>();
        buf.resize(start, 0.0);
        buf.extend(values.take(len));
        assert_eq!(buf.len(), start + len, "the values fill the array");
        Component { buf, start, len }
    }

    fn as_slice(&self) -> &[f64] {
        &self.buf[self.start..self.start + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl Clone for Component {
    /// A copy at a placement of its own.
    fn clone(&self) -> Self {
        Component::from_iter(self.len, self.as_slice().iter().copied())
    }
}

impl PartialEq for Component {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl std::fmt::Debug for Component {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.as_slice().fmt(f)
    }
}

/// Read-only component slices of consecutive vectors (a chunk of agents).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slices<'a> {
    /// x components.
    pub(crate) x: &'a [f64],
    /// y components.
    pub(crate) y: &'a [f64],
    /// z components.
    pub(crate) z: &'a [f64],
}

/// Mutable component slices of consecutive vectors (a chunk of agents).
#[derive(Debug)]
pub(crate) struct SlicesMut<'a> {
    /// x components.
    pub(crate) x: &'a mut [f64],
    /// y components.
    pub(crate) y: &'a mut [f64],
    /// z components.
    pub(crate) z: &'a mut [f64],
}

impl Vectors {
    /// `n` zero vectors.
    pub fn zeros(n: usize) -> Self {
        let zeros = || Component::from_iter(n, std::iter::repeat(0.0));
        Vectors { x: zeros(), y: zeros(), z: zeros() }
    }

    /// The number of vectors.
    pub fn len(&self) -> usize {
        self.x.len
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.x.len == 0
    }

    /// Vector `i`.
    #[inline(always)]
    pub fn get(&self, i: usize) -> Vec3 {
        self.slices().get(i)
    }

    /// Sets vector `i`.
    #[inline(always)]
    pub fn set(&mut self, i: usize, v: Vec3) {
        self.slices_mut().set(i, v);
    }

    /// Swaps vectors `i` and `j`.
    pub fn swap(&mut self, i: usize, j: usize) {
        for c in [&mut self.x, &mut self.y, &mut self.z] {
            c.as_mut_slice().swap(i, j);
        }
    }

    /// The vectors in index order.
    pub fn iter(&self) -> Iter<'_> {
        Iter { v: self, range: 0..self.len() }
    }

    /// The vectors as `Vec3`s.
    pub fn to_vec(&self) -> Vec<Vec3> {
        self.iter().collect()
    }

    /// All the component arrays.
    pub(crate) fn slices(&self) -> Slices<'_> {
        Slices { x: self.x.as_slice(), y: self.y.as_slice(), z: self.z.as_slice() }
    }

    /// All the component arrays, mutable (their length cannot change).
    pub(crate) fn slices_mut(&mut self) -> SlicesMut<'_> {
        SlicesMut { x: self.x.as_mut_slice(), y: self.y.as_mut_slice(), z: self.z.as_mut_slice() }
    }
}

impl FromIterator<Vec3> for Vectors {
    fn from_iter<I: IntoIterator<Item = Vec3>>(iter: I) -> Self {
        let all: Vec<Vec3> = iter.into_iter().collect();
        Vectors::from(&all[..])
    }
}

/// The vectors of a [`Vectors`] in index order.
#[derive(Debug, Clone)]
pub struct Iter<'a> {
    v: &'a Vectors,
    range: std::ops::Range<usize>,
}

impl Iterator for Iter<'_> {
    type Item = Vec3;
    #[inline]
    fn next(&mut self) -> Option<Vec3> {
        self.range.next().map(|i| self.v.get(i))
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        self.range.size_hint()
    }
}

impl ExactSizeIterator for Iter<'_> {}

impl<'a> IntoIterator for &'a Vectors {
    type Item = Vec3;
    type IntoIter = Iter<'a>;
    fn into_iter(self) -> Iter<'a> {
        self.iter()
    }
}

impl From<&[Vec3]> for Vectors {
    fn from(v: &[Vec3]) -> Self {
        let n = v.len();
        Vectors {
            x: Component::from_iter(n, v.iter().map(|a| a.x)),
            y: Component::from_iter(n, v.iter().map(|a| a.y)),
            z: Component::from_iter(n, v.iter().map(|a| a.z)),
        }
    }
}

impl<'a> Slices<'a> {
    /// The vectors of `range`, with all three slices of the same length (so that indexing below
    /// that length needs no bounds check).
    #[inline(always)]
    pub fn range(&self, range: std::ops::Range<usize>) -> Slices<'a> {
        let (x, y, z) = (&self.x[range.clone()], &self.y[range.clone()], &self.z[range]);
        let n = x.len();
        Slices { x, y: &y[..n], z: &z[..n] }
    }

    /// The number of vectors.
    #[inline(always)]
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Vector `i`.
    #[inline(always)]
    pub fn get(&self, i: usize) -> Vec3 {
        Vec3::new(self.x[i], self.y[i], self.z[i])
    }

    /// The component slices `[x, y, z]`.
    #[inline(always)]
    pub fn components(&self) -> [&'a [f64]; 3] {
        [self.x, self.y, self.z]
    }
}

impl<'a> SlicesMut<'a> {
    /// The component slices `[x, y, z]`.
    #[inline(always)]
    pub fn into_components(self) -> [&'a mut [f64]; 3] {
        [self.x, self.y, self.z]
    }

    /// The vectors of `range`, mutable for as long as these.
    #[inline(always)]
    pub fn into_range(self, range: std::ops::Range<usize>) -> SlicesMut<'a> {
        SlicesMut { x: &mut self.x[range.clone()], y: &mut self.y[range.clone()], z: &mut self.z[range] }
    }
}

impl SlicesMut<'_> {
    /// The vectors of `range`, read-only.
    #[inline(always)]
    pub fn range(&self, range: std::ops::Range<usize>) -> Slices<'_> {
        Slices { x: &self.x[range.clone()], y: &self.y[range.clone()], z: &self.z[range] }
    }

    /// The component slices `[x, y, z]` of the vectors of `range`, mutable.
    #[inline(always)]
    pub fn range_mut(&mut self, range: std::ops::Range<usize>) -> [&mut [f64]; 3] {
        [&mut self.x[range.clone()], &mut self.y[range.clone()], &mut self.z[range]]
    }

    /// The number of vectors.
    #[inline(always)]
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Sets vector `i`.
    #[inline(always)]
    pub fn set(&mut self, i: usize, v: Vec3) {
        self.x[i] = v.x;
        self.y[i] = v.y;
        self.z[i] = v.z;
    }

    /// The same slices, reborrowed.
    #[inline(always)]
    pub fn reborrow(&mut self) -> SlicesMut<'_> {
        SlicesMut { x: self.x, y: self.y, z: self.z }
    }

    /// The same slices, read-only.
    #[inline(always)]
    pub fn as_slices(&self) -> Slices<'_> {
        Slices { x: self.x, y: self.y, z: self.z }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_vec3s_and_keeps_the_components_apart() {
        let v = [Vec3::new(1.0, 2.0, 3.0), Vec3::new(-4.0, 5.5, 6.0)];
        let mut s = Vectors::from(&v[..]);
        assert_eq!(s.len(), 2);
        assert_eq!(s.to_vec(), v);
        assert_eq!(s.slices().y, &[2.0, 5.5]);
        s.swap(0, 1);
        assert_eq!(s.get(0), v[1]);
        s.set(1, Vec3::zeros());
        assert_eq!(s.slices().range(1..2).get(0), Vec3::zeros());
        assert_eq!(s.clone(), s);
        assert_eq!(Vectors::zeros(0), Vectors::default());
    }

    /// Arrays made one after another start at different offsets modulo 4 KiB, 128 B apart
    /// and aligned to 64 B, whatever their length (a multiple of 4 KiB included); copies too.
    #[test]
    fn arrays_made_in_a_row_start_apart_modulo_4_kib() {
        for n in [1, 512, 1024, 5000, 499_712] {
            let v: Vec<Vectors> = (0..6).map(|_| Vectors::zeros(n)).collect();
            let copies: Vec<Vectors> = v.iter().map(Vectors::clone).collect();
            let offsets: Vec<usize> = v
                .iter()
                .chain(&copies)
                .flat_map(|v| v.slices().components().map(|c| c.as_ptr() as usize % 4096))
                .collect();
            assert!(offsets.iter().all(|o| o % 64 == 0), "{offsets:?}");
            // Other tests may make arrays meanwhile, so consecutive ones can skip placements, but
            // 36 arrays in a row reuse at most a few of the 32.
            let mut distinct = offsets.clone();
            distinct.sort();
            distinct.dedup();
            assert!(distinct.len() >= 16, "n {n}: {offsets:?}");
        }
    }
}
