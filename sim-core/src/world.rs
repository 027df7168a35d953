//! A run: validated model, state, integer step counter and the RK4 buffers.

use crate::integration::{Input, Rk4, Schedule};
use crate::model::{Geometry, Model, TargetLaw};
use crate::parallel::Exec;
use crate::simd::{VectorUnit, VectorUnitError};
use crate::split::{Part, Peers, Replicas, Splitting, Words};
use crate::state::{State, StateError};
use crate::vectors::Vectors;
use crate::Metrics;
use crate::Vec3;
use std::borrow::Cow;
use thiserror::Error;

/// How the run is integrated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepConfig {
    /// The fixed step dt > 0.
    pub dt: f64,
    /// Project every body back onto the sphere after each step (sphere model only). Off by
    /// default: plain RK4 is what the paper used.
    pub projection: bool,
    /// Worker threads for the agents (1: serial). The bits do not depend on it.
    pub threads: usize,
    /// The vector unit of the agent loops; `None`: the best one of the CPU. The bits do not
    /// depend on it either.
    pub vector_unit: Option<VectorUnit>,
    /// How the RK4 stages run over the agents; the bits do not depend on it.
    pub schedule: Schedule,
}

/// A run that cannot be set up.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum WorldError {
    /// dt ≤ 0 or not finite.
    #[error("dt must be a finite number > 0, got {dt}")]
    InvalidTimeStep {
        /// The offending value.
        dt: f64,
    },
    /// The state has a different number of agents than the model.
    #[error("the initial data has {state} agents but the model has n = {model}")]
    AgentCount {
        /// Agents in the state.
        state: usize,
        /// N of the model.
        model: usize,
    },
    /// Bad initial data.
    #[error(transparent)]
    State(#[from] StateError),
    /// Projection was asked for on the flat model.
    #[error("projection applies only to model = \"sphere\"")]
    ProjectionOnFlat,
    /// The worker threads cannot start.
    #[error(transparent)]
    Threads(#[from] crate::parallel::ExecError),
    /// The vector unit asked for is not on this CPU.
    #[error(transparent)]
    VectorUnit(#[from] VectorUnitError),
    /// The held input `u_γ` of a restored run is not finite.
    #[error("the held input u_γ has a non-finite component")]
    NonFiniteInput,
    /// A start or restored step at or beyond 2^53.
    #[error("step {step} is beyond the last step a run can count to (2^53: t = step·dt stays exact below it)")]
    StepTooLarge {
        /// The step asked for.
        step: u64,
    },
    /// The streaming schedule was asked for a model whose agents couple otherwise.
    #[error("the streaming schedule needs model = \"sphere\" with the mean field (no kernel) and psi = 0")]
    ScheduleNotForModel,
    /// A scenario parsed for one part of a split run, built as another part or as the whole run.
    #[error(
        "the scenario holds the agents of part {} of {} and cannot be built as part {} of {}: parse it for the part \
         that builds it",
        parsed.0, parsed.1, built.0, built.1
    )]
    WrongPart {
        /// The part it was parsed for (index, parts).
        parsed: (usize, usize),
        /// The part asked for (index, parts; the whole run is part 0 of 1).
        built: (usize, usize),
    },
}

/// The steps a world can count to: below 2^53, `t = step · dt` is exact in f64, and the counter
/// is far from overflowing (a restored or recorded step beyond it is refused, not wrapped).
pub(crate) const MAX_STEP: u64 = 1 << 53;

/// The checks a step passes before a world starts or resumes there.
/// A held input must be finite.
fn check_input(u: &Vec3) -> Result<(), WorldError> {
    if u.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(WorldError::NonFiniteInput)
    }
}

fn check_step(step: u64) -> Result<(), WorldError> {
    if step >= MAX_STEP {
        return Err(WorldError::StepTooLarge { step });
    }
    Ok(())
}

