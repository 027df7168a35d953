//! End-to-end tests: the binaries run as processes, as a user runs them.

// `sim-server run`: headless runs, their files and their errors.
mod headless;
// `sim-server sweep`: a grid of headless runs into one table.
mod sweep;
// `sim-server serve` with real iceoryx2 ports: snapshots, commands, control, journal, faults.
mod serve;
// The golden manifest's bits from the binary under glibc's CPU-feature masks and every vector unit.
mod cross_cpu;
// Server and client processes together: the paper's claims, determinism, faults, figures.
mod processes;
// Readers of the light streams: `sim-monitor --thin`, streams not published, the end of a run.
mod readers;
// Faults a user causes: job control, stray signals, eviction, the soak.
mod faults;
// A journal on a full disk (a tmpfs the test mounts as root).
mod full_disk;
// Inputs refused at the command line and output cut short (`| head`): never a panic.
mod inputs;
// What a new user meets first: help texts, the end of a run, an interrupted demo.
mod first_contact;
// The soak's engine, shared with `benches`' long soak (`cargo bench --bench soak`).
#[path = "../soak/engine.rs"]
mod soak;
