//! Wire values to typed values, once: a [`ControlRequest`] becomes a [`Request`], a
//! [`TargetCommand`] a [`Command`], or a refusal that says what is wrong.

use crate::layout::UnknownValue;
use crate::{AckStatus, CommandKind, ControlKind, ControlRequest, TargetCommand, TimeoutPolicy};

/// A text that does not fit a fixed field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("text of {len} bytes does not fit the field of {max} bytes")]
pub struct TextTooLong {
    /// Its length in bytes.
    pub len: usize,
    /// The field's capacity.
    pub max: usize,
}

/// NUL-pads `s` into a fixed field.
pub fn encode_text<const N: usize>(s: &str) -> Result<[u8; N], TextTooLong> {
    let bytes = s.as_bytes();
    if bytes.len() > N {
        return Err(TextTooLong { len: bytes.len(), max: N });
    }
    let mut out = [0u8; N];
    out[..bytes.len()].copy_from_slice(bytes);
    Ok(out)
}

/// `s` cut at a character boundary to fit a fixed field (for the server's own texts).
pub fn encode_text_lossy<const N: usize>(s: &str) -> [u8; N] {
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    encode_text(&s[..end]).expect("cut to fit")
}

/// A text field: the bytes up to the first NUL (or the whole field) as UTF-8, or the offset of
/// the first byte that is not.
pub fn decode_text(bytes: &[u8]) -> Result<&str, std::str::Utf8Error> {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end])
}

/// A text field for display: invalid UTF-8 replaced (never used to act on).
pub fn decode_text_lossy(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// A control request, decoded and checked for what it says by itself (whether it can be carried
/// out depends on the server's state).
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// [`ControlKind::Status`].
    Status,
    /// [`ControlKind::Info`].
    Info,
    /// [`ControlKind::Pause`].
    Pause,
    /// [`ControlKind::Resume`].
    Resume,
    /// [`ControlKind::Step`]: `count ≥ 1` more steps.
    Step {
        /// How many.
        count: u64,
    },
    /// [`ControlKind::RunUntil`].
    RunUntil {
        /// The step to pause at.
        step: u64,
    },
    /// [`ControlKind::Reset`].
    Reset,
    /// [`ControlKind::SaveState`].
    SaveState {
        /// The file.
        path: String,
    },
    /// [`ControlKind::RestoreState`].
    RestoreState {
        /// The file.
        path: String,
    },
    /// [`ControlKind::SetPace`].
    SetPace {
        /// `fast`, `realtime[:F]` or `lockstep`, as sent (the server parses it).
        pace: String,
    },
    /// [`ControlKind::Shutdown`].
    Shutdown,
    /// [`ControlKind::Register`].
    Register {
        /// The client; `None` (id 0 on the wire): the server assigns one.
        client: Option<u64>,
        /// The sender's iceoryx2 node id (0: not given).
        node: u128,
    },
    /// [`ControlKind::Join`].
    Join {
        /// The client; `None` (id 0 on the wire): the server assigns one.
        client: Option<u64>,
        /// The sender's iceoryx2 node id (0: not given).
        node: u128,
        /// The deadline per step in ms (≥ 1).
        deadline_ms: u64,
        /// What happens when it passes.
        policy: TimeoutPolicy,
    },
    /// [`ControlKind::Leave`].
    Leave {
        /// The client.
        client: u64,
    },
    /// [`ControlKind::ThinEvery`].
    ThinEvery {
        /// Publish on `snapshot-thin` every this many steps; 0 stops it.
        every: u64,
    },
}

/// Why a control request cannot be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RequestError {
    /// `kind` is not a [`ControlKind`]. The message names the range, not every kind, so that
    /// it fits the response's 192 bytes whole.
    #[error("unknown control request kind {}; valid kinds are {} to {} (see PROTOCOL.md, ControlKind)", .0.value, first_kind(), last_kind())]
    UnknownKind(UnknownValue),
    /// `policy` is not a [`TimeoutPolicy`].
    #[error("join: {0}")]
    UnknownPolicy(UnknownValue),
    /// `text` is not UTF-8.
    #[error("{kind}: `text` is not valid UTF-8 (byte {at} is not); send the path or pace as UTF-8, NUL-padded")]
    TextNotUtf8 {
        /// The request.
        kind: ControlKind,
        /// The offset of the first bad byte.
        at: usize,
    },
    /// `text` is empty where a path or pace is needed.
    #[error("{kind} needs {what} in `text`")]
    MissingText {
        /// The request.
        kind: ControlKind,
        /// What it needs.
        what: &'static str,
    },
    /// `arg` is 0 where a count or deadline ≥ 1 is needed.
    #[error("{kind} needs {what} ≥ 1 in `arg`")]
    ZeroArg {
        /// The request.
        kind: ControlKind,
        /// What `arg` means for it.
        what: &'static str,
    },
}

fn first_kind() -> String {
    let k = ControlKind::ALL[0];
    format!("{} ({k})", k as u32)
}

