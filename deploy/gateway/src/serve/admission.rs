//! Who may send samples: a joining host's request, the answer it gets (the run's config and a
//! range of actor ids), and which admitted host an actor id belongs to. With TLS a host joins
//! only under the name in its certificate. A host that rejoins under its name gets its range
//! again; the ranges start past the run's local actors.

use super::Counts;
use crate::identity::{NameCheck, NameProof};
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// What a joining host asks for.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinRequest {
    pub host: String,
    pub actors: u32,
    pub protocol_version: u32,
    /// With TLS: that `host` is the name in the host's certificate.
    #[serde(default)]
    pub proof: Option<NameProof>,
}

/// What it is given.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinReply {
    /// The run's resolved config.toml.
    pub config_toml: String,
    /// Its actors are `first_actor_id..first_actor_id + actors`.
    pub first_actor_id: u32,
}

/// Where replies go that no admitted host can be told from (refusals, weights on request).
pub const UNKNOWN_HOST: &str = "";

/// Admits the host whose join request for `run` is `bytes`: the host's name (or
/// [`UNKNOWN_HOST`] for a request that is not one) and its answer. With `names` (TLS) the
/// host's name must be its certificate's. A new host's range starts past every admitted host's
/// and past the `local_actors` of the learner's host.
pub fn admit(bytes: &[u8], run: &str, names: Option<&NameCheck>, config_toml: &str, local_actors: u32, counts: &mut Counts) -> (String, Result<JoinReply>) {
    match serde_json::from_slice::<JoinRequest>(bytes) {
        Ok(request) => (request.host.clone(), admit_request(request, run, names, config_toml, local_actors, counts)),
        Err(_) => (UNKNOWN_HOST.to_string(), Err(anyhow::anyhow!("a join request that is not JSON {{host, actors, protocol_version, proof}}"))),
    }
}

fn admit_request(request: JoinRequest, run: &str, names: Option<&NameCheck>, config_toml: &str, local_actors: u32, counts: &mut Counts) -> Result<JoinReply> {
    anyhow::ensure!(request.protocol_version == cocrit_protocol::PROTOCOL_VERSION, "host '{}' speaks cocrit protocol version {}, the learner's host {}: build both from the same source", request.host, request.protocol_version, cocrit_protocol::PROTOCOL_VERSION);
    anyhow::ensure!((1..=cocrit_protocol::MAX_ACTORS as u32).contains(&request.actors), "host '{}' asks for {} actors; allowed: 1..={}", request.host, request.actors, cocrit_protocol::MAX_ACTORS);
    if let Some(names) = names {
        names.check(run, &request.host, request.actors, request.proof.as_ref()).map_err(anyhow::Error::msg)?;
    }
    let first_actor_id = match counts.hosts.get(&request.host) {
        Some(&(first, n)) => {
            anyhow::ensure!(n == request.actors, "host '{}' joined with {n} actors before and now asks for {}: rejoin with {n}, or use another host name", request.host, request.actors);
            first
        }
        None => {
            let first = next_actor_id(counts, local_actors);
            counts.hosts.insert(request.host.clone(), (first, request.actors));
            counts.hosts_joined += 1;
            first
        }
    };
    tracing::info!(host = %request.host, actors = request.actors, first_actor_id, "a remote host joined");
    Ok(JoinReply { config_toml: config_toml.to_string(), first_actor_id })
}

/// The first actor id no one has: past the local actors and every admitted host's range.
fn next_actor_id(counts: &Counts, local_actors: u32) -> u32 {
    counts.hosts.values().map(|&(first, n)| first + n).max().unwrap_or(0).max(local_actors)
}

