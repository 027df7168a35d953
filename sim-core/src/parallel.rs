//! Deterministic data parallelism over fixed chunks of agents.
//!
//! Agents are split into chunks of a size that depends on the model only (never on the number
//! of threads) and processed in index order. Per-agent work is independent; every
//! floating-point reduction is computed per chunk and the chunk partials are combined in chunk
//! order, so a run gives the same bits on 1 thread or on many. With one chunk the sums are the
//! plain sequential ones.

use crate::simd::{CheckedUnit, VectorUnit, VectorUnitError};
use crate::vectors::{SlicesMut, Vectors};
use rayon::iter::IndexedParallelIterator;
use std::ops::Range;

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

/// Runs chunk work serially or on a private thread pool, on one [`VectorUnit`].
#[derive(Debug)]
pub(crate) struct Exec {
    pool: Option<rayon::ThreadPool>,
    unit: CheckedUnit,
}

/// A thread pool that cannot be created.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot start {threads} worker threads: {reason}")]
pub struct ExecError {
    /// The requested number of threads.
    pub threads: usize,
    /// The operating system's reason.
    pub reason: String,
}

impl Exec {
    /// Everything on the calling thread.
    pub(crate) fn serial() -> Self {
        Exec { pool: None, unit: CheckedUnit::best() }
    }

    /// `threads` workers (1 means serial).
    pub(crate) fn with_threads(threads: usize) -> Result<Self, ExecError> {
        if threads <= 1 {
            return Ok(Self::serial());
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("sim-core-{i}"))
            .build()
            .map_err(|e| ExecError { threads, reason: e.to_string() })?;
        Ok(Exec { pool: Some(pool), unit: CheckedUnit::best() })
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

    /// Runs `f` on the pool (when there is one and `n` spans several chunks), so that the chunk
    /// loops inside it start on a worker: entering the pool from outside queues a job (rayon's
    /// injector allocates a block every 63 entries), entering from inside does not.
    pub(crate) fn install<R: Send>(&self, n: usize, chunk: usize, f: impl FnOnce() -> R + Send) -> R {
        match self.pool_for(n, chunk) {
            Some(pool) => pool.install(f),
            None => f(),
        }
    }

    fn pool_for(&self, n: usize, chunk: usize) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref().filter(|_| n > chunk)
    }

    /// Calls `f(c, chunk c of parts)` for every chunk of `size` agents and stores its result in
    /// `out[c]` (`out.len()` = [`n_chunks`]`(parts.len(), size)`).
    pub(crate) fn map_chunks<P, T, F>(&self, size: usize, parts: P, out: &mut [T], f: F)
    where
        P: Split,
        T: Send,
        F: Fn(usize, P::Chunk) -> T + Sync + Send,
    {
        debug_assert_eq!(out.len(), n_chunks(parts.len(), size));
        match self.pool_for(parts.len(), size) {
            None => {
                for (c, (part, o)) in parts.chunks(size).zip(out.iter_mut()).enumerate() {
                    *o = f(c, part);
                }
            }
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                parts.par_chunks(size).zip(out.par_iter_mut()).enumerate().for_each(|(c, (part, o))| *o = f(c, part));
            }),
        }
    }

    /// Calls `f(c, chunk c of parts)` for every chunk of `size` agents.
    pub(crate) fn for_chunks<P, F>(&self, size: usize, parts: P, f: F)
    where
        P: Split,
        F: Fn(usize, P::Chunk) + Sync + Send,
    {
        match self.pool_for(parts.len(), size) {
            None => parts.chunks(size).enumerate().for_each(|(c, part)| f(c, part)),
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                parts.par_chunks(size).enumerate().for_each(|(c, part)| f(c, part));
            }),
        }
    }

    /// Stores `f(chunk range c)` in `out[c]` for every chunk of `n` agents.
    pub(crate) fn map_ranges<T, F>(&self, chunk: usize, n: usize, out: &mut [T], f: F)
    where
        T: Send,
        F: Fn(Range<usize>) -> T + Sync + Send,
    {
        debug_assert_eq!(out.len(), n_chunks(n, chunk));
        match self.pool_for(n, chunk) {
            None => {
                for (c, o) in out.iter_mut().enumerate() {
                    *o = f(chunk_range(c, n, chunk));
                }
            }
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                out.par_iter_mut().enumerate().for_each(|(c, o)| *o = f(chunk_range(c, n, chunk)));
            }),
        }
    }

    /// Folds `f(chunk range)` over the chunks of `n` agents with `combine`, which must be exactly
    /// associative (integer arithmetic, not floating point): then the result does not depend on
    /// how the chunks were split between threads.
    pub(crate) fn reduce_chunks<T, F, C>(&self, chunk: usize, n: usize, identity: T, f: F, combine: C) -> T
    where
        T: Send + Sync + Copy,
        F: Fn(Range<usize>) -> T + Sync + Send,
        C: Fn(T, T) -> T + Sync + Send,
    {
        match self.pool_for(n, chunk) {
            None => (0..n_chunks(n, chunk)).map(|c| f(chunk_range(c, n, chunk))).fold(identity, &combine),
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                (0..n_chunks(n, chunk))
                    .into_par_iter()
                    .map(|c| f(chunk_range(c, n, chunk)))
                    .reduce(|| identity, &combine)
            }),
        }
    }
}

