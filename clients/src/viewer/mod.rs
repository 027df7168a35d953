//! # viewer: the run for Foxglove, recorded (MCAP) and live (Foxglove's WebSocket protocol)
//!
//! A [`Viewer`] turns the snapshots a monitor reads into the topics that Foxglove (or its open
//! fork Lichtblick) shows, into an MCAP file ([`Viewer::record`]), to live viewers
//! ([`Viewer::serve`]), or both:
//!
//! - `/agents` (`foxglove.PointCloud`): one point per agent shown, [`POINT_FIELDS`] (the
//!   position and the velocity as float64, the speed, the agent's index), at most a chosen
//!   number of points: every ⌈N/M⌉-th agent ([`stride`]);
//! - `/scene` (`foxglove.SceneUpdate`): the unit sphere (translucent), the target with its trail
//!   over the last [`TRAIL`] time units, the agents' mean; the target entity's metadata names the
//!   frame's `step`, `t` (exact), `epoch` and `state_hash`;
//! - `/metrics` (JSON, schema [`METRICS_SCHEMA`]): d, d_p, the energy, the drifts, the theory's
//!   envelope `d(t₀)·e^{-μ(t-t₀)/2}` from the first step seen, the practical bound `2/√c_p`,
//!   and `log10` of d, d_p and the envelope for Plot panels, at every step seen;
//! - `/commands` and `/acks` (`foxglove.Log`): each input the server applied (from the
//!   snapshots' headers) and each acknowledgement it published, a refusal with its reason.
//!
//! Messages are stamped with the simulated time (`t` in ns), shifted after a reset or restore
//! so that it never goes back. The MCAP file has zstd chunks, the run's information as
//! metadata (`spheretrack.run`, and `spheretrack.end` when it is closed) and is closed cleanly
//! by [`Viewer::finish`] or, on any other way out, when the viewer is dropped. A live viewer
//! never slows the run: its messages queue per connection, the oldest dropped when it falls
//! behind.
//!
//! Built with the crate's `foxglove` feature; without it, [`Viewer::new`] refuses with
//! [`ViewerError::NotBuilt`]. [`read`] reads a recording back (for `sim-plot sphere --mcap`).

#[cfg(feature = "foxglove")]
mod encode;
#[cfg(feature = "foxglove")]
pub mod read;
#[cfg(feature = "foxglove")]
mod sinks;

#[cfg(feature = "foxglove")]
pub use sinks::Viewer;
#[cfg(not(feature = "foxglove"))]
pub use stub::Viewer;

use std::path::PathBuf;
use thiserror::Error;

/// The length of the target's trail in `/scene`, in simulated time.
pub const TRAIL: f64 = 3.0;

/// The fields of one point of `/agents`, in order: name, byte offset, and whether it is a
/// float64 (else a uint32). A point is [`POINT_STRIDE`] bytes, little-endian.
pub const POINT_FIELDS: [(&str, u32, bool); 8] = [
    ("x", 0, true),
    ("y", 8, true),
    ("z", 16, true),
    ("vx", 24, true),
    ("vy", 32, true),
    ("vz", 40, true),
    ("speed", 48, true),
    ("agent", 56, false),
];

/// The bytes of one point of `/agents`.
pub const POINT_STRIDE: u32 = 60;

/// The JSON schema of `/metrics` (name `spheretrack.Metrics`, encoding `jsonschema`).
pub const METRICS_SCHEMA: &str = r#"{
  "title": "spheretrack.Metrics",
  "description": "The metrics of one step of a spheretrack run, with the theory's prediction",
  "type": "object",
  "properties": {
    "step": {"type": "integer", "description": "the step k (t = k dt)"},
    "t": {"type": "number", "description": "simulated time"},
    "epoch": {"type": "integer", "description": "resets and restores so far"},
    "state_hash": {"type": "string", "description": "the state hash, 16 hex digits"},
    "d": {"type": ["number", "null"], "description": "max_i |q_i - q_target|"},
    "d_p": {"type": ["number", "null"], "description": "max_i |p_i - p_target|"},
    "energy": {"type": ["number", "null"], "description": "the energy E of Section 5.1"},
    "norm_drift": {"type": ["number", "null"], "description": "max_i ||q_i| - 1|"},
    "tangent_drift": {"type": ["number", "null"], "description": "max_i |<q_i, p_i>|"},
    "target_norm_drift": {"type": ["number", "null"], "description": "||q_target| - 1|"},
    "target_tangent_drift": {"type": ["number", "null"], "description": "|<q_target, p_target>|"},
    "dissipated": {"type": ["number", "null"], "description": "the integral of 2 c_p E_k dt"},
    "envelope": {"type": ["number", "null"], "description": "d(t0) exp(-mu (t - t0) / 2) from the epoch's first step seen"},
    "practical_bound": {"type": ["number", "null"], "description": "2 / sqrt(c_p), the practical bound"},
    "predicted_rate": {"type": ["number", "null"], "description": "mu / 2, the predicted decay rate of d"},
    "log10": {
      "type": "object",
      "description": "log10 of d, d_p and the envelope (a Plot panel has no log scale)",
      "properties": {
        "d": {"type": ["number", "null"]},
        "d_p": {"type": ["number", "null"]},
        "envelope": {"type": ["number", "null"]}
      }
    }
  }
}"#;

