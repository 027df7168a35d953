//! Publishing cost: one snapshot (loan, fill, send, notify) against one `memcpy` of the same
//! bytes, and a server step with and without publishing and with a filtered-out tracing span.
//!
//!     cargo bench -p sim-server --bench publish
//!
//! Real iceoryx2 ports in this process, in a prefix of their own, with one subscriber that
//! drains every sample (as a monitor would).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sim_core::{scenario, Scenario, World};
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::{AgentState, Instance, Side, SnapshotHeader};
use std::hint::black_box;
use std::time::Duration;

fn world(n: usize, threads: usize) -> World {
    let sc = Scenario::parse(scenario::builtin("large-random").unwrap(), &[format!("random.n={n}")], None).unwrap();
    let sc = sc.with_execution(threads, None, sim_core::Schedule::Auto).unwrap();
    sc.world().unwrap()
}

struct Ports {
    publisher: sim_protocol::iceoryx2::port::publisher::Publisher<ipc::Service, [AgentState], SnapshotHeader>,
    subscriber: sim_protocol::iceoryx2::port::subscriber::Subscriber<ipc::Service, [AgentState], SnapshotHeader>,
    notifier: sim_protocol::iceoryx2::port::notifier::Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

fn ports(n: usize) -> Ports {
    set_log_level(LogLevel::Error);
    let instance = Instance::new(&format!("bench{n}"), Some(&format!("bench_{}_", std::process::id()))).unwrap();
    let node = instance.node("bench").unwrap();
    let service =
        sim_protocol::snapshot_service(&node, &instance, Side::Server(sim_protocol::Limits::default())).unwrap();
    let publisher = service.publisher_builder().initial_max_slice_len(n).max_loaned_samples(1).create().unwrap();
    let subscriber = service.subscriber_builder().create().unwrap();
    let notifier =
        sim_protocol::event_service(&node, &instance, "snapshot", Side::Server(sim_protocol::Limits::default()))
            .unwrap()
            .notifier_builder()
            .create()
            .unwrap();
    Ports { publisher, subscriber, notifier, _node: node }
}

fn publish(p: &Ports, w: &World) {
    let st = w.state();
    let header = SnapshotHeader { step: w.step_index(), n: st.n() as u64, ..Default::default() };
    // SAFETY: `export_agents` writes every slot, as the server does.
    unsafe {
        sim_protocol::publish_snapshot(&p.publisher, &p.notifier, header, st.n(), |slots| {
            w.export_agents(slots, |_, q, p| std::mem::MaybeUninit::new(AgentState { q: (*q).into(), p: (*p).into() }))
        })
    }
    .unwrap();
    // The subscriber takes the sample and returns it, as a monitor does.
    while let Ok(Some(s)) = p.subscriber.receive() {
        black_box(s.payload().len());
    }
}

fn snapshot_vs_memcpy(c: &mut Criterion) {
    let mut g = c.benchmark_group("publish_snapshot");
    g.warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2)).sample_size(30);
    for n in [6usize, 1_000, 100_000, 1_000_000] {
        let bytes = n * std::mem::size_of::<AgentState>();
        g.throughput(Throughput::Bytes(bytes as u64));
        let p = ports(n);
        for threads in [1, 2] {
            let w = world(n, threads);
            let id = BenchmarkId::new(format!("loan_fill_send_notify_{threads}t"), n);
            g.bench_with_input(id, &n, |b, _| b.iter(|| publish(&p, &w)));
        }
        let src = vec![1u8; bytes];
        let mut dst = vec![0u8; bytes];
        g.bench_with_input(BenchmarkId::new("memcpy", n), &n, |b, _| {
            b.iter(|| {
                dst.copy_from_slice(black_box(&src));
                black_box(&dst);
            })
        });
    }
    g.finish();
}

fn server_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("server_step");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(10);
    let n = 100_000;
    g.throughput(Throughput::Elements(n as u64));
    let p = ports(n);
    for threads in [1, 2] {
        let mut w = world(n, threads);
        g.bench_with_input(BenchmarkId::new(format!("step_{threads}t"), n), &n, |b, _| b.iter(|| w.step()));
        // As the server runs it: the hash computed inside the step, then the snapshot.
        let mut w = world(n, threads);
        w.hash_every_step(true);
        g.bench_with_input(BenchmarkId::new(format!("step_hash_publish_{threads}t"), n), &n, |b, _| {
            b.iter(|| {
                w.step();
                black_box(w.state_hash());
                publish(&p, &w);
            })
        });
    }
    g.finish();
}

fn tracing_span(c: &mut Criterion) {
    // The server's stage spans are at debug level; under the default `info` filter they are
    // compiled in but disabled. This measures what such a span costs around a step at N = 10⁴.
    let _ = tracing_subscriber::fmt().with_max_level(tracing::Level::INFO).with_writer(std::io::sink).try_init();
    let mut g = c.benchmark_group("tracing_overhead");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3)).sample_size(30);
    let n = 10_000;
    g.throughput(Throughput::Elements(n as u64));
    let mut w = world(n, 1);
    g.bench_with_input(BenchmarkId::new("step", n), &n, |b, _| b.iter(|| w.step()));
    g.bench_with_input(BenchmarkId::new("step_in_filtered_spans", n), &n, |b, _| {
        b.iter(|| {
            let _apply = tracing::debug_span!("apply").entered();
            drop(_apply);
            let _s = tracing::debug_span!("integrate").entered();
            w.step();
        })
    });
    g.finish();
}

criterion_group!(benches, snapshot_vs_memcpy, server_step, tracing_span);
criterion_main!(benches);
