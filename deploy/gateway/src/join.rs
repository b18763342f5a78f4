//! A remote host's side: joins the run over Zenoh (the learner's host gives it the run's
//! config and a range of actor ids), starts and restarts its actors on its own shared memory,
//! forwards their transition batches and episode summaries to the learner's host (at most two
//! per actor unacknowledged, so a slow link or a busy learner makes the actors wait as a full
//! local queue would), and publishes the learner's weights to them. Ends when the learner's
//! host says the run ended. Counts go to `gateway.json` in this host's run dir.

use crate::serve::{self, JoinReply, JoinRequest};
use crate::counts;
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
const IDLE: Duration = Duration::from_millis(1);
const COUNTS_EVERY: Duration = Duration::from_secs(1);

#[derive(Debug, Default, Serialize)]
struct Counts {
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
    let session = session::open(session::config(&Side::Connect(args.connect.clone()), args.certificates.as_ref(), &keys.all())?)?;
    let joined = join(&session, &keys, &args)?;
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
    let mut counts = Counts { first_actor_id: joined.first_actor_id, actors: args.actors, ..Default::default() };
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
    let session = session::open(session::config(&Side::Connect(connect.to_string()), certificates, &keys.all())?)?;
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

/// Asks to join until the learner's host answers; its refusal ends this host's part.
fn join(session: &zenoh::Session, keys: &Keys, args: &JoinArgs) -> Result<JoinReply> {
    let request = serde_json::to_vec(&JoinRequest { host: args.host.clone(), actors: args.actors, protocol_version: cocrit_protocol::PROTOCOL_VERSION })?;
    let mut told = None::<Instant>;
    loop {
        let replies = session.get(keys.join()).payload(request.clone()).timeout(JOIN_TIMEOUT).wait().map_err(zenoh_error("asking to join"))?;
        if let Ok(reply) = replies.recv() {
            return match reply.result() {
                Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes()).context("the learner's host answered the join with something other than a join reply"),
                Err(e) => anyhow::bail!("the learner's host refused this host: {}", e.payload().try_to_string().unwrap_or_default()),
            };
        }
        if told.is_none_or(|t| t.elapsed() >= Duration::from_secs(30)) {
            tracing::info!(connect = %args.connect, "waiting for the learner's host to answer");
            told = Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(500));
    }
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
