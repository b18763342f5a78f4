//! The learner process's loop, once for every algorithm: take the episode summaries and the
//! evaluator's answers, do the work the data path says is owed, take the actors' input, ask
//! the evaluator for test episodes, write train.csv rows and checkpoints when due, and at the
//! end the final evaluation, checkpoint, networks and summary (or, after a stop request, a
//! checkpoint where it stands). What differs between off-policy and on-policy training lives in
//! the data path (`crate::data_path`); what the loop sends and receives, behind [`Ports`].

pub mod eval_book;
pub mod pack;
pub mod ports;
#[cfg(test)]
pub(crate) mod memory_ports;
#[cfg(test)]
pub(crate) mod tests;

pub use eval_book::EvalBook;
pub use ports::{Ports, ServicePorts};

use crate::checkpoint::{self, AlgorithmState, Counters, LearnerState, LoopState, WrittenFor};
use crate::data_path::{DataPath, replay::ReplayPath, segments::SegmentPath};
use crate::metrics::{self, RunLog};
use crate::schedule::Schedule;
use anyhow::{Context, Result};
use cocrit_protocol::messages::{EvalRequestHeader, WeightsHeader};
use cocrit_protocol::services::RunServices;
use cocrit_protocol::{ActorLayout, EnvShape, RunConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How long an idle learner sleeps before looking at its queues again, at most.
const IDLE_WAIT: Duration = Duration::from_millis(2);

/// Context of an error for which the learner refuses to start: no restart would mend it (see
/// [`cocrit_protocol::restart::EXIT_REFUSED`]). `main` exits with that status when an error
/// carries it.
#[derive(Debug, Clone, Copy)]
pub struct CannotStart;

impl std::fmt::Display for CannotStart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the learner cannot start")
    }
}

/// Runs the learner of the run in `run_dir` to completion, on the data path its algorithm
/// takes; writes its summary. With `resume`, it continues from the run's newest valid
/// checkpoint, written for this config, and refuses to start without one; without, it refuses
/// a run dir that has checkpoints (a fresh start would overwrite the run).
pub fn run(run_dir: &Path, config: &RunConfig, epoch: u32, resume: bool) -> Result<()> {
    let env = crate::env_shape(config).context(CannotStart)?;
    let lc = &config.learner;
    let layout = config.actor_layout(env.obs_dim, env.act_dim);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let actors = config.run.actors.resolve(cores);
    if lc.threads > 1 && lc.threads + actors > cores {
        // libtorch's OpenMP threads wait for each other at every operation: on cores the actors
        // need, a second thread made updates 14-18x slower here (2 cores, one actor).
        tracing::warn!(threads = lc.threads, actors, cores, "learner.threads + actors exceed the cores: expect far slower updates; 1 thread is the measured best here");
    }
    // Before the first tensor operation and libtorch's thread pool: see `denormals`.
    crate::denormals::flush_to_zero();
    tch::set_num_threads(lc.threads as i32);
    tch::manual_seed(config.run.seed as i64);
    let device = crate::device::resolve(lc.device).context(CannotStart)?;
    if config.run.algo.on_policy() {
        let ports = ServicePorts::open(run_dir, layout.param_count(), RunServices::segments)?;
        let path = SegmentPath::new(device, layout, config)?;
        stopped_is_an_error(Learner::start(run_dir, config, epoch, resume, env, actors, path, ports)?.run()?)
    } else {
        let ports = ServicePorts::open(run_dir, layout.param_count(), RunServices::transitions)?;
        let path = ReplayPath::new(device, layout, config, &env)?;
        stopped_is_an_error(Learner::start(run_dir, config, epoch, resume, env, actors, path, ports)?.run()?)
    }
}

/// A run stopped by its path ends its learner with the reason, as an error that a restart
/// would not mend ([`Stopped`]).
fn stopped_is_an_error(ending: Ending) -> Result<()> {
    match ending {
        Ending::Stopped(why) => Err(anyhow::anyhow!(why).context(Stopped)),
        Ending::Completed | Ending::Interrupted => Ok(()),
    }
}

