//! Reading a recording back: the frames of an MCAP file that [`Viewer`](super::Viewer) wrote
//! (for `sim-plot sphere --mcap`). Any input gets a [`Frame`] list or a [`ReadError`] that
//! names the message and what is wrong with it, never a panic.

use foxglove::messages::{packed_element_field::NumericType, PointCloud, SceneUpdate};
use prost::Message as _;
use std::collections::BTreeMap;
use thiserror::Error;

/// One agent of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShownAgent {
    /// Its index among the run's N agents.
    pub index: u32,
    /// Its position.
    pub q: [f64; 3],
    /// Its velocity.
    pub p: [f64; 3],
}

/// One frame: a `/scene` message and the `/agents` point cloud of the same log time.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The step.
    pub step: u64,
    /// Its time, exact (from the scene's metadata).
    pub t: f64,
    /// Resets and restores before it.
    pub epoch: u64,
    /// The target's position.
    pub target: [f64; 3],
    /// The agents shown, in index order.
    pub agents: Vec<ShownAgent>,
}

/// Why a recording cannot be read.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ReadError {
    /// The MCAP container itself is damaged or cut short.
    #[error("not a readable MCAP file: {0}")]
    Mcap(String),
    /// A message of `topic` is not of the schema a spheretrack recording has there.
    #[error("{topic} message {index}: expected schema {expected} (protobuf), found {found}")]
    Schema {
        /// The topic.
        topic: &'static str,
        /// The message's number on its topic, from 0.
        index: usize,
        /// The schema expected.
        expected: &'static str,
        /// The schema found.
        found: String,
    },
    /// A message does not decode, or decodes to something a recording never holds.
    #[error("{topic} message {index}: {reason}")]
    Bad {
        /// The topic.
        topic: &'static str,
        /// The message's number on its topic, from 0.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A point cloud with no scene of the same log time, or the other way round.
    #[error("the frame at log time {log_time} ns has {has} but no {lacks}")]
    Unpaired {
        /// The log time.
        log_time: u64,
        /// The topic present.
        has: &'static str,
        /// The topic missing.
        lacks: &'static str,
    },
    /// No frame at all.
    #[error("no frames: the file has no /agents and /scene messages")]
    Empty,
}

/// Where each of the six float64 fields and the agent's index sit in a point.
struct Layout {
    stride: usize,
    floats: [usize; 6],
    index: Option<usize>,
}

fn layout(cloud: &PointCloud) -> Result<Layout, String> {
    let stride = cloud.point_stride as usize;
    if stride == 0 {
        return Err("point_stride is 0".into());
    }
    let find = |name: &str, kind: NumericType, size: usize| -> Result<Option<usize>, String> {
        let Some(f) = cloud.fields.iter().find(|f| f.name == name) else { return Ok(None) };
        if f.r#type != kind as i32 {
            return Err(format!("field `{name}` has type {}, not {}", f.r#type, kind.as_str_name()));
        }
        let end = (f.offset as usize).checked_add(size).filter(|end| *end <= stride);
        end.map(|_| Some(f.offset as usize)).ok_or_else(|| format!("field `{name}` ends past the stride {stride}"))
    };
    let mut floats = [0; 6];
    for (slot, name) in floats.iter_mut().zip(["x", "y", "z", "vx", "vy", "vz"]) {
        *slot = find(name, NumericType::Float64, 8)?.ok_or_else(|| format!("no float64 field `{name}`"))?;
    }
    Ok(Layout { stride, floats, index: find("agent", NumericType::Uint32, 4)? })
}

fn agents(cloud: &PointCloud) -> Result<Vec<ShownAgent>, String> {
    let l = layout(cloud)?;
    if !cloud.data.len().is_multiple_of(l.stride) {
        return Err(format!("{} bytes of points, not a multiple of the stride {}", cloud.data.len(), l.stride));
    }
    let f64_at = |point: &[u8], at: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&point[at..at + 8]);
        f64::from_le_bytes(b)
    };
    Ok(cloud
        .data
        .chunks_exact(l.stride)
        .enumerate()
        .map(|(k, point)| {
            let v = l.floats.map(|at| f64_at(point, at));
            let index = l.index.map_or(k as u32, |at| {
                let mut b = [0u8; 4];
                b.copy_from_slice(&point[at..at + 4]);
                u32::from_le_bytes(b)
            });
            ShownAgent { index, q: [v[0], v[1], v[2]], p: [v[3], v[4], v[5]] }
        })
        .collect())
}

