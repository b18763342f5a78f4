//! The supervisor: starts the learner, the actors and the evaluator of a launch (one run, or
//! each run of a pack, whose one learner trains them all), restarts an actor or the evaluator
//! that dies, stops everything when the learner finishes or on Ctrl-C/SIGTERM, and cleans the
//! runs' shared memory. A run of a pack that ends before the others (its summary is written)
//! has its actors and evaluator stopped while the others go on.
//!
//! A learner that dies is restarted from the run's newest checkpoint with a new learner epoch;
//! the actors keep running and pick up the new learner's weights. Restart counts and the
//! epoch go to `supervisor.json` in the run dir, where the learner reads them for its summary
//! and a `--resume` continues them. A process that keeps dying right after its start stops
//! the run instead of restarting forever.
//!
//! Deaths are noticed twice over: by the child's exit (which restarts it), and by a watchdog
//! that asks iceoryx2's dead-node detection every second for the run's dead nodes and removes
//! their resources, so that any number of deaths never exhausts a service's port slots; the
//! restart path cleans the same way before the successor opens its services. Both count the
//! nodes they removed (`dead_nodes_cleaned` in supervisor.json and summary.json).

use crate::cli::{Launch, Plan};
use crate::ownership::RunLock;
use anyhow::{Context, Result, bail};
use cocrit_protocol::RunNamespace;
use cocrit_learner::checkpoint;
use cocrit_protocol::restart::{EXIT_REFUSED, MAX_EARLY_DEATHS, RestartRule, Verdict};
use cocrit_protocol::services::clean_dead_nodes;
use cocrit_protocol::logging::{human_duration, thousands};
use cocrit_protocol::shm_fault;
use std::os::unix::process::ExitStatusExt;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};
use tokio::process::Command;
use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::mpsc;

/// A process of the launch: the learner, or one of a run's (its index in the launch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Learner,
    Actor { run: usize, id: u32 },
    Evaluator(usize),
    /// The bridge to remote actor hosts (`--listen`; a single run's).
    Gateway,
}

impl Role {
    fn log_name(self) -> String {
        match self {
            Role::Learner => "learner".into(),
            Role::Actor { id, .. } => format!("actor-{id}"),
            Role::Evaluator(_) => "evaluator".into(),
            Role::Gateway => "gateway".into(),
        }
    }

    /// The run whose process it is (None: the learner's, of every run).
    fn run(self) -> Option<usize> {
        match self {
            Role::Learner => None,
            Role::Actor { run, .. } | Role::Evaluator(run) => Some(run),
            Role::Gateway => Some(0),
        }
    }
}

/// How often the watchdog looks for the run's dead iceoryx2 nodes.
const WATCHDOG_PERIOD: Duration = Duration::from_secs(1);

/// When the launcher says how long the run will take, from the learner's rate so far.
const FIRST_ESTIMATE_AFTER: Duration = Duration::from_secs(60);

/// How long actors and the evaluator get to stop after SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(5);
/// How long the learner gets: its final checkpoint (a full buffer of 1e6 half_cheetah rows is
/// 0.27 GB).
const LEARNER_STOP_GRACE: Duration = Duration::from_secs(60);

struct Exit {
    role: Role,
    status: std::io::Result<ExitStatus>,
    lived: Duration,
}

/// A run of the launch as the supervisor keeps it.
struct Run {
    plan: Plan,
    /// The run namespace of `plan.run_dir`.
    namespace: RunNamespace,
    counts: Counts,
    /// When the launch started, the run's summary.json's time (a former attempt's), if any.
    former_summary: Option<std::time::SystemTime>,
    /// A run of a pack whose summary came while others train: its processes are stopped.
    ended: bool,
}

impl Run {
    fn summary_time(&self) -> Option<std::time::SystemTime> {
        std::fs::metadata(self.plan.run_dir.join("summary.json")).and_then(|m| m.modified()).ok()
    }
}

