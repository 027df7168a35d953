//! The long soak: `cargo build --release --workspace --bins && cargo bench -p spheretrack-tests
//! --bench soak -- --seconds 60 [--seed S]`. Prints the figures for BENCHMARKS.md. Run by
//! `cargo test --benches` (without `--bench`), it soaks for 3 seconds as a check.
#![allow(clippy::print_stdout, reason = "a benchmark prints its figures")]

mod engine;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned();
    let benching = args.iter().any(|a| a == "--bench");
    let seconds: f64 = match value("--seconds") {
        Some(s) => s.parse().expect("--seconds takes a number"),
        None if benching => 60.0,
        None => 3.0,
    };
    let seed: u64 = value("--seed").map_or(1, |s| s.parse().expect("--seed takes an integer"));
    let start = std::time::Instant::now();
    let report = engine::run("soak_bench", seconds, seed);
    println!("soak of {seconds} s (seed {seed}), {:.1} s in all: {report}", start.elapsed().as_secs_f64());
}
