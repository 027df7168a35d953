//! The validated [`Scenario`], apart from the file's schema and the overrides (the parent
//! module) so that its fields are private to it alone: a scenario is built by the parsers here
//! and read through its accessors.

use super::*;

/// A scenario that cannot be used; every message names the key or flag to fix.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The TOML does not parse or does not fit the schema (unknown key, wrong type).
    #[error("{0}")]
    Syntax(String),
    /// A `--set` argument that is not `key=value`.
    #[error("--set {arg}: {reason}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        reason: String,
    },
    /// A key whose value is not allowed.
    #[error("{key}: {reason}")]
    Invalid {
        /// The scenario key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A bad model parameter.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// A body of a states file whose position is off the unit sphere, taken verbatim.
    #[error(
        "initial data: {body} has |q| = {norm}, off the unit sphere by more than {OFF_SPHERE_TOLERANCE:e}: \
         project the data with `initial = \"projected\"` (--set initial=projected), or keep them as they \
         are with `initial = \"raw\"`"
    )]
    OffSphere {
        /// `target` or `agent <i>`.
        body: String,
        /// Its |q|.
        norm: f64,
    },
    /// Bad initial data (its message is part of this one, so it is not also a `source`).
    #[error("initial data: {0}")]
    State(StateError),
    /// Bad run settings.
    #[error(transparent)]
    World(#[from] WorldError),
    /// No worker thread ([`Scenario::with_execution`]).
    #[error("a run needs at least 1 worker thread")]
    Threads,
    /// More agents than the memory the caller allows can hold.
    #[error("{n} agents need about {} of memory, and {} is available: use fewer agents (random.n or [data])", gib(*needed), gib(*available))]
    TooLarge {
        /// The number of agents.
        n: u64,
        /// The estimate of [`memory_estimate`].
        needed: u64,
        /// The caller's budget.
        available: u64,
    },
    /// More agents in one part of a split run ([`Scenario::parse_part`]) than its share of the
    /// memory can hold.
    #[error(
        "part {index} of {parts} holds {n} of the {total} agents and needs about {} of memory{}, and {} is \
         available to it: {}",
        gib(*needed),
        if *whole_data && !*whole_state { " (its initial data are read whole before they are cut: use [random] data to draw a part's alone)" } else { "" },
        gib(*available),
        if *whole_state {
            "every part of a model whose agents each sum over all the others (a pairwise kernel, psi ≠ 0) holds the \
             whole state; use fewer parts (ranks) on each host, or fewer agents"
        } else {
            "use more parts (ranks), fewer of them on each host, or fewer agents"
        }
    )]
    PartTooLarge {
        /// The part's index.
        index: usize,
        /// The number of parts.
        parts: usize,
        /// Its agents.
        n: u64,
        /// The run's agents.
        total: u64,
        /// The estimate of [`memory_estimate`] for its agents.
        needed: u64,
        /// The part's budget.
        available: u64,
        /// The initial data are whole in memory before they are cut (`[data]`, a states file).
        whole_data: bool,
        /// Every part holds the whole state ([`Part::whole_state`]).
        whole_state: bool,
    },
}

impl From<StateError> for ScenarioError {
    fn from(e: StateError) -> Self {
        ScenarioError::State(e)
    }
}

/// A validated scenario: everything a run needs, nothing read from raw keys afterwards. It is
/// parsed once ([`Scenario::parse`] and its kin) and sealed: its fields are read through
/// accessors, and the one change a caller may make, how the run is executed
/// ([`Scenario::with_execution`]), is checked again, so that a scenario that exists is a
/// validated one.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The file after overrides.
    file: ScenarioFile,
    /// The canonical TOML text of `file`.
    toml: String,
    model: Model,
    /// Of a scenario parsed for one part of a split run, the target and that part's agents only.
    initial: State,
    part: Option<Part>,
    start_step: u64,
    step: StepConfig,
    until_step: u64,
    every_steps: u64,
    fit_window: [f64; 2],
}