/// The checks a state passes before a world integrates it ([`World::at_step`], [`World::restore`]):
/// it holds `held` agents (all of the model's, or a part's).
fn check_state(model: &Model, state: &State, held: usize) -> Result<(), WorldError> {
    if state.n() != held {
        return Err(WorldError::AgentCount { state: state.n(), model: held });
    }
    state.validate(model.spec().geometry == Geometry::Sphere)?;
    Ok(())
}

/// The checks the integration settings pass against the model before a world is built with
/// them (beside the worker threads, which only starting them can check): dt, projection, the
/// schedule and the vector unit.
pub(crate) fn check_config(model: &Model, config: &StepConfig) -> Result<(), WorldError> {
    if !(config.dt.is_finite() && config.dt > 0.0) {
        return Err(WorldError::InvalidTimeStep { dt: config.dt });
    }
    if model.spec().geometry != Geometry::Sphere && config.projection {
        return Err(WorldError::ProjectionOnFlat);
    }
    if config.schedule == Schedule::Streaming && !model.is_local_sphere() {
        return Err(WorldError::ScheduleNotForModel);
    }
    if let Some(unit) = config.vector_unit {
        unit.check()?;
    }
    Ok(())
}

/// The simulation: `t = step · dt`, never accumulated.
#[derive(Debug)]
pub struct World {
    model: Model,
    state: State,
    step: u64,
    config: StepConfig,
    held: Vec3,
    rk4: Rk4,
    exec: Exec,
}

impl World {
    /// A run starting at step 0.
    pub fn new(model: Model, state: State, config: StepConfig) -> Result<Self, WorldError> {
        Self::at_step(model, state, config, 0)
    }

    /// A run resuming at `step` (t = step · dt), e.g. from a recorded state.
    pub fn at_step(model: Model, state: State, config: StepConfig, step: u64) -> Result<Self, WorldError> {
        Self::build(model, state, config, step, None)
    }

    /// One part of a run split across processes (`sim-mpi`), resuming at `step`: `state` holds
    /// the target and the agents [`Part::of_model`]`(&model, peers.parts(), peers.part())`
    /// holds (its own, or every agent where each sums over all the others), and every part
    /// steps in lockstep with the others, whose sums and agents reach it through `peers`. Every
    /// part's agents then have the bits the whole run gives them, and [`World::state_hash`],
    /// [`World::metrics`], [`World::gather_state`] and [`World::is_finite`] are of the whole run
    /// (each a collective call: every part makes it).
    pub fn part(
        model: Model,
        state: State,
        config: StepConfig,
        step: u64,
        peers: std::sync::Arc<dyn Peers>,
    ) -> Result<Self, WorldError> {
        Self::build(model, state, config, step, Some(peers))
    }

    fn build(
        model: Model,
        state: State,
        config: StepConfig,
        step: u64,
        peers: Option<std::sync::Arc<dyn Peers>>,
    ) -> Result<Self, WorldError> {
        check_config(&model, &config)?;
        let held = peers.as_ref().map_or(model.n(), |p| Part::of_model(&model, p.parts(), p.part()).held.len());
        check_state(&model, &state, held)?;
        check_step(step)?;
        let mut rk4 = Rk4::with_schedule(&model, config.schedule, held).ok_or(WorldError::ScheduleNotForModel)?;
        let mut exec = Exec::with_threads(config.threads)?;
        if let Some(unit) = config.vector_unit {
            exec = exec.with_unit(unit)?;
        }
        match peers {
            // The part's sums are its subtrees of every sum; the rest is the others'.
            Some(peers) if model.holds_part() => {
                exec = exec.with_split(Splitting::new(model.n(), model.chunk(), peers))
            }
            // The part holds the whole state: every sum is taken whole, but the step's.
            Some(peers) => rk4.replicate(Replicas::new(&model, peers)),
            None => {}
        }
        Ok(World { model, state, step, config, held: Vec3::zeros(), rk4, exec })
    }

