//! Target commands: validation, the queue of future steps, application at their step, acks.

use super::{Ports, Session, MAX_PENDING};
use crate::journal::bits;
use sim_core::Vec3;
use sim_protocol::{AckStatus, CommandAck, CommandKind, LastApplied, TargetCommand, MAX_SOURCES};
use tracing::warn;

impl Session {
    fn ack(&self, ports: &Ports, c: &TargetCommand, status: AckStatus, step: u64) {
        let ack = CommandAck {
            client_id: c.client_id,
            seq: c.seq,
            apply_at_step: c.apply_at_step,
            step,
            send_ns: c.send_ns,
            status: status as u32,
            _pad: 0,
        };
        if let Err(e) = ports.acks.send_copy(ack) {
            warn!("cannot send an ack: {e:?}");
        }
    }

    fn check(&self, c: &TargetCommand) -> Result<(), AckStatus> {
        let kind = match c.kind {
            k if k == CommandKind::Input as u32 => CommandKind::Input,
            k if k == CommandKind::Done as u32 => CommandKind::Done,
            _ => return Err(AckStatus::BadKind),
        };
        let client = self.clients.iter().find(|x| x.id == c.client_id).ok_or(AckStatus::UnknownClient)?;
        if client.last_seq.is_some_and(|s| c.seq <= s) {
            return Err(AckStatus::StaleSeq);
        }
        if kind == CommandKind::Input {
            if !self.external {
                return Err(AckStatus::BuiltinControl);
            }
            if !c.u.iter().all(|x| x.is_finite()) {
                return Err(AckStatus::NonFinite);
            }
            let norm = c.u.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > self.max_u {
                return Err(AckStatus::AboveBound);
            }
        }
        if c.apply_at_step < self.world.step_index() {
            return Err(AckStatus::Late);
        }
        if self.pending_len >= MAX_PENDING {
            return Err(AckStatus::QueueFull);
        }
        Ok(())
    }

    pub(super) fn take_commands(&mut self, ports: &Ports) {
        loop {
            let c = match ports.commands.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive commands: {e:?}");
                    break;
                }
            };
            match self.check(&c) {
                Err(status) => self.ack(ports, &c, status, self.world.step_index()),
                Ok(()) => {
                    if let Some(client) = self.client_mut(c.client_id) {
                        client.last_seq = Some(c.seq);
                        if let Some(p) = client.lockstep.as_mut() {
                            p.ready_through = Some(p.ready_through.map_or(c.apply_at_step, |r| r.max(c.apply_at_step)));
                        }
                    }
                    self.pending.entry(c.apply_at_step).or_default().push(c);
                    self.pending_len += 1;
                }
            }
        }
    }

    /// Applies the commands due at the current step: the highest (client id, seq) input wins.
    pub(super) fn apply_due(&mut self, ports: &Ports) {
        let k = self.world.step_index();
        let Some(cmds) = self.pending.remove(&k) else { return };
        self.pending_len -= cmds.len();
        let winner =
            cmds.iter().filter(|c| c.kind == CommandKind::Input as u32).max_by_key(|c| (c.client_id, c.seq)).copied();
        for c in &cmds {
            let is_winner = winner.is_some_and(|w| w.client_id == c.client_id && w.seq == c.seq);
            let status = if c.kind == CommandKind::Done as u32 || is_winner {
                AckStatus::Applied
            } else {
                AckStatus::Superseded
            };
            if is_winner {
                self.world.hold_input(Vec3::new(c.u[0], c.u[1], c.u[2]));
                self.journal_line(format_args!(
                    "input {k} {} {} {} {} {}",
                    c.client_id,
                    c.seq,
                    bits(c.u[0]),
                    bits(c.u[1]),
                    bits(c.u[2])
                ));
                if let Some(slot) = self.clients.iter().position(|x| x.id == c.client_id).filter(|s| *s < MAX_SOURCES) {
                    self.last_applied[slot] = LastApplied { client_id: c.client_id, seq: c.seq, step: k };
                }
            }
            self.ack(ports, c, status, k);
        }
    }

    pub(super) fn drop_pending(&mut self, ports: &Ports) {
        let pending = std::mem::take(&mut self.pending);
        self.pending_len = 0;
        for c in pending.values().flatten() {
            self.ack(ports, c, AckStatus::Superseded, self.world.step_index());
        }
        for c in &mut self.clients {
            if let Some(p) = c.lockstep.as_mut() {
                p.ready_through = None;
            }
        }
    }
}
