//! A run split into parts, each in a process of its own (`sim-mpi` runs one per MPI rank),
//! with the same bits as the whole run on one process.
//!
//! Each part holds the agents of a contiguous range of whole chunks ([`Part::of`]). The
//! agents' motion needs only sums over all agents (the mean field's means, the kinetic sum), and
//! every such sum is a fixed pairwise tree over chunk indices (`integration::blocks`): a part
//! computes the subtrees it owns whole, every part's roots are gathered ([`Peers::all_gather`])
//! and every part finishes the same tree, so the sums, and so the states, are the whole run's
//! bit for bit, for any count of parts. The target, the moving frame and the dissipated energy
//! are integrated by every part alike. sim-core knows no transport: [`Peers`] is the caller's.
//!
//! Models whose agents each sum over all the others (a pairwise kernel, flocking) split too, with
//! every part holding the whole state ([`Part::held`]): a part integrates the agents of its
//! chunks (the model's, [`Part::of_model`]), each agent summing over all the others in the
//! single process's order, and after each stage pass every part's new agents are gathered on
//! every part ([`Replicas`]); the kinetic sum takes the same tree over the model's chunks. Such a
//! run needs the whole run's memory on every part and divides only the O(N²) work.

use crate::integration::blocks;
use crate::parallel::{n_chunks, CHUNK};
use crate::vectors::Vectors;
use crate::Vec3;
use std::ops::{Add, Range};
use std::sync::{Arc, Mutex};

/// The other parts of a split run, as the caller's transport reaches them (MPI in `sim-mpi`).
///
/// Both calls are collective: every part makes the same calls in the same order, each with its
/// own words, and a call returns once every part's words are there. The words are raw bits (f64
/// values travel as their bits), so the transport must copy them unchanged.
pub trait Peers: Send + Sync + std::fmt::Debug {
    /// This part's index, `0..parts()`.
    fn part(&self) -> usize;
    /// The number of parts.
    fn parts(&self) -> usize;
    /// Writes every part's `mine` into `all`, part after part in index order; part `r` sends
    /// `counts[r]` words, and `all.len()` is their sum.
    fn all_gather(&self, mine: &[u64], counts: &[usize], all: &mut [u64]);
    /// The same, but only part 0 receives (`all` is empty on the others).
    fn gather_to_first(&self, mine: &[u64], counts: &[usize], all: &mut [u64]);
}

/// The agents one part integrates: a contiguous range of whole chunks of the model's (1024
/// agents for the mean field, fewer where each agent sums over all the others).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    /// This part's index.
    pub index: usize,
    /// The number of parts.
    pub parts: usize,
    /// Its chunks, as indices among the run's chunks.
    pub chunks: Range<usize>,
    /// The agents it integrates, as indices among the run's agents (empty when there are more
    /// parts than chunks).
    pub agents: Range<usize>,
    /// The agents its state holds: `agents`, or, where every part holds the whole state, every
    /// agent of the run.
    pub held: Range<usize>,
    /// Every part holds the whole state (a model whose agents each sum over all the others):
    /// it integrates `agents` and receives the others' after each stage.
    pub whole_state: bool,
}

impl Part {
    /// Part `index` of `parts` of a run of `n` agents: the chunks split as evenly as whole
    /// chunks allow (part `r` gets chunks `r·k/parts .. (r+1)·k/parts` of the `k`), so parts
    /// beyond the chunk count hold none.
    ///
    /// # Panics
    ///
    /// If `index >= parts`.
    pub fn of(n: usize, parts: usize, index: usize) -> Part {
        Self::of_chunks(n, CHUNK, parts, index)
    }

    /// Part `index` of `parts` of a run of `model`: [`Part::of`] for the mean field; where each
    /// agent sums over all the others, the same split of the model's smaller chunks, with the
    /// whole state held.
    ///
    /// # Panics
    ///
    /// If `index >= parts`.
    pub fn of_model(model: &crate::Model, parts: usize, index: usize) -> Part {
        Self::in_chunks(model.n(), model.chunk(), parts, index)
    }

