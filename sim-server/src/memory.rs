//! What the machine can hold: checked before a run allocates, so an impossible size is refused
//! with the figures instead of aborting in the allocator or being killed by the kernel.

use anyhow::{bail, Result};

/// The memory available for a new process (`MemAvailable` of `/proc/meminfo`), or no limit when
/// the kernel does not say.
pub fn available() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
            let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
            Some(kib.saturating_mul(1024))
        })
        .unwrap_or(u64::MAX)
}

/// Free bytes in the file system of `path` (`/dev/shm` for iceoryx2's segments), if known.
pub fn free_in(path: &str) -> Option<u64> {
    let c_path = std::ffi::CString::new(path).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c_path` is a valid NUL-terminated string and `st` a valid statvfs to fill.
    if unsafe { libc::statvfs(c_path.as_ptr(), &mut st) } != 0 {
        return None;
    }
    Some((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

fn gib(bytes: u64) -> String {
    format!("{:.1} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// Refuses a snapshot service that shared memory cannot hold.
pub fn check_shared(snapshot_bytes: u64, n: usize, samples: u64) -> Result<()> {
    if let Some(free) = free_in("/dev/shm") {
        if snapshot_bytes > free {
            bail!(
                "the snapshot service needs {} of shared memory for {samples} snapshots of {n} agents \
                 (--max-subscribers × (--snapshot-buffer + 1) + 2), and /dev/shm has {} free: lower \
                 --max-subscribers, --snapshot-buffer or the number of agents, or enlarge /dev/shm",
                gib(snapshot_bytes),
                gib(free)
            );
        }
    }
    Ok(())
}

/// Refuses `--states` on part 0 of a split run (`sim-mpi`) when gathering the whole state of `n`
/// agents beside its own `held` ones does not fit in its share of the host's memory (where every
/// part holds the whole state, `whole_state`, nothing is gathered).
pub fn check_gather(n: usize, held: usize, whole_state: bool, share: u64) -> Result<()> {
    if whole_state {
        return Ok(());
    }
    let (own, gather) =
        (sim_core::scenario::memory_estimate(held as u64), sim_core::scenario::gather_estimate(n as u64));
    if own.saturating_add(gather) > share {
        bail!(
            "--states: rank 0 gathers the whole state of {n} agents for each row, about {} beside the {} of its \
             own agents, and {} is available to it: drop --states, give rank 0 a host of its own, or use fewer agents",
            gib(gather),
            gib(own),
            gib(share)
        );
    }
    Ok(())
}
