//! Control requests: every kind is answered, refusals carry a reason naming what to fix.

use super::{Client, Exit, Participant, Ports, Session};
use crate::pace::Pace;
use crate::savefile;
use anyhow::{bail, Context, Result};
use sim_protocol::{ControlKind, ControlRequest, ControlResponse, TimeoutPolicy};
use std::path::PathBuf;
use std::time::Duration;
use tracing::warn;

impl Session {
    fn respond(&self, ok: bool, message: &str) -> ControlResponse {
        let spec = self.sc.model.spec();
        let (pace, pace_factor) = self.pace.wire();
        ControlResponse {
            ok: ok as u32,
            schema: sim_protocol::SCHEMA_VERSION,
            step: self.world.step_index(),
            t: self.world.time(),
            state_hash: self.world.state_hash(),
            flags: self.flags(),
            pace,
            pace_factor,
            overruns: self.overruns,
            participants: self.participants().count() as u64,
            epoch: self.epoch,
            n: spec.n as u64,
            dt: self.world.dt(),
            params: [spec.sigma, spec.c_q, spec.c_p, spec.psi, spec.k0, self.sc.file.a],
            model: match spec.geometry {
                sim_core::Geometry::Sphere => sim_protocol::MODEL_SPHERE,
                sim_core::Geometry::Flat => sim_protocol::MODEL_FLAT,
            },
            law: match spec.law {
                sim_core::ControlLaw::None => sim_protocol::LAW_NONE,
                sim_core::ControlLaw::Paper => sim_protocol::LAW_PAPER,
                sim_core::ControlLaw::Exact => sim_protocol::LAW_EXACT,
                sim_core::ControlLaw::MatchTarget => sim_protocol::LAW_TARGET,
            },
            protocol_hash: sim_protocol::protocol_hash(),
            scenario: sim_protocol::encode_text_lossy(&self.sc.file.name),
            message: sim_protocol::encode_text_lossy(message),
        }
    }

    fn control(&mut self, req: &ControlRequest, ports: &Ports) -> ControlResponse {
        match self.try_control(req, ports) {
            Ok(msg) => self.respond(true, &msg),
            Err(e) => self.respond(false, &format!("{e:#}")),
        }
    }