    /// The part of a run of `n` agents in chunks of `chunk` ([`crate::Model::chunk`]): it holds
    /// only its own agents in the mean field's chunks, every agent in the others.
    pub(crate) fn in_chunks(n: usize, chunk: usize, parts: usize, index: usize) -> Part {
        let part = Self::of_chunks(n, chunk, parts, index);
        match chunk == CHUNK {
            true => part,
            false => Part { held: 0..n, whole_state: true, ..part },
        }
    }

    fn of_chunks(n: usize, chunk: usize, parts: usize, index: usize) -> Part {
        assert!(index < parts, "part {index} of {parts}");
        let k = n_chunks(n, chunk);
        // In u128: `index · k` overflows usize for a count of agents from a file or a flag that
        // is refused as too large only after its part is known.
        let bound = |i: usize| (i as u128 * k as u128 / parts as u128) as usize;
        let chunks = bound(index)..bound(index + 1);
        let agents = chunks.start.saturating_mul(chunk).min(n)..chunks.end.saturating_mul(chunk).min(n);
        Part { index, parts, chunks, held: agents.clone(), agents, whole_state: false }
    }
}

/// A value that crosses between parts as a few words of raw bits.
pub(crate) trait Words: Copy {
    /// Its number of words.
    const W: usize;
    /// Writes its words.
    fn put(self, out: &mut Vec<u64>);
    /// Reads it back from `W` words.
    fn take(words: &[u64]) -> Self;
}

impl Words for f64 {
    const W: usize = 1;
    fn put(self, out: &mut Vec<u64>) {
        out.push(self.to_bits());
    }
    fn take(w: &[u64]) -> Self {
        f64::from_bits(w[0])
    }
}

impl Words for Vec3 {
    const W: usize = 3;
    fn put(self, out: &mut Vec<u64>) {
        out.extend(self.iter().map(|x| x.to_bits()));
    }
    fn take(w: &[u64]) -> Self {
        Vec3::new(f64::from_bits(w[0]), f64::from_bits(w[1]), f64::from_bits(w[2]))
    }
}

/// Two sums taken over the same chunks, combined side by side in one exchange (each in the
/// tree's order, so each has the bits it has alone).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Both<A, B>(pub A, pub B);

impl<A: Add<Output = A>, B: Add<Output = B>> Add for Both<A, B> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Both(self.0 + o.0, self.1 + o.1)
    }
}

impl<A: Words, B: Words> Words for Both<A, B> {
    const W: usize = A::W + B::W;
    fn put(self, out: &mut Vec<u64>) {
        self.0.put(out);
        self.1.put(out);
    }
    fn take(w: &[u64]) -> Self {
        Both(A::take(&w[..A::W]), B::take(&w[A::W..]))
    }
}

impl<const N: usize> Words for [f64; N] {
    const W: usize = N;
    fn put(self, out: &mut Vec<u64>) {
        out.extend(self.iter().map(|x| x.to_bits()));
    }
    fn take(w: &[u64]) -> Self {
        std::array::from_fn(|i| f64::from_bits(w[i]))
    }
}

impl Words for u64 {
    const W: usize = 1;
    fn put(self, out: &mut Vec<u64>) {
        out.push(self);
    }
    fn take(w: &[u64]) -> Self {
        w[0]
    }
}

/// The widest value [`Splitting::tree_over`] carries, for its buffers.
const MAX_WORDS: usize = 16;

/// How the integrator of one part combines its sums with the others' (held by its `Exec`).
#[derive(Debug)]
pub(crate) struct Splitting {
    peers: Arc<dyn Peers>,
    part: Part,
    /// The run's agent count.
    n: usize,
    /// The run's chunk count.
    chunks: usize,
    /// Every part's subtrees, part after part: the order of the gathered roots.
    roots: Vec<Range<usize>>,
    /// The subtrees of each part.
    counts: Vec<usize>,
    /// Which of `roots` are this part's.
    mine: Range<usize>,
    /// The exchange's buffers, allocated once (a step allocates nothing).
    buffers: Mutex<Buffers>,
}

#[derive(Debug)]
struct Buffers {
    mine: Vec<u64>,
    all: Vec<u64>,
    counts: Vec<usize>,
}