struct Supervisor {
    runs: Vec<Run>,
    /// A pack's parent dir (the learner's log); None for a single run.
    pack_dir: Option<PathBuf>,
    /// The run dirs' locks, which the learner holds too (see `ownership`).
    lock_fds: Vec<std::os::fd::RawFd>,
    bin_dir: PathBuf,
    /// The run's env is a Gymnasium env: actors and evaluator are Python processes.
    python: bool,
    exits: mpsc::UnboundedSender<Exit>,
    live: HashMap<Role, u32>,
    incarnations: HashMap<Role, u32>,
    /// When a process that died is started again, and when the run stops instead.
    restart_rule: RestartRule<Role>,
    /// Of the one learner, kept in every run's counts.
    learner_restarts: u64,
    learner_epoch: u32,
}

/// The restart counts and learner epoch kept in `supervisor.json` (with the dead iceoryx2
/// nodes of the run found and removed).
#[derive(Debug, Default, Clone, serde::Deserialize)]
struct Counts {
    #[serde(default)]
    actor_restarts: u64,
    #[serde(default)]
    evaluator_restarts: u64,
    #[serde(default)]
    gateway_restarts: u64,
    #[serde(default)]
    learner_restarts: u64,
    #[serde(default)]
    learner_epoch: u32,
    #[serde(default)]
    dead_nodes_cleaned: u64,
}

impl Counts {
    fn read(run_dir: &Path) -> Self {
        std::fs::read_to_string(run_dir.join("supervisor.json")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default()
    }
}

/// What the checks before a start found: where the binaries are and the runs' namespaces.
pub struct Prepared {
    bin_dir: PathBuf,
    namespaces: Vec<RunNamespace>,
}

/// The checks before anything starts: the binaries are there, the runs' stale shared memory
/// is removed, and what the runs need of /dev/shm is free.
pub async fn prepare(launch: &Launch) -> Result<Prepared> {
    let exe = std::env::current_exe().context("locating the launcher binary")?;
    let bin_dir = exe.parent().context("launcher binary has no folder")?.to_path_buf();
    let gateway = launch.runs.iter().any(|p| p.listen.is_some()).then_some("cocrit-gateway");
    for bin in ["cocrit-learner", "cocrit-actor"].into_iter().chain(gateway) {
        if !bin_dir.join(bin).exists() {
            bail!("{} not found next to the launcher; build the workspace first (deploy/launch.sh does)", bin);
        }
    }
    let mut namespaces = Vec::with_capacity(launch.runs.len());
    for plan in &launch.runs {
        let namespace = RunNamespace::for_run_dir(&plan.run_dir)?;
        let cleaned = clean_dead_nodes(&namespace)?;
        if !cleaned.is_empty() {
            tracing::info!(run_dir = %plan.run_dir.display(), ?cleaned, "removed stale shared memory of this run");
        }
        namespaces.push(namespace);
    }
    // After the clean-up, which may have freed some of it.
    let plan = &launch.runs[0];
    let actors = launch.runs.iter().map(|p| p.actors).sum();
    crate::cli::check_shared_memory(&plan.config, actors, shm_fault::space(shm_fault::SHM_DIR).map(|(free, _)| free))?;
    Ok(Prepared { bin_dir, namespaces })
}

/// Runs the launch to its end; returns the launcher's exit code.
pub async fn supervise(launch: Launch, prepared: Prepared, locks: &[RunLock]) -> i32 {
    match run(launch, prepared, locks).await {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e:#}");
            1
        }
    }
}