/// Context of an error for which a run was stopped ([`Ending::Stopped`]): its summary says why,
/// and a restart would resume into the same state. `main` exits as for [`CannotStart`].
#[derive(Debug, Clone, Copy)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the run was stopped")
    }
}

/// How a run's training ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// The run's steps are in.
    Completed,
    /// A stop (SIGINT, SIGTERM) was requested: a checkpoint where it stands, for `--resume`.
    Interrupted,
    /// The run was stopped for the reason given (its losses went non-finite): no final
    /// evaluation and no checkpoint of the state it ended in; the summary says why.
    Stopped(String),
}

impl Ending {
    pub fn completed(&self) -> bool {
        *self == Ending::Completed
    }

    /// Why the run was stopped, where it was.
    pub fn stopped_because(&self) -> Option<String> {
        match self {
            Ending::Stopped(why) => Some(why.clone()),
            _ => None,
        }
    }
}

/// What a round of the loop's own work (beside the updates) did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Served {
    /// Input was taken in (and an evaluation, train.csv row or checkpoint made where due).
    Took,
    /// Nothing had arrived.
    Idle,
    /// The run's steps are in.
    Done,
}

/// One logging period's sums over what the loop took in (the data path keeps its own).
#[derive(Debug)]
pub struct Period {
    pub start: Instant,
    pub env_steps: u64,
    /// Sum and count of the policy lags of the inputs acted with this learner's weights.
    pub lag_sum: f64,
    pub lagged: u64,
    pub episode_return_sum: f64,
    pub episodes: u64,
}

impl Period {
    fn start() -> Self {
        Self { start: Instant::now(), env_steps: 0, lag_sum: 0.0, lagged: 0, episode_return_sum: 0.0, episodes: 0 }
    }
}

/// This learner process's counts and timings of the loop's own work (the run's counters are
/// checkpointed apart; the data path counts its own).
#[derive(Debug, Default)]
pub struct Totals {
    pub update_time: Duration,
    pub broadcast_time: Duration,
    pub broadcasts: u64,
    pub checkpoint_time: Duration,
    pub checkpoints: u64,
    pub blown_up_episodes: u64,
}

/// The loop's state, shared with the data path's methods: the run, the counters and
/// generator (checkpointed), the evaluation book, the period, the schedules, the run log and
/// the ports.
pub struct Shell<X: Ports> {
    pub run_dir: PathBuf,
    pub config: RunConfig,
    pub epoch: u32,
    pub started: Instant,
    pub env: EnvShape,
    pub layout: ActorLayout,
    /// Actors on the learner's host.
    pub actors: usize,
    pub counters: Counters,
    pub rng: ChaCha8Rng,
    pub book: EvalBook,
    pub totals: Totals,
    pub period: Period,
    log_schedule: Schedule,
    checkpoint_schedule: Schedule,
    pub log: RunLog,
    pub ports: X,
}

impl<X: Ports> Shell<X> {
    /// The header of the weights after the updates so far.
    pub fn weights_header(&self, path: &impl DataPath, acked_sequence: u32) -> WeightsHeader {
        WeightsHeader {
            version: path.version(self.counters.updates),
            layout_hash: self.layout.layout_hash(),
            learner_epoch: self.epoch,
            param_count: self.layout.param_count() as u32,
            acked_sequence,
            _reserved: 0,
        }
    }

    /// Sends the path's weights to the actors (waking them where they wait), timed and counted.
    pub fn broadcast(&mut self, path: &mut impl DataPath, acked_sequence: u32) -> Result<()> {
        let t0 = Instant::now();
        let header = self.weights_header(path, acked_sequence);
        self.ports.publish_weights(header, path.weights())?;
        if path.actors_wait_for_weights() {
            self.ports.wake_actors();
        }
        self.totals.broadcast_time += t0.elapsed();
        self.totals.broadcasts += 1;
        Ok(())
    }

