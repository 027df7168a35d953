//! Deterministic data parallelism over fixed chunks of agents.
//!
//! Agents are split into chunks of a size that depends on the model only (never on the number
//! of threads) and processed in index order. Per-agent work is independent; every
//! floating-point reduction is computed per chunk and the chunk partials are combined in chunk
//! order, so a run gives the same bits on 1 thread or on many. With one chunk the sums are the
//! plain sequential ones.

use std::ops::Range;

/// Agents per chunk for O(N) work per step (the mean field, the state hash): large enough that
/// a chunk's work dwarfs the cost of handing it to a thread.
pub const CHUNK: usize = 1024;

/// Agents per chunk for O(N²) work (pairwise kernels, flocking): each agent sums over all the
/// others, so small chunks already carry enough work and spread well over the threads.
pub const PAIRWISE_CHUNK: usize = 32;

/// The number of chunks of `n` agents.
pub fn n_chunks(n: usize, chunk: usize) -> usize {
    n.div_ceil(chunk).max(1)
}

/// The agent range of chunk `c`.
pub fn chunk_range(c: usize, n: usize, chunk: usize) -> Range<usize> {
    let start = c * chunk;
    start.min(n)..(start + chunk).min(n)
}

/// Runs chunk work serially or on a private thread pool.
#[derive(Debug)]
pub struct Exec {
    pool: Option<rayon::ThreadPool>,
    threads: usize,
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
    pub fn serial() -> Self {
        Exec { pool: None, threads: 1 }
    }

    /// `threads` workers (1 means serial).
    pub fn with_threads(threads: usize) -> Result<Self, ExecError> {
        if threads <= 1 {
            return Ok(Self::serial());
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("sim-core-{i}"))
            .build()
            .map_err(|e| ExecError { threads, reason: e.to_string() })?;
        Ok(Exec { pool: Some(pool), threads })
    }

    /// The number of worker threads.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `f` on the pool (when there is one and `n` spans several chunks), so that the chunk
    /// loops inside it start on a worker: entering the pool from outside queues a job (rayon's
    /// injector allocates a block every 63 entries), entering from inside does not.
    pub fn install<R: Send>(&self, n: usize, chunk: usize, f: impl FnOnce() -> R + Send) -> R {
        match self.pool_for(n, chunk) {
            Some(pool) => pool.install(f),
            None => f(),
        }
    }

    fn pool_for(&self, n: usize, chunk: usize) -> Option<&rayon::ThreadPool> {
        self.pool.as_ref().filter(|_| n > chunk)
    }

    /// Calls `f(c, &mut a[chunk c], &mut b[chunk c])` for every chunk of `chunk` elements and
    /// stores its result in `out[c]` (`out.len()` = [`n_chunks`]`(a.len(), chunk)`).
    pub fn zip_chunks<A, B, T, F>(&self, chunk: usize, a: &mut [A], b: &mut [B], out: &mut [T], f: F)
    where
        A: Send,
        B: Send,
        T: Send,
        F: Fn(usize, &mut [A], &mut [B]) -> T + Sync + Send,
    {
        debug_assert_eq!(a.len(), b.len());
        debug_assert_eq!(out.len(), n_chunks(a.len(), chunk));
        match self.pool_for(a.len(), chunk) {
            None => {
                for (c, ((a, b), o)) in a.chunks_mut(chunk).zip(b.chunks_mut(chunk)).zip(out.iter_mut()).enumerate() {
                    *o = f(c, a, b);
                }
            }
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                a.par_chunks_mut(chunk)
                    .zip(b.par_chunks_mut(chunk))
                    .zip(out.par_iter_mut())
                    .enumerate()
                    .for_each(|(c, ((a, b), o))| *o = f(c, a, b));
            }),
        }
    }

    /// Calls `f(c, &mut a[chunk c])` for every chunk of `chunk` elements.
    pub fn chunks_mut<A, F>(&self, chunk: usize, a: &mut [A], f: F)
    where
        A: Send,
        F: Fn(usize, &mut [A]) + Sync + Send,
    {
        match self.pool_for(a.len(), chunk) {
            None => a.chunks_mut(chunk).enumerate().for_each(|(c, a)| f(c, a)),
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                a.par_chunks_mut(chunk).enumerate().for_each(|(c, a)| f(c, a));
            }),
        }
    }

    /// Like [`Exec::zip_chunks`] over four slices of one length.
    #[allow(clippy::too_many_arguments)]
    pub fn zip4_chunks<A, B, C, D, T, F>(
        &self,
        chunk: usize,
        a: &mut [A],
        b: &mut [B],
        c: &mut [C],
        d: &mut [D],
        out: &mut [T],
        f: F,
    ) where
        A: Send,
        B: Send,
        C: Send,
        D: Send,
        T: Send,
        F: Fn(usize, &mut [A], &mut [B], &mut [C], &mut [D]) -> T + Sync + Send,
    {
        debug_assert!(a.len() == b.len() && b.len() == c.len() && c.len() == d.len());
        debug_assert_eq!(out.len(), n_chunks(a.len(), chunk));
        match self.pool_for(a.len(), chunk) {
            None => {
                let chunks =
                    a.chunks_mut(chunk).zip(b.chunks_mut(chunk)).zip(c.chunks_mut(chunk)).zip(d.chunks_mut(chunk));
                for (k, ((((a, b), c), d), o)) in chunks.zip(out.iter_mut()).enumerate() {
                    *o = f(k, a, b, c, d);
                }
            }
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                a.par_chunks_mut(chunk)
                    .zip(b.par_chunks_mut(chunk))
                    .zip(c.par_chunks_mut(chunk))
                    .zip(d.par_chunks_mut(chunk))
                    .zip(out.par_iter_mut())
                    .enumerate()
                    .for_each(|(k, ((((a, b), c), d), o))| *o = f(k, a, b, c, d));
            }),
        }
    }

    /// Stores `f(chunk range c)` in `out[c]` for every chunk of `n` agents.
    pub fn map_chunks<T, F>(&self, chunk: usize, n: usize, out: &mut [T], f: F)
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
    pub fn reduce_chunks<T, F, C>(&self, chunk: usize, n: usize, identity: T, f: F, combine: C) -> T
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
