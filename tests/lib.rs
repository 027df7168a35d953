//! Helpers for the end-to-end tests: find the workspace's binaries, give each test its own
//! folder, and run a command with a watchdog so that no test can hang.
//!
//! The binaries are built by `cargo build --workspace --bins` (README's test command does that
//! before `cargo test`); they sit next to the test executable's `deps/` folder.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The path of a workspace binary in the same profile folder as this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/<test>");
    let path = dir.join(name);
    assert!(path.exists(), "{} is missing: run `cargo build --workspace --bins` first", path.display());
    path
}

/// A fresh, empty folder for one test under the target directory, removed on drop.
pub struct TestDir(PathBuf);

impl TestDir {
    /// A folder named after the test.
    pub fn new(test: &str) -> Self {
        let exe = std::env::current_exe().expect("the test knows its own path");
        let root = exe.parent().and_then(Path::parent).expect("target/<profile>").join("e2e");
        let dir = root.join(format!("{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create the test folder");
        TestDir(dir)
    }

    /// A path inside the folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Runs `cmd` to completion, killing it if it outlives `limit` (a watchdog, not a timing
/// assertion: the test then fails with the command's name).
pub fn run_with_watchdog(cmd: &mut Command, limit: Duration) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn the command");
    let start = Instant::now();
    loop {
        match child.try_wait().expect("poll the child") {
            Some(_) => return child.wait_with_output().expect("collect the output"),
            None if start.elapsed() > limit => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("watchdog: {cmd:?} still running after {limit:?}");
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}