impl Scenario {
    /// Parses a scenario, applies `--set` overrides, and validates everything. `init`, a step
    /// recorded in a states CSV ([`crate::records::read_step`]), replaces the scenario's own
    /// initial data, and the run resumes at its step.
    pub fn parse(text: &str, overrides: &[String], init: Option<RecordedStep>) -> Result<Self, ScenarioError> {
        Self::parse_within(text, overrides, init, u64::MAX)
    }

    /// [`Scenario::parse`], refusing with [`ScenarioError::TooLarge`] (before allocating the
    /// agents) a scenario whose [`memory_estimate`] exceeds `memory` bytes.
    pub fn parse_within(
        text: &str,
        overrides: &[String],
        init: Option<RecordedStep>,
        memory: u64,
    ) -> Result<Self, ScenarioError> {
        Self::parse_holding(text, overrides, init, memory, Holding::Whole)
    }

    /// [`Scenario::parse_within`] for part `index` of a run split into `parts` (`sim-mpi`, one
    /// part per rank): `initial` holds the target and the agents [`Part::of_model`] holds, for
    /// the mean field its own only (random data are drawn for those agents alone, by jumping
    /// the generator over the others' draws; `[data]` and `init` are checked whole, then cut),
    /// `memory` bounds that part's estimate ([`ScenarioError::PartTooLarge`]: of the agents it
    /// holds for random data, of the whole run's for data that are whole in memory first), and
    /// [`Scenario::world_part`] builds its world, where the run settings are checked.
    ///
    /// # Panics
    ///
    /// If `index >= parts`.
    pub fn parse_part(
        text: &str,
        overrides: &[String],
        init: Option<RecordedStep>,
        memory: u64,
        parts: usize,
        index: usize,
    ) -> Result<Self, ScenarioError> {
        assert!(index < parts, "part {index} of {parts}");
        Self::parse_holding(text, overrides, init, memory, Holding::Part { parts, index })
    }

    fn parse_holding(
        text: &str,
        overrides: &[String],
        init: Option<RecordedStep>,
        memory: u64,
        holding: Holding,
    ) -> Result<Self, ScenarioError> {
        let syntax = |e: toml::de::Error| ScenarioError::Syntax(e.to_string());
        let mut table: toml::Table = toml::from_str(text).map_err(syntax)?;
        apply_overrides(&mut table, overrides)?;
        let toml = toml::to_string(&table).map_err(|e| ScenarioError::Syntax(e.to_string()))?;
        // Schema errors point at the file's own line and key. The overrides were checked key by
        // key, so what the overridden text still gets wrong is the file's: its error as written,
        // unless an override cured that one and another remains (then without a line).
        let as_written = toml::from_str::<ScenarioFile>(text);
        let file: ScenarioFile = match as_written {
            Ok(file) if overrides.is_empty() => file,
            as_written => match (table.clone().try_into::<ScenarioFile>(), as_written) {
                (Ok(file), _) => file,
                (Err(e), Err(written)) if e.message() == written.message() => return Err(syntax(written)),
                // Without a line, but with the key's path (`missing field `seed` in `random``).
                (Err(e), _) => {
                    let e = e.to_string().trim().replace('\n', " ");
                    return Err(ScenarioError::Syntax(format!("{e} (the file with the overrides applied)")));
                }
            },
        };
        let n = match (&init, &file.data, &file.random) {
            (Some(ext), _, _) => ext.agents.len() as u64,
            (None, Some(d), _) => d.q.len() as u64,
            (None, None, Some(r)) => r.n as u64,
            (None, None, None) => 0,
        };
        let part = match holding {
            Holding::Whole => {
                let needed = memory_estimate(n);
                if needed > memory {
                    return Err(ScenarioError::TooLarge { n, needed, available: memory });
                }
                None
            }
            Holding::Part { parts, index } => {
                // A count of agents that needs more than an address space is refused above.
                let n = usize::try_from(n).unwrap_or(usize::MAX);
                let part =
                    Part::in_chunks(n, chunk_for(n, cooperation(file.kernel, file.beta), file.psi), parts, index);
                let held = part.held.len() as u64;
                // Data from a file are whole on every part until they are cut (only random data
                // are drawn for the part alone): such a part needs the whole run's estimate.
                let whole_data = init.is_some() || file.data.is_some();
                let needed = match part.whole_state {
                    // The whole run, and the exchange's buffer of every part's agents.
                    true => {
                        memory_estimate(n as u64).saturating_add((n as u64).saturating_mul(REPLICA_BYTES_PER_AGENT))
                    }
                    false => memory_estimate(if whole_data { n as u64 } else { held }),
                };
                if needed > memory {
                    return Err(ScenarioError::PartTooLarge {
                        index,
                        parts,
                        n: held,
                        total: n as u64,
                        needed,
                        available: memory,
                        whole_data,
                        whole_state: part.whole_state,
                    });
                }
                Some(part)
            }
        };
        Self::from_file(file, toml, init, part)
    }