fn last_kind() -> String {
    let k = ControlKind::ALL[ControlKind::ALL.len() - 1];
    format!("{} ({k})", k as u32)
}

impl ControlRequest {
    /// Decodes the request; see [`Request`].
    pub fn decode(&self) -> Result<Request, RequestError> {
        let kind = ControlKind::try_from(self.kind).map_err(RequestError::UnknownKind)?;
        let text = |what| -> Result<String, RequestError> {
            let s = decode_text(&self.text).map_err(|e| RequestError::TextNotUtf8 { kind, at: e.valid_up_to() })?;
            if s.is_empty() {
                return Err(RequestError::MissingText { kind, what });
            }
            Ok(s.to_string())
        };
        let client = (self.client_id != 0).then_some(self.client_id);
        let node = self.node_id();
        Ok(match kind {
            ControlKind::Status => Request::Status,
            ControlKind::Info => Request::Info,
            ControlKind::Pause => Request::Pause,
            ControlKind::Resume => Request::Resume,
            ControlKind::Step if self.arg == 0 => return Err(RequestError::ZeroArg { kind, what: "a count" }),
            ControlKind::Step => Request::Step { count: self.arg },
            ControlKind::RunUntil => Request::RunUntil { step: self.arg },
            ControlKind::Reset => Request::Reset,
            ControlKind::SaveState => Request::SaveState { path: text("a file path")? },
            ControlKind::RestoreState => Request::RestoreState { path: text("a file path")? },
            ControlKind::SetPace => Request::SetPace { pace: text("a pace (fast, realtime[:F], lockstep)")? },
            ControlKind::Shutdown => Request::Shutdown,
            ControlKind::Register => Request::Register { client, node },
            ControlKind::Join => {
                let policy = TimeoutPolicy::try_from(self.policy).map_err(RequestError::UnknownPolicy)?;
                if self.arg == 0 {
                    return Err(RequestError::ZeroArg { kind, what: "a deadline in ms" });
                }
                Request::Join { client, node, deadline_ms: self.arg, policy }
            }
            ControlKind::Leave => Request::Leave { client: self.client_id },
            ControlKind::ThinEvery => Request::ThinEvery { every: self.arg },
        })
    }
}

/// What a decoded command asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Hold `u` from the command's step on.
    Input([f64; 3]),
    /// No new input; in lockstep: done with the command's step.
    Done,
}

/// A target command, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The sender.
    pub client_id: u64,
    /// Its sequence number.
    pub seq: u64,
    /// The step it is for.
    pub apply_at_step: u64,
    /// Echoed in the ack.
    pub send_ns: u64,
    /// What it asks for.
    pub action: Action,
}

impl TargetCommand {
    /// Decodes the command: an unknown kind is [`AckStatus::BadKind`], a NaN or infinite input
    /// [`AckStatus::NonFinite`].
    pub fn decode(&self) -> Result<Command, AckStatus> {
        let action = match CommandKind::try_from(self.kind).map_err(|_| AckStatus::BadKind)? {
            CommandKind::Input if self.u.iter().all(|x| x.is_finite()) => Action::Input(self.u),
            CommandKind::Input => return Err(AckStatus::NonFinite),
            CommandKind::Done => Action::Done,
        };
        Ok(Command {
            client_id: self.client_id,
            seq: self.seq,
            apply_at_step: self.apply_at_step,
            send_ns: self.send_ns,
            action,
        })
    }
}

impl Command {
    /// The ack of this command with `status` at `step`.
    pub fn ack(&self, status: AckStatus, step: u64) -> crate::CommandAck {
        crate::CommandAck::new(self.client_id, self.seq, self.apply_at_step, self.send_ns, status, step)
    }
}

impl TargetCommand {
    /// The ack of this (undecodable) command with `status` at `step`.
    pub fn ack(&self, status: AckStatus, step: u64) -> crate::CommandAck {
        crate::CommandAck::new(self.client_id, self.seq, self.apply_at_step, self.send_ns, status, step)
    }
}

