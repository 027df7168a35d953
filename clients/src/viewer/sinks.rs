//! The viewer: the topics on one Foxglove context per output (the recording takes frames by
//! steps, the live view by wall time), each message encoded once into the viewer's buffers.

use super::encode::Encoder;
use super::{stride, LiveFrames, RecordFrames, ViewerError, ViewerReport, METRICS_SCHEMA, POINT_STRIDE};
use foxglove::messages::{Log, PointCloud, SceneUpdate};
use foxglove::{
    Context, Encode, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata, RawChannel, Schema,
    WebSocketServerHandle,
};
use sim_client::{Ack, Snapshot};
use sim_core::Metrics;
use sim_protocol::{CooperationKind, LawKind, ModelKind, RunInfo, SnapshotHeader, TargetLawKind};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The messages a live viewer may have queued before the oldest are dropped: a viewer that
/// falls behind loses frames, and the queue's memory stays bounded (a few frames' worth).
const LIVE_BACKLOG: usize = 64;

/// The five topics on one context.
struct Topics {
    agents: Arc<RawChannel>,
    scene: Arc<RawChannel>,
    metrics: Arc<RawChannel>,
    commands: Arc<RawChannel>,
    acks: Arc<RawChannel>,
}

impl Topics {
    fn new(ctx: &Arc<Context>) -> Result<Self, foxglove::FoxgloveError> {
        fn typed<T: Encode>(ctx: &Arc<Context>, topic: &str) -> Result<Arc<RawChannel>, foxglove::FoxgloveError> {
            ctx.channel_builder(topic).message_encoding(T::get_message_encoding()).schema(T::get_schema()).build_raw()
        }
        Ok(Topics {
            agents: typed::<PointCloud>(ctx, "/agents")?,
            scene: typed::<SceneUpdate>(ctx, "/scene")?,
            metrics: ctx
                .channel_builder("/metrics")
                .message_encoding("json")
                .schema(Schema::new("spheretrack.Metrics", "jsonschema", METRICS_SCHEMA.as_bytes()))
                .build_raw()?,
            commands: typed::<Log>(ctx, "/commands")?,
            acks: typed::<Log>(ctx, "/acks")?,
        })
    }
}

/// The MCAP file.
struct Recording {
    topics: Topics,
    // Dropped before the context: closing the file unregisters it from the context.
    handle: McapWriterHandle<BufWriter<File>>,
    _ctx: Arc<Context>,
    path: PathBuf,
    frames: RecordFrames,
    /// The step of the last frame.
    last: Option<u64>,
    written: u64,
    steps: u64,
}

/// The live server.
struct Live {
    topics: Topics,
    handle: WebSocketServerHandle,
    _ctx: Arc<Context>,
    frames: LiveFrames,
    last: Option<Instant>,
    sent: u64,
}

/// The log time of each snapshot: the simulated time in ns, shifted after a reset or restore
/// so that it never goes back.
#[derive(Debug, Default)]
struct Clock {
    offset: u64,
    last: Option<u64>,
    epoch: Option<u64>,
    dt_ns: u64,
}

impl Clock {
    /// The log time of `h`, and whether it starts a new epoch.
    fn at(&mut self, h: &SnapshotHeader) -> (u64, bool) {
        let t_ns = (h.t.max(0.0) * 1e9).round() as u64;
        let new_epoch = self.epoch.is_some_and(|e| e != h.epoch);
        if new_epoch {
            if let Some(last) = self.last {
                self.offset = self.offset.max((last + self.dt_ns.max(1)).saturating_sub(t_ns));
            }
        }
        self.epoch = Some(h.epoch);
        let ns = t_ns.saturating_add(self.offset);
        self.last = Some(ns);
        (ns, new_epoch)
    }
}

/// The run for Foxglove: see the [module docs](super).
pub struct Viewer {
    program: &'static str,
    info: RunInfo,
    spec: sim_core::ModelSpec,
    enc: Encoder,
    recording: Option<Recording>,
    live: Option<Live>,
    clock: Clock,
    buf: Vec<u8>,
    json: String,
    observed: u64,
    busy: Duration,
    last_step: Option<u64>,
}

