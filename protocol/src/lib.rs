//! # The spheretrack wire protocol
//!
//! One definition of everything that crosses a process boundary, shared by `sim-server`, the
//! clients and the tests; `PROTOCOL.md` at the repository root is its specification for other
//! languages, and a test checks that the two agree.
//!
//! - [`types`]: the `#[repr(C)]` [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend) types, with
//!   explicit type names and explicit padding.
//! - [`codes`]: every enum that travels as a u32, declared once with its values, names and
//!   meanings (`TryFrom<u32>` is the one decoder).
//! - [`decode`]: requests and commands decoded once into typed values, or refused with a reason.
//! - [`layout`]: the layout as data, and [`protocol_hash`], the fingerprint clients compare.
//! - [`services`]: the instance's service names and the builders every side uses, so QoS can
//!   never disagree.
//! - [`signals`]: SIGINT/SIGTERM as termination requests, apart from interrupted waits.
//! - [`wait`]: block, spin or hybrid waits, for server and clients alike.
//! - [`stdout`]: printing that ends quietly when the reader of stdout has gone (`| head`).
//! - [`csv_file`]: the CSV outputs (metrics, states) written in blocks, for server and clients.
//!
//! Services of an instance `I` (every name starts with `spheretrack/I/`):
//!
//! | name | pattern | payload | who writes |
//! |---|---|---|---|
//! | `snapshot` | publish-subscribe, history 1 | `[AgentState]` + [`SnapshotHeader`] | the server, every step |
//! | `snapshot` | event | — | the server, after each snapshot |
//! | `commands` | publish-subscribe | [`TargetCommand`] | any client |
//! | `acks` | publish-subscribe | [`CommandAck`] | the server, one per command |
//! | `control` | request-response | [`ControlRequest`] → [`ControlResponse`] | clients ask, the server answers |
//! | `wake` | event | — | clients, after a command or request, so a waiting server wakes |
//! | `summary` | publish-subscribe, history 1 | [`Summary`] | the server, every step while read |
//! | `snapshot-thin` | publish-subscribe, history 1 | as `snapshot` | the server, every K steps after `thin-every K` |
//! | `control-relay/requests`, `…/responses` | publish-subscribe | [`ControlRequest`], [`ControlResponse`] + [`RelayTag`] | `sim-gateway`s, carrying `control` between hosts |
//! | `control-relay/snapshots` | publish-subscribe | as `snapshot` | the server's host's `sim-gateway`, the newest snapshot again for a clients' host that missed it |

pub mod codes;
pub mod csv_file;
pub mod decode;
pub mod layout;
#[cfg(feature = "model")]
pub mod model;
pub mod services;
pub mod signals;
pub mod stdout;
pub mod types;
pub mod wait;

pub use codes::*;
pub use decode::{
    decode_text, decode_text_lossy, encode_text, encode_text_lossy, Action, Command, Request, RequestError, TextTooLong,
};
pub use iceoryx2;
pub use layout::{protocol_hash, UnknownValue};
pub use services::*;
pub use types::*;
pub use wait::WaitStrategy;

/// Bumped on every incompatible change of a type (the [`protocol_hash`] changes with any layout
/// change anyway; the schema names the generation for people).
pub const SCHEMA_VERSION: u32 = 3;
