//! The learner's host side: admits remote hosts (the run's config and a range of actor ids
//! each), validates every sample they send and publishes it into the run's shared memory as
//! a local actor would, acknowledging it only then (the backpressure that holds the replay
//! ratio), and forwards the learner's weights to them. Counts go to `gateway.json` in the run
//! dir.

use crate::counts;
use crate::session::{self, zenoh_error, Certificates, Side};
use crate::wire::{self, Expected, Keys, Message};
use anyhow::{Context, Result};
use cocrit_protocol::messages::{EpisodeSummary, TransitionHeader, TransitionRow};
use cocrit_protocol::services::{self, Ipc, SlicePublisher};
use cocrit_protocol::services::RunServices;
use cocrit_protocol::{RunConfig, RunNamespace};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::SendError;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::query::Query;

/// What a joining host asks for.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinRequest {
    pub host: String,
    pub actors: u32,
    pub protocol_version: u32,
}

/// What it is given.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinReply {
    /// The run's resolved config.toml.
    pub config_toml: String,
    /// Its actors are `first_actor_id..first_actor_id + actors`.
    pub first_actor_id: u32,
}

/// What remote actors send up.
enum Upstream {
    Transitions(TransitionHeader, Vec<f32>),
    Episode(EpisodeSummary),
}

/// Remote hosts' samples not yet in shared memory, per actor, and the queries to acknowledge.
type Pending = BTreeMap<u32, VecDeque<(Query, Upstream)>>;

/// The counts written to `gateway.json`; a restarted gateway (or a resumed run's) reads them
/// back, so the admitted hosts keep their actor ids and the counts go on.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(default)]
struct Counts {
    hosts_joined: u64,
    host_disconnects: u64,
    host_returns: u64,
    transition_batches: u64,
    transition_rows: u64,
    episodes: u64,
    /// Samples refused by validation (malformed, foreign protocol, wrong sizes, non-finite).
    rejected_samples: u64,
    /// Samples from an actor id outside every admitted host's range.
    unknown_actor_samples: u64,
    weights_forwarded: u64,
    /// The last reason a sample was refused.
    last_rejection: Option<String>,
    /// Each admitted host's first actor id and actor count.
    hosts: BTreeMap<String, (u32, u32)>,
}

/// How often the counts are written.
const COUNTS_EVERY: Duration = Duration::from_secs(1);
/// Weights go to remote hosts at most this often (the newest each time): a broadcast per
/// update would be the whole network (~0.3 MB for half_cheetah's actor, hundreds a second).
const WEIGHTS_EVERY: Duration = Duration::from_millis(50);
/// How long the loop sleeps when nothing moved.
const IDLE: Duration = Duration::from_millis(1);

pub struct ServeArgs {
    pub run_dir: PathBuf,
    pub listen: String,
    pub certificates: Option<Certificates>,
}

/// The run's name: its run dir's last path component.
pub fn run_name(run_dir: &Path) -> Result<String> {
    run_dir.file_name().and_then(|n| n.to_str()).map(str::to_string).with_context(|| format!("run dir {} has no name", run_dir.display()))
}

