//! Deterministic data parallelism over fixed chunks of agents.
//!
//! Agents are split into chunks of a size that depends on the model only (never on the number
//! of threads) and processed in index order. Per-agent work is independent; every
//! floating-point reduction is computed per chunk and the chunk partials are combined in a fixed
//! order (`integration::blocks` owns it), so a run gives the same bits on 1 thread or on many.

mod team;

use crate::simd::{CheckedUnit, VectorUnit, VectorUnitError};
use crate::split::{Splitting, Words};
use crate::vectors::{SlicesMut, Vectors};
use std::marker::PhantomData;
use std::ops::Add;
use std::ops::Range;
use team::Team;

/// Agents per chunk for O(N) work per step (the mean field, the state hash): large enough that
/// a chunk's work dwarfs the cost of handing it to a thread.
pub(crate) const CHUNK: usize = 1024;

/// Agents per chunk for O(N²) work (pairwise kernels, flocking): each agent sums over all the
/// others, so small chunks already carry enough work and spread well over the threads (at most
/// this many; fewer agents get smaller chunks, see [`crate::Model::chunk`]).
pub(crate) const PAIRWISE_CHUNK: usize = 32;

/// The number of chunks of `n` agents.
pub(crate) fn n_chunks(n: usize, chunk: usize) -> usize {
    n.div_ceil(chunk).max(1)
}

/// The agent range of chunk `c`.
pub(crate) fn chunk_range(c: usize, n: usize, chunk: usize) -> Range<usize> {
    let start = c * chunk;
    start.min(n)..(start + chunk).min(n)
}

/// Runs chunk work serially or on a persistent team of threads ([`team`]), on one [`VectorUnit`].
#[derive(Debug)]
pub(crate) struct Exec {
    team: Option<Team>,
    unit: CheckedUnit,
    /// The other parts of a run split across processes ([`crate::split`]), if it is.
    split: Option<Splitting>,
}

/// A team of threads that cannot be started.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot start {threads} worker threads: {reason}")]
pub struct ExecError {
    /// The requested number of threads.
    pub threads: usize,
    /// The operating system's reason.
    pub reason: String,
}

/// The most groups [`Exec::reduce_chunks`] splits its chunks into (its partials live on the
/// stack).
const REDUCE_GROUPS: usize = 64;

impl Exec {
    /// Everything on the calling thread.
    pub(crate) fn serial() -> Self {
        Exec { team: None, unit: CheckedUnit::best(), split: None }
    }

    /// `threads` threads, the caller one of them (1 means serial).
    pub(crate) fn with_threads(threads: usize) -> Result<Self, ExecError> {
        if threads <= 1 {
            return Ok(Self::serial());
        }
        let team = Team::new(threads)?;
        Ok(Exec { team: Some(team), unit: CheckedUnit::best(), split: None })
    }

    /// The same workers for one part of a split run: its sums combine with the other parts'.
    pub(crate) fn with_split(self, split: Splitting) -> Self {
        Exec { split: Some(split), ..self }
    }

    /// The split this part belongs to, if the run is split.
    pub(crate) fn split(&self) -> Option<&Splitting> {
        self.split.as_ref()
    }

    /// The run's sum of the partials of its chunks (`parts`, one per chunk held, in order) by the
    /// fixed tree of [`crate::integration::blocks::tree_sum`]; on a split run, every part's.
    pub(crate) fn tree_sum<P, T>(&self, parts: &[P], get: impl Fn(&P) -> T + Copy) -> T
    where
        T: Words + Add<Output = T>,
    {
        match &self.split {
            Some(split) => split.tree_over(|c| get(&parts[c])),
            None => crate::integration::blocks::tree_sum(parts, get),
        }
    }

    /// The same of `leaf(c)` for the `held` chunks held, each computed when the tree reaches it.
    pub(crate) fn tree_over<T>(&self, held: usize, leaf: impl Fn(usize) -> T + Copy) -> T
    where
        T: Words + Add<Output = T>,
    {
        match &self.split {
            Some(split) => split.tree_over(leaf),
            None => crate::integration::blocks::tree_over(0..held, leaf),
        }
    }

    /// The same workers on `unit` instead of the best unit of the CPU (which is the default).
    pub(crate) fn with_unit(self, unit: VectorUnit) -> Result<Self, VectorUnitError> {
        Ok(Exec { unit: CheckedUnit::new(unit)?, ..self })
    }

    /// The vector unit the agent loops run on (available on this CPU: [`Exec::with_unit`]
    /// checked it).
    pub(crate) fn unit(&self) -> VectorUnit {
        self.unit.unit()
    }

    /// The same, as the token the multiversioned loops take.
    pub(crate) fn checked_unit(&self) -> CheckedUnit {
        self.unit
    }

    /// `task(i)` for every `i < tasks`: on the team when there is one and more than one task.
    fn run(&self, tasks: usize, task: impl Fn(usize) + Sync) {
        match &self.team {
            Some(team) if tasks > 1 => team.run(tasks, &task),
            _ => (0..tasks).for_each(task),
        }
    }

