//! A remote host's side: joins the run over Zenoh (the learner's host gives it the run's
//! config and a range of actor ids), starts and restarts its actors on its own shared memory,
//! forwards their transition batches and episode summaries to the learner's host (at most two
//! per actor unacknowledged, so a slow link or a busy learner makes the actors wait as a full
//! local queue would), and publishes the learner's weights to them. Ends when the learner's
//! host says the run ended. Until it is in, it asks again every [`JOIN_RETRY`] and says why it
//! is not (the learner's host's refusal, or why there is no link: [`crate::reach`]). Counts go
//! to `gateway.json` in this host's run dir.

use crate::identity::HostKey;
use crate::serve::{self, JoinReply, JoinRequest};
use crate::{counts, reach};
use crate::session::{self, zenoh_error, Certificates, Side};
use crate::wire::{self, Keys, Message};
use anyhow::{Context, Result};
use cocrit_protocol::messages::WeightsHeader;
use cocrit_protocol::restart::{MAX_EARLY_DEATHS, RestartRule, Verdict};
use cocrit_protocol::services::{self, TRANSITION_QUEUE_DEPTH};
use cocrit_protocol::services::RunServices;
use cocrit_protocol::{RunConfig, RunNamespace};
use serde::Serialize;
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::Reply;

pub struct JoinArgs {
    /// This host's part of the run: config.toml (from the learner's host), logs, counts.
    pub run_dir: PathBuf,
    pub connect: String,
    pub run: String,
    pub host: String,
    pub actors: u32,
    pub certificates: Option<Certificates>,
    /// The `cocrit-actor` binary.
    pub actor_binary: PathBuf,
}

/// How long the learner's host may take to acknowledge a sample before it is sent again.
const ACK_TIMEOUT: Duration = Duration::from_secs(30);
/// How long to wait before sending again after the link dropped a sample.
const RESEND_DELAY: Duration = Duration::from_millis(200);
/// How long a join waits for an answer before asking again.
const JOIN_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a host that is not in waits before asking again.
const JOIN_RETRY: Duration = Duration::from_secs(2);
/// How often the log says again why the host is not in, while the reason is the same.
const REASON_AGAIN: Duration = Duration::from_secs(30);
const IDLE: Duration = Duration::from_millis(1);
const COUNTS_EVERY: Duration = Duration::from_secs(1);

#[derive(Debug, Default, Serialize)]
struct Counts {
    /// Why this host is not in the run yet (None once it is), and how often it asked.
    cannot_join: Option<String>,
    join_attempts: u64,
    first_actor_id: u32,
    actors: u32,
    transition_batches_acknowledged: u64,
    episodes_acknowledged: u64,
    /// Samples the learner's host refused (its reason in `last_refusal`).
    refused_samples: u64,
    last_refusal: Option<String>,
    /// Samples sent again after the link lost them (a cut, an expired acknowledgement).
    resent_samples: u64,
    weights_received: u64,
    /// The newest weights' version and learner epoch.
    policy_version: u64,
    learner_epoch: u32,
    weights_refused: u64,
    /// From the learner's host's gateway sending weights to this one receiving them, in ms
    /// (the two hosts' clocks as they are: synchronize them, e.g. NTP): median and 99th
    /// percentile over the newest `latency_samples`.
    weights_latency_ms_median: f64,
    weights_latency_ms_p99: f64,
    latency_samples: usize,
    actor_restarts: u64,
    /// Seconds since this host joined.
    active_s: f64,
}

/// Weights latencies kept for the percentiles.
const LATENCY_WINDOW: usize = 10_000;

impl Counts {
    fn record_latency(&mut self, latencies: &mut VecDeque<f64>, bytes: &[u8]) {
        let Some(sent) = wire::sent_at_ns(bytes) else { return };
        if latencies.len() == LATENCY_WINDOW {
            latencies.pop_front();
        }
        latencies.push_back(wire::unix_ns().saturating_sub(sent) as f64 / 1e6);
        let mut sorted: Vec<f64> = latencies.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        (self.weights_latency_ms_median, self.weights_latency_ms_p99, self.latency_samples) = (at(0.5), at(0.99), sorted.len());
    }
}

/// A sample sent and not yet acknowledged.
struct InFlight {
    bytes: Vec<u8>,
    episode: bool,
    replies: Option<FifoChannelHandler<Reply>>,
    resend_at: Instant,
}