    /// The agents this world integrates and holds, when it is a part of a split run
    /// ([`World::part`]).
    pub fn part_of_run(&self) -> Option<&Part> {
        self.exec.split().map(|s| s.part()).or_else(|| self.rk4.replicas().map(|r| r.part()))
    }

    /// The agents this world holds: all of the model's, or its part's.
    fn held(&self) -> usize {
        self.part_of_run().map_or(self.model.n(), |p| p.held.len())
    }

    /// Advances one step. Cannot fail: non-finite values or drift show up in the diagnostics.
    pub fn step(&mut self) {
        let (t, dt) = (self.time(), self.config.dt);
        let World { model, state, rk4, exec, held, .. } = self;
        let model = &*model;
        let law = &model.spec().target_law;
        let input = match law {
            TargetLaw::External => Input::Held(*held),
            _ => Input::Law(law),
        };
        rk4.step(model, input, t, dt, state, exec);
        if self.config.projection {
            // It moves the agents after the pass that hashed and summed them.
            self.state.project();
            self.rk4.forget();
        }
        self.step += 1;
    }

    /// Advances `n` steps.
    pub fn step_n(&mut self, n: u64) {
        for _ in 0..n {
            self.step();
        }
    }

    /// Sets the external `u_γ` held over the following steps (used with [`TargetLaw::External`]),
    /// refusing a non-finite one as [`World::restore`] does (a refused input changes nothing).
    /// A bound on its norm is the caller's policy (the server's `--max-u`).
    pub fn hold_input(&mut self, u: Vec3) -> Result<(), WorldError> {
        check_input(&u)?;
        self.held = u;
        Ok(())
    }

    /// The external input in force.
    pub fn held_input(&self) -> Vec3 {
        self.held
    }

    /// The step counter.
    pub fn step_index(&self) -> u64 {
        self.step
    }