impl Splitting {
    /// The splitting of a run of `n` agents in chunks of `chunk` for the part `peers` stands
    /// for.
    pub(crate) fn new(n: usize, chunk: usize, peers: Arc<dyn Peers>) -> Self {
        let (index, parts) = (peers.part(), peers.parts());
        let chunks = n_chunks(n, chunk);
        let (mut roots, mut counts, mut mine) = (Vec::new(), Vec::new(), 0..0);
        for r in 0..parts {
            let owned = Part::of_chunks(n, chunk, parts, r).chunks;
            let trees = blocks::subtrees(owned, chunks);
            if r == index {
                mine = roots.len()..roots.len() + trees.len();
            }
            counts.push(trees.len());
            roots.extend(trees);
        }
        let buffers = Buffers {
            mine: Vec::with_capacity(mine.len() * MAX_WORDS),
            all: Vec::with_capacity(roots.len() * MAX_WORDS),
            counts: vec![0; parts],
        };
        Splitting {
            part: Part::of_chunks(n, chunk, parts, index),
            peers,
            n,
            chunks,
            roots,
            counts,
            mine,
            buffers: Mutex::new(buffers),
        }
    }

    /// The agents this part holds.
    pub(crate) fn part(&self) -> &Part {
        &self.part
    }

    /// The run's agent count.
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// The run's [`blocks::tree_over`] of `leaf(c)` over every chunk, from the leaves of the
    /// chunks this part holds (`c` counts them from 0): the same bits on every part.
    pub(crate) fn tree_over<T>(&self, leaf: impl Fn(usize) -> T + Copy) -> T
    where
        T: Words + Add<Output = T>,
    {
        const { assert!(T::W <= MAX_WORDS) };
        let mut guard = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        let Buffers { mine, all, counts } = &mut *guard;
        mine.clear();
        let offset = self.part.chunks.start;
        for r in &self.roots[self.mine.clone()] {
            blocks::tree_over(r.start - offset..r.end - offset, leaf).put(mine);
        }
        for (c, n) in counts.iter_mut().zip(&self.counts) {
            *c = n * T::W;
        }
        all.clear();
        all.resize(self.roots.len() * T::W, 0);
        self.peers.all_gather(mine, counts, all);
        let all = &*all;
        blocks::tree_of_ranges(self.chunks, &self.roots, |i| T::take(&all[i * T::W..(i + 1) * T::W]))
            .expect("the parts' subtrees cover every chunk")
    }

    /// Every part's `mine`, in part order (outside the step: it allocates).
    pub(crate) fn each_part<T: Words>(&self, value: T) -> Vec<T> {
        let mut mine = Vec::with_capacity(T::W);
        value.put(&mut mine);
        let parts = self.part.parts;
        let mut all = vec![0; parts * T::W];
        self.peers.all_gather(&mine, &vec![T::W; parts], &mut all);
        all.chunks_exact(T::W).map(T::take).collect()
    }

    /// Every part's words on part 0, in part order (`counts[r]` from part `r`); `None` on the
    /// other parts.
    pub(crate) fn gather_to_first(&self, mine: &[u64], counts: &[usize]) -> Option<Vec<u64>> {
        let first = self.part.index == 0;
        let mut all = vec![0; if first { counts.iter().sum() } else { 0 }];
        self.peers.gather_to_first(mine, counts, &mut all);
        first.then_some(all)
    }
}

/// One part of a split run whose agents each sum over all the others ([`Part::of_model`]): it
/// holds the whole state and integrates its own chunks; after each stage pass, [`Replicas::share`]
/// hands its agents to every other part and takes theirs, so that the next stage reads the
/// whole run's state, as on one process. Held by the integrator.
#[derive(Debug)]
pub(crate) struct Replicas {
    /// The part, its whole state held.
    part: Part,
    /// The kinetic sum's tree over the model's chunks.
    tree: Splitting,
    /// The words each part sends: 6 per agent it integrates.
    counts: Vec<usize>,
    /// The exchange's buffers, allocated once (a step allocates nothing).
    buffers: Mutex<Buffers>,
}