    /// Sends the current weights to the evaluator, keeping the path's estimator to compare
    /// with the returns the test episodes will see; then what the path adds.
    fn evaluate(&mut self, path: &mut impl DataPath) -> Result<()> {
        if path.stopped_because().is_some() || !path.weights_finite(self.counters.env_steps) {
            // Nothing to evaluate: the run stops at the loop's next look.
            return Ok(());
        }
        let (env_steps, updates) = (self.counters.env_steps, self.counters.updates);
        let request_id = self.book.evals.request(env_steps, updates);
        self.book.critics.insert(request_id, path.estimator());
        let header = EvalRequestHeader { request_id, env_steps, updates, weights: self.weights_header(path, 0), episodes: self.config.run.eval_episodes, _reserved: 0 };
        self.ports.publish_eval_request(header, path.weights())?;
        path.after_eval_request(self)
    }

    /// Takes every episode summary that has arrived (counts, returns, blow-ups; the path's own).
    fn take_episodes(&mut self, path: &mut impl DataPath) -> Result<()> {
        while let Some(episode) = self.ports.receive_episode()? {
            self.counters.episodes += 1;
            self.period.episodes += 1;
            self.period.episode_return_sum += episode.episode_return;
            path.observe_episode(&episode);
            if episode.blew_up != 0 {
                self.totals.blown_up_episodes += 1;
                tracing::warn!(actor = episode.actor_id, "an episode ended in a physics blow-up");
            }
        }
        Ok(())
    }

    /// A train.csv row once a logging period is over.
    fn log_if_due(&mut self, path: &mut impl DataPath) -> Result<()> {
        let env_steps = self.counters.env_steps;
        if !self.log_schedule.due(env_steps) {
            return Ok(());
        }
        self.log_schedule.advance_aligned(env_steps);
        path.log_period(self)?;
        self.period = Period::start();
        self.ports.update_connections();
        Ok(())
    }

    /// A checkpoint once one is due and no evaluation is in flight.
    fn checkpoint_if_due(&mut self, path: &mut impl DataPath) -> Result<()> {
        let env_steps = self.counters.env_steps;
        if self.checkpoint_schedule.due(env_steps) && self.book.evals.pending() == 0 {
            self.checkpoint_schedule.advance_aligned(env_steps);
            self.write_checkpoint(path)?;
        }
        Ok(())
    }

    /// The loop's part of a checkpoint.
    fn loop_state(&self) -> LoopState {
        LoopState {
            counters: self.counters.clone(),
            epoch: self.epoch,
            wall_s: self.started.elapsed().as_secs_f64(),
            next_log_at: self.log_schedule.next_at,
            next_checkpoint_at: self.checkpoint_schedule.next_at,
            rng: self.rng.clone(),
            evaluations: self.book.evals.clone(),
            overestimation: self.book.overestimation.clone(),
        }
    }

    /// Installs the loop's part of a checkpoint.
    fn restore_loop_state(&mut self, state: LoopState) {
        self.counters = state.counters;
        self.rng = state.rng;
        self.book.evals = state.evaluations;
        self.book.overestimation = state.overestimation;
        self.log_schedule.next_at = state.next_log_at;
        self.checkpoint_schedule.next_at = state.next_checkpoint_at;
    }

    /// Writes a checkpoint of everything the run needs to go on: the loop's, the path's and
    /// the algorithm's state.
    fn write_checkpoint(&mut self, path: &mut impl DataPath) -> Result<()> {
        let t0 = Instant::now();
        let written_for = WrittenFor::of(&self.config, &self.env);
        let mut state = LearnerState { written_for, run: self.loop_state(), data_path: path.lend_state(), algorithm: AlgorithmState::named(self.config.run.algo.name()) };
        let written = checkpoint::write(&self.run_dir, path.algorithm(), &mut state);
        path.return_state(state.data_path);
        let dir = written?;
        self.totals.checkpoint_time += t0.elapsed();
        self.totals.checkpoints += 1;
        tracing::info!(env_steps = self.counters.env_steps, checkpoint = %dir.display(), seconds = format!("{:.2}", t0.elapsed().as_secs_f64()), "checkpoint written");
        Ok(())
    }
}