    /// `task(i)` for every `i < tasks`, on the team when there is one and more than one task
    /// (tasks that share data must keep to their own parts of it: the caller's proof).
    pub(crate) fn run_tasks(&self, tasks: usize, task: impl Fn(usize) + Sync) {
        self.run(tasks, task);
    }

    /// Calls `f(c, chunk c of parts)` for every chunk of `size` agents and stores its result in
    /// `out[c]` (`out.len()` = [`n_chunks`]`(parts.len(), size)`).
    pub(crate) fn map_chunks<P, T, F>(&self, size: usize, parts: P, out: &mut [T], f: F)
    where
        P: Split,
        T: Send,
        F: Fn(usize, P::Chunk) -> T + Sync,
    {
        let k = n_chunks(parts.len(), size);
        assert_eq!(out.len(), k, "one output slot per chunk");
        let (parts, out) = (parts.share(), out.share());
        self.run(k, |c| {
            // SAFETY: each task index c < k is run exactly once, so every chunk is cut once.
            let (part, slot) = unsafe { (P::chunk(&parts, c, size), out.chunk(c, 1)) };
            slot[0] = f(c, part);
        });
    }

    /// Calls `f(c, chunk c of parts)` for every chunk of `size` agents.
    pub(crate) fn for_chunks<P, F>(&self, size: usize, parts: P, f: F)
    where
        P: Split,
        F: Fn(usize, P::Chunk) + Sync,
    {
        let k = n_chunks(parts.len(), size);
        let parts = parts.share();
        // SAFETY: each task index c < k is run exactly once.
        self.run(k, |c| f(c, unsafe { P::chunk(&parts, c, size) }));
    }

    /// Stores `f(chunk range c)` in `out[c]` for every chunk of `n` agents.
    pub(crate) fn map_ranges<T, F>(&self, chunk: usize, n: usize, out: &mut [T], f: F)
    where
        T: Send,
        F: Fn(Range<usize>) -> T + Sync,
    {
        assert_eq!(out.len(), n_chunks(n, chunk), "one output slot per chunk");
        self.for_chunks(1, out, |c, o| o[0] = f(chunk_range(c, n, chunk)));
    }

    /// Folds `f(chunk range)` over the chunks of `n` agents with `combine`, which must be exactly
    /// associative (integer arithmetic, not floating point): then the result does not depend on
    /// how the chunks were grouped between threads.
    pub(crate) fn reduce_chunks<T, F, C>(&self, chunk: usize, n: usize, identity: T, f: F, combine: C) -> T
    where
        T: Send + Sync + Copy,
        F: Fn(Range<usize>) -> T + Sync,
        C: Fn(T, T) -> T + Sync,
    {
        let k = n_chunks(n, chunk);
        let groups = k.min(REDUCE_GROUPS);
        let mut partials = [identity; REDUCE_GROUPS];
        self.for_chunks(1, &mut partials[..groups], |g, partial| {
            let fold = |acc, c| combine(acc, f(chunk_range(c, n, chunk)));
            partial[0] = (g * k / groups..(g + 1) * k / groups).fold(identity, fold);
        });
        partials[..groups].iter().fold(identity, |a, b| combine(a, *b))
    }
}

/// Per-agent data that splits into consecutive chunks, each handed to one task: a mutable slice,
/// the component arrays of [`Vectors`] (cut alike), or a pair of such.
pub(crate) trait Split: Send + Sized {
    /// One chunk of it.
    type Chunk: Send;
    /// The data as pointers the team's threads can share, to cut chunks from.
    type Shared: Sync;
    /// The number of agents.
    fn len(&self) -> usize;
    /// Gives up the exclusive borrow for [`Split::chunk`].
    fn share(self) -> Self::Shared;
    /// Chunk `c` of `size` agents.
    ///
    /// # Safety
    ///
    /// `c` < [`n_chunks`]`(len, size)`, and no chunk is cut twice from one `shared` (so the
    /// mutable chunks never overlap).
    unsafe fn chunk(shared: &Self::Shared, c: usize, size: usize) -> Self::Chunk;
}

/// A mutable slice as a pointer and a length, shareable between threads (see [`Split`]).
pub(crate) struct RawSlice<'a, T> {
    ptr: *mut T,
    len: usize,
    borrow: PhantomData<&'a mut [T]>,
}

// SAFETY: it stands for a `&'a mut [T]` whose disjoint chunks go to different threads.
unsafe impl<T: Send> Sync for RawSlice<'_, T> {}
// SAFETY: as above.
unsafe impl<T: Send> Send for RawSlice<'_, T> {}

impl<'a, T> RawSlice<'a, T> {
    fn new(s: &'a mut [T]) -> Self {
        RawSlice { ptr: s.as_mut_ptr(), len: s.len(), borrow: PhantomData }
    }

