//! Accepted commands waiting for their step, and the rule that picks the input applied at a step.

use sim_protocol::{Action, Command};

/// Commands waiting for a future step, at most (more are refused with `queue-full`).
pub(super) const MAX_PENDING: usize = 4096;

/// The accepted commands not yet due, in arrival order. Two buffers reused for the life of the
/// server, so taking the due commands every step allocates nothing.
#[derive(Debug, Default)]
pub(super) struct CommandQueue {
    pending: Vec<Command>,
    due: Vec<Command>,
}

impl CommandQueue {
    pub(super) fn is_full(&self) -> bool {
        self.pending.len() >= MAX_PENDING
    }

    pub(super) fn push(&mut self, cmd: Command) {
        debug_assert!(!self.is_full());
        self.pending.push(cmd);
    }

    /// The commands for `step` (in arrival order), removed from the queue. Commands for earlier
    /// steps cannot be queued: they are refused as late when they arrive.
    pub(super) fn take_due(&mut self, step: u64) -> &[Command] {
        self.due.clear();
        let due = &mut self.due;
        self.pending.retain(|c| {
            if c.apply_at_step == step {
                due.push(*c);
            }
            c.apply_at_step != step
        });
        &self.due
    }

    /// Every waiting command, removed from the queue (a reset or restore supersedes them).
    pub(super) fn take_all(&mut self) -> Vec<Command> {
        std::mem::take(&mut self.pending)
    }
}

/// The input applied at a step among the commands for it: the highest (client id, seq). A rule of
/// the data alone, so a replay and every arrival order agree.
pub(super) fn winner(cmds: &[Command]) -> Option<&Command> {
    cmds.iter().filter(|c| matches!(c.action, Action::Input(_))).max_by_key(|c| (c.client_id, c.seq))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(client_id: u64, seq: u64, step: u64, action: Action) -> Command {
        Command { client_id, seq, apply_at_step: step, send_ns: 0, action }
    }

    #[test]
    fn the_highest_client_then_seq_input_wins_whatever_the_arrival_order() {
        let a = cmd(1, 9, 5, Action::Input([1.0, 0.0, 0.0]));
        let b = cmd(2, 1, 5, Action::Input([2.0, 0.0, 0.0]));
        let c = cmd(2, 3, 5, Action::Input([3.0, 0.0, 0.0]));
        let done = cmd(9, 9, 5, Action::Done);
        assert_eq!(winner(&[a, b, c, done]), Some(&c));
        assert_eq!(winner(&[done, c, b, a]), Some(&c));
        assert_eq!(winner(&[done]), None, "a done is never the input");
    }

    #[test]
    fn due_commands_leave_the_queue_others_stay() {
        let mut q = CommandQueue::default();
        q.push(cmd(1, 1, 3, Action::Done));
        q.push(cmd(1, 2, 4, Action::Done));
        q.push(cmd(2, 1, 3, Action::Done));
        assert_eq!(q.take_due(3).iter().map(|c| (c.client_id, c.seq)).collect::<Vec<_>>(), [(1, 1), (2, 1)]);
        assert!(q.take_due(3).is_empty());
        assert_eq!(q.take_all().len(), 1);
        assert!(q.take_due(4).is_empty());
    }

    #[test]
    fn the_queue_is_bounded() {
        let mut q = CommandQueue::default();
        for s in 0..MAX_PENDING as u64 {
            q.push(cmd(1, s + 1, 10 + s, Action::Done));
        }
        assert!(q.is_full());
        q.take_due(10);
        assert!(!q.is_full());
    }
}