/// One learner process: the shell and its data path.
pub struct Learner<P: DataPath, X: Ports<Input = P::Input>> {
    pub shell: Shell<X>,
    pub path: P,
}

impl<P: DataPath, X: Ports<Input = P::Input>> Learner<P, X> {
    /// Restores the newest checkpoint when resuming and serves the first weights where they
    /// are owed. `path` holds the freshly built algorithm (from tch's generator, seeded).
    #[allow(clippy::too_many_arguments)]
    pub fn start(run_dir: &Path, config: &RunConfig, epoch: u32, resume: bool, env: EnvShape, actors: usize, mut path: P, ports: X) -> Result<Self> {
        let mut started = Instant::now();
        let lc = &config.learner;
        for partial in checkpoint::retention::remove_partial(run_dir)? {
            tracing::warn!("removed the partial checkpoint {} (a write that was cut off)", partial.display());
        }
        let restored = if resume {
            Some(checkpoint::resume::resume_point(run_dir, &WrittenFor::of(config, &env)).context(CannotStart)?)
        } else {
            let found = checkpoint::list(run_dir)?;
            if let Some(newest) = found.first() {
                return Err(anyhow::anyhow!("{} has {} checkpoint(s), the newest {}: a start without --resume would overwrite the run", run_dir.display(), found.len(), newest.display()).context(CannotStart));
            }
            None
        };
        let mut loop_state = None;
        let log = match restored {
            Some((dir, state)) => {
                checkpoint::restore(&dir, path.algorithm_mut(), config.run.algo.name(), &state.algorithm).context(CannotStart)?;
                path.restore(state.data_path).context(CannotStart)?;
                let run = state.run;
                let log = RunLog::resume(run_dir, config.run.steps, path.scores_compatibility(), config.run.tensorboard, run.counters.env_steps, &run.evaluations.rows)?;
                record_resume(run_dir, epoch, &dir, &run.counters, path.resume_record())?;
                tracing::info!(checkpoint = %dir.display(), env_steps = run.counters.env_steps, updates = run.counters.updates, "resumed");
                started = Instant::now().checked_sub(Duration::from_secs_f64(run.wall_s)).unwrap_or(started);
                loop_state = Some(run);
                log
            }
            None => RunLog::create(run_dir, config.run.steps, path.scores_compatibility(), config.run.tensorboard)?,
        };
        let mut shell = Shell {
            run_dir: run_dir.to_path_buf(),
            config: config.clone(),
            epoch,
            started,
            layout: config.actor_layout(env.obs_dim, env.act_dim),
            actors,
            counters: Counters::default(),
            rng: ChaCha8Rng::seed_from_u64(config.run.seed ^ 0x006c_6561_726e_6572),
            book: EvalBook::new(config.run.eval_every, env.obs_dim, env.act_dim),
            totals: Totals::default(),
            period: Period::start(),
            log_schedule: Schedule::new(lc.log_every, lc.log_every),
            checkpoint_schedule: Schedule::new(lc.checkpoint_every, lc.checkpoint_every),
            log,
            ports,
            env,
        };
        if let Some(state) = loop_state {
            shell.restore_loop_state(state);
        }
        if let Some(acked_sequence) = path.first_broadcast(&shell, resume) {
            shell.broadcast(&mut path, acked_sequence)?;
        }
        tracing::info!(env = %shell.env.name, algo = %config.run.algo, actors, steps = config.run.steps, "learner started");
        Ok(Self { shell, path })
    }

    /// Trains to the end and finishes; returns how it ended.
    pub fn run(mut self) -> Result<Ending> {
        let ending = self.train()?;
        self.finish(ending.clone())?;
        Ok(ending)
    }