/// Per-agent data that splits into the same consecutive chunks serially and on the pool: a
/// mutable slice, the component arrays of [`Vectors`] (cut alike), or a pair of such.
pub(crate) trait Split: Send + Sized {
    /// One chunk of it.
    type Chunk: Send;
    /// The number of agents.
    fn len(&self) -> usize;
    /// The chunks of `size` agents, in order.
    fn chunks(self, size: usize) -> impl Iterator<Item = Self::Chunk>;
    /// The same chunks for the pool.
    fn par_chunks(self, size: usize) -> impl IndexedParallelIterator<Item = Self::Chunk>;
}

impl<'a, T: Send> Split for &'a mut [T] {
    type Chunk = &'a mut [T];
    fn len(&self) -> usize {
        <[T]>::len(self)
    }
    fn chunks(self, size: usize) -> impl Iterator<Item = Self::Chunk> {
        self.chunks_mut(size)
    }
    fn par_chunks(self, size: usize) -> impl IndexedParallelIterator<Item = Self::Chunk> {
        rayon::slice::ParallelSliceMut::par_chunks_mut(self, size)
    }
}

impl<'a> Split for &'a mut Vectors {
    type Chunk = SlicesMut<'a>;
    fn len(&self) -> usize {
        Vectors::len(self)
    }
    fn chunks(self, size: usize) -> impl Iterator<Item = Self::Chunk> {
        let SlicesMut { x, y, z } = self.slices_mut();
        x.chunks_mut(size).zip(y.chunks_mut(size)).zip(z.chunks_mut(size)).map(|((x, y), z)| SlicesMut { x, y, z })
    }
    fn par_chunks(self, size: usize) -> impl IndexedParallelIterator<Item = Self::Chunk> {
        use rayon::prelude::*;
        let SlicesMut { x, y, z } = self.slices_mut();
        x.par_chunks_mut(size).zip(y.par_chunks_mut(size)).zip(z.par_chunks_mut(size)).map(|((x, y), z)| SlicesMut {
            x,
            y,
            z,
        })
    }
}

impl<A: Split, B: Split> Split for (A, B) {
    type Chunk = (A::Chunk, B::Chunk);
    fn len(&self) -> usize {
        debug_assert_eq!(self.0.len(), self.1.len());
        self.0.len()
    }
    fn chunks(self, size: usize) -> impl Iterator<Item = Self::Chunk> {
        self.0.chunks(size).zip(self.1.chunks(size))
    }
    fn par_chunks(self, size: usize) -> impl IndexedParallelIterator<Item = Self::Chunk> {
        use rayon::prelude::*;
        self.0.par_chunks(size).zip(self.1.par_chunks(size))
    }
}
