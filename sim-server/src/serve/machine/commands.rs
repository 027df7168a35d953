//! Target commands: each checked on arrival (refused at once with its reason, or queued for its
//! step), gaps in a client's seqs told as `lost`, and the commands due applied at their step.

use super::{Effect, Machine};
use crate::journal::Entry;
use crate::serve::queue::winner;
use sim_core::Vec3;
use sim_protocol::{AckStatus, Action, Command, CommandKind, LastApplied, TargetCommand, MAX_SOURCES};

impl Machine {
    /// Takes in a command: refused at once with its reason, or queued for its step.
    pub(super) fn command(&mut self, raw: &TargetCommand) {
        let k = self.world.step_index();
        self.notice_gap(raw, k);
        let cmd = match self.check(raw) {
            Ok(cmd) => cmd,
            Err(status) => {
                self.effects.push(Effect::Ack(raw.ack(status, k)));
                return;
            }
        };
        let client = self.clients.get_mut(cmd.client_id).expect("checked: registered");
        client.last_seq = Some(cmd.seq);
        if let Some(p) = client.lockstep.as_mut() {
            p.ready_through = Some(p.ready_through.map_or(cmd.apply_at_step, |r| r.max(cmd.apply_at_step)));
        }
        self.queue.push(cmd);
    }

    /// Commands of a registered client carry consecutive seqs from 1: a seq beyond the next one
    /// means the ones between never arrived (the `commands` buffer overflowed), the first ones
    /// included. The sender is told with one `lost` notice per gap, so that no command
    /// disappears unknown.
    fn notice_gap(&mut self, raw: &TargetCommand, k: u64) {
        let Some(client) = self.clients.get_mut(raw.client_id) else { return };
        let expected = client.last_seen.map_or(1, |s| s.saturating_add(1));
        if client.last_seen.is_none_or(|s| raw.seq > s) {
            client.last_seen = Some(raw.seq);
        }
        if raw.seq > expected {
            let (first, last) = (expected, raw.seq - 1);
            self.lost = self.lost.saturating_add(last - first + 1);
            self.effects.push(Effect::Ack(sim_protocol::CommandAck::new(
                raw.client_id,
                first,
                last,
                0,
                AckStatus::Lost,
                k,
            )));
        }
    }

    /// Decodes and checks a command, in the order PROTOCOL.md gives: kind, client, seq, builtin
    /// control, finiteness, bound, lateness, queue room.
    fn check(&self, raw: &TargetCommand) -> Result<Command, AckStatus> {
        let kind = CommandKind::try_from(raw.kind).map_err(|_| AckStatus::BadKind)?;
        let client = self.clients.get(raw.client_id).ok_or(AckStatus::UnknownClient)?;
        if client.last_seq.is_some_and(|s| raw.seq <= s) {
            return Err(AckStatus::StaleSeq);
        }
        if kind == CommandKind::Input && !self.settings.external {
            return Err(AckStatus::BuiltinControl);
        }
        let cmd = raw.decode()?;
        if let Action::Input(u) = cmd.action {
            if u.iter().map(|x| x * x).sum::<f64>().sqrt() > self.settings.max_u {
                return Err(AckStatus::AboveBound);
            }
        }
        if cmd.apply_at_step < self.world.step_index() {
            return Err(AckStatus::Late);
        }
        if self.queue.is_full() {
            return Err(AckStatus::QueueFull);
        }
        Ok(cmd)
    }

    /// Drops every queued command (acked `superseded` at step `k`, the step before the reset or
    /// restore) and every participant's readiness.
    pub(super) fn drop_pending(&mut self, k: u64) {
        for c in self.queue.take_all() {
            self.effects.push(Effect::Ack(c.ack(AckStatus::Superseded, k)));
        }
        self.clients.clear_readiness();
    }

    /// Applies the commands due at the current step: the winning input is held, every command
    /// is acked.
    pub(super) fn apply_due(&mut self) {
        let k = self.world.step_index();
        let due = self.queue.take_due(k);
        if due.is_empty() {
            return;
        }
        let won = winner(due).copied();
        for c in due {
            let applied =
                matches!(c.action, Action::Done) || won.is_some_and(|w| (w.client_id, w.seq) == (c.client_id, c.seq));
            let status = if applied { AckStatus::Applied } else { AckStatus::Superseded };
            self.effects.push(Effect::Ack(c.ack(status, k)));
        }
        if let Some(w) = won {
            let Action::Input(u) = w.action else { unreachable!("the winner is an input") };
            // Decoding refused every non-finite input: a command that got here is finite.
            self.world.hold_input(Vec3::new(u[0], u[1], u[2])).expect("a decoded input is finite");
            self.journal(Entry::Input { step: k, client: w.client_id, seq: w.seq, u });
            if let Some(slot) = self.clients.slot(w.client_id).filter(|s| *s < MAX_SOURCES) {
                self.last_applied[slot] = LastApplied { client_id: w.client_id, seq: w.seq, step: k };
            }
        }
    }
}