pub fn run(args: ServeArgs) -> Result<()> {
    let config_toml = std::fs::read_to_string(args.run_dir.join("config.toml")).with_context(|| format!("reading {}/config.toml", args.run_dir.display()))?;
    let config: RunConfig = RunConfig::from_file(&args.run_dir.join("config.toml"))?;
    refuse_unbridged(&config)?;
    let expected = expected(&config)?;
    let keys = Keys::new(&run_name(&args.run_dir)?)?;
    let services = RunServices::new(RunNamespace::for_run_dir(&args.run_dir)?, "gateway")?;
    let transitions = services.transitions()?;
    let episodes = services.episodes()?;
    let weights = services.weights()?;
    let weights_in = services::slice_subscriber(&weights)?;
    let wakeup_service = services.learner_wakeup()?;
    let wakeup = wakeup_service.notifier_builder().create().map_err(|e| anyhow::anyhow!("learner wake-up notifier: {e:?}"))?;
    let batch_floats = config.actor.batch_rows * TransitionRow::width(expected.obs_dim, expected.act_dim);

    let session = session::open(session::config(&Side::Listen(args.listen.clone()), args.certificates.as_ref(), &keys.all())?)?;
    let joins = session.declare_queryable(keys.join()).wait().map_err(zenoh_error("join queryable"))?;
    let upstream = session.declare_queryable(keys.upstream()).wait().map_err(zenoh_error("upstream queryable"))?;
    let newest = session.declare_queryable(keys.newest_weights()).wait().map_err(zenoh_error("weights queryable"))?;
    let weights_out = session.declare_publisher(keys.weights()).congestion_control(zenoh::qos::CongestionControl::Drop).wait().map_err(zenoh_error("weights publisher"))?;
    let heartbeats = session.declare_subscriber(keys.hosts()).wait().map_err(zenoh_error("heartbeat subscriber"))?;
    tracing::info!(run = %keys.all(), listen = %args.listen, secure = args.certificates.is_some(), "gateway listening for remote actor hosts");

    let mut counts = match counts::read::<Counts>(&args.run_dir)? {
        Some(earlier) => {
            tracing::info!(hosts = earlier.hosts.len(), "continuing the counts and admitted hosts of an earlier gateway of this run");
            earlier
        }
        None => Counts::default(),
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let local_actors = config.run.actors.resolve(cores) as u32;
    let mut next_actor_id = counts.hosts.values().map(|&(first, n)| first + n).max().unwrap_or(0).max(local_actors);
    // Each host's last heartbeat, and whether it was counted as gone since.
    let mut heard: HashMap<String, (Instant, bool)> = HashMap::new();
    let mut transition_ports: HashMap<u32, SlicePublisher<TransitionHeader>> = HashMap::new();
    let mut episode_ports: HashMap<u32, Publisher<Ipc, EpisodeSummary, ()>> = HashMap::new();
    let mut pending = Pending::new();
    let mut replies = Replies::default();
    let mut newest_weights: Option<Vec<u8>> = None;
    let mut weights_due = false;
    let mut weights_sent = Instant::now() - WEIGHTS_EVERY;
    let mut counts_written = Instant::now();
    while !services.termination_requested() {
        let mut moved = false;
        while let Ok(Some(query)) = joins.try_recv() {
            moved = true;
            let (host, reply) = admit(&query, &config_toml, &mut next_actor_id, &mut counts);
            let answer = match reply {
                Ok(reply) => Ok(serde_json::to_vec(&reply)?),
                Err(e) => Err(e.to_string()),
            };
            replies.send(&host, query, keys.join(), answer);
        }
        while let Ok(Some(query)) = upstream.try_recv() {
            moved = true;
            let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
            match upstream_sample(&bytes, &expected, config.actor.batch_rows) {
                Ok((id, sample)) if host_of(&counts, id).is_some() => pending.entry(id).or_default().push_back((query, sample)),
                Ok((id, _)) => {
                    counts.unknown_actor_samples += 1;
                    replies.send(UNKNOWN_HOST, query, keys.upstream(), Err(format!("refused: actor id {id} was not given to any joined host")));
                }
                Err(e) => {
                    counts.rejected_samples += 1;
                    tracing::warn!("refused a remote sample: {e}");
                    counts.last_rejection = Some(e.clone());
                    replies.send(UNKNOWN_HOST, query, keys.upstream(), Err(format!("refused: {e}")));
                }
            }
        }
        // Each remote actor has its own ports, so one whose queue is full holds up only itself.
        for (&actor, queue) in pending.iter_mut() {
            while let Some((_, message)) = queue.front() {
                let delivered = match message {
                    Upstream::Transitions(header, rows) => {
                        let port = match transition_ports.get(&actor) {
                            Some(port) => port,
                            None => transition_ports.entry(actor).or_insert(services::forwarding_slice_publisher(&transitions, batch_floats)?),
                        };
                        let mut sample = port.loan_slice_uninit(rows.len()).map_err(|e| anyhow::anyhow!("loaning a transition sample: {e:?}"))?;
                        *sample.user_header_mut() = *header;
                        sent(sample.write_from_slice(rows).send())?
                    }
                    Upstream::Episode(summary) => {
                        let port = match episode_ports.get(&actor) {
                            Some(port) => port,
                            None => episode_ports.entry(actor).or_insert(services::forwarding_episode_publisher(&episodes)?),
                        };
                        sent(port.send_copy(*summary))?
                    }
                };
                if !delivered {
                    break;
                }
                moved = true;
                let (query, message) = queue.pop_front().expect("looked at above");
                match message {
                    Upstream::Transitions(header, _) => {
                        counts.transition_batches += 1;
                        counts.transition_rows += u64::from(header.rows);
                    }
                    Upstream::Episode(_) => counts.episodes += 1,
                }
                let _ = wakeup.notify();
                replies.send(host_of(&counts, actor).unwrap_or(UNKNOWN_HOST), query, keys.upstream(), Ok(b"ok".to_vec()));
            }
        }
        // The latest-value service holds only the newest weights: one receive is all there is.
        if let Some(sample) = weights_in.receive().map_err(|e| anyhow::anyhow!("receiving weights: {e:?}"))? {
            newest_weights = Some(wire::encode(wire::Kind::Weights, sample.user_header(), sample.payload()));
            weights_due = true;
        }
        if weights_due && weights_sent.elapsed() >= WEIGHTS_EVERY {
            let bytes = newest_weights.as_ref().expect("due weights are kept");
            weights_out.put(bytes.clone()).wait().map_err(zenoh_error("forwarding weights"))?;
            (weights_due, weights_sent) = (false, Instant::now());
            counts.weights_forwarded += 1;
            moved = true;
        }
        while let Ok(Some(query)) = newest.try_recv() {
            let answer = newest_weights.clone().ok_or_else(|| "no weights yet".to_string());
            replies.send(UNKNOWN_HOST, query, keys.newest_weights(), answer);
        }
        while let Ok(Some(sample)) = heartbeats.try_recv() {
            let host = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_string();
            if let Some((_, true)) = heard.insert(host.clone(), (Instant::now(), false)) {
                counts.host_returns += 1;
                tracing::info!(%host, "a remote host is back");
            }
        }
        for (host, (last, gone)) in heard.iter_mut() {
            if !*gone && last.elapsed() > session::HOST_SILENCE {
                *gone = true;
                counts.host_disconnects += 1;
                tracing::warn!(%host, silent_s = last.elapsed().as_secs_f64(), "a remote host is gone (link cut or process ended); the run goes on");
            }
        }
        if counts_written.elapsed() >= COUNTS_EVERY {
            counts::write(&args.run_dir, &counts)?;
            counts_written = Instant::now();
        }
        if !moved {
            std::thread::sleep(IDLE);
        }
    }
    // Tell the remote hosts that the run is over, then let the message go out.
    let _ = session.put(keys.ended(), "ended").wait();
    std::thread::sleep(Duration::from_millis(200));
    counts::write(&args.run_dir, &counts)?;
    Ok(())
}

/// Remote actors feed the replay buffer; the runs that cannot take them are refused.
fn refuse_unbridged(config: &RunConfig) -> Result<()> {
    anyhow::ensure!(!config.run.lockstep, "remote actors cannot join a lockstep run (it has exactly one actor, on the learner's host)");
    anyhow::ensure!(!config.run.algo.on_policy(), "remote actors feed off-policy runs only; {} trains on the segments of its own host's actors", config.run.algo);
    anyhow::ensure!(config.gym.is_none(), "remote actors step the registered rapier envs; a [gym] run's Python actors stay on the learner's host");
    Ok(())
}

/// The sizes and layout of the run's samples.
pub fn expected(config: &RunConfig) -> Result<Expected> {
    let shape = config.env_shape(|name| cocrit_envs::spec(name).map(|s| cocrit_protocol::EnvShape { name: s.name.into(), obs_dim: s.obs_dim, act_dim: s.act_dim, max_episode_steps: s.max_episode_steps }))?;
    let layout = config.actor_layout(shape.obs_dim, shape.act_dim);
    Ok(Expected { obs_dim: shape.obs_dim, act_dim: shape.act_dim, layout_hash: layout.layout_hash(), param_count: layout.param_count() })
}

/// Admits a host: the same range of ids again for a host that rejoins under its name.
fn admit(query: &Query, config_toml: &str, next_actor_id: &mut u32, counts: &mut Counts) -> (String, Result<JoinReply>) {
    let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    match serde_json::from_slice::<JoinRequest>(&bytes) {
        Ok(request) => (request.host.clone(), admit_request(request, config_toml, next_actor_id, counts)),
        Err(_) => (UNKNOWN_HOST.to_string(), Err(anyhow::anyhow!("a join request that is not JSON {{host, actors, protocol_version}}"))),
    }
}

fn admit_request(request: JoinRequest, config_toml: &str, next_actor_id: &mut u32, counts: &mut Counts) -> Result<JoinReply> {
    anyhow::ensure!(request.protocol_version == cocrit_protocol::PROTOCOL_VERSION, "host '{}' speaks cocrit protocol version {}, the learner's host {}: build both from the same source", request.host, request.protocol_version, cocrit_protocol::PROTOCOL_VERSION);
    anyhow::ensure!((1..=cocrit_protocol::MAX_ACTORS as u32).contains(&request.actors), "host '{}' asks for {} actors; allowed: 1..={}", request.host, request.actors, cocrit_protocol::MAX_ACTORS);
    let first_actor_id = match counts.hosts.get(&request.host) {
        Some(&(first, n)) => {
            anyhow::ensure!(n == request.actors, "host '{}' joined with {n} actors before and now asks for {}: rejoin with {n}, or use another host name", request.host, request.actors);
            first
        }
        None => {
            let first = *next_actor_id;
            *next_actor_id += request.actors;
            counts.hosts.insert(request.host.clone(), (first, request.actors));
            counts.hosts_joined += 1;
            first
        }
    };
    tracing::info!(host = %request.host, actors = request.actors, first_actor_id, "a remote host joined");
    Ok(JoinReply { config_toml: config_toml.to_string(), first_actor_id })
}

/// A sample from a remote actor, validated, with that actor's id: transitions of at most the
/// run's `batch_rows` (what the actors' ports are sized for) or an episode summary.
fn upstream_sample(bytes: &[u8], expected: &Expected, batch_rows: usize) -> Result<(u32, Upstream), String> {
    match wire::decode(bytes, expected).map_err(|e| e.to_string())? {
        Message::Transitions(header, _) if header.rows as usize > batch_rows => Err(format!("a batch of {} rows; this run's batches hold at most {batch_rows} (actor.batch_rows)", header.rows)),
        Message::Transitions(header, rows) => Ok((header.actor_id, Upstream::Transitions(header, rows))),
        Message::Episode(summary) => Ok((summary.actor_id, Upstream::Episode(summary))),
        Message::Weights(..) => Err("weights go from the learner's host, not to it".into()),
    }
}

/// The host an admitted actor id belongs to.
fn host_of(counts: &Counts, actor: u32) -> Option<&str> {
    counts.hosts.iter().find(|(_, range)| (range.0..range.0 + range.1).contains(&actor)).map(|(host, _)| host.as_str())
}

/// Where replies go that no admitted host can be told from (refusals, weights on request).
const UNKNOWN_HOST: &str = "";

/// Replies go out from a thread per host: Zenoh blocks a reply to a host whose link is down
/// (until its transport gives up), and that must hold up neither the gateway's loop (which has
/// to notice the cut) nor the other hosts' acknowledgements.
#[derive(Default)]
struct Replies {
    threads: HashMap<String, std::sync::mpsc::Sender<(Query, String, Result<Vec<u8>, String>)>>,
}

impl Replies {
    fn send(&mut self, host: &str, query: Query, key: String, answer: Result<Vec<u8>, String>) {
        let tx = self.threads.entry(host.to_string()).or_insert_with(|| {
            let (tx, rx) = std::sync::mpsc::channel::<(Query, String, Result<Vec<u8>, String>)>();
            std::thread::spawn(move || {
                for (query, key, answer) in rx {
                    let result = match answer {
                        Ok(bytes) => query.reply(key, bytes).wait(),
                        Err(reason) => query.reply_err(reason).wait(),
                    };
                    if let Err(e) = result {
                        tracing::debug!("a reply did not go out (its host is gone and sends again when back): {e}");
                    }
                }
            });
            tx
        });
        // The thread ends only with the gateway.
        let _ = tx.send((query, key, answer));
    }
}

/// True if a forwarding send reached the learner; false if its queue is full (or no learner
/// is connected yet, during a learner restart): the sample waits and goes again.
fn sent(result: Result<usize, SendError>) -> Result<bool> {
    match result {
        Ok(0) | Err(SendError::UnableToDeliver) => Ok(false),
        Ok(_) => Ok(true),
        Err(e) => Err(anyhow::anyhow!("publishing a remote sample: {e:?}")),
    }
}