    /// `t = step · dt`.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.config.dt
    }

    /// The fixed step.
    pub fn dt(&self) -> f64 {
        self.config.dt
    }

    /// The integration settings.
    pub fn config(&self) -> StepConfig {
        self.config
    }

    /// The current state (of a split run: the target and the agents this part holds, its own or,
    /// where every part holds the whole state, all).
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The whole run's state: this one, or, on a split run, every part's agents gathered on
    /// part 0 (`None` on the others; a collective call, but where a part holds every agent).
    pub fn gather_state(&self) -> Option<Cow<'_, State>> {
        // Whole here already: the run's, or a part's that holds every agent.
        if let Some(part) = self.part_of_run().filter(|p| p.whole_state) {
            return (part.index == 0).then_some(Cow::Borrowed(&self.state));
        }
        let Some(split) = self.exec.split() else {
            return Some(Cow::Borrowed(&self.state));
        };
        let mut mine = Vec::with_capacity(6 * self.state.n());
        for v in [&self.state.q, &self.state.p] {
            for x in v.iter() {
                x.put(&mut mine);
            }
        }
        let parts = split.part().parts;
        let counts: Vec<usize> = (0..parts).map(|r| 6 * Part::of(self.model.n(), parts, r).agents.len()).collect();
        let all = split.gather_to_first(&mine, &counts)?;
        let (mut q, mut p) = (Vec::with_capacity(self.model.n()), Vec::with_capacity(self.model.n()));
        let mut at = 0;
        for count in counts {
            let words = &all[at..at + count];
            let (qs, ps) = words.split_at(count / 2);
            q.extend(qs.chunks_exact(3).map(Vec3::take));
            p.extend(ps.chunks_exact(3).map(Vec3::take));
            at += count;
        }
        Some(Cow::Owned(State {
            q: Vectors::from(&q[..]),
            p: Vectors::from(&p[..]),
            ..self.state.clone_without_agents()
        }))
    }

    /// The whole run's [`Metrics`] (on a split run, every part gets them: a collective call).
    pub fn metrics(&self) -> Metrics {
        Metrics::on(self.model.spec(), &self.state, &self.exec)
    }

    /// Whether the whole run's state is finite (on a split run, a collective call).
    pub fn is_finite(&self) -> bool {
        let mine = self.state.is_finite();
        match self.exec.split() {
            Some(split) => split.each_part(u64::from(mine)).into_iter().all(|f| f == 1),
            None => mine,
        }
    }

    /// The RK4 schedule in use ([`Schedule::Stages`] or [`Schedule::Streaming`]).
    pub fn schedule(&self) -> Schedule {
        self.rk4.schedule()
    }

    /// The vector unit the agent loops run on.
    pub fn vector_unit(&self) -> VectorUnit {
        self.exec.unit()
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Replaces the state and the step counter (restore from a saved run), after the checks of
    /// [`World::at_step`]: as many agents as the model, one p per q, finite values, a direction
    /// for every position on the sphere, and a finite held input. A refused state changes nothing.
    pub fn restore(&mut self, state: State, step: u64, held: Vec3) -> Result<(), WorldError> {
        check_state(&self.model, &state, self.held())?;
        check_step(step)?;
        check_input(&held)?;
        self.state = state;
        self.step = step;
        self.held = held;
        self.rk4.forget();
        Ok(())
    }

    /// Writes `out[i] = f(i, q_i, p_i)` for every agent, on the world's threads (for exporting
    /// the state, e.g. into a shared-memory snapshot, without an intermediate copy).
    pub fn export_agents<T: Send>(&self, out: &mut [T], f: impl Fn(usize, &Vec3, &Vec3) -> T + Sync + Send) {
        assert_eq!(out.len(), self.state.n(), "one output slot per agent");
        let st = &self.state;
        self.exec.for_chunks(crate::parallel::CHUNK, out, |c, slots| {
            let base = c * crate::parallel::CHUNK;
            for (j, slot) in slots.iter_mut().enumerate() {
                *slot = f(base + j, &st.q.get(base + j), &st.p.get(base + j));
            }
        });
    }

    /// The state hash ([`crate::hash::state_hash`]: 64 FNV-style lanes per chunk of
    /// agents, combined exactly) of the motion's bits (target, agents), a determinism fingerprint.
    ///
    /// After [`World::hash_every_step`] the step has computed it already, while the agents were
    /// in cache (the same value).
    pub fn state_hash(&self) -> u64 {
        match self.rk4.chunk_hashes() {
            Some(chunks) => crate::hash::state_hash_of_chunks(&self.exec, &self.state, chunks),
            _ => crate::hash::state_hash_on(&self.state, &self.exec),
        }
    }

    /// Computes the agents' part of [`World::state_hash`] inside every step, in its last pass
    /// over the agents (for callers that hash every step, like the server's journal). Only the
    /// O(N) paths do so; elsewhere the hash is computed when asked, as without it.
    pub fn hash_every_step(&mut self, on: bool) {
        let held = self.held();
        self.rk4.set_hashing(&self.model, held, on);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{scenario, Scenario, Vectors};

    fn world() -> World {
        let sc = Scenario::parse(scenario::builtin("paper-complete-exact").unwrap(), &[], None).unwrap();
        sc.world().unwrap()
    }

    /// `restore(state)` refuses with `expect` and leaves the world as it was.
    fn refused(state: State, held: Vec3, expect: impl Fn(&WorldError) -> bool) {
        let mut w = world();
        w.step_n(3);
        let before = (w.state().clone(), w.step_index(), w.held_input());
        let err = w.restore(state, 99, held).unwrap_err();
        assert!(expect(&err), "unexpected refusal: {err}");
        assert_eq!((w.state().clone(), w.step_index(), w.held_input()), before);
    }

    /// The step carries the next step's position sum; a state changed behind the integrator's
    /// back (without `Rk4::forget`) is caught in debug builds instead of giving wrong physics.
    #[test]
    #[cfg(debug_assertions)]
    #[should_panic(expected = "the state changed without Rk4::forget")]
    fn a_state_changed_without_forget_is_caught() {
        let mut w = world();
        w.step();
        let q = w.state.q.get(0);
        w.state.q.set(0, q * 1.5);
        w.step();
    }

    #[test]
    fn restore_accepts_a_valid_state() {
        let mut w = world();
        let saved = w.state().clone();
        w.step_n(5);
        w.restore(saved.clone(), 0, Vec3::zeros()).unwrap();
        assert_eq!((w.state(), w.step_index()), (&saved, 0));
    }

    #[test]
    fn a_step_a_run_cannot_count_from_is_refused_by_restore_and_at_step() {
        let mut w = world();
        let before = (w.state().clone(), w.step_index());
        let err = w.restore(w.state().clone(), u64::MAX, Vec3::zeros()).unwrap_err();
        assert!(matches!(err, WorldError::StepTooLarge { step: u64::MAX }), "{err}");
        assert_eq!((w.state().clone(), w.step_index()), before, "nothing changed");
        assert!(w.restore(w.state().clone(), MAX_STEP - 1, Vec3::zeros()).is_ok());
        let sc = crate::Scenario::parse(crate::scenario::builtin("paper-complete-exact").unwrap(), &[], None).unwrap();
        let err = World::at_step(sc.model().clone(), w.state().clone(), sc.step_config(), MAX_STEP).unwrap_err();
        assert!(err.to_string().contains("2^53"), "{err}");
    }

    #[test]
    fn restore_refuses_another_number_of_agents() {
        let mut s = world().state().clone();
        s.q = Vectors::from(&s.q.to_vec()[1..]);
        s.p = Vectors::from(&s.p.to_vec()[1..]);
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::AgentCount { .. }));
    }

    #[test]
    fn restore_refuses_fewer_velocities_than_positions() {
        let mut s = world().state().clone();
        s.p = Vectors::from(&s.p.to_vec()[1..]);
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::LengthMismatch { .. })));
    }

    #[test]
    fn restore_refuses_a_non_finite_position_or_velocity() {
        let mut s = world().state().clone();
        s.q.set(1, Vec3::new(f64::NAN, 0.0, 1.0));
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::NonFinite { field: "q", .. })));
        let mut s = world().state().clone();
        s.target.p = Vec3::new(0.0, f64::INFINITY, 0.0);
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::NonFinite { field: "p", .. })));
    }

    #[test]
    fn restore_refuses_a_non_finite_frame_or_dissipated_energy() {
        let mut s = world().state().clone();
        s.frame[2].x = f64::NAN;
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::NonFinite { .. })));
        let mut s = world().state().clone();
        s.dissipated = f64::INFINITY;
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::NonFinite { .. })));
    }

    #[test]
    fn restore_refuses_a_zero_position_on_the_sphere() {
        let mut s = world().state().clone();
        s.q.set(0, Vec3::zeros());
        refused(s, Vec3::zeros(), |e| matches!(e, WorldError::State(StateError::ZeroPosition { .. })));
    }

    #[test]
    fn restore_refuses_a_non_finite_held_input() {
        let s = world().state().clone();
        refused(s, Vec3::new(0.0, f64::NAN, 0.0), |e| matches!(e, WorldError::NonFiniteInput));
    }

    #[test]
    fn hold_input_refuses_a_non_finite_input_and_keeps_the_one_in_force() {
        let mut w = world();
        let u = Vec3::new(0.5, -0.25, 1.0);
        w.hold_input(u).unwrap();
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let err = w.hold_input(Vec3::new(0.0, 0.0, bad)).unwrap_err();
            assert!(matches!(err, WorldError::NonFiniteInput), "{err}");
            assert_eq!(w.held_input(), u);
        }
    }
}