    fn from_file(
        file: ScenarioFile,
        toml: String,
        init: Option<RecordedStep>,
        part: Option<Part>,
    ) -> Result<Self, ScenarioError> {
        check_finite(&file)?;
        let dt = file.dt;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ScenarioError::Invalid { key: "dt", reason: format!("must be a finite number > 0, got {dt}") });
        }
        let until_step = steps_of("until", file.until, dt, true)?;
        let every_steps = steps_of("every", file.every, dt, false)?;

        // Random data of a part are drawn for its agents only; other data are whole in memory
        // already, so they are checked whole (errors name the agent by its index in the run)
        // and then cut to the part.
        let drawn_for =
            part.as_ref().filter(|p| init.is_none() && file.data.is_none() && !p.whole_state).map(|p| p.held.clone());
        let (mode, start_step, target, agents) = match init {
            Some(ext) => {
                // Taken verbatim by default, so they must be on the sphere already.
                if file.initial.is_none() && file.model == GeometryKey::Sphere {
                    check_on_sphere(&ext.target, &ext.agents)?;
                }
                let mode = file.initial.unwrap_or(InitialKey::Raw);
                (mode, ext.step, ext.target, ext.agents)
            }
            None => {
                let (target, agents) = scenario_data(&file, drawn_for.clone())?;
                (file.initial.unwrap_or(InitialKey::Projected), 0, target, agents)
            }
        };
        let mode = match mode {
            InitialKey::Projected => InitialMode::Projected,
            InitialKey::Raw => InitialMode::Raw,
        };
        let (q, p) = agents.iter().map(|b| (b.q, b.p)).unzip();
        let (initial, n) = match (&part, drawn_for) {
            (None, _) => {
                let initial = State::new(target, q, p, mode)?;
                let n = initial.n();
                (initial, n)
            }
            (Some(_), Some(_)) => {
                let n = file.random.as_ref().map_or(0, |r| r.n);
                (State::of_part(target, q, p, mode)?, n)
            }
            (Some(part), None) => {
                let whole = State::new(target, q, p, mode)?;
                // What World::part checks of the part, checked of the whole, so that an error
                // names the agent by its index in the run, as the whole run's check does.
                whole.validate(file.model == GeometryKey::Sphere).map_err(|e| ScenarioError::World(e.into()))?;
                let n = whole.n();
                (if part.whole_state { whole } else { whole.with_agents(part.held.clone()) }, n)
            }
        };

        let model = Model::new(model_spec(&file, n)?)?;
        debug_assert!(part.as_ref().is_none_or(|p| *p == Part::of_model(&model, p.parts, p.index)));
        let step =
            StepConfig { dt, projection: file.projection, threads: 1, vector_unit: None, schedule: Default::default() };
        let fit_window = match file.fit_window {
            Some(w) if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) => {
                return Err(ScenarioError::Invalid {
                    key: "fit_window",
                    reason: format!("must be [t0, t1] with t0 < t1, got {w:?}"),
                })
            }
            Some(w) => w,
            // Empty for a run of length 0: the fit then reports that it has no samples.
            None => [0.2 * file.until, 0.75 * file.until],
        };
        let scenario =
            Scenario { file, toml, model, initial, part, start_step, step, until_step, every_steps, fit_window };
        // Check the run settings against the model once, here, rather than at first use (a
        // part's world, which needs its peers, checks them when it is built).
        if scenario.part.is_none() {
            scenario.world()?;
        }
        Ok(scenario)
    }

    /// The scenario's short name (`name`).
    pub fn name(&self) -> &str {
        &self.file.name
    }

    /// What the scenario reproduces (`description`).
    pub fn description(&self) -> &str {
        &self.file.description
    }

    /// The canonical TOML text of the scenario after overrides (journals store it; parsed again
    /// it gives the same scenario).
    pub fn toml(&self) -> &str {
        &self.toml
    }

    /// The validated model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The initial state (treated per `initial`); of a scenario parsed for one part of a split
    /// run ([`Scenario::parse_part`]), the target and that part's agents only.
    pub fn initial(&self) -> &State {
        &self.initial
    }

    /// The part of a split run whose agents [`Scenario::initial`] holds, if it was parsed for one.
    pub fn part(&self) -> Option<&Part> {
        self.part.as_ref()
    }

    /// The step at which the run starts (non-zero when resumed from a states CSV).
    pub fn start_step(&self) -> u64 {
        self.start_step
    }

    /// The integration settings a world of this scenario is built with.
    pub fn step_config(&self) -> StepConfig {
        self.step
    }

    /// The end time of a headless run (`until`), as written.
    pub fn until(&self) -> f64 {
        self.file.until
    }

    /// The last step of a headless run (`until / dt`).
    pub fn until_step(&self) -> u64 {
        self.until_step
    }

    /// Steps between output rows (`every / dt`, at least 1).
    pub fn every_steps(&self) -> u64 {
        self.every_steps
    }

    /// The decay-fit window `[t0, t1]`.
    pub fn fit_window(&self) -> [f64; 2] {
        self.fit_window
    }

    /// The amplitude `a` of the periodic target law, also when the target is driven otherwise
    /// (a client can drive that law).
    pub fn target_amplitude(&self) -> f64 {
        self.file.a
    }

    /// The same scenario executed on `threads` worker threads (1: serial), on `vector_unit`
    /// (`None`: the CPU's best) and on `schedule`; none of them changes the bits. Checked as a
    /// world checks them: at least one thread, a unit this CPU has
    /// ([`WorldError::VectorUnit`]), a schedule the model can run
    /// ([`WorldError::ScheduleNotForModel`]).
    pub fn with_execution(
        mut self,
        threads: usize,
        vector_unit: Option<VectorUnit>,
        schedule: Schedule,
    ) -> Result<Self, ScenarioError> {
        if threads == 0 {
            return Err(ScenarioError::Threads);
        }
        let step = StepConfig { threads, vector_unit, schedule, ..self.step };
        check_config(&self.model, &step)?;
        self.step = step;
        Ok(self)
    }

    /// A fresh world at the scenario's start (of the whole run: a scenario parsed for one part
    /// is refused, [`WorldError::WrongPart`]).
    pub fn world(&self) -> Result<World, WorldError> {
        if let Some(part) = &self.part {
            return Err(WorldError::WrongPart { parsed: (part.index, part.parts), built: (0, 1) });
        }
        World::at_step(self.model.clone(), self.initial.clone(), self.step, self.start_step)
    }

    /// The part `peers` stands for of a run split across processes, at the scenario's start
    /// ([`World::part`]): the target and that part's agents, cut from the whole initial state,
    /// or, of a scenario parsed for that part ([`Scenario::parse_part`]), its own.
    pub fn world_part(&self, peers: std::sync::Arc<dyn crate::Peers>) -> Result<World, WorldError> {
        let state = match &self.part {
            Some(part) if (part.index, part.parts) == (peers.part(), peers.parts()) => self.initial.clone(),
            Some(part) => {
                return Err(WorldError::WrongPart {
                    parsed: (part.index, part.parts),
                    built: (peers.part(), peers.parts()),
                })
            }
            None => {
                let part = Part::of_model(&self.model, peers.parts(), peers.part());
                if part.whole_state {
                    self.initial.clone()
                } else {
                    self.initial.with_agents(part.held)
                }
            }
        };
        World::part(self.model.clone(), state, self.step, self.start_step, peers)
    }
}
