//! Helpers for the end-to-end tests: find the workspace's binaries, give each test its own
//! folder, and run a command with a watchdog so that no test can hang.
//!
//! The binaries are built by `cargo build --workspace --bins` (README's test command does that
//! before `cargo test`, which builds the examples); they sit next to the test executable's
//! `deps/` folder, the examples in `examples/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The path of a workspace binary in the same profile folder as this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps/<test>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace --bins --examples` first (README's test command does)",
        path.display()
    );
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

/// A unique iceoryx2 prefix for one test, so parallel tests never see each other.
pub fn unique_prefix(test: &str) -> String {
    format!("st_{test}_{}_", std::process::id())
}

/// A child process that is killed and reaped on drop (on every exit path of a test). At once,
/// with SIGKILL: unlike `sim-demo`'s children, which are asked to stop first, a test's leftover
/// process is not waited for, and what a killed one leaves behind is for the server to clean up.
pub struct ChildGuard {
    /// The child.
    pub child: std::process::Child,
    name: String,
    /// Whether the child leads a process group of its own ([`ChildGuard::spawn_group`]),
    /// killed whole on drop.
    group: bool,
}

impl ChildGuard {
    /// Spawns `bin` with `args`, stdout and stderr captured to files in `dir`.
    pub fn spawn(dir: &TestDir, name: &str, bin_name: &str, args: &[&str]) -> Self {
        Self::spawn_path(dir, name, &bin(bin_name), args)
    }

    /// Spawns the program at `path` (a binary of another workspace, say) as [`ChildGuard::spawn`]
    /// does.
    pub fn spawn_path(dir: &TestDir, name: &str, path: &Path, args: &[&str]) -> Self {
        Self::start(dir, name, path, args, false)
    }

    /// Spawns the program at `path` as the leader of a process group of its own, as a shell
    /// starts a job: [`ChildGuard::signal_group`] then reaches it and its children, as Ctrl-C
    /// in a terminal does.
    pub fn spawn_group(dir: &TestDir, name: &str, path: &Path, args: &[&str]) -> Self {
        Self::start(dir, name, path, args, true)
    }

    fn start(dir: &TestDir, name: &str, path: &Path, args: &[&str], group: bool) -> Self {
        use std::os::unix::process::CommandExt;
        let out = std::fs::File::create(dir.path(&format!("{name}.stdout"))).expect("stdout file");
        let err = std::fs::File::create(dir.path(&format!("{name}.stderr"))).expect("stderr file");
        let mut cmd = Command::new(path);
        cmd.args(args).env("RUST_LOG", "info").stdout(out).stderr(err);
        if group {
            cmd.process_group(0);
        }
        let child = cmd.spawn().unwrap_or_else(|e| panic!("spawn {}: {e}", path.display()));
        ChildGuard { child, name: name.to_string(), group }
    }

    /// Sends a signal (SIGTERM = 15, SIGKILL = 9, SIGINT = 2).
    pub fn signal(&self, sig: i32) {
        let status = Command::new("kill").arg(format!("-{sig}")).arg(self.child.id().to_string()).status();
        assert!(status.is_ok_and(|s| s.success()), "kill -{sig} {}", self.name);
    }

    /// Sends a signal to the child's whole process group (a child of
    /// [`ChildGuard::spawn_group`]), as a terminal sends Ctrl-C to its foreground job.
    pub fn signal_group(&self, sig: i32) {
        assert!(self.group, "{} leads no process group of its own", self.name);
        let group = format!("-{}", self.child.id());
        let status = Command::new("kill").arg(format!("-{sig}")).arg("--").arg(&group).status();
        assert!(status.is_ok_and(|s| s.success()), "kill -{sig} -- {group} ({})", self.name);
    }

    /// Whether any process of the child's group is still there (zombies included).
    pub fn group_alive(&self) -> bool {
        let group = format!("-{}", self.child.id());
        Command::new("kill").args(["-0", "--", &group]).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
    }

    /// The process state letter of `/proc/<pid>/stat` (`T`: stopped, `S`: sleeping, `R`: running).
    pub fn proc_state(&self) -> char {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).unwrap_or_default();
        // The state follows the command name in parentheses, which may itself hold spaces.
        stat.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next()).unwrap_or('?')
    }

    /// Waits until the process state is `state` (a watchdog of `limit`).
    pub fn wait_state(&self, state: char, limit: Duration) {
        let start = Instant::now();
        while self.proc_state() != state {
            assert!(start.elapsed() < limit, "watchdog: {} not in state {state} (is {})", self.name, self.proc_state());
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits for the exit, killing the child after `limit` (a watchdog).
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("poll the child") {
                return status;
            }
            if start.elapsed() > limit {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("watchdog: {} still running after {limit:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.group {
            let group = format!("-{}", self.child.id());
            let _ = Command::new("kill").args(["-9", "--", &group]).stderr(Stdio::null()).status();
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The files that an iceoryx2 prefix has in `/dev/shm` and under iceoryx2's root folder.
pub fn prefix_files(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

/// Removes every file of `prefix` (call once no process of the prefix is alive).
pub fn remove_prefix(prefix: &str) {
    for p in prefix_files(prefix) {
        let _ = std::fs::remove_file(p);
    }
}
