//! The embedded iceoryx2 link over a Zenoh carrier, restricted to one instance's services
//! ([`Stream`] says which), and the Zenoh configuration it opens with.

use anyhow::{Context, Result};
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use sim_protocol::iceoryx2;
use sim_protocol::iceoryx2::identifiers::UniqueNodeId;
use sim_protocol::iceoryx2::prelude::*;
use sim_protocol::iceoryx2::service::messaging_pattern::MessagingPattern;
use sim_protocol::Instance;
use std::path::Path;

/// What the link carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Stream {
    /// Every service of the instance.
    Full,
    /// Every service but the full `snapshot`.
    Light,
}

/// The link of one gateway.
pub(crate) type GatewayLink = Link<ipc::Service, Tunnel<ZenohCarrier>>;

/// Opens the Zenoh session and the link on a node of its own (the link skips what its own node
/// publishes, so the gateway's relay ports must sit on another node to be carried).
///
/// The link bridges only services that a process of this host other than the link holds (those
/// it exports, never mirrors it would create). Left alone, it would create the
/// services the other host offers as mirrors with iceoryx2's default sizes (history 0, …): on a
/// clients' host before the gateway learnt the server's sizes, on the server's host when its
/// server died; clients could not open those, nor a new server. Every side creates its
/// services itself instead (the server, or the gateway of a clients' host from `info`).
pub(crate) fn open(instance: &Instance, zenoh: zenoh::Config, stream: Stream) -> Result<GatewayLink> {
    let node = instance.node(&format!("sim-gateway/{}/link", instance.name)).map_err(|e| anyhow::anyhow!("{e}"))?;
    let carrier = ZenohCarrier::create(zenoh)
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e:?}; check --zenoh-config"))?;
    let prefix = format!("spheretrack/{}/", instance.name);
    let config = instance.config.clone();
    let link_node = *node.id();
    Ok(Link::new(node, Tunnel::new(carrier, &instance.config))
        .with_filter(move |name| carried(&prefix, name, stream) && held_here(name, &config, &link_node)))
}

/// Whether a live node of this host other than the link's holds a port on every service of this
/// name (`snapshot` is a publish-subscribe and an event service; the others carried are
/// publish-subscribe): the services are this host's own, to export. Both patterns of `snapshot`
/// are asked for, because the filter sees names only and the link would otherwise mirror the
/// one that is missing.
fn held_here(name: &ServiceName, config: &Config, link_node: &UniqueNodeId) -> bool {
    use iceoryx2::node::NodeView;
    let patterns: &[MessagingPattern] = match name.as_str().rsplit('/').next() {
        Some("snapshot") => &[MessagingPattern::PublishSubscribe, MessagingPattern::Event],
        _ => &[MessagingPattern::PublishSubscribe],
    };
    patterns.iter().all(|&pattern| {
        let Ok(Some(details)) = <ipc::Service as iceoryx2::service::Service>::details(name, config, pattern) else {
            return false;
        };
        details.dynamic_details.as_ref().is_some_and(|d| {
            d.nodes.iter().any(|n| matches!(n, iceoryx2::node::NodeState::Alive(view) if view.id() != link_node))
        })
    })
}

/// Whether the link carries the service `name`: this instance's services but `control` (the
/// relay carries it, the link cannot), `wake` and, on a light stream, the full `snapshot` (the
/// filter sees names only, so its event goes too: the gateway wakes the readers itself).
///
/// `wake` stays on its host: the gateway there sleeps on it and carries the commands across,
/// and the gateway of the server's host wakes the server itself once they arrive (it must
/// anyway: a relayed notification may come before the commands). Carried, it was one Zenoh
/// message more per command, on two cores that every message's threads share.
fn carried(prefix: &str, name: &ServiceName, stream: Stream) -> bool {
    let Some(leaf) = name.as_str().strip_prefix(prefix) else { return false };
    match leaf {
        "control" | "wake" => false,
        "snapshot" => stream == Stream::Full,
        _ => true,
    }
}

/// The services that steer the run and tell liveness: small messages that must never wait
/// behind snapshots (a 4.8 MB snapshot at N = 10⁵ is 74 Zenoh batches), with their pattern.
const CONTROL_SERVICES: [(&str, MessagingPattern); 5] = [
    ("control-relay/requests", MessagingPattern::PublishSubscribe),
    ("control-relay/responses", MessagingPattern::PublishSubscribe),
    ("commands", MessagingPattern::PublishSubscribe),
    ("acks", MessagingPattern::PublishSubscribe),
    ("snapshot", MessagingPattern::Event),
];

