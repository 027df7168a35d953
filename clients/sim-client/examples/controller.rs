//! A controller in 40 lines: each snapshot read in place in the server's shared memory (no
//! copy), the agents' mean position computed from it, and the target driven by that.
//!
//! Start a server that takes the target's input from clients and waits for them each step:
//!
//!     target/release/sim-server serve --scenario paper-complete --pace lockstep --target-control external
//!
//! then run this (`cargo run --release -p sim-client --example controller [INSTANCE
//! [PREFIX]]`).

use sim_client::sim_protocol::AckStatus;
use sim_client::{ClientError, Connection, TimeoutPolicy};
use std::time::Duration;

fn main() -> Result<(), ClientError> {
    let args: Vec<String> = std::env::args().collect();
    let (instance, prefix) = (args.get(1).map_or("default", |s| s), args.get(2).map(|s| s.as_str()));
    let mut conn = Connection::connect(instance, prefix, 42, Duration::from_secs(5))?;
    // Lockstep: the server waits up to 500 ms for this client's input each step.
    conn.join(Duration::from_millis(500), TimeoutPolicy::Evict)?;
    for _ in 0..1000 {
        let (step, mean) = {
            let snap = conn.next_snapshot_view(Duration::from_secs(2))?;
            let agents = snap.agents(); // the server's memory, borrowed
            let mut sum = [0.0; 3];
            for a in agents {
                (0..3).for_each(|c| sum[c] += a.q[c]);
            }
            (snap.header().step, sum.map(|x| x / agents.len() as f64))
        }; // the view is dropped: the sample goes back to the server
           // Your controller here: the target pushed round the agents' mean, and upwards.
        let u = [-mean[1], mean[0], 0.2];
        conn.send_input(step, u)?; // drives step `step` → `step + 1`
        for ack in conn.acks()? {
            if ack.status != AckStatus::Applied {
                eprintln!("step {}: refused: {}", ack.step, ack.status.reason());
            }
        }
    }
    conn.leave()?;
    Ok(())
}
