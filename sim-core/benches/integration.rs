//! Integration throughput: RK4 steps of the mean-field and the kernel paths, serial and on two
//! threads, the two schedules at large N, and the cost of the state hash. Seeded (`large-random`), sized for a few minutes on
//! 2 cores; `cargo test --benches` (or `cargo bench -- --test`) runs each once as a check.
//!
//!     cargo bench -p sim-core --bench integration
//!
//! Throughput is in agent-steps (mean field, hash) or pair evaluations (kernel: β = 0.5, a square
//! root per pair; kernel_beta: β = 0.3, an exp and a log) per second.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sim_core::{scenario, Scenario, Schedule, World};
use std::hint::black_box;
use std::time::Duration;

fn world(n: usize, threads: usize, extra: &[&str]) -> World {
    world_on(n, threads, extra, Schedule::Auto)
}

fn world_on(n: usize, threads: usize, extra: &[&str], schedule: Schedule) -> World {
    let mut o = vec![format!("random.n={n}")];
    o.extend(extra.iter().map(|s| s.to_string()));
    let sc = Scenario::parse(scenario::builtin("large-random").expect("built-in"), &o, None).expect("valid");
    let sc = sc.with_execution(threads, None, schedule).expect("valid");
    let mut w = sc.world().expect("world");
    w.step();
    w
}

fn mean_field(c: &mut Criterion) {
    let mut g = c.benchmark_group("mean_field_step");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    for n in [6usize, 1_000, 10_000, 100_000, 1_000_000] {
        g.sample_size(if n >= 100_000 { 10 } else { 30 });
        g.throughput(Throughput::Elements(n as u64));
        for threads in [1, 2] {
            let mut w = world(n, threads, &[]);
            g.bench_with_input(BenchmarkId::new(format!("{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
        }
    }
    g.finish();
}

fn schedules(c: &mut Criterion) {
    let mut g = c.benchmark_group("mean_field_schedule");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(10);
    for n in [10_000usize, 100_000, 1_000_000] {
        g.throughput(Throughput::Elements(n as u64));
        for threads in [1, 2] {
            for (name, schedule) in [("stages", Schedule::Stages), ("streaming", Schedule::Streaming)] {
                let mut w = world_on(n, threads, &[], schedule);
                g.bench_with_input(BenchmarkId::new(format!("{name}_{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
            }
        }
    }
    g.finish();
}

fn kernel(c: &mut Criterion) {
    let mut g = c.benchmark_group("kernel_step");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(4)).sample_size(10);
    for n in [100usize, 1_000, 10_000] {
        // Four stages, each summing over the N - 1 other agents of every agent.
        g.throughput(Throughput::Elements((4 * n * (n - 1)) as u64));
        for threads in [1, 2] {
            let mut w = world(n, threads, &["kernel=cucker-smale", "beta=0.5"]);
            g.bench_with_input(BenchmarkId::new(format!("{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
        }
    }
    g.finish();
}

/// The kernel with a β whose power is not a square root (`exp(β ln x)` per pair).
fn kernel_beta(c: &mut Criterion) {
    let mut g = c.benchmark_group("kernel_step_beta");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(4)).sample_size(10);
    for n in [100usize, 1_000] {
        g.throughput(Throughput::Elements((4 * n * (n - 1)) as u64));
        for threads in [1, 2] {
            let mut w = world(n, threads, &["kernel=cucker-smale", "beta=0.3"]);
            g.bench_with_input(BenchmarkId::new(format!("{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
        }
    }
    g.finish();
}

fn hash(c: &mut Criterion) {
    let mut g = c.benchmark_group("state_hash");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2)).sample_size(20);
    let n = 100_000;
    g.throughput(Throughput::Elements(n as u64));
    for threads in [1, 2] {
        let w = world(n, threads, &[]);
        g.bench_with_input(BenchmarkId::new(format!("{threads}t"), n), &n, |b, _| b.iter(|| black_box(w.state_hash())));
        // The server's way: hashed inside the step's last pass; against the step alone.
        let mut w = world(n, threads, &[]);
        g.bench_with_input(BenchmarkId::new(format!("step_{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
        w.hash_every_step(true);
        g.bench_with_input(BenchmarkId::new(format!("step_hashed_{threads}t"), n), &n, |b, _| {
            b.iter(|| {
                w.step();
                black_box(w.state_hash())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, mean_field, schedules, kernel, kernel_beta, hash);
criterion_main!(benches);