/// The step, t, epoch and target position of a scene.
fn scene(update: &SceneUpdate) -> Result<(u64, f64, u64, [f64; 3]), String> {
    let target = update.entities.iter().find(|e| e.id == "target").ok_or("no entity `target`")?;
    let value = |key: &str| {
        target
            .metadata
            .iter()
            .find(|kv| kv.key == key)
            .map(|kv| kv.value.as_str())
            .ok_or(format!("no `{key}` in the target's metadata"))
    };
    let number = |key: &str| value(key)?.parse::<u64>().map_err(|_| format!("`{key}` is not a whole number"));
    let t = value("t")?.parse::<f64>().map_err(|_| "`t` is not a number".to_string())?;
    let p = target
        .spheres
        .first()
        .and_then(|s| s.pose.as_ref())
        .and_then(|p| p.position.as_ref())
        .ok_or("the target has no position")?;
    Ok((number("step")?, t, number("epoch")?, [p.x, p.y, p.z]))
}

/// The largest record (a chunk decompressed included) that [`frames`] reads, for a file of
/// `len` bytes: 64 times the file, within 1 MiB and 1 GiB. A damaged length field then
/// fails to read instead of asking for petabytes (`mcap`'s `MessageStream` has no such limit
/// and aborts on the allocation).
fn record_limit(len: usize) -> usize {
    len.saturating_mul(64).clamp(1 << 20, 1 << 30)
}