fn name<E: Copy + TryFrom<u32>>(value: u32, name: impl Fn(E) -> &'static str) -> String {
    E::try_from(value).map(name).map_or_else(|_| format!("unknown ({value})"), str::to_string)
}

impl Viewer {
    /// A viewer of the run `info` for `program` (its name goes into the recording), with no
    /// output yet: add them with [`Viewer::record`] and [`Viewer::serve`].
    pub fn new(program: &'static str, info: &RunInfo) -> Result<Self, ViewerError> {
        let spec = sim_client::model_spec(info).map_err(|e| ViewerError::Invalid(e.to_string()))?;
        Ok(Viewer {
            program,
            info: *info,
            spec,
            enc: Encoder::new(),
            recording: None,
            live: None,
            clock: Clock { dt_ns: (info.dt * 1e9).round() as u64, ..Clock::default() },
            buf: Vec::new(),
            json: String::new(),
            observed: 0,
            busy: Duration::ZERO,
            last_step: None,
        })
    }

    /// The run's information as `key → value`: the MCAP metadata `spheretrack.run` and the
    /// live server's info.
    pub fn run_metadata(&self) -> BTreeMap<String, String> {
        use sim_core::records::Exact;
        let i = &self.info;
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_string(), v);
        };
        put("scenario", i.scenario());
        put("model", name(i.model, ModelKind::name));
        put("law", name(i.law, LawKind::name));
        put("cooperation", name(i.cooperation, CooperationKind::name));
        put("target_law", name(i.target_law, TargetLawKind::name));
        put("n", i.n.to_string());
        put("dt", Exact(i.dt).to_string());
        put("start_step", i.start_step.to_string());
        put("until_step", i.until_step.to_string());
        for (k, v) in [
            ("sigma", i.sigma),
            ("beta", i.beta),
            ("c_q", i.c_q),
            ("c_p", i.c_p),
            ("psi", i.psi),
            ("k0", i.k0),
            ("target_a", i.target_a),
            ("max_u", i.max_u),
        ] {
            put(k, Exact(v).to_string());
        }
        put("target_u", format!("{},{},{}", Exact(i.target_u[0]), Exact(i.target_u[1]), Exact(i.target_u[2])));
        put("protocol_hash", format!("{:016x}", sim_protocol::protocol_hash()));
        put("schema", sim_protocol::SCHEMA_VERSION.to_string());
        put("hash_version", sim_core::hash::HASH_VERSION.to_string());
        put("bits_version", sim_core::hash::BITS_VERSION.to_string());
        put("recorder", format!("{} {}", self.program, env!("CARGO_PKG_VERSION")));
        m
    }

    /// Records to the MCAP file `path` (created or truncated) from now on: zstd chunks, the
    /// run's information as metadata.
    pub fn record(&mut self, path: &Path, frames: RecordFrames) -> Result<(), ViewerError> {
        if frames.every == 0 || frames.max_points == 0 {
            return Err(ViewerError::Invalid("--mcap-every and --mcap-max-points must be at least 1".into()));
        }
        let failed =
            |e: foxglove::FoxgloveError| ViewerError::Write { path: path.to_path_buf(), reason: e.to_string() };
        let file = File::create(path).map_err(|source| ViewerError::Create { path: path.to_path_buf(), source })?;
        let ctx = Context::new();
        let topics = Topics::new(&ctx).map_err(failed)?;
        // Level 1 (zstd's fastest) and one compression thread beside the monitor's: a frame of
        // 10⁴ agents is 600 kB, and the monitor must keep up with the server.
        let options = McapWriteOptions::default()
            .compression(Some(McapCompression::Zstd))
            .compression_level(1)
            .compression_threads(1);
        let handle = ctx.mcap_writer_with_options(options).create(BufWriter::new(file)).map_err(failed)?;
        handle.write_metadata("spheretrack.run", self.run_metadata()).map_err(failed)?;
        let n = usize::try_from(self.info.n).unwrap_or(usize::MAX);
        let recording = BTreeMap::from([
            ("mcap_every".to_string(), frames.every.to_string()),
            ("max_points".to_string(), frames.max_points.to_string()),
            ("agent_stride".to_string(), stride(n, frames.max_points).to_string()),
            ("point_stride_bytes".to_string(), POINT_STRIDE.to_string()),
            ("log_time".to_string(), "simulated time in ns, shifted after a reset so it never goes back".to_string()),
        ]);
        handle.write_metadata("spheretrack.recording", recording).map_err(failed)?;
        self.recording = Some(Recording {
            topics,
            handle,
            _ctx: ctx,
            path: path.to_path_buf(),
            frames,
            last: None,
            written: 0,
            steps: 0,
        });
        Ok(())
    }

    /// Serves the topics live on `addr` (`HOST:PORT`, port 0 for any free one) over Foxglove's
    /// WebSocket protocol (subprotocols `foxglove.sdk.v1` and `v1.1`, the protocol formerly
    /// named `foxglove.websocket.v1`); returns the address bound.
    pub fn serve(&mut self, addr: &str, frames: LiveFrames) -> Result<std::net::SocketAddr, ViewerError> {
        if !(frames.fps > 0.0 && frames.fps.is_finite()) || frames.max_points == 0 {
            return Err(ViewerError::Invalid(
                "--foxglove-fps must be a number above 0 and --foxglove-max-points at least 1".into(),
            ));
        }
        let (host, port) = super::parse_address(addr)?;
        let failed = |e: foxglove::FoxgloveError| ViewerError::Serve { addr: addr.to_string(), reason: e.to_string() };
        let ctx = Context::new();
        let topics = Topics::new(&ctx).map_err(failed)?;
        let info = self.run_metadata().into_iter().collect();
        let handle = ctx
            .websocket_server()
            .name(format!("spheretrack {}", self.info.scenario()))
            .bind(host.clone(), port)
            .server_info(info)
            .message_backlog_size(LIVE_BACKLOG)
            .start_blocking()
            .map_err(failed)?;
        let ip: std::net::IpAddr = host.parse().unwrap_or(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST));
        let bound = std::net::SocketAddr::new(ip, handle.port());
        self.live = Some(Live { topics, handle, _ctx: ctx, frames, last: None, sent: 0 });
        Ok(bound)
    }

    /// Takes in one snapshot read from the server, its metrics and the acks that arrived with
    /// it: `/metrics`, `/commands` and `/acks` for every output, a frame (`/scene`, `/agents`)
    /// for each output whose turn it is.
    pub fn observe(&mut self, snap: &Snapshot, m: &Metrics, acks: &[Ack]) -> Result<(), ViewerError> {
        let start = Instant::now();
        let h = &snap.header;
        let (ns, new_epoch) = self.clock.at(h);
        let Viewer { enc, recording, live, buf, json, spec, .. } = self;
        let meta = PartialMetadata { log_time: Some(ns) };
        // Whose turn it is for a frame: the recording by steps (and the run's last step), the
        // live view by wall time.
        let record_frame = recording.as_mut().is_some_and(|r| {
            let due = r.last.is_none_or(|last| h.step >= last + r.frames.every || h.step < last)
                || h.flags & sim_protocol::FLAG_FINISHED != 0
                || new_epoch;
            if due {
                r.last = Some(h.step);
                r.written += 1;
            }
            r.steps += 1;
            due
        });
        let live_frame = live.as_mut().is_some_and(|l| {
            let now = Instant::now();
            let due = l.last.is_none_or(|last| now.duration_since(last).as_secs_f64() >= 1.0 / l.frames.fps);
            if due {
                l.last = Some(now);
                l.sent += 1;
            }
            due
        });
        let outputs = || recording.iter().map(|r| &r.topics).chain(live.iter().map(|l| &l.topics));
        if new_epoch {
            enc.new_epoch();
            enc.note(format_args!("the server was reset or restored: step {} (epoch {})", h.step, h.epoch), ns, buf);
            outputs().for_each(|t| t.commands.log_with_meta(buf, meta));
        }
        enc.observe(snap, m, spec);
        enc.metrics(snap, m, json);
        outputs().for_each(|t| t.metrics.log_with_meta(json.as_bytes(), meta));
        enc.commands(snap, ns, buf, |b| outputs().for_each(|t| t.commands.log_with_meta(b, meta)));
        for ack in acks {
            enc.ack(ack, ns, buf);
            outputs().for_each(|t| t.acks.log_with_meta(buf, meta));
        }
        if record_frame || live_frame {
            enc.scene(snap, ns, buf);
            let frame_outputs = || {
                recording
                    .iter()
                    .filter(|_| record_frame)
                    .map(|r| (&r.topics, r.frames.max_points))
                    .chain(live.iter().filter(|_| live_frame).map(|l| (&l.topics, l.frames.max_points)))
            };
            frame_outputs().for_each(|(t, _)| t.scene.log_with_meta(buf, meta));
            // The point cloud, encoded once per size asked for.
            let mut encoded_for = None;
            for (t, max_points) in frame_outputs() {
                if encoded_for != Some(max_points) {
                    enc.agents(snap, max_points, ns, buf);
                    encoded_for = Some(max_points);
                }
                t.agents.log_with_meta(buf, meta);
            }
        }
        self.last_step = Some(h.step);
        self.observed += 1;
        self.busy += start.elapsed();
        Ok(())
    }

    /// Closes the outputs: the recording gets its `spheretrack.end` metadata (`end` says how
    /// the run ended, for example `finished` or `stopped by SIGINT`) and its summary, and is
    /// flushed; the live server stops.
    pub fn finish(self, end: &str) -> Result<ViewerReport, ViewerError> {
        let mut report = ViewerReport { observed: (self.observed, self.busy.as_secs_f64()), ..Default::default() };
        if let Some(live) = self.live {
            report.live = Some((live.sent, live.handle.client_count()));
            live.handle.stop().wait_blocking();
        }
        if let Some(rec) = self.recording {
            let failed = |reason: String| ViewerError::Write { path: rec.path.clone(), reason };
            let mut meta = BTreeMap::from([
                ("end".to_string(), end.to_string()),
                ("frames".to_string(), rec.written.to_string()),
                ("steps".to_string(), rec.steps.to_string()),
            ]);
            if let Some(step) = self.last_step {
                meta.insert("last_step".to_string(), step.to_string());
            }
            rec.handle.write_metadata("spheretrack.end", meta).map_err(|e| failed(e.to_string()))?;
            let file = rec.handle.close().map_err(|e| failed(e.to_string()))?;
            let file = file.into_inner().map_err(|e| failed(e.error().to_string()))?;
            let size = file.metadata().map(|m| m.len()).unwrap_or(0);
            report.recording = Some((rec.path.clone(), rec.written, rec.steps, size));
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_time_never_goes_back_across_resets() {
        let mut clock = Clock { dt_ns: 10_000_000, ..Clock::default() };
        let h = |step: u64, epoch: u64| SnapshotHeader { step, t: step as f64 * 0.01, epoch, ..Default::default() };
        let mut last = None;
        for (step, epoch, starts) in
            [(0, 0, false), (1, 0, false), (500, 0, false), (0, 1, true), (3, 1, false), (9000, 2, true), (1, 3, true)]
        {
            let (ns, new_epoch) = clock.at(&h(step, epoch));
            assert_eq!(new_epoch, starts, "step {step} epoch {epoch}");
            assert!(last.is_none_or(|l| ns > l), "step {step} epoch {epoch}: {ns} after {last:?}");
            last = Some(ns);
        }
        let (a, b) = (clock.at(&h(2, 3)).0, clock.at(&h(2, 3)).0);
        assert_eq!(a, b, "the same step twice: the same time");
    }
}