    fn try_control(&mut self, req: &ControlRequest, ports: &Ports) -> Result<String> {
        let Some(kind) = ControlKind::from_u32(req.kind) else {
            bail!("unknown control request kind {} (see sim_protocol::ControlKind)", req.kind);
        };
        let text = sim_protocol::decode_text(&req.text);
        let k = self.world.step_index();
        Ok(match kind {
            ControlKind::Status | ControlKind::Info => "ok".into(),
            ControlKind::Pause => {
                self.paused = true;
                self.note(format_args!("paused by request"));
                format!("paused at step {k}")
            }
            ControlKind::Resume => {
                if self.finished {
                    bail!("the run reached --until at step {k}; use step or run-until to go on");
                }
                self.paused = false;
                self.stop_at = None;
                self.reanchor();
                self.note(format_args!("resumed by request"));
                format!("resumed at step {k}")
            }
            ControlKind::Step => {
                if req.arg == 0 {
                    bail!("step needs a count ≥ 1 in `arg`");
                }
                self.run_to(k.saturating_add(req.arg));
                format!("running {} steps from step {k}", req.arg)
            }
            ControlKind::RunUntil => {
                if req.arg <= k {
                    bail!("run-until step {} is not after the current step {k}", req.arg);
                }
                self.run_to(req.arg);
                format!("running until step {}", req.arg)
            }
            ControlKind::Reset => {
                self.drop_pending(ports);
                self.world = super::served_world(&self.sc)?;
                self.epoch += 1;
                self.finished = false;
                self.reanchor();
                let (new_step, hash) = (self.world.step_index(), self.world.state_hash());
                self.journal_line(format_args!("reset {k}"));
                self.journal_line(format_args!("hash {new_step} {hash:016x}"));
                self.publish_now(ports);
                format!("reset to step {new_step}")
            }
            ControlKind::SaveState => {
                let path = path_arg(&text, "save-state")?;
                savefile::save(&self.world, &path)?;
                self.note(format_args!("saved the state to {}", path.display()));
                format!("saved step {k} to {}", path.display())
            }
            ControlKind::RestoreState => {
                let path = path_arg(&text, "restore-state")?;
                if path.to_str().is_none_or(|p| p.contains(char::is_whitespace)) {
                    bail!("restore-state: the path must be UTF-8 without spaces (it is journaled as one word)");
                }
                let saved = savefile::load(&path, self.world.model().n())?;
                self.drop_pending(ports);
                self.world.restore(saved.state, saved.step, saved.held)?;
                self.epoch += 1;
                self.finished = false;
                self.reanchor();
                let (new_step, hash) = (self.world.step_index(), self.world.state_hash());
                self.journal_line(format_args!("restore {k} {} {new_step} {hash:016x}", path.display()));
                self.publish_now(ports);
                format!("restored step {new_step} from {}", path.display())
            }
            ControlKind::SetPace => {
                let pace = Pace::parse(&text)?;
                self.pace = pace;
                self.reanchor();
                self.note(format_args!("pace set to {pace}"));
                format!("pace {}", self.pace)
            }
            ControlKind::Shutdown => {
                self.exit = Some(Exit::Requested);
                "shutting down".into()
            }
            ControlKind::Register => {
                self.register(req.client_id)?;
                format!("client {} registered", req.client_id)
            }
            ControlKind::Join => {
                let policy = TimeoutPolicy::from_u32(req.policy).with_context(|| {
                    format!("join: unknown timeout policy {} (0 hold, 1 pause, 2 evict, 3 abort)", req.policy)
                })?;
                if req.arg == 0 {
                    bail!("join: the deadline `arg` must be ≥ 1 ms");
                }
                self.register(req.client_id)?;
                let client = self.client_mut(req.client_id).expect("just registered");
                client.lockstep =
                    Some(Participant { deadline: Duration::from_millis(req.arg), policy, ready_through: None });
                self.note(format_args!(
                    "lockstep client {} joined (deadline {} ms, policy {})",
                    req.client_id,
                    req.arg,
                    policy.name()
                ));
                format!("client {} joined lockstep", req.client_id)
            }
            ControlKind::Leave => {
                let Some(client) = self.client_mut(req.client_id) else {
                    bail!("leave: client {} is not registered", req.client_id);
                };
                client.lockstep = None;
                self.note(format_args!("lockstep client {} left", req.client_id));
                format!("client {} left lockstep", req.client_id)
            }
        })
    }

    fn run_to(&mut self, step: u64) {
        self.stop_at = Some(step);
        self.paused = false;
        self.finished = false;
        self.reanchor();
    }

    fn register(&mut self, id: u64) -> Result<()> {
        if id == 0 {
            bail!("client id 0 is reserved; pick another");
        }
        if self.clients.iter().all(|c| c.id != id) {
            self.clients.push(Client { id, last_seq: None, lockstep: None });
        }
        Ok(())
    }

    pub(super) fn answer_requests(&mut self, ports: &Ports) {
        loop {
            let active = match ports.control.receive() {
                Ok(Some(active)) => active,
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive control requests: {e:?}");
                    break;
                }
            };
            let req = *active.payload();
            let resp = self.control(&req, ports);
            if let Err(e) = active.send_copy(resp) {
                warn!("cannot answer a control request (client gone?): {e:?}");
            }
        }
    }
}

fn path_arg(text: &str, what: &str) -> Result<PathBuf> {
    if text.is_empty() {
        bail!("{what} needs a file path in `text`");
    }
    Ok(PathBuf::from(text))
}