    /// The loop: until the run's steps are in, a stop is requested or the path stops the run.
    pub fn train(&mut self) -> Result<Ending> {
        loop {
            if self.shell.ports.stop_requested() {
                return Ok(Ending::Interrupted);
            }
            self.take_reports()?;
            if self.path.work(&mut self.shell)? {
                continue;
            }
            match self.serve()? {
                Served::Done => return Ok(Ending::Completed),
                Served::Idle => self.shell.ports.wait(IDLE_WAIT)?,
                Served::Took => {}
            }
            if let Some(why) = self.path.stopped_because() {
                return Ok(Ending::Stopped(why));
            }
        }
    }

    /// Takes the episode summaries and the evaluator's answers that have arrived.
    pub fn take_reports(&mut self) -> Result<()> {
        let (shell, path) = (&mut self.shell, &mut self.path);
        shell.take_episodes(path)?;
        shell.book.collect(&mut shell.ports, &mut shell.log)
    }

    /// The loop's work once the path owes none: unless the run's steps are in, takes the input
    /// that has arrived, then asks for an evaluation, writes a train.csv row and a checkpoint
    /// where due.
    pub fn serve(&mut self) -> Result<Served> {
        let (shell, path) = (&mut self.shell, &mut self.path);
        if shell.counters.env_steps >= shell.config.run.steps {
            return Ok(Served::Done);
        }
        if !path.ingest(shell)? {
            return Ok(Served::Idle);
        }
        if shell.book.evals.due(shell.counters.env_steps) {
            shell.evaluate(path)?;
        }
        shell.log_if_due(path)?;
        // No checkpoint of a run that stops for its state.
        if path.stopped_because().is_none() {
            shell.checkpoint_if_due(path)?;
        }
        Ok(Served::Took)
    }

    /// The end of the run: the final evaluation and checkpoint (after a stop request, a
    /// checkpoint where it stands; for a run stopped by its path, neither), the final networks
    /// and the summary, which it returns.
    pub fn finish(mut self, ending: Ending) -> Result<P::Summary> {
        let (shell, path) = (&mut self.shell, &mut self.path);
        match &ending {
            Ending::Completed => {
                if !shell.book.evals.requested_at(shell.counters.env_steps) {
                    shell.evaluate(path)?;
                }
                if shell.book.await_answers(&mut shell.ports, &mut shell.log)? {
                    shell.write_checkpoint(path)?;
                }
            }
            Ending::Interrupted => {
                // A graceful stop (SIGINT, SIGTERM) checkpoints where it stands, so that `--resume`
                // continues from here; evaluations in flight are made good after the resume.
                let cancelled = shell.book.evals.cancel_pending();
                shell.book.critics.clear();
                if cancelled > 0 {
                    tracing::info!(cancelled, "evaluations in flight at the stop will be made at the resume's first step");
                }
                shell.write_checkpoint(path)?;
            }
            Ending::Stopped(why) => tracing::error!(env_steps = shell.counters.env_steps, "the run is stopped: {why}"),
        }
        shell.log.finish();
        let dir = shell.run_dir.join("networks");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for (name, net) in path.algorithm().networks() {
            net.save(&dir.join(format!("{name}.safetensors")))?;
        }
        path.save_data(&dir)?;
        let summary = path.summary(shell, &ending);
        metrics::write_summary(&shell.run_dir, &summary)?;
        tracing::info!(env_steps = shell.counters.env_steps, updates = shell.counters.updates, best = shell.book.evals.best().unwrap_or(f64::NAN), wall_s = format!("{:.1}", shell.started.elapsed().as_secs_f64()), "learner finished");
        Ok(summary)
    }
}

/// Appends a line to `resumes.jsonl`: which checkpoint a learner epoch resumed from, and the
/// data path's figures of it.
fn record_resume(run_dir: &Path, epoch: u32, dir: &Path, counters: &Counters, path_record: serde_json::Map<String, serde_json::Value>) -> Result<()> {
    use std::io::Write;
    let mut line = serde_json::json!({
        "epoch": epoch,
        "checkpoint": dir.display().to_string(),
        "env_steps": counters.env_steps,
        "updates": counters.updates,
    });
    line.as_object_mut().expect("an object").extend(path_record);
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(run_dir.join("resumes.jsonl"))?;
    writeln!(f, "{line}")?;
    Ok(())
}