async fn run(launch: Launch, prepared: Prepared, locks: &[RunLock]) -> Result<i32> {
    let Prepared { bin_dir, namespaces } = prepared;
    let first = &launch.runs[0];
    match &launch.pack_dir {
        None => tracing::info!(run_dir = %first.run_dir.display(), env = %first.config.run.env, algo = %first.config.run.algo, actors = first.actors, "starting run"),
        Some(parent) => tracing::info!(pack = %parent.display(), runs = launch.runs.len(), env = %first.config.run.env, algo = %first.config.run.algo, actors_per_run = first.actors, "starting a pack of runs in one learner"),
    }

    let (tx, mut rx) = mpsc::unbounded_channel();
    // A resumed run continues its counts and starts a new learner epoch.
    let runs: Vec<Run> = launch
        .runs
        .into_iter()
        .zip(namespaces)
        .map(|(plan, namespace)| {
            let counts = if plan.resume { Counts::read(&plan.run_dir) } else { Counts::default() };
            let mut run = Run { plan, namespace, counts, former_summary: None, ended: false };
            run.former_summary = run.summary_time();
            run
        })
        .collect();
    let learner_restarts = runs.iter().map(|r| r.counts.learner_restarts).max().unwrap_or(0);
    let learner_epoch = runs.iter().map(|r| r.counts.learner_epoch).max().unwrap_or(0) + 1;
    let mut sup = Supervisor {
        python: runs[0].plan.config.gym.is_some(),
        runs,
        pack_dir: launch.pack_dir,
        lock_fds: locks.iter().map(RunLock::raw_fd).collect(),
        bin_dir,
        exits: tx,
        live: HashMap::new(),
        incarnations: HashMap::new(),
        restart_rule: RestartRule::default(),
        learner_restarts,
        learner_epoch,
    };
    sup.write_counts()?;
    sup.spawn(Role::Learner)?;
    for run in 0..sup.runs.len() {
        for id in 0..sup.runs[run].plan.actors as u32 {
            sup.spawn(Role::Actor { run, id })?;
        }
        sup.spawn(Role::Evaluator(run))?;
    }
    if let Some(listen) = &sup.runs[0].plan.listen {
        let name = sup.runs[0].plan.run_dir.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
        tracing::info!(run = %name, listen = %listen.endpoint, "remote hosts join with: deploy/actors.sh --connect ENDPOINT --run {name} --actors N");
        sup.spawn(Role::Gateway)?;
    }

    let mut sigterm = signal(SignalKind::terminate())?;
    let mut watchdog = tokio::time::interval(WATCHDOG_PERIOD);
    let total = sup.runs[0].plan.config.run.steps;
    tracing::info!("{} env steps to go; the time they take follows in a minute", thousands(total));
    let estimate = tokio::time::sleep(FIRST_ESTIMATE_AFTER);
    tokio::pin!(estimate);
    let mut estimate_tries = 0;
    let code = loop {
        tokio::select! {
            () = &mut estimate, if estimate_tries < 5 => {
                estimate_tries += 1;
                match cocrit_learner::metrics::newest_train_rate(&sup.runs[0].plan.run_dir) {
                    Some((steps, rate)) if rate > 0.0 && rate.is_finite() => {
                        tracing::info!("{} env steps; at the first minute's rate ({rate:.0} env steps/s) about {} to go", thousands(total), human_duration(total.saturating_sub(steps) as f64 / rate));
                        estimate_tries = 5;
                    }
                    // No training row yet: ask again a little later (5 times at most).
                    _ => estimate.as_mut().reset(tokio::time::Instant::now() + FIRST_ESTIMATE_AFTER / 2),
                }
            }
            _ = watchdog.tick() => {
                if let Err(e) = sup.sweep_dead_nodes() {
                    tracing::warn!("looking for dead nodes: {e:#}");
                }
                sup.stop_ended_runs();
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::warn!("interrupted: stopping the run");
                sup.stop_all(&mut rx).await;
                break 130;
            }
            _ = sigterm.recv() => {
                tracing::warn!("terminated: stopping the run");
                sup.stop_all(&mut rx).await;
                break 143;
            }
            Some(exit) = rx.recv() => {
                sup.live.remove(&exit.role);
                let code = exit.status.as_ref().ok().and_then(|s| s.code());
                let bus_error = exit.status.as_ref().ok().and_then(|s| s.signal()) == Some(Signal::SIGBUS as i32);
                if code == Some(shm_fault::EXIT_SHM_EXHAUSTED) || bus_error {
                    tracing::error!("{} ran out of shared memory (SIGBUS): {}", exit.role.log_name(), shm_fault::exhaustion_advice());
                    sup.stop_all(&mut rx).await;
                    break 1;
                }
                if exit.role == Role::Learner && code == Some(EXIT_REFUSED) {
                    let log = sup.log_path(Role::Learner);
                    let why = last_error(&log).unwrap_or_else(|| "no cause in its log".into());
                    tracing::error!("the learner stopped for a reason no restart mends: {why} (see {})", log.display());
                    sup.stop_all(&mut rx).await;
                    break EXIT_REFUSED;
                }
                if exit.role == Role::Learner && code != Some(0) {
                    tracing::warn!(status = ?exit.status, "the learner died; restarting it from its newest checkpoint");
                    if let Err(e) = sup.restart(Role::Learner, exit.lived) {
                        tracing::error!("{e:#}");
                        sup.stop_all(&mut rx).await;
                        break 1;
                    }
                    continue;
                }
                if exit.role == Role::Learner {
                    sup.stop_all(&mut rx).await;
                    match code {
                        Some(0) => break sup.report_end(),
                        _ => tracing::error!(status = ?exit.status, "the learner failed; see {}", sup.log_path(Role::Learner).display()),
                    }
                    break code.unwrap_or(1);
                }
                if exit.role.run().is_some_and(|run| sup.runs[run].ended) {
                    continue;
                }
                tracing::warn!(role = ?exit.role, status = ?exit.status, "process died; restarting it");
                if let Err(e) = sup.restart(exit.role, exit.lived) {
                    tracing::error!("{e:#}");
                    sup.stop_all(&mut rx).await;
                    break 1;
                }
            }
        }
    };
    for run in &sup.runs {
        match clean_dead_nodes(&run.namespace) {
            Ok(cleaned) if !cleaned.is_empty() => tracing::info!(?cleaned, "removed the shared memory of killed processes"),
            Ok(_) => {}
            Err(e) => tracing::warn!("cleaning shared memory: {e}"),
        }
    }
    Ok(code)
}

