//! N vectors of R³ stored by component: one array of x, one of y, one of z.
//!
//! This is the agents' layout in [`crate::State`] and in the integrator's buffers. With the
//! components apart, the loop over agents runs the same arithmetic on consecutive elements of
//! each array, which the compiler turns into vector instructions (4 or 8 agents at a time, see
//! [`crate::VectorUnit`]); with `[x, y, z]` records it cannot.

use crate::geometry::Vec3;

/// N vectors of R³, by component. The three arrays always have the same length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Vectors {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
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
        Vectors { x: vec![0.0; n], y: vec![0.0; n], z: vec![0.0; n] }
    }

    /// The number of vectors.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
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
        self.x.swap(i, j);
        self.y.swap(i, j);
        self.z.swap(i, j);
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
        Slices { x: &self.x, y: &self.y, z: &self.z }
    }

    /// All the component arrays, mutable (their length cannot change).
    pub(crate) fn slices_mut(&mut self) -> SlicesMut<'_> {
        SlicesMut { x: &mut self.x, y: &mut self.y, z: &mut self.z }
    }
}

impl FromIterator<Vec3> for Vectors {
    fn from_iter<I: IntoIterator<Item = Vec3>>(iter: I) -> Self {
        let mut v = Vectors::default();
        for a in iter {
            v.x.push(a.x);
            v.y.push(a.y);
            v.z.push(a.z);
        }
        v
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
        v.iter().copied().collect()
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
    }
}