pub fn run(args: JoinArgs) -> Result<()> {
    let keys = Keys::new(&args.run)?;
    std::fs::create_dir_all(args.run_dir.join("logs")).with_context(|| format!("creating {}", args.run_dir.display()))?;
    let mut counts = Counts { actors: args.actors, ..Default::default() };
    let (session, joined) = join(&keys, &args, &mut counts)?;
    std::fs::write(args.run_dir.join("config.toml"), &joined.config_toml)?;
    let config = RunConfig::from_file(&args.run_dir.join("config.toml"))?;
    let expected = serve::expected(&config)?;
    tracing::info!(run = %args.run, host = %args.host, first_actor_id = joined.first_actor_id, actors = args.actors, env = %config.run.env, "joined the run");

    let services = RunServices::new(RunNamespace::for_run_dir(&args.run_dir)?, "gateway")?;
    let transitions = services.transitions()?;
    let transitions_in = services::slice_subscriber(&transitions)?;
    let episodes = services.episodes()?;
    let episodes_in = episodes.subscriber_builder().create().map_err(|e| anyhow::anyhow!("episode subscriber: {e:?}"))?;
    let weights = services.weights()?;
    let weights_out = services::latest_slice_publisher(&weights, expected.param_count)?;
    let heartbeat = session.declare_publisher(keys.host(&args.host)).congestion_control(zenoh::qos::CongestionControl::Drop).wait().map_err(zenoh_error("heartbeat publisher"))?;
    let mut heartbeat_at = Instant::now();
    let weights_in = session.declare_subscriber(keys.weights()).wait().map_err(zenoh_error("weights subscriber"))?;
    let ended = session.declare_subscriber(keys.ended()).wait().map_err(zenoh_error("end subscriber"))?;
    let mut newest = Some(session.get(keys.newest_weights()).wait().map_err(zenoh_error("asking for the newest weights"))?);

    let joined_at = Instant::now();
    let mut actors = Actors::start(&args, joined.first_actor_id)?;
    (counts.cannot_join, counts.first_actor_id) = (None, joined.first_actor_id);
    let window = TRANSITION_QUEUE_DEPTH * args.actors as usize;
    let mut in_flight: VecDeque<InFlight> = VecDeque::new();
    let mut counts_written = Instant::now();
    let mut latencies = VecDeque::new();
    let send = |bytes: &[u8]| session.get(keys.upstream()).payload(bytes.to_vec()).timeout(ACK_TIMEOUT).wait().map_err(zenoh_error("sending a sample"));
    loop {
        if services.termination_requested() {
            break;
        }
        if let Ok(Some(_)) = ended.try_recv() {
            tracing::info!("the learner's host ended the run");
            break;
        }
        let mut moved = false;
        if heartbeat_at.elapsed() >= session::HEARTBEAT_EVERY {
            let _ = heartbeat.put(Vec::<u8>::new()).wait();
            heartbeat_at = Instant::now();
        }
        // Take local samples while the window has room: the actors wait on a full queue.
        while in_flight.len() < window {
            let (bytes, episode) = if let Some(s) = episodes_in.receive().map_err(|e| anyhow::anyhow!("receiving episodes: {e:?}"))? {
                (wire::encode(wire::Kind::Episode, s.payload(), &[]), true)
            } else if let Some(s) = transitions_in.receive().map_err(|e| anyhow::anyhow!("receiving transitions: {e:?}"))? {
                (wire::encode(wire::Kind::Transitions, s.user_header(), s.payload()), false)
            } else {
                break;
            };
            let replies = Some(send(&bytes)?);
            in_flight.push_back(InFlight { bytes, episode, replies, resend_at: Instant::now() });
            moved = true;
        }
        let mut i = 0;
        while i < in_flight.len() {
            let sample = &mut in_flight[i];
            let Some(replies) = &sample.replies else {
                if Instant::now() >= sample.resend_at {
                    sample.replies = Some(send(&sample.bytes)?);
                    counts.resent_samples += 1;
                }
                i += 1;
                continue;
            };
            match replies.try_recv() {
                Ok(Some(reply)) => {
                    match reply.result() {
                        Ok(_) if sample.episode => counts.episodes_acknowledged += 1,
                        Ok(_) => counts.transition_batches_acknowledged += 1,
                        Err(e) => {
                            let reason = e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_else(|_| "a reply that is not text".into());
                            tracing::warn!("the learner's host refused a sample: {reason}");
                            counts.refused_samples += 1;
                            counts.last_refusal = Some(reason);
                        }
                    }
                    in_flight.remove(i);
                    moved = true;
                }
                Ok(None) => i += 1,
                // No answer (the link is down or the acknowledgement expired): again, later.
                Err(_) => {
                    sample.replies = None;
                    sample.resend_at = Instant::now() + RESEND_DELAY;
                    i += 1;
                }
            }
        }
        while let Ok(Some(sample)) = weights_in.try_recv() {
            let bytes = sample.payload().to_bytes();
            counts.record_latency(&mut latencies, &bytes);
            publish_weights(&bytes, &expected, &weights_out, &mut counts)?;
            moved = true;
        }
        if let Some(replies) = &newest {
            match replies.try_recv() {
                Ok(Some(reply)) => {
                    if let Ok(sample) = reply.result() {
                        publish_weights(&sample.payload().to_bytes(), &expected, &weights_out, &mut counts)?;
                    }
                }
                Ok(None) => {}
                Err(_) => newest = None,
            }
        }
        actors.restart_dead(&mut counts)?;
        if counts_written.elapsed() >= COUNTS_EVERY {
            counts.active_s = joined_at.elapsed().as_secs_f64();
            counts::write(&args.run_dir, &counts)?;
            counts_written = Instant::now();
        }
        if !moved {
            std::thread::sleep(IDLE);
        }
    }
    actors.stop();
    counts.active_s = joined_at.elapsed().as_secs_f64();
    counts::write(&args.run_dir, &counts)?;
    Ok(())
}