/// The host an admitted actor id belongs to.
pub fn host_of(counts: &Counts, actor: u32) -> Option<&str> {
    counts.hosts.iter().find(|(_, range)| (range.0..range.0 + range.1).contains(&actor)).map(|(host, _)| host.as_str())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(host: &str, actors: u32) -> Vec<u8> {
        serde_json::to_vec(&JoinRequest { host: host.into(), actors, protocol_version: cocrit_protocol::PROTOCOL_VERSION, proof: None }).unwrap()
    }

    /// Admits `bytes` to run "r" of an insecure learner's host.
    fn admit(bytes: &[u8], config_toml: &str, local_actors: u32, counts: &mut Counts) -> (String, Result<JoinReply>) {
        super::admit(bytes, "r", None, config_toml, local_actors, counts)
    }

    fn first_id(answer: (String, Result<JoinReply>)) -> u32 {
        answer.1.unwrap().first_actor_id
    }

    #[test]
    fn hosts_get_consecutive_ranges_past_the_local_actors_and_the_config() {
        let mut counts = Counts::default();
        let (host, reply) = admit(&request("a", 3), "[run]\n", 2, &mut counts);
        let reply = reply.unwrap();
        assert_eq!((host.as_str(), reply.first_actor_id, reply.config_toml.as_str()), ("a", 2, "[run]\n"));
        assert_eq!(first_id(admit(&request("b", 4), "", 2, &mut counts)), 5, "after a's 2..5");
        assert_eq!(first_id(admit(&request("c", 1), "", 2, &mut counts)), 9);
        assert_eq!(counts.hosts_joined, 3);
        assert_eq!([1, 2, 4, 5, 8, 9, 10].map(|id| host_of(&counts, id)), [None, Some("a"), Some("a"), Some("b"), Some("b"), Some("c"), None]);
    }

    #[test]
    fn a_rejoining_host_keeps_its_range_and_must_ask_for_as_many_actors() {
        let mut counts = Counts::default();
        assert_eq!(first_id(admit(&request("a", 2), "", 1, &mut counts)), 1);
        assert_eq!(first_id(admit(&request("b", 2), "", 1, &mut counts)), 3);
        assert_eq!(first_id(admit(&request("a", 2), "", 1, &mut counts)), 1, "the same range again");
        assert_eq!(counts.hosts_joined, 2, "a rejoin is not a new host");
        let e = admit(&request("a", 3), "", 1, &mut counts).1.unwrap_err().to_string();
        assert!(e.contains("joined with 2 actors before and now asks for 3"), "{e}");
    }

    #[test]
    fn a_restarted_gateway_continues_the_ranges_it_reads_back() {
        // The counts of an earlier gateway: ids 4..6 went to "a"; more local actors now.
        let mut counts = Counts::default();
        counts.hosts.insert("a".into(), (4, 2));
        assert_eq!(first_id(admit(&request("b", 1), "", 2, &mut counts)), 6, "past a's range");
        assert_eq!(first_id(admit(&request("c", 1), "", 10, &mut counts)), 10, "past the local actors");
    }

    #[test]
    fn foreign_requests_are_refused_with_the_reason_and_admit_no_one() {
        let mut counts = Counts::default();
        let (host, reply) = admit(b"hello", "", 0, &mut counts);
        assert_eq!(host, UNKNOWN_HOST);
        assert!(reply.unwrap_err().to_string().contains("not JSON"));
        let other = serde_json::to_vec(&JoinRequest { host: "a".into(), actors: 1, protocol_version: cocrit_protocol::PROTOCOL_VERSION + 1, proof: None }).unwrap();
        let (host, reply) = admit(&other, "", 0, &mut counts);
        assert_eq!(host, "a", "a refusal of a named host goes to its reply thread");
        assert!(reply.unwrap_err().to_string().contains("protocol version"));
        for actors in [0, cocrit_protocol::MAX_ACTORS as u32 + 1] {
            assert!(admit(&request("a", actors), "", 0, &mut counts).1.unwrap_err().to_string().contains("allowed: 1..="));
        }
        assert_eq!((counts.hosts_joined, counts.hosts.len()), (0, 0));
    }
}
