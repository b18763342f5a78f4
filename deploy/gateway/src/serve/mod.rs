//! The learner's host side: admits remote hosts (the run's config and a range of actor ids
//! each), validates every sample they send and publishes it into the run's shared memory as
//! a local actor would, acknowledging it only then (the backpressure that holds the replay
//! ratio), and forwards the learner's weights to them. Counts go to `gateway.json` in the run
//! dir.
//!
//! [`Gateway`] holds one session's ports and state; its loop only dispatches each event (a
//! host joins, a sample comes up, samples go on to the learner, weights go down, a host asks
//! for the newest weights, a heartbeat, TLS handshakes refused, the liveness and counts ticks)
//! to its handler.

mod admission;
mod liveness;
mod refusals;
mod replies;
mod upstream;
mod weights;

pub use admission::{JoinReply, JoinRequest};
pub use refusals::HandshakeRefusals;

use crate::counts;
use crate::identity::NameCheck;
use crate::session::{self, zenoh_error, Certificates, Side};
use crate::wire::{self, Expected, Keys};
use admission::UNKNOWN_HOST;
use anyhow::{Context, Result};
use cocrit_protocol::messages::{TransitionRow, WeightsHeader};
use cocrit_protocol::services::{self, Ipc, RunServices, SliceSubscriber};
use cocrit_protocol::{RunConfig, RunNamespace};
use iceoryx2::port::notifier::Notifier;
use liveness::HostLiveness;
use refusals::{RefusalLog, Refused};
use replies::Replies;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use upstream::{ForwardingPorts, Pending, Screened, Upstream};
use weights::WeightsDownstream;
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;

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
    /// TLS handshakes refused before a host could ask anything (a certificate of another CA,
    /// a plain TCP client, noise): in all, and per reason.
    refused_handshakes: u64,
    handshake_refusals: BTreeMap<String, u64>,
    /// Joins that name a run other than this one (a wrong `--run`).
    unknown_run_joins: u64,
    /// Joins of this run refused (another protocol version, a name that is not the host
    /// certificate's, a different actor count on a rejoin), and the last reason of either kind.
    refused_joins: u64,
    last_join_refusal: Option<String>,
    /// Each admitted host's first actor id and actor count.
    hosts: BTreeMap<String, (u32, u32)>,
}

/// How often the counts are written.
const COUNTS_EVERY: Duration = Duration::from_secs(1);
/// How long the loop sleeps when nothing moved.
const IDLE: Duration = Duration::from_millis(1);

pub struct ServeArgs {
    pub run_dir: PathBuf,
    pub listen: String,
    pub certificates: Option<Certificates>,
    /// What the logging layer counts of Zenoh's refused TLS handshakes.
    pub handshake_refusals: HandshakeRefusals,
}

/// The run's name: its run dir's last path component.
pub fn run_name(run_dir: &Path) -> Result<String> {
    run_dir.file_name().and_then(|n| n.to_str()).map(str::to_string).with_context(|| format!("run dir {} has no name", run_dir.display()))
}