impl crate::CommandAck {
    /// An ack: of a command (its client, seq, step and send time), or a notice (`seq` 0).
    pub fn new(client_id: u64, seq: u64, apply_at_step: u64, send_ns: u64, status: AckStatus, step: u64) -> Self {
        crate::CommandAck { client_id, seq, apply_at_step, step, send_ns, status: status as u32, _pad: 0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_fields_round_trip_and_refuse_overflow() {
        let t: [u8; 8] = encode_text("abc").unwrap();
        assert_eq!(decode_text(&t), Ok("abc"));
        assert!(encode_text::<2>("abc").is_err());
        assert_eq!(decode_text_lossy(&encode_text_lossy::<4>("héllo")), "hél");
        assert_eq!(decode_text_lossy(&encode_text_lossy::<2>("héllo")), "h");
    }

    #[test]
    fn a_path_that_is_not_utf8_is_refused_not_replaced() {
        let mut req = ControlRequest::new(ControlKind::SaveState);
        req.text[..6].copy_from_slice(b"/tmp/\xff");
        let err = req.decode().unwrap_err();
        assert_eq!(err, RequestError::TextNotUtf8 { kind: ControlKind::SaveState, at: 5 });
        assert!(err.to_string().starts_with("save-state: `text` is not valid UTF-8 (byte 5"), "{err}");
    }

    #[test]
    fn requests_decode_to_what_they_say_or_name_the_fix() {
        let req = |k: ControlKind| ControlRequest::new(k);
        assert_eq!(req(ControlKind::Step).with_arg(3).decode(), Ok(Request::Step { count: 3 }));
        assert_eq!(req(ControlKind::Step).decode().unwrap_err().to_string(), "step needs a count ≥ 1 in `arg`");
        assert_eq!(
            req(ControlKind::SaveState).decode().unwrap_err().to_string(),
            "save-state needs a file path in `text`"
        );
        let mut join = req(ControlKind::Join).with_client(7).with_arg(500);
        join.policy = 2;
        assert_eq!(
            join.decode(),
            Ok(Request::Join { client: Some(7), node: 0, deadline_ms: 500, policy: TimeoutPolicy::Evict })
        );
        join.policy = 9;
        assert!(join.decode().unwrap_err().to_string().starts_with("join: unknown timeout policy 9"));
        let node = 0x1234_5678_9abc_def0_1122_3344_5566_7788_u128;
        assert_eq!(
            req(ControlKind::Register).with_node(node).decode(),
            Ok(Request::Register { client: None, node }),
            "id 0 asks the server for one; the node id crosses whole"
        );
        let unknown = ControlRequest { kind: 99, ..Default::default() };
        assert_eq!(
            unknown.decode().unwrap_err().to_string(),
            "unknown control request kind 99; valid kinds are 1 (status) to 15 (thin-every) (see PROTOCOL.md, ControlKind)"
        );
    }

    #[test]
    fn commands_decode_once_into_a_typed_action() {
        let c =
            TargetCommand { client_id: 1, seq: 2, apply_at_step: 3, u: [1.0, 0.0, 0.0], kind: 0, ..Default::default() };
        assert_eq!(c.decode().unwrap().action, Action::Input([1.0, 0.0, 0.0]));
        assert_eq!(TargetCommand { kind: 1, u: [f64::NAN; 3], ..c }.decode().unwrap().action, Action::Done);
        assert_eq!(TargetCommand { u: [f64::NAN, 0.0, 0.0], ..c }.decode(), Err(AckStatus::NonFinite));
        assert_eq!(TargetCommand { kind: 7, ..c }.decode(), Err(AckStatus::BadKind));
    }

    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        /// A request with any bytes in every field, the kind biased towards real kinds (the
        /// rest of the field space is decoded too).
        fn any_request() -> impl Strategy<Value = ControlRequest> {
            let kind = prop_oneof![3 => 0u32..18, 1 => any::<u32>()];
            let text = proptest::collection::vec(any::<u8>(), 0..=crate::TEXT_LEN);
            (kind, prop_oneof![0u32..5, any::<u32>()], any::<u64>(), any::<u64>(), text, any::<[u64; 2]>()).prop_map(
                |(kind, policy, client_id, arg, bytes, node)| {
                    let mut text = [0u8; crate::TEXT_LEN];
                    text[..bytes.len()].copy_from_slice(&bytes);
                    ControlRequest { kind, policy, client_id, arg, text, node }
                },
            )
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(4096))]

            #[test]
            fn any_request_decodes_or_is_refused_with_a_message_that_fits(req in any_request()) {
                match req.decode() {
                    Ok(r) => {
                        // What it says is what was sent.
                        if let Request::Step { count } = r { prop_assert_eq!(count, req.arg) }
                        if let Request::Register { client, node } = r {
                            prop_assert_eq!(client.unwrap_or(0), req.client_id);
                            prop_assert_eq!(node, req.node_id());
                        }
                    }
                    Err(e) => {
                        let m = e.to_string();
                        prop_assert!(!m.is_empty() && m.len() <= crate::TEXT_LEN, "{} bytes: {}", m.len(), m);
                    }
                }
            }

            #[test]
            fn any_command_decodes_or_gets_its_status(
                kind in prop_oneof![0u32..3, any::<u32>()],
                u in any::<[u64; 3]>(),
                seq in any::<u64>(),
                step in any::<u64>(),
            ) {
                let u = u.map(f64::from_bits);
                let cmd = TargetCommand { client_id: 1, seq, apply_at_step: step, u, kind, ..Default::default() };
                match cmd.decode() {
                    Ok(c) => {
                        prop_assert_eq!((c.seq, c.apply_at_step), (seq, step));
                        if let Action::Input(v) = c.action { prop_assert!(v.iter().all(|x| x.is_finite())) }
                    }
                    Err(status) => prop_assert!(matches!(status, AckStatus::BadKind | AckStatus::NonFinite)),
                }
            }
        }
    }
}
