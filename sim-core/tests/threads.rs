//! Parallel code gives the same bits as serial code, on every path.

use sim_core::{scenario, Scenario};

fn run(overrides: &[&str], threads: usize, steps: u64) -> (u64, sim_core::State) {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let mut sc = Scenario::parse(scenario::builtin("large-random").unwrap(), &o, None).unwrap();
    sc.step.threads = threads;
    let mut world = sc.world().unwrap();
    world.step_n(steps);
    (world.state_hash(), world.state().clone())
}

#[test]
fn thread_count_does_not_change_a_bit() {
    for (overrides, steps) in [
        (vec!["random.n=5000"], 20),
        (vec!["random.n=5000", "law=paper", "projection=true"], 20),
        (vec!["random.n=2100", "kernel=cucker-smale", "beta=0.5"], 3),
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
fn the_state_hash_sees_a_single_bit() {
    let (h, mut state) = run(&["random.n=3000"], 2, 1);
    let exec = sim_core::parallel::Exec::with_threads(2).unwrap();
    assert_eq!(sim_core::diagnostics::state_hash(&state, &exec), h);
    assert_eq!(sim_core::diagnostics::state_hash(&state, &sim_core::parallel::Exec::serial()), h);
    for i in [0, 1023, 1024, 2999] {
        let saved = state.p[i];
        state.p[i].y = f64::from_bits(state.p[i].y.to_bits() ^ 1);
        assert_ne!(sim_core::diagnostics::state_hash(&state, &exec), h, "a flipped bit of agent {i}");
        state.p[i] = saved;
    }
    // Swapping two agents is a different state too.
    state.q.swap(5, 2000);
    assert_ne!(sim_core::diagnostics::state_hash(&state, &exec), h);
}