    /// # Safety
    ///
    /// As [`Split::chunk`].
    unsafe fn chunk(&self, c: usize, size: usize) -> &'a mut [T] {
        let start = (c * size).min(self.len);
        debug_assert!(c == 0 || start < self.len, "chunk {c} of {size} beyond {}", self.len);
        // SAFETY: start + len ≤ self.len, and the caller cuts each chunk once.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), size.min(self.len - start)) }
    }
}

impl<'a, T: Send> Split for &'a mut [T] {
    type Chunk = &'a mut [T];
    type Shared = RawSlice<'a, T>;
    fn len(&self) -> usize {
        <[T]>::len(self)
    }
    fn share(self) -> Self::Shared {
        RawSlice::new(self)
    }
    unsafe fn chunk(shared: &Self::Shared, c: usize, size: usize) -> Self::Chunk {
        // SAFETY: the caller's contract.
        unsafe { shared.chunk(c, size) }
    }
}

impl<'a> Split for &'a mut Vectors {
    type Chunk = SlicesMut<'a>;
    type Shared = [RawSlice<'a, f64>; 3];
    fn len(&self) -> usize {
        Vectors::len(self)
    }
    fn share(self) -> Self::Shared {
        self.slices_mut().share()
    }
    unsafe fn chunk(shared: &Self::Shared, c: usize, size: usize) -> Self::Chunk {
        // SAFETY: the caller's contract.
        unsafe { SlicesMut::chunk(shared, c, size) }
    }
}

impl<'a> Split for SlicesMut<'a> {
    type Chunk = SlicesMut<'a>;
    type Shared = [RawSlice<'a, f64>; 3];
    fn len(&self) -> usize {
        SlicesMut::len(self)
    }
    fn share(self) -> Self::Shared {
        let SlicesMut { x, y, z } = self;
        [RawSlice::new(x), RawSlice::new(y), RawSlice::new(z)]
    }
    unsafe fn chunk([x, y, z]: &Self::Shared, c: usize, size: usize) -> Self::Chunk {
        // SAFETY: the caller's contract, for each component.
        unsafe { SlicesMut { x: x.chunk(c, size), y: y.chunk(c, size), z: z.chunk(c, size) } }
    }
}

impl<A: Split, B: Split> Split for (A, B) {
    type Chunk = (A::Chunk, B::Chunk);
    type Shared = (A::Shared, B::Shared);
    fn len(&self) -> usize {
        debug_assert_eq!(self.0.len(), self.1.len());
        self.0.len()
    }
    fn share(self) -> Self::Shared {
        (self.0.share(), self.1.share())
    }
    unsafe fn chunk((a, b): &Self::Shared, c: usize, size: usize) -> Self::Chunk {
        // SAFETY: the caller's contract, for each part.
        unsafe { (A::chunk(a, c, size), B::chunk(b, c, size)) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exactly associative, non-commutative combination (as the state hash's): `(a, p)·(b, q)
    /// = (a·q + b, p·q)` mod 2⁶⁴. Any regrouping gives the same value; any reordering would not.
    fn poly((a, pa): (u64, u64), (b, pb): (u64, u64)) -> (u64, u64) {
        (a.wrapping_mul(pb).wrapping_add(b), pa.wrapping_mul(pb))
    }

    #[test]
    fn reductions_over_more_chunks_than_groups_equal_the_serial_fold() {
        let leaf = |r: Range<usize>| (r.start as u64 * 0x9e37_79b9 + r.len() as u64, 1_000_003u64);
        for n in [1, 7, 64, 65, 1000, 4099] {
            let serial = Exec::serial().reduce_chunks(3, n, (0, 1), leaf, poly);
            let by_hand = (0..n_chunks(n, 3)).map(|c| leaf(chunk_range(c, n, 3))).fold((0, 1), poly);
            assert_eq!(serial, by_hand, "n = {n}");
            for threads in [2, 3] {
                let team = Exec::with_threads(threads).unwrap().reduce_chunks(3, n, (0, 1), leaf, poly);
                assert_eq!(team, serial, "n = {n}, {threads} threads");
            }
        }
    }

    #[test]
    fn chunks_cut_alike_on_any_thread_count_including_a_short_last_one() {
        for threads in [1, 2, 3] {
            let exec = Exec::with_threads(threads).unwrap();
            let mut v = Vectors::zeros(10);
            let mut w = vec![0usize; 10];
            let mut out = vec![(0, 0); n_chunks(10, 4)];
            exec.map_chunks(4, (&mut v, &mut w[..]), &mut out, |c, (mut v, w)| {
                for (j, x) in w.iter_mut().enumerate() {
                    *x = c * 4 + j;
                    v.set(j, crate::Vec3::repeat(*x as f64));
                }
                (c, w.len())
            });
            assert_eq!(out, [(0, 4), (1, 4), (2, 2)], "{threads} threads");
            assert_eq!(w, (0..10).collect::<Vec<_>>());
            assert!(v.iter().enumerate().all(|(i, x)| x == crate::Vec3::repeat(i as f64)));
            let mut ranges = vec![0..0; 3];
            exec.map_ranges(4, 10, &mut ranges, |r| r);
            assert_eq!(ranges, [0..4, 4..8, 8..10]);
        }
    }
}
