//! Control requests: what each does to the run state; refusals carry a code for programs and
//! a reason naming what to fix for people.

use super::{Effect, Exit, FileDone, FileFault, Machine, Pending, Run, FIRST_ASSIGNED_ID};
use crate::journal::{Entry, Restored};
use crate::pace::Pace;
use crate::savefile;
use sim_core::Vec3;
use sim_protocol::{ControlRequest, ControlResponse, RefusalCode, Request};
use std::path::PathBuf;
use std::time::Instant;

/// A refused request: what kind of refusal, and why in words.
#[derive(Debug)]
pub(super) struct Refusal {
    code: RefusalCode,
    message: String,
}

impl Refusal {
    fn new(code: RefusalCode, message: impl Into<String>) -> Self {
        Refusal { code, message: message.into() }
    }

    /// A save file that could not be written or read: a path the server must not replace is
    /// an invalid value, anything the file system refused a file error.
    fn file(fault: FileFault) -> Self {
        match fault {
            FileFault::Forbidden(why) => Refusal::new(RefusalCode::InvalidValue, why),
            FileFault::Io(why) => Refusal::new(RefusalCode::FileError, why),
        }
    }
}

/// A request carried out: the confirmation, and the client id for `register` and `join`.
struct Done {
    message: String,
    client_id: u64,
}

/// What became of a request: answered now, or once its file is done.
enum Outcome {
    Answer(Result<Done, Refusal>),
    AfterFile,
}

impl From<String> for Done {
    fn from(message: String) -> Self {
        Done { message, client_id: 0 }
    }
}

impl From<&str> for Done {
    fn from(message: &str) -> Self {
        message.to_string().into()
    }
}

impl Machine {
    /// Answers one control request at `now`, or asks for its file first.
    pub(super) fn request(&mut self, raw: &ControlRequest, now: Instant) {
        let outcome = match raw.decode() {
            Err(e) => Outcome::Answer(Err(Refusal::new(RefusalCode::Malformed, e.to_string()))),
            // The IO side answers every file effect before the next event: a request while one
            // is pending is a broken caller, refused rather than left unanswered.
            Ok(_) if self.pending.is_some() => {
                Outcome::Answer(Err(Refusal::new(RefusalCode::WrongState, "a save or restore is in progress")))
            }
            Ok(req) => self.carry_out(req, now),
        };
        if let Outcome::Answer(answer) = outcome {
            self.answer(answer);
        }
    }

    /// The file of the pending save or restore is done: the request is answered now.
    pub(super) fn file_done(&mut self, done: FileDone) {
        let answer = match (self.pending.take(), done) {
            (Some(Pending::Save { path, step }), FileDone::Written(result)) => {
                result.map_err(Refusal::file).map(|()| {
                    self.note(format!("saved the state to {}", path.display()));
                    format!("saved step {step} to {}", path.display()).into()
                })
            }
            (Some(Pending::Restore { path, now }), FileDone::Read(result)) => {
                result.map_err(Refusal::file).and_then(|bytes| self.restore(&path, bytes, now)).map(Done::from)
            }
            (pending, done) => {
                debug_assert!(false, "a file done that no request waits for: {done:?} for {pending:?}");
                return;
            }
        };
        self.answer(answer);
    }

    fn answer(&mut self, answer: Result<Done, Refusal>) {
        let response = match answer {
            Ok(done) => self.response(RefusalCode::Accepted, &done.message, done.client_id),
            Err(refusal) => self.response(refusal.code, &refusal.message, 0),
        };
        self.effects.push(Effect::Respond(Box::new(response)));
    }

    fn response(&self, code: RefusalCode, message: &str, client_id: u64) -> ControlResponse {
        ControlResponse {
            ok: (code == RefusalCode::Accepted) as u32,
            schema: sim_protocol::SCHEMA_VERSION,
            protocol_hash: sim_protocol::protocol_hash(),
            status: self.status(),
            info: self.info,
            message: sim_protocol::encode_text_lossy(message),
            code: code as u32,
            _pad: 0,
            client_id,
        }
    }

