//! The supervisor: starts the learner, the actors and the evaluator of a plan, restarts an
//! actor or the evaluator that dies, stops everything when the learner finishes or on
//! Ctrl-C/SIGTERM, and cleans the run's shared memory.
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

use crate::cli::Plan;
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

/// A process of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Role {
    Learner,
    Actor(u32),
    Evaluator,
    /// The bridge to remote actor hosts (`--listen`).
    Gateway,
}

impl Role {
    fn log_name(self) -> String {
        match self {
            Role::Learner => "learner".into(),
            Role::Actor(i) => format!("actor-{i}"),
            Role::Evaluator => "evaluator".into(),
            Role::Gateway => "gateway".into(),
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

struct Supervisor {
    plan: Plan,
    /// The run dir's lock, which the learner holds too (see `ownership`).
    lock_fd: std::os::fd::RawFd,
    /// The run namespace of `plan.run_dir`.
    namespace: RunNamespace,
    bin_dir: PathBuf,
    /// The run's env is a Gymnasium env: actors and evaluator are Python processes.
    python: bool,
    exits: mpsc::UnboundedSender<Exit>,
    live: HashMap<Role, u32>,
    incarnations: HashMap<Role, u32>,
    /// When a process that died is started again, and when the run stops instead.
    restart_rule: RestartRule<Role>,
    actor_restarts: u64,
    evaluator_restarts: u64,
    gateway_restarts: u64,
    learner_restarts: u64,
    learner_epoch: u32,
    /// Dead iceoryx2 nodes of the run found and removed.
    dead_nodes_cleaned: u64,
}

/// The restart counts and learner epoch kept in `supervisor.json`.
#[derive(Debug, Default, serde::Deserialize)]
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

/// What the checks before a start found: where the binaries are and the run's namespace.
pub struct Prepared {
    bin_dir: PathBuf,
    namespace: RunNamespace,
}

/// The checks before anything starts: the binaries are there, the run's stale shared memory
/// is removed, and what the run needs of /dev/shm is free.
pub async fn prepare(plan: &Plan) -> Result<Prepared> {
    let exe = std::env::current_exe().context("locating the launcher binary")?;
    let bin_dir = exe.parent().context("launcher binary has no folder")?.to_path_buf();
    let gateway = plan.listen.as_ref().map(|_| "cocrit-gateway");
    for bin in ["cocrit-learner", "cocrit-actor"].into_iter().chain(gateway) {
        if !bin_dir.join(bin).exists() {
            bail!("{} not found next to the launcher; build the workspace first (deploy/launch.sh does)", bin);
        }
    }
    let namespace = RunNamespace::for_run_dir(&plan.run_dir)?;
    let cleaned = clean_dead_nodes(&namespace)?;
    if !cleaned.is_empty() {
        tracing::info!(?cleaned, "removed stale shared memory of this run");
    }
    // After the clean-up, which may have freed some of it.
    crate::cli::check_shared_memory(&plan.config, plan.actors, shm_fault::space(shm_fault::SHM_DIR).map(|(free, _)| free))?;
    Ok(Prepared { bin_dir, namespace })
}

/// Runs the plan to its end; returns the launcher's exit code.
pub async fn supervise(plan: Plan, prepared: Prepared, lock: &RunLock) -> i32 {
    match run(plan, prepared, lock).await {
        Ok(code) => code,
        Err(e) => {
            tracing::error!("{e:#}");
            1
        }
    }
}

async fn run(plan: Plan, prepared: Prepared, lock: &RunLock) -> Result<i32> {
    let Prepared { bin_dir, namespace } = prepared;
    tracing::info!(run_dir = %plan.run_dir.display(), env = %plan.config.run.env, algo = %plan.config.run.algo, actors = plan.actors, "starting run");

    let (tx, mut rx) = mpsc::unbounded_channel();
    // A resumed run continues its counts and starts a new learner epoch.
    let counts = if plan.resume { Counts::read(&plan.run_dir) } else { Counts::default() };
    let mut sup = Supervisor {
        python: plan.config.gym.is_some(),
        plan,
        lock_fd: lock.raw_fd(),
        namespace: namespace.clone(),
        bin_dir,
        exits: tx,
        live: HashMap::new(),
        incarnations: HashMap::new(),
        restart_rule: RestartRule::default(),
        actor_restarts: counts.actor_restarts,
        evaluator_restarts: counts.evaluator_restarts,
        gateway_restarts: counts.gateway_restarts,
        learner_restarts: counts.learner_restarts,
        learner_epoch: counts.learner_epoch + 1,
        dead_nodes_cleaned: counts.dead_nodes_cleaned,
    };
    sup.write_counts()?;
    sup.spawn(Role::Learner)?;
    for i in 0..sup.plan.actors as u32 {
        sup.spawn(Role::Actor(i))?;
    }
    sup.spawn(Role::Evaluator)?;
    if let Some(listen) = &sup.plan.listen {
        let name = sup.plan.run_dir.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
        tracing::info!(run = %name, listen = %listen.endpoint, "remote hosts join with: deploy/actors.sh --connect ENDPOINT --run {name} --actors N");
        sup.spawn(Role::Gateway)?;
    }

    let mut sigterm = signal(SignalKind::terminate())?;
    let mut watchdog = tokio::time::interval(WATCHDOG_PERIOD);
    let total = sup.plan.config.run.steps;
    tracing::info!("{} env steps to go; the time they take follows in a minute", thousands(total));
    let estimate = tokio::time::sleep(FIRST_ESTIMATE_AFTER);
    tokio::pin!(estimate);
    let mut estimate_tries = 0;
    let code = loop {
        tokio::select! {
            () = &mut estimate, if estimate_tries < 5 => {
                estimate_tries += 1;
                match cocrit_learner::metrics::newest_train_rate(&sup.plan.run_dir) {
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
                        Some(0) => tracing::info!(run_dir = %sup.plan.run_dir.display(), "run finished"),
                        _ => tracing::error!(status = ?exit.status, "the learner failed; see {}", sup.log_path(Role::Learner).display()),
                    }
                    break code.unwrap_or(1);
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
    match clean_dead_nodes(&namespace) {
        Ok(cleaned) if !cleaned.is_empty() => tracing::info!(?cleaned, "removed the shared memory of killed processes"),
        Ok(_) => {}
        Err(e) => tracing::warn!("cleaning shared memory: {e}"),
    }
    Ok(code)
}

impl Supervisor {
    fn log_path(&self, role: Role) -> PathBuf {
        self.plan.run_dir.join("logs").join(format!("{}.log", role.log_name()))
    }

    fn spawn(&mut self, role: Role) -> Result<()> {
        let incarnation = *self.incarnations.entry(role).or_insert(0);
        let run_dir = self.plan.run_dir.to_str().context("run dir is not valid UTF-8")?.to_string();
        let mut cmd = match role {
            Role::Learner => {
                let mut c = Command::new(self.bin_dir.join("cocrit-learner"));
                c.args(["--run-dir", &run_dir, "--epoch", &self.learner_epoch.to_string()]);
                // A run with checkpoints continues from them: a learner that started afresh
                // would overwrite it (and refuses to).
                if self.plan.resume || !checkpoint::list(&self.plan.run_dir)?.is_empty() {
                    c.arg("--resume");
                }
                c
            }
            Role::Actor(i) => {
                let mut c = if self.python { self.python_command("actor") } else { Command::new(self.bin_dir.join("cocrit-actor")) };
                c.args(["--run-dir", &run_dir, "--actor-id", &i.to_string(), "--incarnation", &incarnation.to_string()]);
                c
            }
            Role::Evaluator => {
                if self.python {
                    let mut c = self.python_command("evaluator");
                    c.args(["--run-dir", &run_dir]);
                    c
                } else {
                    let mut c = Command::new(self.bin_dir.join("cocrit-actor"));
                    c.args(["--run-dir", &run_dir, "--evaluator"]);
                    c
                }
            }
            Role::Gateway => {
                let listen = self.plan.listen.as_ref().context("a gateway without --listen")?;
                let mut c = Command::new(self.bin_dir.join("cocrit-gateway"));
                c.args(["serve", "--run-dir", &run_dir, "--listen", &listen.endpoint]);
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
        // The learner holds the run dir's lock too: its copy of the descriptor stays open
        // across exec (an orphaned learner keeps the dir locked until it ends).
        let inherit_lock = (role == Role::Learner).then_some(self.lock_fd);
        // SAFETY: between fork and exec the closure only makes system calls (prctl, fcntl and
        // getppid), all async-signal-safe, and allocates nothing (its error is an errno).
        unsafe {
            cmd.pre_exec(move || {
                nix::sys::prctl::set_pdeathsig(Signal::SIGTERM)?;
                if let Some(fd) = inherit_lock {
                    // SAFETY: the launcher's lock descriptor, open for the launcher's life.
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
            Role::Evaluator => self.evaluator_restarts += 1,
            Role::Gateway => self.gateway_restarts += 1,
            Role::Actor(_) => self.actor_restarts += 1,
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

    /// The watchdog's round: removes the run's dead nodes and counts them.
    fn sweep_dead_nodes(&mut self) -> Result<()> {
        let cleaned = self.clean_dead_nodes()?;
        if cleaned.is_empty() {
            return Ok(());
        }
        tracing::warn!(?cleaned, "iceoryx2 reports dead nodes; removed their shared memory");
        self.write_counts()
    }

    /// Removes the run's dead nodes (iceoryx2's dead-node detection) and counts them.
    fn clean_dead_nodes(&mut self) -> Result<Vec<String>> {
        let cleaned = clean_dead_nodes(&self.namespace)?;
        self.dead_nodes_cleaned += cleaned.len() as u64;
        Ok(cleaned)
    }

    fn write_counts(&self) -> Result<()> {
        let path = self.plan.run_dir.join("supervisor.json");
        let tmp = self.plan.run_dir.join("supervisor.json.tmp");
        let text = serde_json::json!({
            "actor_restarts": self.actor_restarts,
            "evaluator_restarts": self.evaluator_restarts,
            "gateway_restarts": self.gateway_restarts,
            "learner_restarts": self.learner_restarts,
            "learner_epoch": self.learner_epoch,
            "dead_nodes_cleaned": self.dead_nodes_cleaned,
        });
        std::fs::write(&tmp, text.to_string()).context("writing supervisor.json")?;
        std::fs::rename(&tmp, &path).context("renaming supervisor.json")?;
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
