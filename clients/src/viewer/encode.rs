//! The messages of the topics, encoded into buffers that live as long as the viewer: after the
//! first frame, a frame allocates nothing but the scene's few strings.

use super::{stride, POINT_FIELDS, POINT_STRIDE, TRAIL};
use foxglove::messages::{
    line_primitive, log, packed_element_field, Color, KeyValuePair, LinePrimitive, Log, PackedElementField, Point3,
    PointCloud, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use foxglove::Encode;
use sim_client::Ack;
use sim_client::Snapshot;
use sim_core::records::Exact;
use sim_core::{Metrics, Prediction};
use sim_protocol::{AckStatus, LastApplied};
use std::collections::VecDeque;
use std::fmt::Write as _;

/// The frame every message is drawn in.
pub const FRAME_ID: &str = "world";

/// The most points of the target's trail in one scene (older ones are thinned evenly).
const TRAIL_POINTS: usize = 512;

/// The trail's positions kept at most (one per step seen; the trail is [`TRAIL`] long).
const TRAIL_KEPT: usize = 8192;

/// A Foxglove timestamp of `ns` nanoseconds.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new(u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX), (ns % 1_000_000_000) as u32)
}

fn identity() -> Pose {
    Pose {
        position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
        orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
    }
}

fn at(q: [f64; 3]) -> Pose {
    Pose { position: Some(Vector3 { x: q[0], y: q[1], z: q[2] }), ..identity() }
}

fn ball(size: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive { pose: Some(identity()), size: Some(Vector3 { x: size, y: size, z: size }), color: Some(color) }
}

fn entity(id: &str) -> SceneEntity {
    SceneEntity { frame_id: FRAME_ID.into(), id: id.into(), ..Default::default() }
}

/// The color of the target (and its trail), as in `sim-plot sphere`.
const TARGET: Color = Color { r: 0.9, g: 0.75, b: 0.0, a: 1.0 };

/// The point cloud's header, the scene, the log message and the buffers they are encoded into.
pub struct Encoder {
    cloud: PointCloud,
    scene: SceneUpdate,
    log: Log,
    /// The target's recent positions (t, q).
    trail: VecDeque<(f64, [f64; 3])>,
    /// The last applied input of each source, as the previous snapshot said.
    applied: [LastApplied; 8],
    /// The prediction and its anchor (t₀, d(t₀)): the epoch's first step seen.
    prediction: Option<Prediction>,
    anchor: Option<(f64, f64)>,
}

