//! Parallel code gives the same bits as serial code, and every vector unit the same bits as the
//! baseline, on every path.

use sim_core::{scenario, InitialMode, Scenario, Schedule, State, StateParts, VectorUnit};

/// The `large-random` scenario with `overrides` (`key=value`).
fn large_random(overrides: &[&str]) -> Scenario {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::parse(scenario::builtin("large-random").unwrap(), &o, None).unwrap()
}

fn run(overrides: &[&str], threads: usize, steps: u64) -> (u64, sim_core::State) {
    run_on(overrides, threads, None, steps)
}

fn run_on(overrides: &[&str], threads: usize, unit: Option<VectorUnit>, steps: u64) -> (u64, sim_core::State) {
    run_with(overrides, threads, unit, Schedule::Auto, steps)
}

fn run_with(
    overrides: &[&str],
    threads: usize,
    unit: Option<VectorUnit>,
    schedule: Schedule,
    steps: u64,
) -> (u64, sim_core::State) {
    let sc = large_random(overrides).with_execution(threads, unit, schedule).unwrap();
    let mut world = sc.world().unwrap();
    assert_eq!(world.vector_unit(), unit.unwrap_or_else(VectorUnit::best));
    if schedule != Schedule::Auto {
        assert_eq!(world.schedule(), schedule);
    }
    world.step_n(steps);
    (world.state_hash(), world.state().clone())
}

#[test]
fn thread_count_does_not_change_a_bit() {
    for (overrides, steps) in [
        (vec!["random.n=5000"], 20),
        (vec!["random.n=5000", "law=paper", "projection=true"], 20),
        (vec!["random.n=2100", "kernel=cucker-smale", "beta=0.5"], 3),
        // The pairs taken at once on AVX-512 (model::pairs): anti-diagonals of 1 to 11 tasks.
        (vec!["random.n=700", "kernel=cucker-smale", "beta=0.3"], 2),
        (vec!["random.n=1500", "psi=1.0", "k0=10.0"], 3),
        (vec!["random.n=3000", "model=flat", "law=target", "psi=0.5"], 20),
    ] {
        let serial = run(&overrides, 1, steps);
        for threads in [2, 3] {
            let parallel = run(&overrides, threads, steps);
            assert_eq!(parallel.0, serial.0, "{overrides:?}: hash with {threads} threads");
            assert_eq!(parallel.1, serial.1, "{overrides:?}: state with {threads} threads");
        }
    }
}

#[test]
fn vector_units_do_not_change_a_bit() {
    let units: Vec<VectorUnit> = VectorUnit::available().collect();
    eprintln!("vector units on this CPU: {units:?}");
    // Every specialised loop (law × radial feedback), block boundaries (N = 300: blocks of 64) and a
    // remainder that fills no full vector (N = 7).
    for overrides in [
        vec!["random.n=300"],
        vec!["random.n=300", "law=paper", "k0=10.0"],
        vec!["random.n=300", "law=none"],
        vec!["random.n=300", "law=none", "k0=3.0"],
        vec!["random.n=300", "law=paper"],
        vec!["random.n=7", "k0=1.0"],
        // Pairwise kernels: the pairs at once (a short last tile, a short last super-tile) on
        // AVX-512 at both β and on AVX2 at β = 0.3, the tiles of 8 agents on AVX2 at β = ½; the
        // square root and the power, with flocking.
        vec!["random.n=300", "kernel=cucker-smale", "beta=0.3"],
        vec!["random.n=37", "kernel=cucker-smale", "beta=0.5", "psi=0.5"],
    ] {
        let baseline = run_on(&overrides, 1, Some(VectorUnit::Baseline), 20);
        for &unit in &units {
            let other = run_on(&overrides, 1, Some(unit), 20);
            assert_eq!(other.0, baseline.0, "{overrides:?}: hash on {unit}");
            assert_eq!(other.1, baseline.1, "{overrides:?}: state on {unit}");
        }
    }
}

#[test]
fn the_streaming_schedule_gives_the_bits_of_the_stage_passes() {
    // Several chunks with a short last one and a short last block; every law, the radial
    // feedback, projection, and an external input held over the step.
    for overrides in [
        vec!["random.n=2500"],
        vec!["random.n=2100", "law=paper", "k0=2.0", "projection=true"],
        vec!["random.n=1100", "law=none", "target_law=external"],
        vec!["random.n=5"],
    ] {
        let stages = run_with(&overrides, 1, Some(VectorUnit::Baseline), Schedule::Stages, 15);
        for (threads, unit) in [(1, None), (2, None), (3, Some(VectorUnit::Baseline))] {
            let streaming = run_with(&overrides, threads, unit, Schedule::Streaming, 15);
            assert_eq!(streaming.0, stages.0, "{overrides:?}: hash, {threads} threads, {unit:?}");
            assert_eq!(streaming.1, stages.1, "{overrides:?}: state, {threads} threads, {unit:?}");
        }
    }
    // Large N streams by default, small N does not.
    let world = |n: usize| large_random(&[&format!("random.n={n}")]).world().unwrap();
    assert_eq!(world(sim_core::STREAMING_FROM).schedule(), Schedule::Streaming);
    assert_eq!(world(1000).schedule(), Schedule::Stages);
}

