//! What the gateway's loop sleeps on: the link's wake (what arrives from the other host) and the
//! local event that comes with each publication of this host's processes (the server notifies
//! `snapshot` after each snapshot, clients notify `wake` after each command and request), in one
//! `select`, so that either wakes the loop itself.
//!
//! A thread of its own waiting on the local event and signalling the link's wake would cost a
//! hand-over between threads for every message, on a path whose cost is counted in them
//! (BENCHMARKS.md, "Across hosts").

use anyhow::Result;
use iceoryx2_bb_posix::file_descriptor_set::{FileDescriptorSet, FileDescriptorSetWaitError, FileEvent};
use sim_protocol::iceoryx2::port::listener::Listener;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::service::local_threadsafe;
use sim_protocol::{Instance, Side};
use std::time::{Duration, Instant};
use tracing::debug;

/// How often the local event's service is looked for while it does not exist yet.
const LOOK_AGAIN: Duration = Duration::from_millis(100);

/// What ended a wait.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Woken {
    /// The link's wake: something arrived from the other host.
    pub(crate) link: bool,
    /// The local event: a process of this host published.
    pub(crate) local: bool,
}

impl Woken {
    /// Whether either fired.
    pub(crate) fn any(self) -> bool {
        self.link || self.local
    }
}

/// The two listeners the loop sleeps on.
pub(crate) struct Waiter {
    link: Listener<local_threadsafe::Service>,
    /// The local event `leaf`, once its service exists: it appears with its creator (the
    /// server, or the gateway of a clients' host once it knows the server's sizes).
    local: Option<Listener<ipc::Service>>,
    leaf: &'static str,
    next_look: Instant,
}

impl Waiter {
    /// Sleeps on `link` (the link's wake listener) and, once it exists, on the instance's event
    /// service `leaf`.
    pub(crate) fn new(link: Listener<local_threadsafe::Service>, leaf: &'static str) -> Self {
        Waiter { link, local: None, leaf, next_look: Instant::now() }
    }

    /// Opens the local event's listener on `node` once its service exists.
    pub(crate) fn follow(&mut self, instance: &Instance, node: &Node<ipc::Service>, now: Instant) {
        if self.local.is_some() || now < self.next_look {
            return;
        }
        self.next_look = now + LOOK_AGAIN;
        if let Ok(service) = sim_protocol::event_service(node, instance, self.leaf, Side::Client) {
            match service.listener_builder().create() {
                Ok(listener) => {
                    debug!("local `{}` events wake the gateway", self.leaf);
                    self.local = Some(listener);
                }
                Err(e) => debug!("no `{}` listener yet: {e:?}", self.leaf),
            }
        }
    }

    /// Waits up to `timeout` (zero: only a look) for either listener and takes in their
    /// notifications.
    ///
    /// What is pending already is taken first, and the wait begins only once a look found
    /// nothing: an iceoryx2 listener's socket is written only by the first notification after
    /// it was emptied, so one that comes while it is being emptied can leave it marked notified
    /// with nothing to read, and `select` would sleep through every later notification until
    /// its timeout (with `--poll-ms 200`, 3 000 lockstep steps had stalls of 205 ms). A look
    /// that takes nothing clears that mark: the notifier's flag is set before its socket write.
    pub(crate) fn wait(&self, timeout: Duration) -> Result<Woken> {
        let pending = self.take();
        if pending.any() || timeout.is_zero() {
            return Ok(pending);
        }
        let set = FileDescriptorSet::new();
        let _link = set.add(&self.link).map_err(|e| anyhow::anyhow!("the link's wake: {e:?}"))?;
        let _local = match &self.local {
            Some(l) => Some(set.add(l).map_err(|e| anyhow::anyhow!("the `{}` listener: {e:?}", self.leaf))?),
            None => None,
        };
        match set.timed_wait(timeout, FileEvent::Read, |_| {}) {
            // A signal ended the wait: the loop looks for a termination request.
            Ok(_) | Err(FileDescriptorSetWaitError::Interrupt) => {}
            Err(e) => anyhow::bail!("waiting on the link's wake and `{}`: {e:?}", self.leaf),
        }
        Ok(self.take())
    }

    /// Takes in both listeners' notifications, without waiting.
    fn take(&self) -> Woken {
        let mut woken = Woken::default();
        let _ = self.link.try_wait(|_| woken.link = true);
        if let Some(l) = &self.local {
            let _ = l.try_wait(|_| woken.local = true);
        }
        woken
    }
}
