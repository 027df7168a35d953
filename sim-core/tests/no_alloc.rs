//! The step allocates nothing: a counting global allocator watches `World::step`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn stepping_allocates_nothing_on_any_path() {
    for overrides in [
        vec![],
        vec!["kernel=cucker-smale", "beta=0.5"],
        vec!["kernel=cucker-smale", "beta=0.3"],
        vec!["psi=1.0", "k0=10.0", "projection=true"],
        vec!["model=flat", "law=target", "psi=1.0"],
        vec!["target_law=external"],
    ] {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let text = sim_core::scenario::builtin("paper-complete-exact").unwrap();
        let mut world = sim_core::Scenario::parse(text, &o, None).unwrap().world().unwrap();
        world.step();
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        world.step_n(100);
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(after, before, "{overrides:?}: {} allocations in 100 steps", after - before);
    }
    // The streaming schedule.
    let text = sim_core::scenario::builtin("paper-complete-exact").unwrap();
    let sc = sim_core::Scenario::parse(text, &[], None).unwrap();
    let sc = sc.with_execution(1, None, sim_core::Schedule::Streaming).unwrap();
    let mut world = sc.world().unwrap();
    world.step();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    world.step_n(100);
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(after, before, "streaming: {} allocations in 100 steps", after - before);
    // The parallel path: several chunks on a team of threads, plus the state hash; and the
    // pairwise sums at once, a team loop per anti-diagonal.
    for overrides in [vec!["random.n=5000"], vec!["random.n=300", "kernel=cucker-smale", "beta=0.3"]] {
        parallel_steps_allocate_nothing(&overrides);
    }
}

fn parallel_steps_allocate_nothing(overrides: &[&str]) {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let text = sim_core::scenario::builtin("large-random").unwrap();
    let sc = sim_core::Scenario::parse(text, &o, None).unwrap();
    let sc = sc.with_execution(2, None, sim_core::Schedule::Auto).unwrap();
    let mut world = sc.world().unwrap();
    // Warm up through both of a worker's waits: spinning between steps, and asleep after a
    // pause (a thread's first sleep sets up what it parks on, once; under load the first one
    // could otherwise fall inside the count).
    for i in 0..30 {
        world.step();
        let _ = world.state_hash();
        if i % 10 == 9 {
            std::thread::sleep(std::time::Duration::from_millis(3));
        }
    }
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for i in 0..100 {
        world.step();
        let _ = world.state_hash();
        if i % 10 == 9 {
            // The workers fall asleep and are woken again: that allocates nothing either.
            std::thread::sleep(std::time::Duration::from_millis(3));
        }
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    // The team's jobs live on the caller's stack: the parallel path allocates nothing either.
    assert_eq!(after, before, "{overrides:?}, threads = 2: {} allocations in 100 steps", after - before);
}