#[test]
fn the_streaming_schedule_is_refused_where_agents_couple_otherwise() {
    for overrides in [vec!["kernel=cucker-smale"], vec!["psi=1.0"], vec!["model=flat", "law=target"]] {
        let err = large_random(&overrides).with_execution(1, None, Schedule::Streaming).unwrap_err().to_string();
        assert!(err.contains("streaming schedule needs"), "{overrides:?}: {err}");
    }
}

#[test]
fn the_hash_computed_inside_the_step_is_the_state_hash() {
    for (overrides, schedule, threads) in [
        (vec!["random.n=3000"], Schedule::Stages, 1),
        (vec!["random.n=3000"], Schedule::Stages, 2),
        (vec!["random.n=2500", "law=paper"], Schedule::Streaming, 2),
        (vec!["random.n=2500", "projection=true"], Schedule::Streaming, 1),
        (vec!["random.n=300", "kernel=cucker-smale"], Schedule::Stages, 2),
        (vec!["random.n=3000", "model=flat", "law=target"], Schedule::Stages, 3),
    ] {
        let sc = large_random(&overrides).with_execution(threads, None, schedule).unwrap();
        let mut world = sc.world().unwrap();
        world.hash_every_step(true);
        for step in 0..5 {
            let fresh = sim_core::hash::state_hash(world.state());
            assert_eq!(world.state_hash(), fresh, "{overrides:?} {schedule:?} {threads} threads, step {step}");
            world.step();
        }
        // A restored state is hashed afresh, not from the last step's chunks.
        let state = world.state().clone();
        let mut parts = state.to_parts();
        parts.q[0] *= 2.0;
        let moved = State::from_parts(parts, InitialMode::Raw).unwrap();
        world.restore(moved.clone(), 7, sim_core::Vec3::zeros()).unwrap();
        assert_eq!(world.state_hash(), sim_core::hash::state_hash(&moved), "{overrides:?}: restored");
    }
}

#[test]
fn the_positions_summed_in_a_steps_last_pass_are_the_next_steps_sum() {
    // The last pass sums the new positions for the next step's first mean. A world that restores
    // its own state before every step has forgotten them and sums them afresh; a world given
    // another state must not step it with the old sum.
    for (overrides, threads) in [
        (vec!["random.n=2500"], 2),
        (vec!["random.n=2100", "law=paper", "projection=true"], 1),
        (vec!["random.n=3000", "model=flat", "law=target"], 3),
        (vec!["random.n=705", "psi=1.0", "k0=10.0"], 2), // chunks of 11, the last of 1
    ] {
        let sc = large_random(&overrides).with_execution(threads, None, Schedule::Auto).unwrap();
        let mut carried = sc.world().unwrap();
        let mut afresh = sc.world().unwrap();
        carried.step_n(6);
        for _ in 0..6 {
            afresh.restore(afresh.state().clone(), afresh.step_index(), afresh.held_input()).unwrap();
            afresh.step();
        }
        assert_eq!(carried.state(), afresh.state(), "{overrides:?}: carried against afresh");

        let mut parts = carried.state().to_parts();
        parts.q[0] *= 2.0;
        let moved = State::from_parts(parts, InitialMode::Raw).unwrap();
        let mut new = sc.world().unwrap();
        for w in [&mut carried, &mut new] {
            w.restore(moved.clone(), 6, sim_core::Vec3::zeros()).unwrap();
            w.step_n(2);
        }
        assert_eq!(carried.state(), new.state(), "{overrides:?}: a restored state stepped with its own sum");
    }
}

#[test]
fn the_state_hash_sees_a_single_bit() {
    let (h, state) = run(&["random.n=3000"], 2, 1);
    // `h` came from a world on 2 threads; the serial hash agrees.
    assert_eq!(sim_core::hash::state_hash(&state), h);
    let hash_of = |parts: StateParts| sim_core::hash::state_hash(&State::from_parts(parts, InitialMode::Raw).unwrap());
    assert_eq!(hash_of(state.to_parts()), h, "to_parts and from_parts keep every bit");
    for i in [0, 1023, 1024, 2999] {
        let mut parts = state.to_parts();
        parts.p[i].y = f64::from_bits(parts.p[i].y.to_bits() ^ 1);
        assert_ne!(hash_of(parts), h, "a flipped bit of agent {i}");
    }
    // Swapping two agents is a different state too.
    let mut parts = state.to_parts();
    parts.q.swap(5, 2000);
    assert_ne!(hash_of(parts), h);
}