/// The agents shown of `n` when at most `max_points` are: every `stride(n, max_points)`-th,
/// from agent 0 (at least 1).
pub fn stride(n: usize, max_points: usize) -> usize {
    n.div_ceil(max_points.max(1)).max(1)
}

/// How often the recording takes a frame (`/agents` and `/scene`) and how large.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordFrames {
    /// A frame at the first step seen, then at every step seen at least this many steps after
    /// the last frame, and at the run's last step (`--mcap-every`, at least 1).
    pub every: u64,
    /// At most this many points per frame (`--mcap-max-points`, at least 1).
    pub max_points: usize,
}

/// How often the live view sends a frame and how large.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveFrames {
    /// At most this many frames per second of wall time (`--foxglove-fps`, > 0).
    pub fps: f64,
    /// At most this many points per frame (`--foxglove-max-points`, at least 1).
    pub max_points: usize,
}

/// What the viewer wrote, for the monitor's last lines.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewerReport {
    /// The recording: its path, frames written, steps of metrics written and its size in bytes.
    pub recording: Option<(PathBuf, u64, u64, u64)>,
    /// The live view: frames sent and the viewers connected at the end.
    pub live: Option<(u64, usize)>,
    /// Snapshots observed and the wall time spent on them, in seconds (encoding and writing).
    pub observed: (u64, f64),
}

/// Why the viewer cannot start or write.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ViewerError {
    /// This build has no Foxglove support.
    #[error("this {0} was built without Foxglove support: build it with `cargo build --release --workspace --bins --features spheretrack-clients/foxglove`")]
    NotBuilt(&'static str),
    /// The MCAP file cannot be created.
    #[error("--mcap {}: cannot create it: {source}", .path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Writing or closing the MCAP file failed (a full disk, say).
    #[error("writing {}: {reason}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The `--foxglove` address is not `HOST:PORT`.
    #[error("--foxglove `{0}`: expected HOST:PORT, for example 127.0.0.1:8765 (port 0: any free port)")]
    BadAddress(String),
    /// The live server cannot start (the port is taken, say).
    #[error("--foxglove {addr}: cannot serve the live view: {reason}")]
    Serve {
        /// The address asked for.
        addr: String,
        /// Why.
        reason: String,
    },
    /// A frame setting out of range.
    #[error("{0}")]
    Invalid(String),
}

/// Splits `HOST:PORT` (an IPv6 host in brackets: `[::1]:8765`).
pub fn parse_address(addr: &str) -> Result<(String, u16), ViewerError> {
    let bad = || ViewerError::BadAddress(addr.to_string());
    let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
    let host = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
    if host.is_empty() {
        return Err(bad());
    }
    Ok((host.to_string(), port.parse::<u16>().map_err(|_| bad())?))
}

#[cfg(not(feature = "foxglove"))]
mod stub {
    use super::{LiveFrames, RecordFrames, ViewerError, ViewerReport};
    use sim_protocol::RunInfo;

    /// The viewer of a build without the `foxglove` feature: it cannot be made.
    #[derive(Debug)]
    pub struct Viewer {
        never: std::convert::Infallible,
    }

    impl Viewer {
        /// Refuses: this build has no Foxglove support.
        pub fn new(program: &'static str, _info: &RunInfo) -> Result<Self, ViewerError> {
            Err(ViewerError::NotBuilt(program))
        }

        /// Never called (no viewer exists).
        pub fn record(&mut self, _path: &std::path::Path, _frames: RecordFrames) -> Result<(), ViewerError> {
            match self.never {}
        }

        /// Never called (no viewer exists).
        pub fn serve(&mut self, _addr: &str, _frames: LiveFrames) -> Result<std::net::SocketAddr, ViewerError> {
            match self.never {}
        }

        /// Never called (no viewer exists).
        pub fn observe(
            &mut self,
            _snap: &sim_client::Snapshot,
            _m: &sim_core::Metrics,
            _acks: &[sim_client::Ack],
        ) -> Result<(), ViewerError> {
            match self.never {}
        }

        /// Never called (no viewer exists).
        pub fn finish(self, _end: &str) -> Result<ViewerReport, ViewerError> {
            match self.never {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stride_shows_at_most_max_points_from_agent_zero() {
        for n in [1usize, 5, 6, 7, 100, 10_001] {
            for m in [1usize, 2, 3, 4, 6, 10_000, 1 << 20] {
                let s = stride(n, m);
                let shown = (0..n).step_by(s).count();
                assert!(shown <= m, "n {n} m {m}: {shown} shown");
                assert!(shown == n || shown * 2 > m.min(n), "n {n} m {m}: only {shown} of at most {m}");
            }
        }
        assert_eq!(stride(6, 0), 6, "0 points asked: one shown");
    }

    #[test]
    fn addresses_split_at_the_last_colon() {
        assert_eq!(parse_address("127.0.0.1:8765").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_address("[::1]:0").unwrap(), ("::1".into(), 0));
        for bad in ["8765", ":8765", "host:", "host:70000", "host:x"] {
            assert!(matches!(parse_address(bad), Err(ViewerError::BadAddress(_))), "{bad}");
        }
    }
}
