//! The pace: when the next step is due, and lockstep's rules (its start, who it waits for, the
//! deadline policies, participants that join, leave or die, what it does once empty).

use super::{Effect, Exit, Machine, Next, NodeCensus, Run, IDLE_WAIT, REPUBLISH_EVERY};
use crate::pace::Pace;
use crate::serve::clients::Participant;
use sim_protocol::{AckStatus, TimeoutPolicy, WhenEmpty};
use std::time::{Duration, Instant};

impl Machine {
    /// What to do next at `now`; applies lockstep deadline policies on the way.
    pub(super) fn next(&mut self, now: Instant) -> Next {
        if !matches!(self.run, Run::Running | Run::RunningTo(_)) {
            return Next::Wait(IDLE_WAIT);
        }
        let k = self.world.step_index();
        if let Run::RunningTo(target) = self.run {
            // A restore can land at or past the target: stop there, do not step once more.
            if k >= target {
                self.run = Run::Paused;
                self.note("paused after the requested steps".into());
                return Next::Wait(IDLE_WAIT);
            }
        }
        match self.pace {
            Pace::Fast => Next::Step,
            Pace::Realtime(_) => {
                let (t0, s0) = self.anchor;
                let period = self.pace.step_period(self.world.dt());
                let due = t0 + period.mul_f64((k + 1 - s0) as f64);
                if now >= due {
                    if now > due + period {
                        self.overruns += 1;
                    }
                    Next::Step
                } else {
                    Next::Wait(due - now)
                }
            }
            Pace::Lockstep => self.lockstep(k, now),
        }
    }

    fn lockstep(&mut self, k: u64, now: Instant) -> Next {
        if !self.lockstep_started {
            let joined = self.clients.participants().count();
            if joined < self.settings.min_participants.max(1) {
                return Next::Wait(IDLE_WAIT);
            }
            self.lockstep_started = true;
            self.note(format!("lockstep starts with {joined} participants"));
        }
        if self.clients.participants().next().is_none() {
            return self.empty();
        }
        if self.clients.waiting_for(k) == 0 {
            return Next::Step;
        }
        let since = match self.waiting_since {
            Some((step, since)) if step == k => since,
            _ => {
                self.waiting_since = Some((k, now));
                now
            }
        };
        let last_out = self.republished.filter(|(step, _)| *step == k).map_or(since, |(_, at)| at.max(since));
        let mut next_deadline = IDLE_WAIT;
        if self.gateway_here {
            if now >= last_out + REPUBLISH_EVERY {
                self.publish_now();
                self.republished = Some((k, now));
                next_deadline = next_deadline.min(REPUBLISH_EVERY);
            } else {
                next_deadline = next_deadline.min(last_out + REPUBLISH_EVERY - now);
            }
        }
        let mut expired = Vec::new();
        for c in self.clients.iter() {
            if let Some(p) = c.lockstep.as_ref().filter(|p| !p.ready_for(k)) {
                // From the wait's start or the join, whichever is later: a server idle for longer
                // than a joiner's deadline must not evict it at once.
                let due = since.max(p.joined_at) + p.deadline;
                if now >= due {
                    expired.push((c.id, p.policy, p.deadline));
                } else {
                    next_deadline = next_deadline.min(due - now);
                }
            }
        }
        for (id, policy, deadline) in expired {
            self.missed_deadline(id, policy, deadline, k);
        }
        if !matches!(self.run, Run::Running | Run::RunningTo(_)) {
            return Next::Wait(IDLE_WAIT);
        }
        if self.clients.participants().next().is_none() {
            return self.empty();
        }
        if self.clients.waiting_for(k) == 0 {
            Next::Step
        } else {
            Next::Wait(next_deadline)
        }
    }