impl Supervisor {
    fn log_path(&self, role: Role) -> PathBuf {
        let dir = match role.run() {
            Some(run) => &self.runs[run].plan.run_dir,
            None => self.pack_dir.as_ref().unwrap_or(&self.runs[0].plan.run_dir),
        };
        dir.join("logs").join(format!("{}.log", role.log_name()))
    }

    fn spawn(&mut self, role: Role) -> Result<()> {
        let incarnation = *self.incarnations.entry(role).or_insert(0);
        let run_dir_of = |run: usize| -> Result<String> { Ok(self.runs[run].plan.run_dir.to_str().context("run dir is not valid UTF-8")?.to_string()) };
        let mut cmd = match role {
            Role::Learner => {
                let mut c = Command::new(self.bin_dir.join("cocrit-learner"));
                for run in 0..self.runs.len() {
                    c.args(["--run-dir", &run_dir_of(run)?]);
                }
                c.args(["--epoch", &self.learner_epoch.to_string()]);
                if self.pack_dir.is_some() {
                    c.arg("--log").arg(self.log_path(Role::Learner));
                }
                // A run with checkpoints continues from them: a learner that started afresh
                // would overwrite it (and refuses to).
                let mut resume = false;
                for run in &self.runs {
                    resume |= run.plan.resume || !checkpoint::list(&run.plan.run_dir)?.is_empty();
                }
                if resume {
                    c.arg("--resume");
                }
                c
            }
            Role::Actor { run, id } => {
                let mut c = if self.python { self.python_command("actor") } else { Command::new(self.bin_dir.join("cocrit-actor")) };
                c.args(["--run-dir", &run_dir_of(run)?, "--actor-id", &id.to_string(), "--incarnation", &incarnation.to_string()]);
                c
            }
            Role::Evaluator(run) => {
                if self.python {
                    let mut c = self.python_command("evaluator");
                    c.args(["--run-dir", &run_dir_of(run)?]);
                    c
                } else {
                    let mut c = Command::new(self.bin_dir.join("cocrit-actor"));
                    c.args(["--run-dir", &run_dir_of(run)?, "--evaluator"]);
                    c
                }
            }
            Role::Gateway => {
                let listen = self.runs[0].plan.listen.as_ref().context("a gateway without --listen")?;
                let mut c = Command::new(self.bin_dir.join("cocrit-gateway"));
                c.args(["serve", "--run-dir", &run_dir_of(0)?, "--listen", &listen.endpoint]);
                match &listen.certs {
                    Some(certs) => c.arg("--certs").arg(certs),
                    None => c.arg("--insecure"),
                };
                c
            }
        };
        let log = append(&self.log_path(role))?;
        // On a terminal the learner keeps it for its progress bar; otherwise, and for every
        // other process, the log goes to the role's file.
        let stderr = if role == Role::Learner && std::io::stderr().is_terminal() { Stdio::inherit() } else { Stdio::from(log.try_clone()?) };
        cmd.stdin(Stdio::null()).stdout(Stdio::from(log)).stderr(stderr).kill_on_drop(true);
        cmd.env(cocrit_protocol::services::LAUNCHER_PID_ENV, std::process::id().to_string());
        // Nothing outlives the launcher, however it dies: the kernel sends the child SIGTERM
        // (its graceful stop) when the launcher's thread that started it, the only thread of
        // its current-thread runtime, ends. A launcher that died before the child set this up
        // has left it with another parent: then the child does not start.
        let launcher = nix::unistd::getpid();
        // The learner holds the run dirs' locks too: its copies of the descriptors stay open
        // across exec (an orphaned learner keeps the dirs locked until it ends).
        let inherit_locks = if role == Role::Learner { self.lock_fds.clone() } else { Vec::new() };
        // SAFETY: between fork and exec the closure only makes system calls (prctl, fcntl and
        // getppid), all async-signal-safe, and allocates nothing (its error is an errno; the
        // descriptors' list was made before the fork).
        unsafe {
            cmd.pre_exec(move || {
                nix::sys::prctl::set_pdeathsig(Signal::SIGTERM)?;
                for &fd in &inherit_locks {
                    // SAFETY: the launcher's lock descriptors, open for the launcher's life.
                    let fd = std::os::fd::BorrowedFd::borrow_raw(fd);
                    nix::fcntl::fcntl(fd, nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::empty()))?;
                }
                if nix::unistd::getppid() != launcher {
                    // ESRCH: the parent is no more (an errno, so nothing is allocated here).
                    return Err(nix::errno::Errno::ESRCH.into());
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn().with_context(|| format!("starting {}", role.log_name()))?;
        let pid = child.id().context("child has no pid")?;
        self.live.insert(role, pid);
        let tx = self.exits.clone();
        let started = Instant::now();
        tokio::spawn(async move {
            let status = child.wait().await;
            let _ = tx.send(Exit { role, status, lived: started.elapsed() });
        });
        Ok(())
    }

    /// `python -m cocrit_pyactor <command>` for a Gymnasium run's actors and evaluator.
    fn python_command(&self, command: &str) -> Command {
        let mut c = Command::new(crate::python::interpreter());
        c.args(crate::python::module_args(command));
        c
    }

    fn restart(&mut self, role: Role, lived: Duration) -> Result<()> {
        if self.restart_rule.judge(role, lived) == Verdict::GiveUp {
            let log = self.log_path(role);
            let why = last_error(&log).map(|e| format!(": {e}")).unwrap_or_default();
            bail!("{} died {MAX_EARLY_DEATHS} times right after starting{why} (see {})", role.log_name(), log.display());
        }
        *self.incarnations.entry(role).or_insert(0) += 1;
        match role {
            Role::Evaluator(run) => self.runs[run].counts.evaluator_restarts += 1,
            Role::Gateway => self.runs[0].counts.gateway_restarts += 1,
            Role::Actor { run, .. } => self.runs[run].counts.actor_restarts += 1,
            Role::Learner => {
                self.learner_restarts += 1;
                self.learner_epoch += 1;
            }
        }
        // The dead process's iceoryx2 resources go before its successor opens the services.
        let cleaned = self.clean_dead_nodes()?;
        tracing::info!(role = ?role, ?cleaned, "cleaned the dead process's shared memory");
        self.write_counts()?;
        self.spawn(role)
    }

    /// The watchdog's round: removes the runs' dead nodes and counts them.
    fn sweep_dead_nodes(&mut self) -> Result<()> {
        let cleaned = self.clean_dead_nodes()?;
        if cleaned.is_empty() {
            return Ok(());
        }
        tracing::warn!(?cleaned, "iceoryx2 reports dead nodes; removed their shared memory");
        self.write_counts()
    }

    /// Removes the runs' dead nodes (iceoryx2's dead-node detection) and counts them.
    fn clean_dead_nodes(&mut self) -> Result<Vec<String>> {
        let mut all = Vec::new();
        for run in &mut self.runs {
            let cleaned = clean_dead_nodes(&run.namespace)?;
            run.counts.dead_nodes_cleaned += cleaned.len() as u64;
            all.extend(cleaned);
        }
        Ok(all)
    }

    /// A pack's runs whose learner wrote their summary while the others train: their actors
    /// and evaluator are stopped (SIGTERM) and not started again.
    fn stop_ended_runs(&mut self) {
        if self.pack_dir.is_none() {
            return;
        }
        for run in 0..self.runs.len() {
            let r = &self.runs[run];
            if r.ended || r.summary_time().is_none_or(|t| Some(t) == r.former_summary) {
                continue;
            }
            self.runs[run].ended = true;
            tracing::info!(run_dir = %self.runs[run].plan.run_dir.display(), "the run has ended; stopping its actors and evaluator while the pack's others go on");
            for (role, &pid) in &self.live {
                if role.run() == Some(run) {
                    let _ = kill(Pid::from_raw(pid as i32), Signal::SIGTERM);
                }
            }
        }
    }

    /// The launch's exit code once its learner finished: 0 where every run completed; for a
    /// pack with runs that did not, each named with why, and 1.
    fn report_end(&self) -> i32 {
        let Some(parent) = &self.pack_dir else {
            tracing::info!(run_dir = %self.runs[0].plan.run_dir.display(), "run finished");
            return 0;
        };
        let mut incomplete = 0;
        for run in &self.runs {
            let summary: Option<serde_json::Value> = std::fs::read_to_string(run.plan.run_dir.join("summary.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
            let completed = summary.as_ref().and_then(|s| s["completed"].as_bool()) == Some(true);
            if !completed {
                incomplete += 1;
                let why = summary.as_ref().and_then(|s| s["stopped_because"].as_str().map(str::to_string)).unwrap_or_else(|| "it has no completed summary".into());
                tracing::error!(run_dir = %run.plan.run_dir.display(), "the run did not complete: {why}");
            }
        }
        match incomplete {
            0 => {
                tracing::info!(pack = %parent.display(), runs = self.runs.len(), "every run of the pack finished");
                0
            }
            n => {
                tracing::error!(pack = %parent.display(), "{n} of the pack's {} runs did not complete (the others did)", self.runs.len());
                1
            }
        }
    }

    fn write_counts(&self) -> Result<()> {
        for run in &self.runs {
            let dir = &run.plan.run_dir;
            let (path, tmp) = (dir.join("supervisor.json"), dir.join("supervisor.json.tmp"));
            let c = &run.counts;
            let text = serde_json::json!({
                "actor_restarts": c.actor_restarts,
                "evaluator_restarts": c.evaluator_restarts,
                "gateway_restarts": c.gateway_restarts,
                "learner_restarts": self.learner_restarts,
                "learner_epoch": self.learner_epoch,
                "dead_nodes_cleaned": c.dead_nodes_cleaned,
            });
            std::fs::write(&tmp, text.to_string()).context("writing supervisor.json")?;
            std::fs::rename(&tmp, &path).context("renaming supervisor.json")?;
        }
        Ok(())
    }

    /// SIGTERM to every live process, SIGKILL to those still alive after the grace period.
    async fn stop_all(&mut self, rx: &mut mpsc::UnboundedReceiver<Exit>) {
        for &pid in self.live.values() {
            let _ = kill(Pid::from_raw(pid as i32), Signal::SIGTERM);
        }
        let now = tokio::time::Instant::now();
        // Actors and the evaluator first; the learner may still be writing its final checkpoint.
        self.wait_or_kill(rx, now + STOP_GRACE, |role| role != Role::Learner).await;
        self.wait_or_kill(rx, now + LEARNER_STOP_GRACE, |_| true).await;
    }

    /// Waits until no live process is `selected`, and past `deadline` kills those left.
    async fn wait_or_kill(&mut self, rx: &mut mpsc::UnboundedReceiver<Exit>, deadline: tokio::time::Instant, selected: impl Fn(Role) -> bool) {
        let mut killed = false;
        while self.live.keys().any(|&role| selected(role)) {
            let exit = if killed { rx.recv().await } else {
                match tokio::time::timeout_at(deadline, rx.recv()).await {
                    Ok(exit) => exit,
                    Err(_) => {
                        for (role, &pid) in self.live.iter().filter(|(role, _)| selected(**role)) {
                            tracing::warn!(?role, "did not stop in time; killing it");
                            let _ = kill(Pid::from_raw(pid as i32), Signal::SIGKILL);
                        }
                        killed = true;
                        continue;
                    }
                }
            };
            match exit {
                Some(exit) => {
                    self.live.remove(&exit.role);
                }
                None => break,
            }
        }
    }
}

/// The last failure a process wrote to its log: an `Error: ...` line (an error returned from
/// main), a panic with its message, or an abort's reason (an allocation that failed, a C++
/// exception from libtorch).
fn last_error(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    last_failure(&text)
}

fn last_failure(text: &str) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    lines.iter().enumerate().rev().find_map(|(i, line)| {
        let next = || lines.get(i + 1).map(|l| l.trim()).filter(|l| !l.is_empty());
        if let Some(error) = line.strip_prefix("Error: ") {
            Some(error.to_string())
        } else if let Some(at) = line.find("panicked at ") {
            // thread 'main' panicked at src/x.rs:1:2:\nthe message
            let location = line[at + "panicked at ".len()..].trim_end_matches(':');
            Some(match next() {
                Some(message) => format!("panicked at {location}: {message}"),
                None => format!("panicked at {location}"),
            })
        } else if line.starts_with("memory allocation of ") {
            Some(line.trim().to_string())
        } else if line.starts_with("terminate called after throwing") {
            let what = lines[i + 1..].iter().find_map(|l| l.trim().strip_prefix("what():")).map(str::trim);
            Some(match what {
                Some(what) => format!("aborted by a C++ exception: {what}"),
                None => line.trim().to_string(),
            })
        } else {
            None
        }
    })
}

fn append(path: &Path) -> Result<std::fs::File> {
    std::fs::OpenOptions::new().create(true).append(true).open(path).with_context(|| format!("opening {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::last_failure;

    #[test]
    fn the_last_failure_of_a_log_is_quoted_with_its_message() {
        let log = "2026 INFO learner started\nError: config field `run.env`: no env 'x'\n";
        assert_eq!(last_failure(log).as_deref(), Some("config field `run.env`: no env 'x'"));
        let panic = "INFO started\n\nthread 'main' (123) panicked at learner/src/replay.rs:40:9:\nindex out of bounds: the len is 3 but the index is 7\nnote: run with `RUST_BACKTRACE=1`\n";
        assert_eq!(last_failure(panic).as_deref(), Some("panicked at learner/src/replay.rs:40:9: index out of bounds: the len is 3 but the index is 7"));
        let oom = "INFO learner started\nmemory allocation of 5200000000000 bytes failed\n";
        assert_eq!(last_failure(oom).as_deref(), Some("memory allocation of 5200000000000 bytes failed"));
        let torch = "terminate called after throwing an instance of 'c10::Error'\n  what():  mat1 and mat2 shapes cannot be multiplied\nException raised from meta at ...\n";
        assert_eq!(last_failure(torch).as_deref(), Some("aborted by a C++ exception: mat1 and mat2 shapes cannot be multiplied"));
        // The newest failure wins; a clean log has none.
        assert_eq!(last_failure(&format!("{oom}{panic}")).unwrap().split(':').next(), Some("panicked at learner/src/replay.rs"));
        assert_eq!(last_failure("INFO all well\n"), None);
    }
}