    fn carry_out(&mut self, req: Request, now: Instant) -> Outcome {
        let k = self.world.step_index();
        if self.exit().is_some() && !matches!(req, Request::Status | Request::Info) {
            return Outcome::Answer(Err(Refusal::new(RefusalCode::WrongState, "the server is shutting down")));
        }
        match req {
            Request::SaveState { path } => {
                // The state of this moment, whenever the file is written.
                let path = PathBuf::from(path);
                self.effects.push(Effect::WriteSave { path: path.clone(), bytes: savefile::encode(&self.world) });
                self.pending = Some(Pending::Save { path, step: k });
                Outcome::AfterFile
            }
            Request::RestoreState { path } => {
                let path = PathBuf::from(path);
                self.effects.push(Effect::ReadSave { path: path.clone() });
                self.pending = Some(Pending::Restore { path, now });
                Outcome::AfterFile
            }
            req => Outcome::Answer(self.answer_now(req, now)),
        }
    }

    /// Carries out a request that needs no file.
    fn answer_now(&mut self, req: Request, now: Instant) -> Result<Done, Refusal> {
        use RefusalCode::{InvalidValue, UnknownClient, WrongState};
        let k = self.world.step_index();
        Ok(match req {
            Request::Status | Request::Info => "ok".into(),
            Request::Pause => match self.run {
                Run::Finished => format!("already holding at the until step {k}").into(),
                _ => {
                    self.run = Run::Paused;
                    self.note("paused by request".into());
                    format!("paused at step {k}").into()
                }
            },
            Request::Resume => {
                if self.run == Run::Finished {
                    let why = format!("the run reached --until at step {k}; use step or run-until to go on");
                    return Err(Refusal::new(WrongState, why));
                }
                self.run = Run::Running;
                self.reanchor(now);
                self.note("resumed by request".into());
                format!("resumed at step {k}").into()
            }
            Request::Step { count } => {
                self.run_to(k.saturating_add(count), now);
                format!("running {count} steps from step {k}").into()
            }
            Request::RunUntil { step } => {
                if step <= k {
                    let why = format!("run-until step {step} is not after the current step {k}");
                    return Err(Refusal::new(InvalidValue, why));
                }
                self.run_to(step, now);
                format!("running until step {step}").into()
            }
            Request::Reset => {
                // The scenario's start, restored into the world it has (its threads kept): the
                // bits of a world built afresh, as replay builds it.
                let (start, step) = (self.sc.initial().clone(), self.sc.start_step());
                self.world.restore(start, step, Vec3::zeros()).map_err(|e| Refusal::new(WrongState, e.to_string()))?;
                self.drop_pending(k);
                self.renewed(now);
                self.journal(Entry::Reset { step: k });
                let (step, hash) = (self.world.step_index(), self.world.state_hash());
                self.journal(Entry::Hash { step, hash });
                format!("reset to step {step}").into()
            }
            Request::SaveState { .. } | Request::RestoreState { .. } => unreachable!("asked for its file"),
            Request::SetPace { pace } => {
                let invalid = |e: anyhow::Error| Refusal::new(InvalidValue, format!("{e:#}"));
                let pace = Pace::parse(&pace).map_err(invalid)?;
                // A period longer than the pace allows is refused, not capped.
                pace.check(self.world.dt()).map_err(invalid)?;
                self.pace = pace;
                self.reanchor(now);
                self.note(format!("pace set to {}", self.pace));
                format!("pace {}", self.pace).into()
            }
            Request::Shutdown => {
                self.stop(Exit::Requested);
                "shutting down".into()
            }
            Request::Register { client, node } => {
                let client = self.client_id(client)?;
                // A (re)registration starts a new sequence: a restarted client counts from 1 again.
                self.clients.register(client, node);
                if let Some(c) = self.clients.get_mut(client) {
                    c.last_seq = None;
                    c.last_seen = None;
                }
                self.publish_again();
                Done { message: format!("client {client} registered"), client_id: client }
            }
            Request::Join { client, node, deadline_ms, policy } => {
                let client = self.client_id(client)?;
                self.join(client, node, deadline_ms, policy, now);
                self.publish_again();
                self.note(format!("lockstep client {client} joined (deadline {deadline_ms} ms, policy {policy})"));
                Done { message: format!("client {client} joined lockstep"), client_id: client }
            }
            Request::Leave { client } => {
                let Some(c) = self.clients.get_mut(client) else {
                    let why = format!("leave: client {client} is not registered");
                    return Err(Refusal::new(UnknownClient, why));
                };
                if c.lockstep.take().is_none() {
                    // Leaving twice is not an error: the client is where it asked to be.
                    return Ok(format!("client {client} was not a lockstep participant").into());
                }
                self.note(format!("lockstep client {client} left"));
                self.announce_if_empty();
                format!("client {client} left lockstep").into()
            }
            Request::ThinEvery { every } => {
                // Not journaled as an input: what is published changes, never the state.
                self.thin_every = every;
                self.note(format!("snapshot-thin every {every} steps (0: off)"));
                match every {
                    0 => "snapshot-thin off".into(),
                    k => format!("snapshot-thin every {k} steps").into(),
                }
            }
        })
    }