/// Serves the run until the launcher asks it to end.
pub fn run(args: ServeArgs) -> Result<()> {
    Gateway::open(args)?.serve()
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

/// What the gateway hears from the remote hosts and says to them over Zenoh.
struct RemoteLinks {
    session: zenoh::Session,
    joins: Queryable<FifoChannelHandler<Query>>,
    upstream: Queryable<FifoChannelHandler<Query>>,
    newest: Queryable<FifoChannelHandler<Query>>,
    weights_out: Publisher<'static>,
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
}

impl RemoteLinks {
    fn open(keys: &Keys, listen: &str, certificates: Option<&Certificates>) -> Result<Self> {
        let session = session::open(session::config(&Side::Listen(listen.to_string()), certificates, keys)?)?;
        let joins = session.declare_queryable(Keys::joins_of_any_run()).wait().map_err(zenoh_error("join queryable"))?;
        let upstream = session.declare_queryable(keys.upstream()).wait().map_err(zenoh_error("upstream queryable"))?;
        let newest = session.declare_queryable(keys.newest_weights()).wait().map_err(zenoh_error("weights queryable"))?;
        let weights_out = session.declare_publisher(keys.weights()).congestion_control(zenoh::qos::CongestionControl::Drop).wait().map_err(zenoh_error("weights publisher"))?;
        let heartbeats = session.declare_subscriber(keys.hosts()).wait().map_err(zenoh_error("heartbeat subscriber"))?;
        Ok(Self { session, joins, upstream, newest, weights_out, heartbeats })
    }
}

/// One gateway session: its links to the remote hosts and to the run's shared memory, and
/// everything it keeps between events.
struct Gateway {
    run_dir: PathBuf,
    keys: Keys,
    /// The run's config.toml as joining hosts receive it.
    config_toml: String,
    expected: Expected,
    /// Most rows a transition sample may hold (`actor.batch_rows`).
    batch_rows: usize,
    /// The learner's host's own actors: remote actor ids start past them.
    local_actors: u32,
    /// With TLS: what ties a joining host's name to its certificate.
    name_check: Option<NameCheck>,
    services: RunServices,
    remote: RemoteLinks,
    /// The learner's weights (a latest-value service).
    weights_in: SliceSubscriber<WeightsHeader>,
    forwarding: ForwardingPorts,
    /// Wakes the learner when a sample was forwarded.
    wakeup: Notifier<Ipc>,
    counts: Counts,
    pending: Pending<Query>,
    replies: Replies,
    weights: WeightsDownstream,
    liveness: HostLiveness,
    handshake_refusals: HandshakeRefusals,
    refusal_log: RefusalLog,
    counts_written: Instant,
}

impl Gateway {
    /// Reads the run's config, opens the run's services and the Zenoh links, and continues
    /// the counts (and admitted hosts) of an earlier gateway of this run.
    fn open(args: ServeArgs) -> Result<Self> {
        let config_toml = std::fs::read_to_string(args.run_dir.join("config.toml")).with_context(|| format!("reading {}/config.toml", args.run_dir.display()))?;
        let config: RunConfig = RunConfig::from_file(&args.run_dir.join("config.toml"))?;
        refuse_unbridged(&config)?;
        let expected = expected(&config)?;
        let keys = Keys::new(&run_name(&args.run_dir)?)?;
        let services = RunServices::new(RunNamespace::for_run_dir(&args.run_dir)?, "gateway")?;
        let batch_floats = config.actor.batch_rows * TransitionRow::width(expected.obs_dim, expected.act_dim);
        let forwarding = ForwardingPorts::new(services.transitions()?, services.episodes()?, batch_floats);
        let weights_in = services::slice_subscriber(&services.weights()?)?;
        let wakeup = services.learner_wakeup()?.notifier_builder().create().map_err(|e| anyhow::anyhow!("learner wake-up notifier: {e:?}"))?;

        let name_check = args.certificates.as_ref().map(|certs| NameCheck::load(&certs.ca)).transpose()?;
        let remote = RemoteLinks::open(&keys, &args.listen, args.certificates.as_ref())?;
        tracing::info!(run = %keys.all(), listen = %args.listen, secure = args.certificates.is_some(), "gateway listening for remote actor hosts");

        let counts = match counts::read::<Counts>(&args.run_dir)? {
            Some(earlier) => {
                tracing::info!(hosts = earlier.hosts.len(), "continuing the counts and admitted hosts of an earlier gateway of this run");
                earlier
            }
            None => Counts::default(),
        };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Ok(Self {
            local_actors: config.run.actors.resolve(cores) as u32,
            batch_rows: config.actor.batch_rows,
            name_check,
            run_dir: args.run_dir,
            keys,
            config_toml,
            expected,
            services,
            remote,
            weights_in,
            forwarding,
            wakeup,
            counts,
            pending: Pending::default(),
            replies: Replies::default(),
            weights: WeightsDownstream::default(),
            liveness: HostLiveness::default(),
            handshake_refusals: args.handshake_refusals,
            refusal_log: RefusalLog::default(),
            counts_written: Instant::now(),
        })
    }

    /// Dispatches events until the launcher asks the run to end, then tells the remote hosts.
    fn serve(mut self) -> Result<()> {
        while !self.services.termination_requested() {
            let mut moved = false;
            while let Ok(Some(query)) = self.remote.joins.try_recv() {
                self.on_join(query)?;
                moved = true;
            }
            while let Ok(Some(query)) = self.remote.upstream.try_recv() {
                self.on_upstream(query);
                moved = true;
            }
            moved |= self.forward_pending()?;
            moved |= self.on_learner_weights()?;
            while let Ok(Some(query)) = self.remote.newest.try_recv() {
                self.on_newest_weights_asked(query);
            }
            while let Ok(Some(sample)) = self.remote.heartbeats.try_recv() {
                self.on_heartbeat(&sample);
            }
            self.on_refused_handshakes();
            self.on_liveness_tick();
            self.on_counts_tick()?;
            if !moved {
                std::thread::sleep(IDLE);
            }
        }
        self.finish()
    }

    /// A host asks to join: admitted (its range of actor ids and the run's config) or refused
    /// with the reason; a join for another run is refused with this run's name.
    fn on_join(&mut self, query: Query) -> Result<()> {
        let key = query.key_expr().as_str().to_string();
        let named = Keys::run_of_join(&key).unwrap_or(&key);
        let ours = named == self.keys.run();
        let (host, reply) = if ours {
            admission::admit(&payload(&query), self.keys.run(), self.name_check.as_ref(), &self.config_toml, self.local_actors, &mut self.counts)
        } else {
            let run = self.keys.run();
            (UNKNOWN_HOST.to_string(), Err(anyhow::anyhow!("no run named '{named}' here: this learner's host serves run '{run}' (deploy/actors.sh --run {run})")))
        };
        let answer = match reply {
            Ok(reply) => Ok(serde_json::to_vec(&reply)?),
            Err(e) => {
                let reason = e.to_string();
                if ours {
                    self.counts.refused_joins += 1;
                } else {
                    self.counts.unknown_run_joins += 1;
                }
                self.log_refusal(Refused::Join, &reason, 1);
                self.counts.last_join_refusal = Some(reason.clone());
                Err(reason)
            }
        };
        self.replies.send(&host, query, key, answer);
        Ok(())
    }

    /// Logs `n` refusals of `what` for `reason`, at most once per reason per minute.
    fn log_refusal(&mut self, what: Refused, reason: &str, n: u64) {
        if let Some(line) = self.refusal_log.note(what, reason, n, Instant::now()) {
            tracing::warn!("{line}");
        }
    }

    /// The TLS handshakes Zenoh's listener refused since the last look: counted per reason.
    fn on_refused_handshakes(&mut self) {
        for (reason, n) in self.handshake_refusals.take() {
            self.counts.refused_handshakes += n;
            *self.counts.handshake_refusals.entry(reason.clone()).or_default() += n;
            self.log_refusal(Refused::Handshake, &reason, n);
        }
    }

    /// A sample comes up: queued for the learner (acknowledged once it is there), or refused
    /// at once with the reason and counted.
    fn on_upstream(&mut self, query: Query) {
        let refusal = match upstream::screen(&payload(&query), &self.expected, self.batch_rows, &self.counts) {
            Screened::Admitted(actor, sample) => {
                self.pending.push(actor, query, sample);
                return;
            }
            Screened::UnknownActor(id) => {
                self.counts.unknown_actor_samples += 1;
                format!("refused: actor id {id} was not given to any joined host")
            }
            Screened::Invalid(reason) => {
                self.counts.rejected_samples += 1;
                self.log_refusal(Refused::Sample, &reason, 1);
                let refusal = format!("refused: {reason}");
                self.counts.last_rejection = Some(reason);
                refusal
            }
        };
        self.replies.send(UNKNOWN_HOST, query, self.keys.upstream(), Err(refusal));
    }

    /// Queued samples go on to the learner, each actor's as far as its queue has room; each
    /// one there is counted, wakes the learner and is acknowledged. True if any went.
    fn forward_pending(&mut self) -> Result<bool> {
        let delivered = self.pending.deliver(|actor, sample| self.forwarding.send(actor, sample))?;
        let moved = !delivered.is_empty();
        for (actor, query, sample) in delivered {
            match sample {
                Upstream::Transitions(header, _) => {
                    self.counts.transition_batches += 1;
                    self.counts.transition_rows += u64::from(header.rows);
                }
                Upstream::Episode(_) => self.counts.episodes += 1,
            }
            let _ = self.wakeup.notify();
            let host = admission::host_of(&self.counts, actor).unwrap_or(UNKNOWN_HOST).to_string();
            self.replies.send(&host, query, self.keys.upstream(), Ok(b"ok".to_vec()));
        }
        Ok(moved)
    }

    /// The learner's newest weights are taken (the latest-value service holds only those: one
    /// receive is all there is) and broadcast when due. True if a broadcast went.
    fn on_learner_weights(&mut self) -> Result<bool> {
        if let Some(sample) = self.weights_in.receive().map_err(|e| anyhow::anyhow!("receiving weights: {e:?}"))? {
            self.weights.offer(wire::encode(wire::Kind::Weights, sample.user_header(), sample.payload()));
        }
        let Some(envelope) = self.weights.take_due(Instant::now()) else { return Ok(false) };
        self.remote.weights_out.put(envelope.to_vec()).wait().map_err(zenoh_error("forwarding weights"))?;
        self.counts.weights_forwarded += 1;
        Ok(true)
    }

    /// A host asks for the newest weights (on joining): it gets them, or "no weights yet".
    fn on_newest_weights_asked(&mut self, query: Query) {
        let answer = self.weights.newest().map(<[u8]>::to_vec).ok_or_else(|| "no weights yet".to_string());
        self.replies.send(UNKNOWN_HOST, query, self.keys.newest_weights(), answer);
    }

    /// A host's heartbeat; one that was counted as gone is counted as back.
    fn on_heartbeat(&mut self, sample: &Sample) {
        let host = liveness::heartbeat_host(sample.key_expr().as_str());
        if self.liveness.heard(host.clone(), Instant::now()) {
            self.counts.host_returns += 1;
            tracing::info!(%host, "a remote host is back");
        }
    }

    /// Hosts silent for too long are counted as gone (the run goes on without them).
    fn on_liveness_tick(&mut self) {
        for (host, silent) in self.liveness.newly_gone(Instant::now()) {
            self.counts.host_disconnects += 1;
            tracing::warn!(%host, silent_s = silent.as_secs_f64(), "a remote host is gone (link cut or process ended); the run goes on");
        }
    }

    /// Writes the counts every [`COUNTS_EVERY`], and logs the refusals not logged for a minute.
    fn on_counts_tick(&mut self) -> Result<()> {
        if self.counts_written.elapsed() >= COUNTS_EVERY {
            for line in self.refusal_log.due(Instant::now()) {
                tracing::warn!("{line}");
            }
            counts::write(&self.run_dir, &self.counts)?;
            self.counts_written = Instant::now();
        }
        Ok(())
    }

    /// Tells the remote hosts that the run is over, lets the message go out, and writes the
    /// final counts.
    fn finish(self) -> Result<()> {
        let _ = self.remote.session.put(self.keys.ended(), "ended").wait();
        std::thread::sleep(Duration::from_millis(200));
        counts::write(&self.run_dir, &self.counts)
    }
}

/// A query's payload (empty when it has none).
fn payload(query: &Query) -> Vec<u8> {
    query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default()
}