/// The Zenoh key expression of the link's channel for one service: the carrier names it
/// `iox2/v1/channel/<service hash>/<fingerprint>` (`keys::channel` in
/// iceoryx2-integrations-zenoh-link-carrier 0.10), the hash iceoryx2's of the name and pattern.
fn channel_keys(name: &ServiceName, pattern: MessagingPattern) -> String {
    use iceoryx2::service::service_hash::ServiceHash;
    type Hasher = <ipc::Service as iceoryx2::service::Service>::ServiceNameHasher;
    format!("iox2/v1/channel/{}/*", ServiceHash::new::<Hasher>(name, pattern).as_str())
}

/// Puts the instance's control services on their own Zenoh priority (`interactive_high`, above
/// the snapshots' `data`), by a `qos/publication` entry appended to the config's own. Not
/// `express` (unbatched): with it, requests forwarded for clients went unanswered in the
/// two-host tests while the heartbeat's came back (Zenoh 1.10, not understood yet). Their congestion control stays `drop`: a stalled link never
/// blocks the gateway's one loop (a `block` put that finds no free batch would wait up to
/// `wait_before_close` and then close the session); a lost request is answered by the gateway's
/// timeout and a lost snapshot handed over again (`control-relay/snapshots`).
pub(crate) fn prioritise_control(zenoh: &mut zenoh::Config, instance: &Instance) -> Result<()> {
    let mut keys = Vec::new();
    for (leaf, pattern) in CONTROL_SERVICES {
        let name = instance.service_name(leaf).map_err(|e| anyhow::anyhow!("{e}"))?;
        keys.push(channel_keys(&name, pattern));
    }
    let mut entries: Vec<serde_json::Value> =
        zenoh.get_json("qos/publication").ok().and_then(|j| serde_json::from_str(&j).ok()).unwrap_or_default();
    entries.push(serde_json::json!({
        "key_exprs": keys,
        "config": { "priority": "interactive_high" },
    }));
    let list = serde_json::to_string(&entries).context("qos/publication as JSON")?;
    zenoh.insert_json5("qos/publication", &list).map_err(|e| anyhow::anyhow!("qos/publication: {e}"))?;
    Ok(())
}

/// The Zenoh configuration of `--zenoh-config FILE`, its `listen` and `connect` endpoints
/// replaced by those of `--listen` and `--connect` when given.
pub(crate) fn zenoh_config(file: &Path, listen: &[String], connect: &[String]) -> Result<zenoh::Config> {
    // Zenoh's own message for a missing file names a path inside its sources, not the user's.
    if !file.is_file() {
        anyhow::bail!(
            "--zenoh-config {}: no such file (from {}); the examples are gateway/zenoh-listen.json5 and gateway/zenoh-connect.json5",
            file.display(),
            std::env::current_dir().map_or_else(|_| "this directory".to_string(), |d| d.display().to_string())
        );
    }
    let mut zenoh = zenoh::Config::from_file(file)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("--zenoh-config {}", file.display()))?;
    for (key, flag, endpoints) in [("listen", "--listen", listen), ("connect", "--connect", connect)] {
        if !endpoints.is_empty() {
            let list = serde_json::to_string(endpoints).context("endpoints as JSON")?;
            zenoh
                .insert_json5(&format!("{key}/endpoints"), &list)
                .map_err(|e| anyhow::anyhow!("{flag} {}: {e}", endpoints.join(" ")))?;
        }
    }
    Ok(zenoh)
}

