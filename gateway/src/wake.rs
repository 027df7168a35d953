//! Wakes the gateway's loop when a local event fires, not only when the other host sends.
//!
//! The link's wake fires on what arrives from the other host; what local processes publish it
//! would see only at the next poll. A thread waits on the local event that comes with each such
//! publication (the server notifies `snapshot` after each snapshot, clients notify `wake` after
//! each command and request) and signals the link's wake service, so the loop carries the sample
//! on at once. The wake service is the link's own (`link/wake/<node id>`, a process-local
//! service of iceoryx2-link 0.10): if it cannot be opened, the loop still works, at its poll.

use sim_protocol::iceoryx2::identifiers::UniqueNodeId;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::service::local_threadsafe;
use sim_protocol::{Instance, Side};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tracing::{debug, warn};

/// Stops and joins the forwarding thread on drop (its nodes are then removed cleanly).
pub(crate) struct Forwarder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Forwarder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How long each wait of the thread lasts, so it sees the stop flag and retries opens.
const TURN: Duration = Duration::from_millis(100);

/// Forwards the notifications of the instance's event service `leaf` to the wake of the link
/// whose node is `link_node`.
pub(crate) fn forward(instance: &Instance, leaf: &'static str, link_node: &UniqueNodeId) -> Forwarder {
    let stop = Arc::new(AtomicBool::new(false));
    let wake_name = format!("link/wake/{link_node}");
    let instance = instance.clone();
    let flag = stop.clone();
    let thread = std::thread::Builder::new()
        .name("wake-forwarder".into())
        .spawn(move || {
            if let Err(e) = forward_loop(&instance, leaf, &wake_name, &flag) {
                warn!("local events do not wake the gateway ({e}); it polls instead");
            }
        })
        .ok();
    Forwarder { stop, thread }
}

fn forward_loop(instance: &Instance, leaf: &str, wake_name: &str, stop: &AtomicBool) -> Result<(), String> {
    let local = NodeBuilder::new()
        .config(&instance.config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<local_threadsafe::Service>()
        .map_err(|e| format!("wake node: {e:?}"))?;
    let wake_service = ServiceName::new(wake_name).map_err(|e| format!("wake service name {wake_name}: {e:?}"))?;
    let wake = local
        .service_builder(&wake_service)
        .event()
        .open()
        .map_err(|e| format!("the link's wake service {wake_name}: {e:?}"))?
        .notifier_builder()
        .create()
        .map_err(|e| format!("wake notifier: {e:?}"))?;
    let node = instance.node(&format!("sim-gateway/{}/wake", instance.name)).map_err(|e| e.to_string())?;
    // The local event service appears with its creator (the server, or this gateway once it
    // knows the server's sizes): look for it until then.
    let listener = loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        match sim_protocol::event_service(&node, instance, leaf, Side::Client) {
            Ok(service) => match service.listener_builder().create() {
                Ok(l) => break l,
                Err(e) => return Err(format!("{leaf} listener: {e:?}")),
            },
            Err(_) => std::thread::sleep(TURN),
        }
    };
    debug!("local `{leaf}` events wake the gateway");
    while !stop.load(Ordering::Relaxed) {
        let mut fired = false;
        // An interrupted wait is over; the loop looks at the stop flag and waits again.
        let _ = listener.timed_wait(|_| fired = true, TURN);
        if fired {
            let _ = wake.notify();
        }
    }
    Ok(())
}
