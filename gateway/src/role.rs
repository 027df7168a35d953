//! What the two roles share: which one this gateway plays ([`Role`]), the settings both use
//! ([`Timing`]) and what one turn of either did ([`Busy`]). The roles ([`crate::server_host`],
//! [`crate::client_host`]) and the loop ([`crate::main_loop`]) import it; it imports none of them.

use std::time::Duration;

/// Which host the gateway is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Role {
    /// The server's host: a control client of the real server.
    Server,
    /// A clients' host: serves `control` and stands in for the server's node.
    Client,
}

/// The settings both roles use.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Timing {
    /// See `--request-timeout-ms`.
    pub(crate) request_timeout: Duration,
    /// See `--liveness-ms`.
    pub(crate) liveness: Duration,
}

/// What one turn of a role did.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Busy {
    /// It published on a relay service.
    pub(crate) sent: bool,
    /// It waits for an answer that comes without a wake-up (poll soon).
    pub(crate) waiting: bool,
}