/// How this gateway names the gateway of the other host in its log and its refusals: by the
/// endpoints it connects to, when the config names any (with scouting it knows no address).
pub(crate) fn far_side(zenoh: &zenoh::Config) -> String {
    fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(a) => a.iter().for_each(|v| strings(v, out)),
            // Zenoh's mode-dependent form, `{ peer: [...], router: [...] }`.
            serde_json::Value::Object(m) => m.values().for_each(|v| strings(v, out)),
            _ => {}
        }
    }
    let mut endpoints = Vec::new();
    if let Some(v) = zenoh.get_json("connect/endpoints").ok().and_then(|j| serde_json::from_str(&j).ok()) {
        strings(&v, &mut endpoints);
    }
    match endpoints.is_empty() {
        true => "the sim-gateway on the server's host".to_string(),
        false => format!("the sim-gateway on the server's host ({})", endpoints.join(", ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn carried_leaf(full: &str, stream: Stream) -> bool {
        carried("spheretrack/a/", &ServiceName::new(full).expect("a valid name"), stream)
    }

    #[test]
    fn only_this_instances_services_but_control_are_carried() {
        assert!(carried_leaf("spheretrack/a/snapshot", Stream::Full));
        assert!(carried_leaf("spheretrack/a/control-relay/requests", Stream::Full));
        assert!(!carried_leaf("spheretrack/a/control", Stream::Full));
        assert!(!carried_leaf("spheretrack/a/wake", Stream::Full));
        assert!(!carried_leaf("spheretrack/ab/snapshot", Stream::Full));
        assert!(!carried_leaf("spheretrack/b/snapshot", Stream::Full));
        assert!(!carried_leaf("other/service", Stream::Full));
    }

    #[test]
    fn the_example_zenoh_configs_parse() {
        for file in ["zenoh-listen.json5", "zenoh-connect.json5", "zenoh-lan.json5"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            if let Err(e) = zenoh::Config::from_file(&path) {
                panic!("{file}: {e}");
            }
        }
    }

    /// Zenoh warns at every start of a peer without gossip; the two-machine configs keep it on,
    /// one hop, and connect to nothing it names (their peers stay the endpoints written).
    #[test]
    fn the_two_machine_configs_gossip_one_hop_and_connect_to_nothing_they_hear_of() {
        for file in ["zenoh-listen.json5", "zenoh-connect.json5"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            let config = zenoh::Config::from_file(&path).expect("parses");
            let get = |key: &str| config.get_json(key).unwrap_or_else(|e| panic!("{file} {key}: {e}"));
            assert_eq!(get("scouting/gossip/enabled"), "true", "{file}");
            assert_eq!(get("scouting/gossip/multihop"), "false", "{file}");
            assert_eq!(get("scouting/multicast/enabled"), "false", "{file}");
            let autoconnect = get("scouting/gossip/autoconnect");
            assert!(!autoconnect.contains("peer") && !autoconnect.contains("router"), "{file}: {autoconnect}");
        }
    }

    /// The priorities are keyed by the carrier's channel names: the hash must be iceoryx2's own
    /// (a service's port factory tells it), or the entry would match nothing.
    #[test]
    fn control_services_get_their_own_priority_under_the_carriers_channel_keys() {
        let prefix = format!("gwtest_qos_{}_", std::process::id());
        let instance = Instance::new("qos", Some(&prefix)).expect("instance");
        let node = instance.node("qos-test").expect("node");
        let relay = sim_protocol::relay_request_service(&node, &instance).expect("relay service");
        use iceoryx2::service::port_factory::PortFactory as _;
        let name = instance.service_name("control-relay/requests").expect("name");
        assert_eq!(
            channel_keys(&name, MessagingPattern::PublishSubscribe),
            format!("iox2/v1/channel/{}/*", relay.service_hash().as_str())
        );
        let mut config = zenoh::Config::from_json5(
            "{ mode: \"peer\", qos: { publication: [ { key_exprs: [\"mine/**\"], config: { priority: \"data_low\" } } ] } }",
        )
        .expect("config");
        prioritise_control(&mut config, &instance).expect("priorities");
        let entries: serde_json::Value =
            serde_json::from_str(&config.get_json("qos/publication").expect("qos")).expect("json");
        assert_eq!(entries[0]["key_exprs"][0], "mine/**", "the user's own entry is kept first");
        assert_eq!(entries[1]["config"]["priority"], "interactive_high");
        assert_eq!(entries[1]["key_exprs"].as_array().map(Vec::len), Some(CONTROL_SERVICES.len()));
        assert!(entries[1]["key_exprs"][0].as_str().is_some_and(|k| k.contains(relay.service_hash().as_str())));
    }

    #[test]
    fn a_light_stream_leaves_the_full_snapshot_out() {
        assert!(!carried_leaf("spheretrack/a/snapshot", Stream::Light));
        assert!(carried_leaf("spheretrack/a/summary", Stream::Light));
        assert!(carried_leaf("spheretrack/a/snapshot-thin", Stream::Light));
    }

    #[test]
    fn the_far_gateway_is_named_by_the_endpoints_this_one_connects_to() {
        let mut config = zenoh::Config::from_json5("{ mode: \"peer\", connect: { endpoints: [] } }").expect("config");
        assert_eq!(far_side(&config), "the sim-gateway on the server's host");
        config.insert_json5("connect/endpoints", "[\"tcp/127.0.0.1:7447\"]").expect("--connect");
        assert_eq!(far_side(&config), "the sim-gateway on the server's host (tcp/127.0.0.1:7447)");
    }
}