/// The frames of the recording `bytes`, in the order of their log times.
pub fn frames(bytes: &[u8]) -> Result<Vec<Frame>, ReadError> {
    use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
    let options = LinearReaderOptions::default()
        .with_record_length_limit(record_limit(bytes.len()))
        .with_validate_chunk_crcs(true);
    let mut reader = MessageReader::new_with_options(options);
    let mut rest = bytes;
    let mut clouds: BTreeMap<u64, Vec<ShownAgent>> = BTreeMap::new();
    let mut scenes: BTreeMap<u64, (u64, f64, u64, [f64; 3])> = BTreeMap::new();
    let mut counts = (0usize, 0usize);
    while let Some(event) = reader.next_event() {
        let message = match event.map_err(|e| ReadError::Mcap(e.to_string()))? {
            MessageReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            MessageReadEvent::Message(message) => message,
        };
        let (topic, expected, index) = match message.channel.topic.as_str() {
            "/agents" => ("/agents", "foxglove.PointCloud", &mut counts.0),
            "/scene" => ("/scene", "foxglove.SceneUpdate", &mut counts.1),
            _ => continue,
        };
        let i = *index;
        *index += 1;
        let schema = message.channel.schema.as_ref();
        if schema.is_none_or(|s| s.name != expected || s.encoding != "protobuf") {
            let found = schema.map_or("none".to_string(), |s| format!("{} ({})", s.name, s.encoding));
            return Err(ReadError::Schema { topic, index: i, expected, found });
        }
        let bad = |reason: String| ReadError::Bad { topic, index: i, reason };
        if topic == "/agents" {
            let cloud = PointCloud::decode(&message.data[..]).map_err(|e| bad(e.to_string()))?;
            clouds.insert(message.log_time, agents(&cloud).map_err(bad)?);
        } else {
            let update = SceneUpdate::decode(&message.data[..]).map_err(|e| bad(e.to_string()))?;
            scenes.insert(message.log_time, scene(&update).map_err(bad)?);
        }
    }
    if let Some(&log_time) = clouds.keys().find(|k| !scenes.contains_key(k)) {
        return Err(ReadError::Unpaired { log_time, has: "/agents", lacks: "/scene" });
    }
    if let Some(&log_time) = scenes.keys().find(|k| !clouds.contains_key(k)) {
        return Err(ReadError::Unpaired { log_time, has: "/scene", lacks: "/agents" });
    }
    if scenes.is_empty() {
        return Err(ReadError::Empty);
    }
    Ok(scenes
        .into_iter()
        .zip(clouds.into_values())
        .map(|((_, (step, t, epoch, target)), agents)| Frame { step, t, epoch, target, agents })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::viewer::{RecordFrames, Viewer};
    use proptest::prelude::*;
    use sim_client::Snapshot;
    use sim_protocol::{AgentState, RunInfo, SnapshotHeader};

    /// A small recording of `steps` snapshots of `n` agents, written by the viewer.
    fn recording(n: usize, steps: u64, frames: RecordFrames) -> (Vec<u8>, Vec<Snapshot>) {
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("spheretrack-read-{}-{k}.mcap", std::process::id()));
        let mut info = RunInfo { n: n as u64, dt: 0.01, sigma: 1.0, c_q: 5.0, c_p: 0.1, ..RunInfo::default() };
        info.scenario[..4].copy_from_slice(b"test");
        let mut viewer = Viewer::new("test", &info).unwrap();
        viewer.record(&path, frames).unwrap();
        let spec = sim_client::model_spec(&info).unwrap();
        let mut snaps = Vec::new();
        for step in 0..steps {
            let t = step as f64 * 0.01;
            let agents: Vec<AgentState> = (0..n)
                .map(|i| {
                    let a = t + i as f64;
                    AgentState { q: [a.cos(), a.sin(), 0.0], p: [-a.sin(), a.cos(), 0.0] }
                })
                .collect();
            let header = SnapshotHeader { step, t, n: n as u64, target_q: [0.0, 0.0, 1.0], ..Default::default() };
            let snap = Snapshot { header, agents, received_ns: 0 };
            let state = snap.to_state().unwrap();
            viewer.observe(&snap, &sim_core::Metrics::of(&spec, &state), &[]).unwrap();
            snaps.push(snap);
        }
        viewer.finish("finished").unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        (bytes, snaps)
    }

    #[test]
    fn a_recording_reads_back_as_its_frames() {
        let (bytes, snaps) = recording(5, 23, RecordFrames { every: 10, max_points: 3 });
        let frames = frames(&bytes).unwrap();
        assert_eq!(frames.iter().map(|f| f.step).collect::<Vec<_>>(), [0, 10, 20]);
        for f in &frames {
            let snap = &snaps[f.step as usize];
            assert_eq!(f.t.to_bits(), snap.header.t.to_bits());
            assert_eq!(f.agents.iter().map(|a| a.index).collect::<Vec<_>>(), [0, 2, 4]);
            for a in &f.agents {
                let want = snap.agents[a.index as usize];
                assert_eq!(
                    (a.q.map(f64::to_bits), a.p.map(f64::to_bits)),
                    (want.q.map(f64::to_bits), want.p.map(f64::to_bits))
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        /// A damaged recording is refused with a reason, never a panic (and an untouched one
        /// still reads).
        #[test]
        fn a_damaged_recording_is_refused_never_a_panic(
            flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8),
            cut in any::<prop::sample::Index>(),
            cutting in any::<bool>(),
        ) {
            thread_local! {
                static GOOD: Vec<u8> = recording(4, 12, RecordFrames { every: 3, max_points: 10 }).0;
            }
            let mut bytes = GOOD.with(Clone::clone);
            for (at, x) in &flips {
                let i = at.index(bytes.len());
                bytes[i] ^= x;
            }
            if cutting {
                bytes.truncate(cut.index(bytes.len()));
            }
            let untouched = !cutting && flips.iter().all(|(_, x)| *x == 0);
            match frames(&bytes) {
                Ok(f) => prop_assert!(f.iter().all(|f| f.agents.len() <= 4)),
                Err(e) => prop_assert!(!untouched, "the untouched recording was refused: {e}"),
            }
        }
    }

    /// A chunk claiming 2⁴⁹ bytes once made `mcap`'s `MessageStream` abort on the allocation
    /// (found by the property above): refused by the record limit.
    #[test]
    fn a_chunk_claiming_petabytes_is_refused() {
        let (mut bytes, _) = recording(4, 12, RecordFrames { every: 3, max_points: 10 });
        // Top-level records after the 8 magic bytes: opcode, u64 length, body; a chunk (0x06)
        // starts with its start and end times, then its uncompressed size.
        let mut at = 8;
        let chunk = loop {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            if bytes[at] == 0x06 {
                break at + 9;
            }
            at += 9 + len;
        };
        bytes[chunk + 16..chunk + 24].copy_from_slice(&(1u64 << 49).to_le_bytes());
        assert!(matches!(frames(&bytes), Err(ReadError::Mcap(_))));
    }

    #[test]
    fn random_bytes_are_refused() {
        assert!(matches!(frames(b""), Err(ReadError::Mcap(_))));
        assert!(matches!(frames(b"\x89MCAP0\r\n garbage"), Err(ReadError::Mcap(_))));
    }
}