/// Sends `payload` to the run's upstream key once and returns the answer: "ok", or "refused:
/// REASON" (diagnostics; what any sample from this host would meet).
pub fn send_raw(connect: &str, run: &str, certificates: Option<&Certificates>, payload: Vec<u8>) -> Result<String> {
    let keys = Keys::new(run)?;
    let session = session::open(session::config(&Side::Connect(connect.to_string()), certificates, &keys)?)?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        let replies = session.get(keys.upstream()).payload(payload.clone()).timeout(JOIN_TIMEOUT).wait().map_err(zenoh_error("sending"))?;
        if let Ok(reply) = replies.recv() {
            return Ok(match reply.result() {
                Ok(sample) => sample.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default(),
                Err(e) => e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default(),
            });
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    anyhow::bail!("no answer from {connect} within 20 s")
}

/// Opens the session and asks to join until the learner's host admits this host. Each time it
/// is not in, the reason (why no link comes up, or the learner's host's refusal) goes to
/// `gateway.json`, and to the log when it is new or was last logged [`REASON_AGAIN`] ago.
fn join(keys: &Keys, args: &JoinArgs, counts: &mut Counts) -> Result<(zenoh::Session, JoinReply)> {
    let config = session::config(&Side::Connect(args.connect.clone()), args.certificates.as_ref(), keys)?;
    let proof = match &args.certificates {
        Some(certs) => Some(HostKey::load(certs)?.prove(&args.run, &args.host, args.actors)?),
        None => None,
    };
    let request = serde_json::to_vec(&JoinRequest { host: args.host.clone(), actors: args.actors, protocol_version: cocrit_protocol::PROTOCOL_VERSION, proof })?;
    let mut not_in = NotIn { args, logged: None };
    let session = loop {
        counts.join_attempts += 1;
        match session::open(config.clone()) {
            Ok(session) => break session,
            Err(_) => not_in.tell(reach::why_no_link(&args.connect, args.certificates.as_ref()), counts)?,
        }
    };
    loop {
        let replies = session.get(keys.join()).payload(request.clone()).timeout(JOIN_TIMEOUT).wait().map_err(zenoh_error("asking to join"))?;
        let reason = match replies.recv() {
            Ok(reply) => match reply.result() {
                Ok(sample) => return Ok((session, serde_json::from_slice(&sample.payload().to_bytes()).context("the learner's host answered the join with something other than a join reply")?)),
                Err(e) => format!("the learner's host refuses this host: {}", e.payload().try_to_string().unwrap_or_default()),
            },
            Err(_) if linked(&session) => format!("linked to {}, but nothing there answers joins of run '{}' (a gateway of another cocrit version?)", args.connect, args.run),
            Err(_) => reach::why_no_link(&args.connect, args.certificates.as_ref()),
        };
        not_in.tell(reason, counts)?;
        counts.join_attempts += 1;
    }
}

/// Tells why this host is not in the run yet, then waits [`JOIN_RETRY`] before the next try.
struct NotIn<'a> {
    args: &'a JoinArgs,
    /// The reason last logged, and when.
    logged: Option<(String, Instant)>,
}