impl Encoder {
    pub fn new() -> Self {
        let fields = POINT_FIELDS
            .iter()
            .map(|&(name, offset, float)| PackedElementField {
                name: name.into(),
                offset,
                r#type: if float {
                    packed_element_field::NumericType::Float64
                } else {
                    packed_element_field::NumericType::Uint32
                } as i32,
            })
            .collect();
        let cloud = PointCloud {
            timestamp: None,
            frame_id: FRAME_ID.into(),
            pose: Some(identity()),
            point_stride: POINT_STRIDE,
            fields,
            data: Default::default(),
        };
        let mut sphere = entity("sphere");
        sphere.spheres.push(ball(2.0, Color { r: 0.55, g: 0.65, b: 0.85, a: 0.18 }));
        let mut target = entity("target");
        target.spheres.push(ball(0.07, TARGET));
        target.lines.push(LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(identity()),
            thickness: 0.012,
            scale_invariant: false,
            color: Some(Color { a: 0.8, ..TARGET }),
            ..Default::default()
        });
        target.metadata = ["step", "t", "epoch", "state_hash"]
            .map(|key| KeyValuePair { key: key.into(), value: String::new() })
            .into();
        let mut mean = entity("mean");
        mean.spheres.push(ball(0.05, Color { r: 0.85, g: 0.1, b: 0.1, a: 1.0 }));
        mean.metadata = vec![KeyValuePair { key: "norm".into(), value: String::new() }];
        Encoder {
            cloud,
            scene: SceneUpdate { deletions: Vec::new(), entities: vec![sphere, target, mean] },
            log: Log { name: String::new(), file: String::new(), ..Default::default() },
            trail: VecDeque::new(),
            applied: Default::default(),
            prediction: None,
            anchor: None,
        }
    }

    /// Forgets what belonged to the previous epoch (the trail, the envelope's anchor).
    pub fn new_epoch(&mut self) {
        self.trail.clear();
        self.anchor = None;
    }

    /// Takes in the step's target position, and the prediction at the first step.
    pub fn observe(&mut self, snap: &Snapshot, m: &Metrics, spec: &sim_core::ModelSpec) {
        let h = &snap.header;
        self.prediction.get_or_insert_with(|| Prediction::new(spec, m.energy));
        self.anchor.get_or_insert((h.t, m.d));
        while self.trail.front().is_some_and(|(t, _)| *t < h.t - TRAIL) || self.trail.len() >= TRAIL_KEPT {
            self.trail.pop_front();
        }
        self.trail.push_back((h.t, h.target_q));
    }

    /// `/agents`: the point cloud of every `stride`-th agent (at most `max_points`), into `buf`.
    pub fn agents(&mut self, snap: &Snapshot, max_points: usize, ns: u64, buf: &mut Vec<u8>) {
        let s = stride(snap.agents.len(), max_points);
        let count = snap.agents.len().div_ceil(s);
        self.cloud.timestamp = Some(timestamp(ns));
        buf.clear();
        Encode::encode(&self.cloud, buf).expect("a Vec grows as needed");
        // The points go in as field 6 (`data`, length-delimited), appended by hand after the
        // header that prost wrote without them: the field with the highest number last, the
        // order prost itself writes, so the message is the one prost would encode, and the
        // agents are copied once, straight into the buffer.
        let len = count * POINT_STRIDE as usize;
        buf.reserve(len + 16);
        buf.push(6 << 3 | 2);
        put_varint(buf, len as u64);
        for (i, a) in snap.agents.iter().enumerate().step_by(s) {
            for v in a.q.iter().chain(&a.p) {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            let speed = (a.p[0] * a.p[0] + a.p[1] * a.p[1] + a.p[2] * a.p[2]).sqrt();
            buf.extend_from_slice(&speed.to_le_bytes());
            buf.extend_from_slice(&u32::try_from(i).unwrap_or(u32::MAX).to_le_bytes());
        }
    }

    /// `/scene`: the sphere, the target and its trail, the agents' mean, into `buf`.
    pub fn scene(&mut self, snap: &Snapshot, ns: u64, buf: &mut Vec<u8>) {
        let h = &snap.header;
        let stamp = Some(timestamp(ns));
        let [sphere, target, mean] = &mut self.scene.entities[..] else { unreachable!("three entities, built in new") };
        sphere.timestamp = stamp;
        target.timestamp = stamp;
        mean.timestamp = stamp;
        target.spheres[0].pose = Some(at(h.target_q));
        let line = &mut target.lines[0];
        line.points.clear();
        let every = self.trail.len().div_ceil(TRAIL_POINTS).max(1);
        let last = self.trail.len().saturating_sub(1);
        for (k, (_, q)) in self.trail.iter().enumerate() {
            if k % every == 0 || k == last {
                line.points.push(Point3 { x: q[0], y: q[1], z: q[2] });
            }
        }
        let [step, t, epoch, hash] = &mut target.metadata[..] else { unreachable!("four keys, built in new") };
        set(&mut step.value, format_args!("{}", h.step));
        set(&mut t.value, format_args!("{}", Exact(h.t)));
        set(&mut epoch.value, format_args!("{}", h.epoch));
        set(&mut hash.value, format_args!("{:016x}", h.state_hash));
        let n = snap.agents.len().max(1) as f64;
        let mut sum = [0.0f64; 3];
        for a in &snap.agents {
            for (s, q) in sum.iter_mut().zip(a.q) {
                *s += q;
            }
        }
        let c = sum.map(|s| s / n);
        mean.spheres[0].pose = Some(at(c));
        set(&mut mean.metadata[0].value, format_args!("{}", Exact((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())));
        buf.clear();
        Encode::encode(&self.scene, buf).expect("a Vec grows as needed");
    }

    /// `/metrics` as JSON into `out`.
    pub fn metrics(&self, snap: &Snapshot, m: &Metrics, out: &mut String) {
        let h = &snap.header;
        let p = self.prediction.as_ref();
        let envelope = match (p, self.anchor) {
            (Some(p), Some((t0, d0))) => d0 * (-p.distance_rate * (h.t - t0)).exp(),
            _ => f64::NAN,
        };
        out.clear();
        let _ = write!(
            out,
            r#"{{"step":{},"t":{},"epoch":{},"state_hash":"{:016x}""#,
            h.step,
            Json(h.t),
            h.epoch,
            h.state_hash
        );
        for (name, v) in Metrics::COLUMNS.iter().zip(m.values()) {
            let _ = write!(out, r#","{name}":{}"#, Json(v));
        }
        let _ = write!(
            out,
            r#","envelope":{},"practical_bound":{},"predicted_rate":{},"log10":{{"d":{},"d_p":{},"envelope":{}}}}}"#,
            Json(envelope),
            Json(p.map_or(f64::NAN, |p| p.practical_bound)),
            Json(p.map_or(f64::NAN, |p| p.distance_rate)),
            Json(m.d.log10()),
            Json(m.d_p.log10()),
            Json(envelope.log10())
        );
    }

    /// `/commands`: a log message for each input applied since the previous snapshot, handed
    /// to `emit` (the message, encoded, in `buf`).
    pub fn commands(&mut self, snap: &Snapshot, ns: u64, buf: &mut Vec<u8>, mut emit: impl FnMut(&[u8])) {
        let h = &snap.header;
        for (slot, la) in h.last_applied.iter().enumerate() {
            if la.client_id == 0 || *la == self.applied[slot] {
                continue;
            }
            let mut msg = std::mem::take(&mut self.log.message);
            msg.clear();
            let _ = write!(msg, "client {} seq {}: applied at step {}", la.client_id, la.seq, la.step);
            if la.step + 1 == h.step {
                let u = h.u;
                let _ = write!(msg, ", u_γ = ({}, {}, {})", Exact(u[0]), Exact(u[1]), Exact(u[2]));
            } else {
                msg.push_str(" (its u_γ was not seen: this monitor missed that step)");
            }
            self.log.message = msg;
            self.emit_log(log::Level::Info, la.client_id, ns, buf);
            emit(&buf[..]);
        }
        self.applied = h.last_applied;
    }

    /// `/acks`: a log message for `ack` (a refusal with its reason), into `buf`.
    pub fn ack(&mut self, ack: &Ack, ns: u64, buf: &mut Vec<u8>) {
        let mut msg = std::mem::take(&mut self.log.message);
        msg.clear();
        let level = match ack.status {
            AckStatus::Applied => log::Level::Info,
            AckStatus::Lost => log::Level::Error,
            _ => log::Level::Warning,
        };
        match ack.status {
            AckStatus::Applied => {
                let _ = write!(msg, "client {} seq {}: applied at step {}", ack.client_id, ack.seq, ack.step);
            }
            AckStatus::Lost => {
                let _ = write!(
                    msg,
                    "client {} seqs {}..={}: lost: {}",
                    ack.client_id,
                    ack.seq,
                    ack.apply_at_step,
                    AckStatus::Lost.reason()
                );
            }
            AckStatus::Evicted => {
                let _ = write!(
                    msg,
                    "client {}: evicted at step {}: {}",
                    ack.client_id,
                    ack.step,
                    AckStatus::Evicted.reason()
                );
            }
            s => {
                let _ = write!(
                    msg,
                    "client {} seq {} for step {}: refused at step {}: {} ({})",
                    ack.client_id,
                    ack.seq,
                    ack.apply_at_step,
                    ack.step,
                    s.name(),
                    s.reason()
                );
            }
        }
        self.log.message = msg;
        self.emit_log(level, ack.client_id, ns, buf);
    }

    /// A log message of the server itself (a reset, say), into `buf`.
    pub fn note(&mut self, text: std::fmt::Arguments<'_>, ns: u64, buf: &mut Vec<u8>) {
        let mut msg = std::mem::take(&mut self.log.message);
        msg.clear();
        let _ = msg.write_fmt(text);
        self.log.message = msg;
        self.emit_log(log::Level::Warning, 0, ns, buf);
    }

    fn emit_log(&mut self, level: log::Level, client: u64, ns: u64, buf: &mut Vec<u8>) {
        self.log.timestamp = Some(timestamp(ns));
        self.log.level = level as i32;
        self.log.name.clear();
        if client == 0 {
            self.log.name.push_str("sim-server");
        } else {
            let _ = write!(self.log.name, "client {client}");
        }
        buf.clear();
        Encode::encode(&self.log, buf).expect("a Vec grows as needed");
    }
}

/// Replaces `s` by `args`, keeping its allocation.
fn set(s: &mut String, args: std::fmt::Arguments<'_>) {
    s.clear();
    let _ = s.write_fmt(args);
}

/// A protobuf varint.
fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push(v as u8 | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

/// An f64 as JSON: exact (it reads back to the same bits), `null` when not finite.
struct Json(f64);

impl std::fmt::Display for Json {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_finite() {
            write!(f, "{}", Exact(self.0))
        } else {
            f.write_str("null")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message as _;
    use sim_protocol::{AgentState, SnapshotHeader};

    fn snapshot(n: usize) -> Snapshot {
        let agents = (0..n)
            .map(|i| {
                let a = i as f64 * 0.37;
                AgentState { q: [a.cos(), a.sin(), 0.0], p: [-a.sin() * 0.1, a.cos() * 0.1, 1e-300 * i as f64] }
            })
            .collect();
        let header = SnapshotHeader { step: 7, t: 0.07, n: n as u64, target_q: [0.0, 0.0, 1.0], ..Default::default() };
        Snapshot { header, agents, received_ns: 0 }
    }

    #[test]
    fn a_point_cloud_decodes_to_the_agents_bit_for_bit() {
        let mut enc = Encoder::new();
        let snap = snapshot(11);
        let mut buf = Vec::new();
        for max in [100, 4] {
            enc.agents(&snap, max, 70_000_000, &mut buf);
            let cloud = PointCloud::decode(&buf[..]).expect("prost reads what was written");
            assert_eq!(cloud.point_stride, POINT_STRIDE);
            assert_eq!(cloud.frame_id, FRAME_ID);
            assert_eq!(cloud.timestamp, Some(timestamp(70_000_000)));
            let s = stride(11, max);
            let chosen: Vec<usize> = (0..11).step_by(s).collect();
            assert_eq!(cloud.data.len(), chosen.len() * POINT_STRIDE as usize);
            for (point, &i) in cloud.data.chunks(POINT_STRIDE as usize).zip(&chosen) {
                let f = |k: usize| f64::from_le_bytes(point[8 * k..8 * k + 8].try_into().unwrap());
                let a = &snap.agents[i];
                let got = [f(0), f(1), f(2), f(3), f(4), f(5)].map(f64::to_bits);
                let want = [a.q[0], a.q[1], a.q[2], a.p[0], a.p[1], a.p[2]].map(f64::to_bits);
                assert_eq!(got, want, "agent {i}");
                assert_eq!(u32::from_le_bytes(point[56..60].try_into().unwrap()), i as u32);
            }
            // The hand-appended field is where prost puts it: encoding the decoded message
            // again gives the same bytes.
            let mut again = Vec::new();
            Encode::encode(&cloud, &mut again).unwrap();
            assert_eq!(again, buf, "max {max}");
        }
    }

    #[test]
    fn metrics_are_json_that_reads_back_exactly() {
        let enc = Encoder::new();
        let snap = snapshot(3);
        let m = Metrics {
            d: 0.1,
            d_p: 1.0 / 3.0,
            energy: f64::NAN,
            norm_drift: 0.0,
            tangent_drift: 0.0,
            target_norm_drift: 0.0,
            target_tangent_drift: 0.0,
            dissipated: 0.0,
        };
        let mut out = String::new();
        enc.metrics(&snap, &m, &mut out);
        assert!(out.starts_with(r#"{"step":7,"t":0.07,"epoch":0,"state_hash":"0000000000000000","d":0.1,"#), "{out}");
        // Every number reads back to the bits it was written from.
        let number = |key: &str, last: bool| -> f64 {
            let pattern = format!(r#""{key}":"#);
            let at = if last { out.rfind(&pattern) } else { out.find(&pattern) }.unwrap() + pattern.len();
            out[at..].split([',', '}']).next().unwrap().parse().unwrap()
        };
        assert_eq!(number("d_p", false).to_bits(), (1.0f64 / 3.0).to_bits(), "{out}");
        assert!(out.contains(r#""energy":null"#), "not finite: null, {out}");
        assert!(out.contains(r#""log10":{"d":-1,"d_p":"#) && out.ends_with(r#","envelope":null}}"#), "{out}");
        assert_eq!(number("d_p", true).to_bits(), (1.0f64 / 3.0).log10().to_bits(), "log10's d_p, {out}");
    }

    #[test]
    fn a_refusal_names_its_reason() {
        let mut enc = Encoder::new();
        let mut buf = Vec::new();
        let ack = Ack { client_id: 3, seq: 9, apply_at_step: 5, step: 6, send_ns: 0, status: AckStatus::AboveBound };
        enc.ack(&ack, 1, &mut buf);
        let log = Log::decode(&buf[..]).unwrap();
        assert_eq!(log.level, log::Level::Warning as i32);
        assert_eq!(log.name, "client 3");
        assert!(
            log.message.contains("above-bound") && log.message.contains(AckStatus::AboveBound.reason()),
            "{}",
            log.message
        );
    }
}
