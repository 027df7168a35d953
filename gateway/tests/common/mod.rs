//! What the two-host tests share (`hosts.rs`, two prefixes on loopback; `machines.rs`,
//! simulated machines): the main workspace's binaries, the shipped Zenoh configs, `sim-ctl
//! status` read back, and a test's logs for a failure message.

use spheretrack_tests::TestDir;
use std::path::PathBuf;

/// A binary of the main workspace.
pub fn main_bin(name: &str) -> PathBuf {
    let dir = std::env::var_os("SPHERETRACK_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/debug"));
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace --bins` at the repository root first (or set SPHERETRACK_BIN_DIR)",
        path.display()
    );
    path
}

/// A Zenoh config shipped in `gateway/`.
pub fn shipped(file: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(file).to_string_lossy().into_owned()
}

/// The step of a `sim-ctl status` answer.
pub fn step_of(status: &str) -> u64 {
    status
        .split_whitespace()
        .skip_while(|w| *w != "step")
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no step in {status}"))
}

/// A file of the test's folder (a child's log, a recording), empty if it is not there.
pub fn read(dir: &TestDir, name: &str) -> String {
    std::fs::read_to_string(dir.path(name)).unwrap_or_default()
}

/// The last 40 lines of every log of the test, for a failure message (they say what happened;
/// a gateway's whole log can be long).
pub fn logs(dir: &TestDir) -> String {
    let mut out = String::new();
    if let Ok(entries) = std::fs::read_dir(dir.path("")) {
        let mut names: Vec<_> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        for n in names.iter().filter(|n| n.ends_with(".stderr") || n.ends_with(".stdout")) {
            let text = read(dir, n);
            let tail: Vec<&str> = text.lines().rev().take(40).collect();
            out += &format!("--- {n}\n{}\n", tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
        }
    }
    out
}