impl NotIn<'_> {
    fn tell(&mut self, reason: String, counts: &mut Counts) -> Result<()> {
        if self.logged.as_ref().is_none_or(|(last, at)| *last != reason || at.elapsed() >= REASON_AGAIN) {
            tracing::warn!(connect = %self.args.connect, run = %self.args.run, attempts = counts.join_attempts, "cannot join: {reason}; asking again every {} s", JOIN_RETRY.as_secs());
            self.logged = Some((reason.clone(), Instant::now()));
        }
        counts.cannot_join = Some(reason);
        counts::write(&self.args.run_dir, counts)?;
        std::thread::sleep(JOIN_RETRY);
        Ok(())
    }
}

/// Whether the session has a link to the learner's host (a peer or a router).
fn linked(session: &zenoh::Session) -> bool {
    let info = session.info();
    info.peers_zid().wait().next().is_some() || info.routers_zid().wait().next().is_some()
}

/// Validates weights from the learner's host and hands them to the local actors.
fn publish_weights(bytes: &[u8], expected: &wire::Expected, out: &services::SlicePublisher<WeightsHeader>, counts: &mut Counts) -> Result<()> {
    match wire::decode(bytes, expected) {
        Ok(Message::Weights(header, params)) => {
            let mut sample = out.loan_slice_uninit(params.len()).map_err(|e| anyhow::anyhow!("loaning a weights sample: {e:?}"))?;
            *sample.user_header_mut() = header;
            sample.write_from_slice(&params).send().map_err(|e| anyhow::anyhow!("publishing weights: {e:?}"))?;
            counts.weights_received += 1;
            (counts.policy_version, counts.learner_epoch) = (header.version, header.learner_epoch);
        }
        Ok(_) => counts.weights_refused += 1,
        Err(e) => {
            tracing::warn!("refused weights from the learner's host: {e}");
            counts.weights_refused += 1;
        }
    }
    Ok(())
}

/// This host's actor processes.
struct Actors {
    binary: PathBuf,
    run_dir: PathBuf,
    live: HashMap<u32, (Child, Instant, u32)>,
    /// When an actor that died is started again, and when this host's part ends instead.
    restart_rule: RestartRule<u32>,
}

impl Actors {
    fn start(args: &JoinArgs, first_actor_id: u32) -> Result<Self> {
        let mut actors = Self { binary: args.actor_binary.clone(), run_dir: args.run_dir.clone(), live: HashMap::new(), restart_rule: RestartRule::default() };
        for id in first_actor_id..first_actor_id + args.actors {
            actors.spawn(id, 0)?;
        }
        Ok(actors)
    }

    fn spawn(&mut self, id: u32, incarnation: u32) -> Result<()> {
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.run_dir.join("logs").join(format!("actor-{id}.log")))?;
        let child = Command::new(&self.binary)
            .arg("--run-dir")
            .arg(&self.run_dir)
            .args(["--actor-id", &id.to_string(), "--incarnation", &incarnation.to_string()])
            .env(cocrit_protocol::services::LAUNCHER_PID_ENV, std::process::id().to_string())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", self.binary.display()))?;
        self.live.insert(id, (child, Instant::now(), incarnation));
        Ok(())
    }

    fn restart_dead(&mut self, counts: &mut Counts) -> Result<()> {
        let mut dead = Vec::new();
        for (&id, (child, started, incarnation)) in &mut self.live {
            if let Some(status) = child.try_wait()? {
                dead.push((id, status, started.elapsed(), *incarnation));
            }
        }
        for (id, status, lived, incarnation) in dead {
            anyhow::ensure!(self.restart_rule.judge(id, lived) == Verdict::Restart, "actor {id} died {MAX_EARLY_DEATHS} times right after its start ({status}); see {}/logs/actor-{id}.log", self.run_dir.display());
            tracing::warn!(actor = id, %status, "an actor died; restarting it");
            counts.actor_restarts += 1;
            self.spawn(id, incarnation + 1)?;
        }
        Ok(())
    }

    /// SIGTERM to every actor, SIGKILL to those still there after 5 s.
    fn stop(&mut self) {
        for (child, ..) in self.live.values() {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for (child, ..) in self.live.values_mut() {
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