    /// The id of a registering client: its own, or a new one when it asked with 0. Ids from 2^32
    /// up are the server's to give: one is taken only by the client it was given to (registered
    /// already), so an assigned id is never shared.
    fn client_id(&mut self, asked: Option<u64>) -> Result<u64, Refusal> {
        match asked {
            Some(id) if id >= FIRST_ASSIGNED_ID && self.clients.get(id).is_none() => Err(Refusal::new(
                RefusalCode::InvalidValue,
                format!("client id {id} is in the range the server assigns (from 2^32): pick one below, or send 0 to be given one"),
            )),
            Some(id) => Ok(id),
            None => self.assign_id().ok_or_else(|| Refusal::new(RefusalCode::Limit, "no client id left to assign")),
        }
    }

    /// `restore-state`: the world from the save file read from `path`, read once, so that what
    /// is restored is what the journal keeps.
    fn restore(&mut self, path: &std::path::Path, bytes: Vec<u8>, now: Instant) -> Result<String, Refusal> {
        let k = self.world.step_index();
        let bad = |e: String| Refusal::new(RefusalCode::BadFile, format!("{}: {e}", path.display()));
        let saved = savefile::decode(&bytes, &self.world).map_err(|e| bad(format!("{e:#}")))?;
        let digest = saved.checksum;
        self.world.restore(saved.state, saved.step, saved.held).map_err(|e| bad(e.to_string()))?;
        self.drop_pending(k);
        self.renewed(now);
        let (new_step, hash) = (self.world.step_index(), self.world.state_hash());
        self.note(format!("restored step {new_step} from {} (save file {digest:016x})", path.display()));
        self.journal(Entry::Restore { step: k, state: Restored::new(digest, bytes), new_step, hash });
        Ok(format!("restored step {new_step} from {}", path.display()))
    }

    /// Publishes the current step once more for a client that just registered or joined: a
    /// client behind a gateway subscribed to a link that relays only what is published after it
    /// connected, so iceoryx2's history does not reach it, and a lockstep server waiting for it
    /// would otherwise never publish the step it waits on (PROTOCOL.md, sections 3.6 and 6).
    /// Readers that had it see the same (epoch, step) again and skip it.
    fn publish_again(&mut self) {
        self.publish_now();
    }

    fn run_to(&mut self, step: u64, now: Instant) {
        self.run = Run::RunningTo(step);
        self.reanchor(now);
    }

    /// After a reset or restore: a new epoch, published at once; a finished run runs again, a
    /// running-to run already at or past its target is paused (before the snapshot, which then
    /// carries the flag, and the response), any other run state is kept.
    fn renewed(&mut self, now: Instant) {
        self.epoch += 1;
        match self.run {
            Run::Finished => self.run = Run::Running,
            Run::RunningTo(target) if self.world.step_index() >= target => {
                self.run = Run::Paused;
                self.note("paused: the new state is at or past the requested step".into());
            }
            _ => {}
        }
        self.reanchor(now);
        self.publish_now();
    }
}