impl Replicas {
    /// The part `peers` stands for of a run of `model`.
    pub(crate) fn new(model: &crate::Model, peers: Arc<dyn Peers>) -> Self {
        let (n, parts) = (model.n(), peers.parts());
        let part = Part::of_model(model, parts, peers.part());
        let counts: Vec<usize> = (0..parts).map(|r| 6 * Part::of_model(model, parts, r).agents.len()).collect();
        let buffers =
            Buffers { mine: Vec::with_capacity(6 * part.agents.len()), all: vec![0; 6 * n], counts: Vec::new() };
        let tree = Splitting::new(n, model.chunk(), peers);
        Replicas { part, tree, counts, buffers: Mutex::new(buffers) }
    }

    /// The agents this part integrates (and the whole run's, which it holds).
    pub(crate) fn part(&self) -> &Part {
        &self.part
    }

    /// The run's [`blocks::tree_sum`] over the model's chunks from the partials of this part's
    /// chunks (`own`, in order): the same bits on every part (a collective call).
    pub(crate) fn tree_sum<P, T>(&self, own: &[P], get: impl Fn(&P) -> T + Copy) -> T
    where
        T: Words + Add<Output = T>,
    {
        self.tree.tree_over(|c| get(&own[c]))
    }

    /// Writes every other part's agents of `q` and `p` (whole-run vectors) into this part's, and
    /// this part's into theirs (a collective call): raw bits, so every part then holds the state
    /// one process would.
    pub(crate) fn share(&self, q: &mut Vectors, p: &mut Vectors) {
        let mut guard = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        let Buffers { mine, all, .. } = &mut *guard;
        mine.clear();
        let own = self.part.agents.clone();
        for v in [&*q, &*p] {
            for c in v.slices().range(own.clone()).components() {
                mine.extend(c.iter().map(|x| x.to_bits()));
            }
        }
        self.tree.peers.all_gather(mine, &self.counts, all);
        let (mut at, mut first) = (0, 0);
        for (r, &count) in self.counts.iter().enumerate() {
            let len = count / 6;
            if r != self.part.index {
                let words = &all[at..at + count];
                let mut components = words.chunks_exact(len.max(1));
                for v in [&mut *q, &mut *p] {
                    let mut slices = v.slices_mut();
                    for c in slices.range_mut(first..first + len) {
                        let from = components.next().unwrap_or(&[]);
                        for (x, w) in c.iter_mut().zip(from) {
                            *x = f64::from_bits(*w);
                        }
                    }
                }
            }
            at += count;
            first += len;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A barrier that fails the test, rather than hanging it, when a part never arrives (it
    /// panicked, or it hangs).
    #[derive(Debug)]
    pub(crate) struct Barrier {
        parts: usize,
        /// Arrived so far, and the generation.
        state: Mutex<(usize, u64)>,
        all: std::sync::Condvar,
    }

    impl Barrier {
        pub(crate) fn new(parts: usize) -> Self {
            Barrier { parts, state: Mutex::new((0, 0)), all: std::sync::Condvar::new() }
        }

        pub(crate) fn wait(&self) {
            let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
            let generation = state.1;
            state.0 += 1;
            if state.0 == self.parts {
                *state = (0, generation + 1);
                self.all.notify_all();
                return;
            }
            let limit = std::time::Duration::from_secs(120);
            let (_state, waited) =
                self.all.wait_timeout_while(state, limit, |s| s.1 == generation).unwrap_or_else(|e| e.into_inner());
            assert!(!waited.timed_out(), "a part did not reach the exchange within {limit:?}: it failed or hangs");
        }
    }

    /// Parts as threads of one process, exchanging through shared memory: what the tests split
    /// runs with (sim-mpi's processes exchange the same words over MPI).
    #[derive(Debug)]
    pub(crate) struct Threads {
        index: usize,
        board: Arc<Board>,
    }

    #[derive(Debug)]
    pub(crate) struct Board {
        parts: usize,
        barrier: Barrier,
        slots: Mutex<Vec<Vec<u64>>>,
        /// Each part's call: which one, and the counts it gave.
        kinds: Mutex<Vec<(u64, Vec<usize>)>>,
    }

    impl Threads {
        /// `parts` peers that reach one another.
        pub(crate) fn team(parts: usize) -> Vec<Arc<dyn Peers>> {
            let board = Arc::new(Board {
                parts,
                barrier: Barrier::new(parts),
                slots: Mutex::new(vec![Vec::new(); parts]),
                kinds: Mutex::new(vec![(0, Vec::new()); parts]),
            });
            (0..parts).map(|index| Arc::new(Threads { index, board: board.clone() }) as Arc<dyn Peers>).collect()
        }

        /// One collective call: `kind` names it, so that parts making different calls fail the
        /// test (MPI would hang or mix their words up).
        fn exchange(&self, kind: u64, mine: &[u64], counts: &[usize], all: &mut [u64], receive: bool) {
            assert_eq!(mine.len(), counts[self.index], "part {} sends what its count says", self.index);
            self.board.slots.lock().unwrap()[self.index] = mine.to_vec();
            self.board.kinds.lock().unwrap()[self.index] = (kind, counts.to_vec());
            self.board.barrier.wait();
            {
                let kinds = self.board.kinds.lock().unwrap();
                assert!(
                    kinds.iter().all(|k| *k == kinds[self.index]),
                    "the parts made different collective calls: {kinds:?}"
                );
            }
            if receive {
                let slots = self.board.slots.lock().unwrap();
                let mut at = 0;
                for (r, s) in slots.iter().enumerate() {
                    assert_eq!(s.len(), counts[r]);
                    all[at..at + s.len()].copy_from_slice(s);
                    at += s.len();
                }
                assert_eq!(at, all.len());
            }
            self.board.barrier.wait();
        }
    }

    impl Peers for Threads {
        fn part(&self) -> usize {
            self.index
        }
        fn parts(&self) -> usize {
            self.board.parts
        }
        fn all_gather(&self, mine: &[u64], counts: &[usize], all: &mut [u64]) {
            self.exchange(1, mine, counts, all, true);
        }
        fn gather_to_first(&self, mine: &[u64], counts: &[usize], all: &mut [u64]) {
            self.exchange(2, mine, counts, all, self.index == 0);
        }
    }

    #[test]
    fn parts_cover_the_chunks_in_order_and_hold_whole_chunks() {
        for n in [1, 1023, 1024, 1025, 5000, 10_000] {
            for parts in 1..=9 {
                let all: Vec<Part> = (0..parts).map(|r| Part::of(n, parts, r)).collect();
                assert_eq!(all[0].agents.start, 0);
                assert_eq!(all[parts - 1].agents.end, n);
                for w in all.windows(2) {
                    assert_eq!(w[0].agents.end, w[1].agents.start, "n {n} parts {parts}");
                    assert_eq!(w[0].chunks.end, w[1].chunks.start);
                }
                assert!(all.iter().all(|p| p.agents.start % CHUNK == 0));
            }
        }
        // Counts far beyond memory still split (they are refused afterwards, with the figures).
        let last = Part::of(usize::MAX, 1 << 20, (1 << 20) - 1);
        assert_eq!(last.agents.end, usize::MAX);
        assert!(last.chunks.start < last.chunks.end);
    }

    /// A scenario's initial state as a states file would give it.
    fn init_of(sc: &crate::Scenario) -> crate::records::RecordedStep {
        let agents =
            (0..sc.initial().n()).map(|i| crate::Body { q: sc.initial().q().get(i), p: sc.initial().p().get(i) });
        crate::records::RecordedStep { step: 0, target: *sc.initial().target(), agents: agents.collect() }
    }

    /// A scenario parsed for one part holds exactly the agents the whole scenario gives that
    /// part: random data drawn for the part alone, `[data]` and `--init` data cut from the whole,
    /// projected or raw, with more parts than chunks too.
    #[test]
    fn a_scenario_parsed_for_a_part_holds_that_parts_agents_of_the_whole() {
        use crate::records::RecordedStep;
        use crate::scenario;
        use crate::Scenario;
        let random = scenario::builtin("large-random").unwrap();
        let data = scenario::builtin("paper-complete").unwrap();
        let whole_init = Scenario::parse(random, &["random.n=2500".into()], None).unwrap();
        let init = || RecordedStep {
            step: 7,
            target: *whole_init.initial().target(),
            agents: (0..2500)
                .map(|i| crate::Body { q: whole_init.initial().q().get(i), p: whole_init.initial().p().get(i) })
                .collect(),
        };
        let cases: Vec<(&str, &str, Vec<String>, bool)> = vec![
            ("random", random, vec!["random.n=5000".into()], false),
            ("random, raw", random, vec!["random.n=3000".into(), "random.seed=9".into(), "initial=raw".into()], false),
            ("random, flat", random, vec!["random.n=2049".into(), "model=flat".into(), "law=target".into()], false),
            ("data", data, vec![], false),
            ("init", random, vec![], true),
        ];
        for (what, text, set, with_init) in cases {
            let whole = Scenario::parse(text, &set, with_init.then(init)).unwrap();
            for parts in [1, 2, 3, 7] {
                for index in 0..parts {
                    let sc = Scenario::parse_part(text, &set, with_init.then(init), u64::MAX, parts, index).unwrap();
                    let part = Part::of(whole.model().n(), parts, index);
                    assert_eq!(sc.part(), Some(&part), "{what}");
                    assert_eq!(
                        *sc.initial(),
                        whole.initial().with_agents(part.agents.clone()),
                        "{what}: part {index} of {parts}"
                    );
                    assert_eq!(sc.model().spec(), whole.model().spec(), "{what}");
                    assert_eq!(sc.start_step(), whole.start_step());
                }
            }
        }
    }

    #[test]
    fn a_part_scenario_is_refused_as_another_part_and_when_its_share_of_memory_is_too_small() {
        use crate::scenario;
        use crate::WorldError;
        use crate::{Scenario, ScenarioError};
        let text = scenario::builtin("large-random").unwrap();
        let set = ["random.n=10000".to_string()];
        let sc = Scenario::parse_part(text, &set, None, u64::MAX, 3, 1).unwrap();
        assert_eq!(sc.world().unwrap_err(), WorldError::WrongPart { parsed: (1, 3), built: (0, 1) });
        let team = Threads::team(2);
        let err = sc.world_part(team[1].clone()).unwrap_err();
        assert!(err.to_string().contains("part 1 of 3 and cannot be built as part 1 of 2"), "{err}");
        // The part's own estimate counts: 3 chunks of 10 hold 3072 agents.
        let needed = scenario::memory_estimate(3072);
        assert!(Scenario::parse_part(text, &set, None, needed, 3, 1).is_ok());
        let err = Scenario::parse_part(text, &set, None, needed - 1, 3, 1).unwrap_err();
        assert!(
            matches!(err, ScenarioError::PartTooLarge { index: 1, parts: 3, n: 3072, total: 10_000, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("part 1 of 3 holds 3072 of the 10000 agents"), "{err}");
        // The whole run would not fit in that budget.
        assert!(matches!(Scenario::parse_within(text, &set, None, needed), Err(ScenarioError::TooLarge { .. })));
        // Data read whole are counted whole on every part.
        let whole = init_of(&Scenario::parse(text, &set, None).unwrap());
        let err = Scenario::parse_part(text, &set, Some(whole.clone()), needed, 3, 1).unwrap_err();
        assert!(matches!(err, ScenarioError::PartTooLarge { whole_data: true, .. }), "{err:?}");
        let all = scenario::memory_estimate(10_000);
        assert!(Scenario::parse_part(text, &set, Some(whole.clone()), all, 3, 1).is_ok());
        // Bad data are named by their index in the run, on the part that holds them.
        let mut zero = whole;
        zero.agents[5000].q = crate::Vec3::zeros();
        let raw = ["initial=raw".to_string()];
        let err = Scenario::parse_part(text, &raw, Some(zero.clone()), u64::MAX, 3, 1).unwrap_err();
        assert!(err.to_string().contains("agent 5000"), "{err}");
        assert_eq!(err.to_string(), Scenario::parse(text, &raw, Some(zero)).unwrap_err().to_string());
        // Where each agent sums over all the others, every part holds the whole run.
        let pairwise = ["random.n=10000".to_string(), "kernel=constant".into()];
        let err = Scenario::parse_part(text, &pairwise, None, needed, 3, 1).unwrap_err();
        assert!(
            matches!(err, ScenarioError::PartTooLarge { n: 10_000, total: 10_000, whole_state: true, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("holds the whole state; use fewer parts"), "{err}");
        // The whole run's estimate, and the exchange's buffer beside it.
        assert!(Scenario::parse_part(text, &pairwise, None, all, 3, 1).is_err());
        let sc = Scenario::parse_part(text, &pairwise, None, 2 * all, 3, 1).unwrap();
        assert_eq!(sc.initial(), Scenario::parse(text, &pairwise, None).unwrap().initial());
    }

    /// Every entry of the golden manifest gives its hashes on 2 and 3 parts.
    #[test]
    fn split_runs_give_the_golden_manifests_hashes() {
        use crate::golden::{GoldenError, Manifest, RunOn};
        let manifest = Manifest::parse(include_str!("../tests/golden.toml")).unwrap();
        let on = RunOn { threads: 1, unit: None, hash_in_step: false };
        let mut checked = 0;
        for entry in &manifest.entries {
            for parts in [2, 3] {
                let team = Threads::team(parts);
                let results: Vec<Result<Vec<u64>, GoldenError>> = std::thread::scope(|s| {
                    let handles: Vec<_> =
                        team.iter().map(|peers| s.spawn(|| entry.run_part(on, peers.clone()))).collect();
                    handles.into_iter().map(|h| h.join().unwrap()).collect()
                });
                for result in results {
                    let hashes = result.unwrap_or_else(|e| panic!("{e}"));
                    assert_eq!(hashes, entry.hashes, "{} on {parts} parts", entry.name);
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, manifest.entries.len() * (2 + 3), "every entry on every part");
    }

    /// The whole run's hash, metrics and (every `every` steps) state at each of `steps` steps.
    type Trace = Vec<(u64, [u64; 8], Option<crate::State>)>;

    fn trace(world: &mut crate::World, steps: u64, every: u64) -> Trace {
        (0..=steps)
            .map(|s| {
                if s > 0 {
                    world.step();
                }
                let metrics = world.metrics().values().map(f64::to_bits);
                let state = (s % every == 0).then(|| world.gather_state().map(|c| c.into_owned())).flatten();
                (world.state_hash(), metrics, state)
            })
            .collect()
    }

    /// Every built-in scenario at several chunks' worth of agents, and the models whose agents
    /// sum over all the others (pairwise kernels, flocking, on the sphere and flat), split into
    /// 1–5 parts (threads here, processes in sim-mpi), on both schedules, hashing in the step or
    /// not: the whole run's hash, metrics and state at every step, on every part.
    #[test]
    fn a_split_run_has_the_whole_runs_bits_at_every_step() {
        use crate::{scenario, Scenario, Schedule};
        let random = scenario::builtin("large-random").unwrap();
        let quadratic = |n: usize, set: &[&str]| {
            let set: Vec<String> = set.iter().map(|s| s.to_string()).chain([format!("random.n={n}")]).collect();
            (format!("{set:?}"), random, set, vec![(Schedule::Stages, true)])
        };
        let mut cases = vec![
            quadratic(300, &["kernel=constant"]),
            quadratic(300, &["kernel=cucker-smale", "beta=0.3", "law=exact"]),
            quadratic(2100, &["kernel=cucker-smale", "beta=0.5"]),
            quadratic(300, &["psi=1"]),
            quadratic(300, &["psi=1", "kernel=cucker-smale", "beta=0.5", "k0=0.5"]),
            quadratic(300, &["psi=1", "model=flat", "law=target"]),
            quadratic(300, &["kernel=constant", "model=flat", "law=none"]),
        ];
        for (name, text) in scenario::BUILTIN {
            for (n, schedule, hashing) in
                [(3500, Schedule::Stages, false), (2100, Schedule::Streaming, true), (700, Schedule::Auto, true)]
            {
                let set = if name.starts_with("large") || text.contains("[random]") {
                    vec![format!("random.n={n}")]
                } else {
                    vec![]
                };
                cases.push((format!("{name} n {n} {schedule}"), *text, set, vec![(schedule, hashing)]));
            }
        }
        let (mut split_ones, mut whole_state_parts) = (0, 0);
        for (name, text, set, runs) in &cases {
            for &(schedule, hashing) in runs {
                let sc = Scenario::parse(text, set, None).unwrap_or_else(|e| panic!("{name}: {e}"));
                let Ok(sc) = sc.with_execution(1, None, schedule) else { continue }; // streaming: a model it does not fit
                let mut whole = sc.world().unwrap_or_else(|e| panic!("{name}: {e}"));
                whole.hash_every_step(hashing);
                let expect = trace(&mut whole, 12, 4);
                for parts in 1..=5 {
                    let team = Threads::team(parts);
                    let traces: Vec<Result<(Trace, Part), crate::WorldError>> = std::thread::scope(|s| {
                        let handles: Vec<_> = team
                            .iter()
                            .map(|peers| {
                                let sc = &sc;
                                s.spawn(move || {
                                    let mut w = sc.world_part(peers.clone())?;
                                    w.hash_every_step(hashing);
                                    let part = w.part_of_run().expect("a part").clone();
                                    Ok((trace(&mut w, 12, 4), part))
                                })
                            })
                            .collect();
                        handles.into_iter().map(|h| h.join().unwrap()).collect()
                    });
                    for (r, t) in traces.into_iter().enumerate() {
                        let (t, part) = t.unwrap_or_else(|e| panic!("{name}: {e}"));
                        split_ones += 1;
                        assert_eq!(part, Part::of_model(sc.model(), parts, r));
                        let whole_state = sc.model().chunk() != CHUNK;
                        assert_eq!(part.whole_state, whole_state);
                        assert_eq!(part.held, if whole_state { 0..sc.model().n() } else { part.agents.clone() });
                        whole_state_parts += usize::from(whole_state);
                        for (s, (got, want)) in t.iter().zip(&expect).enumerate() {
                            assert_eq!(got.0, want.0, "{name}: hash at step {s}, part {r} of {parts}");
                            assert_eq!(got.1, want.1, "{name}: metrics at step {s}, part {r} of {parts}");
                            let want_state = if r == 0 { want.2.clone() } else { None };
                            assert_eq!(got.2, want_state, "{name}: state at step {s}, part {r} of {parts}");
                        }
                    }
                }
            }
        }
        assert!(split_ones > 100 && whole_state_parts > 50, "only {split_ones} split runs were checked");
    }

    proptest::proptest! {
        /// Any count of parts, any partials: every part gets the whole tree's sum, bit for bit.
        #[test]
        fn every_part_gets_the_whole_trees_sum(n in 1usize..20_000, parts in 1usize..10, chunk in proptest::sample::select(vec![4, 17, 32, CHUNK]), seed: u64) {
            let k = n_chunks(n, chunk);
            let mut rng = crate::init::SplitMix64::new(seed);
            let partials: Vec<Both<f64, Vec3>> = (0..k).map(|_| Both(rng.next_f64() - 0.5, rng.on_sphere() * 1e3)).collect();
            let whole = blocks::tree_sum(&partials, |x| *x);
            let team = Threads::team(parts);
            let sums: Vec<Both<f64, Vec3>> = std::thread::scope(|s| {
                let handles: Vec<_> = team.iter().map(|peers| {
                    let partials = &partials;
                    s.spawn(move || {
                        let split = Splitting::new(n, chunk, peers.clone());
                        let mine = &partials[split.part().chunks.clone()];
                        split.tree_over(|c| mine[c])
                    })
                }).collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            });
            for s in sums {
                proptest::prop_assert_eq!(s.0.to_bits(), whole.0.to_bits());
                proptest::prop_assert_eq!(s.1.map(f64::to_bits), whole.1.map(f64::to_bits));
            }
        }
    }
}