    /// Lockstep without participants (once it has started): `--when-empty`.
    fn empty(&mut self) -> Next {
        match self.settings.when_empty {
            WhenEmpty::Wait => Next::Wait(IDLE_WAIT),
            WhenEmpty::Run => Next::Step,
            WhenEmpty::Pause => {
                self.run = Run::Paused;
                self.waiting_since = None;
                self.note("paused: no lockstep participant (--when-empty pause)".into());
                Next::Wait(IDLE_WAIT)
            }
        }
    }

    fn missed_deadline(&mut self, id: u64, policy: TimeoutPolicy, deadline: Duration, k: u64) {
        let ms = deadline.as_millis();
        self.note(format!("lockstep client {id} missed its {ms} ms deadline for step {k}: policy {policy}"));
        match policy {
            TimeoutPolicy::Hold => {
                if let Some(p) = self.clients.get_mut(id).and_then(|c| c.lockstep.as_mut()) {
                    p.ready_through = Some(k);
                }
            }
            TimeoutPolicy::Pause => {
                self.run = Run::Paused;
                self.waiting_since = None;
            }
            TimeoutPolicy::Evict => {
                if let Some(c) = self.clients.get_mut(id) {
                    c.lockstep = None;
                }
                // Tell the client, so that it reports its eviction rather than a silent server.
                let notice = sim_protocol::CommandAck::new(id, 0, k, 0, AckStatus::Evicted, k);
                self.effects.push(Effect::Ack(notice));
                self.note(format!("evicted lockstep client {id}"));
                self.announce_if_empty();
            }
            TimeoutPolicy::Abort => {
                let why = format!("lockstep client {id} missed its {ms} ms deadline for step {k}");
                self.stop(Exit::Aborted(why));
            }
        }
    }

    /// Removes from lockstep every participant whose process is gone: its node is listed dead,
    /// or was seen alive before and is no longer listed (another process cleaned it up). A node
    /// never listed (a client across a gateway, whose node lives on another host) is never
    /// judged.
    pub(super) fn census(&mut self, census: &NodeCensus) {
        self.gateway_here = census.gateway;
        let mut gone = Vec::new();
        for c in self.clients.iter_mut() {
            if c.node == 0 {
                continue;
            }
            if census.alive.contains(&c.node) {
                c.node_seen_alive = true;
            } else if census.dead.contains(&c.node) || (c.node_seen_alive && !census.unknown.contains(&c.node)) {
                c.node_seen_alive = false;
                if c.lockstep.take().is_some() {
                    gone.push(c.id);
                }
            }
        }
        for id in &gone {
            self.note(format!("lockstep client {id} removed: its process is gone (its iceoryx2 node died)"));
        }
        if !gone.is_empty() {
            self.announce_if_empty();
        }
    }

    /// Says what happens next when the last participant is gone.
    pub(super) fn announce_if_empty(&mut self) {
        if self.lockstep_started && self.clients.participants().next().is_none() {
            let what = match self.settings.when_empty {
                WhenEmpty::Wait => "the server holds until one joins",
                WhenEmpty::Run => "the server steps on without participants until one joins",
                WhenEmpty::Pause => "the run pauses",
            };
            self.note(format!("no lockstep participant left: {what} (--when-empty {})", self.settings.when_empty));
        }
    }

    /// Joins `id` (of iceoryx2 node `node`, 0: unknown) to lockstep at `now`.
    pub(super) fn join(&mut self, id: u64, node: u128, deadline_ms: u64, policy: TimeoutPolicy, now: Instant) {
        self.clients.register(id, node);
        let client = self.clients.get_mut(id).expect("just registered");
        client.lockstep = Some(Participant {
            deadline: Duration::from_millis(deadline_ms),
            policy,
            ready_through: None,
            joined_at: now,
        });
    }
    /// A new id for a client that asked with 0: never one that is registered, never twice.
    pub(super) fn assign_id(&mut self) -> Option<u64> {
        while self.clients.get(self.next_assigned).is_some() {
            self.next_assigned = self.next_assigned.checked_add(1)?;
        }
        let id = self.next_assigned;
        self.next_assigned = id.checked_add(1)?;
        Some(id)
    }
}
