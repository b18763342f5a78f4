//! One cell of a grid on disk, the same for every backend: what its run dir says of it
//! (`Progress`), how its first start is written down (`RUNS_ROOT/<grid>/.cells/<cell>.start.json`,
//! so that a cluster task starts it as a local one does), running it once with the launcher
//! (`run_once`: fresh, resumed from its newest checkpoint, or, cut off before its first
//! checkpoint, started over with the cut-off run dir kept beside it), and the record of every
//! attempt (`.cells/<cell>.attempts.jsonl`) that keeps a cell failing the same way from being
//! started forever.

use crate::grid::{Cell, Start};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What a cell's run dir says of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Progress {
    /// It ran to its end (`finished`).
    Finished,
    /// It holds a config.toml but did not finish: cut off, with or without a checkpoint to resume.
    Interrupted { checkpointed: bool },
    /// No run dir yet.
    Fresh,
    /// A folder that is not a run dir: nothing this grid may touch.
    Foreign,
}

/// Whether the run in `dir` ran to its end: its summary.json says `completed` (a run stopped
/// early, by Ctrl-C or SIGTERM, writes one too, with `completed = false`; one without the field
/// is taken at its word). A pack's dir: whether every run of it did.
pub fn finished(dir: &Path) -> bool {
    if let Some(runs) = crate::packing::runs_of(dir) {
        return !runs.is_empty() && runs.iter().all(|run| run_finished(run));
    }
    run_finished(dir)
}

fn run_finished(dir: &Path) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) else { return false };
    serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|s| s.get("completed").is_none_or(|c| c.as_bool() == Some(true)))
}

pub fn progress(dir: &Path) -> Progress {
    if finished(dir) {
        Progress::Finished
    } else if dir.join(cocrit_launch::pack::PACK_FILE).exists() {
        // A pack resumes as a whole: each run from its own checkpoint, or afresh without one.
        Progress::Interrupted { checkpointed: true }
    } else if dir.join("config.toml").exists() {
        Progress::Interrupted { checkpointed: cocrit_learner::checkpoint::list(dir).is_ok_and(|found| !found.is_empty()) }
    } else if dir.exists() {
        Progress::Foreign
    } else {
        Progress::Fresh
    }
}

/// What a cell's first start needs, written before any backend starts it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StartSpec {
    /// The launcher (`COCRIT_LAUNCH`, or `cocrit-launch` beside the runner).
    pub launcher: PathBuf,
    /// The folder its paths are relative to (the caller's).
    pub cwd: PathBuf,
    /// Its flags for a first start, but the run dir.
    pub args: Vec<String>,
}

/// The files of a grid's cells beside their run dirs.
pub fn cells_dir(root: &Path) -> PathBuf {
    root.join(".cells")
}

fn start_path(root: &Path, name: &str) -> PathBuf {
    cells_dir(root).join(format!("{name}.start.json"))
}

fn attempts_path(root: &Path, name: &str) -> PathBuf {
    cells_dir(root).join(format!("{name}.attempts.jsonl"))
}

/// The cell's launcher output, appended to by every attempt.
pub fn log_path(root: &Path, name: &str) -> PathBuf {
    cells_dir(root).join(format!("{name}.log"))
}

/// Writes down how `cell` starts (its whole config too, for a grid file's cell).
pub fn write_start(root: &Path, cell: &Cell, launcher: &Path) -> Result<()> {
    let dir = cells_dir(root);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let args = match &cell.start {
        Start::Config => {
            let config = dir.join(format!("{}.toml", cell.name));
            std::fs::write(&config, cell.config.to_toml()).with_context(|| format!("writing {}", config.display()))?;
            vec!["--config".to_string(), std::path::absolute(&config)?.display().to_string()]
        }
        Start::Flags(flags) => flags.clone(),
    };
    let mut args = args;
    if let Some(seeds) = &cell.seeds {
        args.extend(["--seeds".to_string(), seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(",")]);
    }
    let spec = StartSpec { launcher: std::path::absolute(launcher)?, cwd: std::env::current_dir()?, args };
    let path = start_path(root, &cell.name);
    std::fs::write(&path, serde_json::to_string_pretty(&spec)? + "\n").with_context(|| format!("writing {}", path.display()))
}

/// How one attempt at a cell ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
pub enum Ended {
    /// The run ran to its end.
    Finished,
    /// Stopped from outside (Ctrl-C, SIGTERM of a cancelled, preempted or timed-out task, a
    /// kill): resumable, not a failure.
    CutOff(String),
    /// The launcher failed: the last error line of its logs.
    Failed(String),
}

/// One attempt at a cell, as `.cells/<cell>.attempts.jsonl` records it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Attempt {
    /// Unix seconds.
    pub started: u64,
    pub ended_at: u64,
    pub resumed: bool,
    /// `local`, or `slurm <job>_<task> on <node>`.
    pub backend: String,
    pub ended: Ended,
}

/// Every attempt at the cell, oldest first (none where nothing is recorded; a line that does
/// not read, as a killed runner may leave, is passed over).
pub fn attempts(root: &Path, name: &str) -> Vec<Attempt> {
    std::fs::read_to_string(attempts_path(root, name)).map(|text| text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()).unwrap_or_default()
}

fn record(root: &Path, name: &str, attempt: &Attempt) -> Result<()> {
    let path = attempts_path(root, name);
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(&path).with_context(|| format!("opening {}", path.display()))?;
    writeln!(file, "{}", serde_json::to_string(attempt)?).with_context(|| format!("writing {}", path.display()))
}

/// Why the cell is not to be started again: its last two attempts failed with the same error.
pub fn failed_twice(root: &Path, name: &str) -> Option<String> {
    let all = attempts(root, name);
    match all.as_slice() {
        [.., Attempt { ended: Ended::Failed(a), .. }, Attempt { ended: Ended::Failed(b), .. }] if a == b => Some(a.clone()),
        _ => None,
    }
}

/// Forgets the cell's failures (`--retry-failed`): its record is kept as `.attempts.jsonl.old`.
pub fn forget_failures(root: &Path, name: &str) -> Result<()> {
    let path = attempts_path(root, name);
    if path.exists() {
        std::fs::rename(&path, path.with_extension("jsonl.old")).with_context(|| format!("renaming {}", path.display()))?;
    }
    Ok(())
}

pub fn unix_now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// The last line of the cell's logs that reports an error (its launcher output first).
pub fn last_error(dir: &Path, launcher_log: &Path) -> Option<String> {
    let mut logs = vec![launcher_log.to_path_buf()];
    if let Ok(entries) = std::fs::read_dir(dir.join("logs")) {
        let mut more: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        more.sort();
        logs.extend(more);
    }
    let is_error = |l: &&str| l.contains("ERROR") || l.contains("Error") || l.contains("error:");
    logs.iter().filter_map(|p| std::fs::read_to_string(p).ok()).flat_map(|text| text.lines().filter(is_error).map(str::to_string).collect::<Vec<_>>()).last()
}

/// How the launcher's exit reads: a signal or the exit codes of Ctrl-C (130) and SIGTERM (143)
/// are a cut-off; any other failure is the cell's.
fn ended(status: ExitStatus, dir: &Path, launcher_log: &Path) -> Ended {
    if status.success() && finished(dir) {
        return Ended::Finished;
    }
    if let Some(signal) = status.signal() {
        return Ended::CutOff(format!("the launcher was killed by signal {signal}"));
    }
    match status.code() {
        Some(130) => Ended::CutOff("interrupted (Ctrl-C)".into()),
        Some(143) => Ended::CutOff("terminated (SIGTERM)".into()),
        code => Ended::Failed(last_error(dir, launcher_log).unwrap_or_else(|| format!("the launcher exited with {} and no error line", code.map_or("no code".into(), |c| c.to_string())))),
    }
}

static STOP_ASKED: AtomicBool = AtomicBool::new(false);

/// Whether this process got SIGTERM or SIGINT since `note_stop_signals`.
pub fn stop_asked() -> bool {
    STOP_ASKED.load(Ordering::SeqCst)
}

extern "C" fn note_stop(_: i32) {
    STOP_ASKED.store(true, Ordering::SeqCst);
}

/// SIGTERM and SIGINT stop the launcher, which stops the run at a checkpoint; this process lives
/// on to record how it ended. The signal reaches the launcher from its sender too (the terminal's
/// process group, or Slurm signalling every process of the task) or, sent to this process alone,
/// is passed on (`run_once`). A handler, unlike an ignored signal, is not inherited by the launcher.
pub fn note_stop_signals() -> Result<()> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(SigHandler::Handler(note_stop), SaFlags::SA_RESTART, SigSet::empty());
    for signal in [Signal::SIGTERM, Signal::SIGINT] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(signal, &action) }.context("installing a signal handler")?;
    }
    Ok(())
}

/// Where a Slurm task runs, from its environment (None outside Slurm).
#[derive(Debug, Clone, Serialize)]
pub struct SlurmTask {
    pub job_id: String,
    pub array_job_id: String,
    pub array_task_id: String,
    pub node: String,
}

impl SlurmTask {
    pub fn from_env() -> Option<Self> {
        let var = |k: &str| std::env::var(k).ok();
        Some(Self { job_id: var("SLURM_JOB_ID")?, array_job_id: var("SLURM_ARRAY_JOB_ID").unwrap_or_default(), array_task_id: var("SLURM_ARRAY_TASK_ID").unwrap_or_default(), node: var("SLURMD_NODENAME").unwrap_or_default() })
    }
}

/// `RUN_DIR/slurm.json`: the task that runs the cell now (or ran it last), earlier tasks under
/// `earlier`.
fn write_slurm_record(dir: &Path, task: &SlurmTask, started: u64, end: Option<(u64, &Ended)>) -> Result<()> {
    let path = dir.join("slurm.json");
    let mut earlier: Vec<serde_json::Value> = std::fs::read_to_string(&path).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).map_or_else(Vec::new, |mut old| {
        let mut list: Vec<serde_json::Value> = old.get_mut("earlier").and_then(|e| e.as_array_mut()).map(std::mem::take).unwrap_or_default();
        if old.get("job_id").and_then(|j| j.as_str()) != Some(task.job_id.as_str()) || old.get("start").and_then(|s| s.as_u64()) != Some(started) {
            list.push(old);
        }
        list
    });
    earlier.retain(|e| e.get("job_id").is_some());
    let (end_time, state) = match end {
        Some((at, ended)) => (Some(at), serde_json::to_value(ended)?),
        None => (None, serde_json::json!({"status": "running"})),
    };
    let value = serde_json::json!({"job_id": task.job_id, "array_job_id": task.array_job_id, "array_task_id": task.array_task_id, "node": task.node, "start": started, "end": end_time, "exit_state": state, "earlier": earlier});
    std::fs::write(&path, serde_json::to_string_pretty(&value)? + "\n").with_context(|| format!("writing {}", path.display()))
}

/// Runs the cell `name` of the grid under `root` once with its launcher, to its end, and records
/// how it ended; the launcher's output is appended to the cell's log.
pub fn run_once(root: &Path, name: &str) -> Result<Ended> {
    let spec_path = start_path(root, name);
    let spec: StartSpec = serde_json::from_str(&std::fs::read_to_string(&spec_path).with_context(|| format!("reading {}", spec_path.display()))?).with_context(|| format!("reading {}", spec_path.display()))?;
    let dir = std::path::absolute(root.join(name))?;
    let mut command = Command::new(&spec.launcher);
    command.current_dir(&spec.cwd);
    let resumed = match progress(&dir) {
        Progress::Finished => return Ok(Ended::Finished),
        Progress::Foreign => bail!("{} exists without a config.toml: not a run this grid can resume; remove it to start the cell afresh", dir.display()),
        Progress::Interrupted { checkpointed: true } => {
            command.arg("--resume").arg(&dir);
            true
        }
        Progress::Interrupted { checkpointed: false } => {
            // Cut off before its first checkpoint: nothing to resume, so the cell starts over and
            // the cut-off run dir is kept beside it (as `--resume-from-scratch` does; done here so
            // that a frozen launcher of an earlier version can run it too).
            let kept = dir.with_file_name(format!("{name}.before-{}", chrono::Local::now().format("%Y%m%d-%H%M%S")));
            std::fs::rename(&dir, &kept).with_context(|| format!("renaming {} to {}", dir.display(), kept.display()))?;
            eprintln!("starting {} over: it was cut off before its first checkpoint (kept as {})", dir.display(), kept.display());
            command.arg("--run-dir").arg(&dir).args(&spec.args);
            false
        }
        Progress::Fresh => {
            command.arg("--run-dir").arg(&dir).args(&spec.args);
            false
        }
    };
    note_stop_signals()?;
    let slurm = SlurmTask::from_env();
    let started = unix_now();
    let log_path = log_path(root, name);
    let log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).with_context(|| format!("opening {}", log_path.display()))?;
    let mut child = command.stdin(std::process::Stdio::null()).stdout(log.try_clone()?).stderr(log).spawn().with_context(|| format!("starting {}", spec.launcher.display()))?;
    let mut recorded_start = false;
    let mut passed_on = false;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if stop_asked() && !passed_on {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM);
            passed_on = true;
        }
        if let (Some(task), false) = (&slurm, recorded_start)
            && dir.join("config.toml").exists()
        {
            write_slurm_record(&dir, task, started, None)?;
            recorded_start = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let how = ended(status, &dir, &log_path);
    let ended_at = unix_now();
    let backend = slurm.as_ref().map_or_else(|| "local".to_string(), |t| format!("slurm {}_{} on {}", t.array_job_id, t.array_task_id, t.node));
    record(root, name, &Attempt { started, ended_at, resumed, backend, ended: how.clone() })?;
    if let Some(task) = &slurm
        && dir.join("config.toml").exists()
    {
        write_slurm_record(&dir, task, started, Some((ended_at, &how)))?;
    }
    Ok(how)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_root(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cocrit-cell-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(cells_dir(&dir)).unwrap();
        dir
    }

    fn attempt(ended: Ended) -> Attempt {
        Attempt { started: 1, ended_at: 2, resumed: false, backend: "local".into(), ended }
    }

    #[test]
    fn a_cell_that_failed_twice_the_same_way_is_held_back_and_a_cut_off_never_counts() {
        let root = temp_root("twice");
        let failed = |why: &str| attempt(Ended::Failed(why.into()));
        record(&root, "c", &failed("error: out of cheese")).unwrap();
        assert_eq!(failed_twice(&root, "c"), None, "once is not twice");
        record(&root, "c", &attempt(Ended::CutOff("terminated (SIGTERM)".into()))).unwrap();
        record(&root, "c", &failed("error: out of cheese")).unwrap();
        assert_eq!(failed_twice(&root, "c"), None, "a cut-off between them: not the same failure twice in a row");
        record(&root, "c", &failed("error: out of cheese")).unwrap();
        assert_eq!(failed_twice(&root, "c").as_deref(), Some("error: out of cheese"));
        record(&root, "d", &failed("error: a")).unwrap();
        record(&root, "d", &failed("error: b")).unwrap();
        assert_eq!(failed_twice(&root, "d"), None, "two different failures");
        forget_failures(&root, "c").unwrap();
        assert_eq!((failed_twice(&root, "c"), attempts(&root, "c").len()), (None, 0));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn the_launchers_exit_reads_as_finished_cut_off_or_failed_with_its_error() {
        let root = temp_root("exit");
        let dir = root.join("run");
        std::fs::create_dir_all(dir.join("logs")).unwrap();
        let log = log_path(&root, "run");
        std::fs::write(&log, "INFO fine\n2026-12-23T00:00:00Z ERROR cocrit_launch: learner died: out of cheese\n").unwrap();
        let code = |c: i32| ExitStatus::from_raw(c << 8);
        assert!(matches!(ended(code(1), &dir, &log), Ended::Failed(why) if why.contains("out of cheese")));
        assert_eq!(ended(code(143), &dir, &log), Ended::CutOff("terminated (SIGTERM)".into()));
        assert_eq!(ended(code(130), &dir, &log), Ended::CutOff("interrupted (Ctrl-C)".into()));
        assert_eq!(ended(ExitStatus::from_raw(9), &dir, &log), Ended::CutOff("the launcher was killed by signal 9".into()));
        assert!(matches!(ended(code(0), &dir, &log), Ended::Failed(_)), "exit 0 without a summary is no finish");
        std::fs::write(dir.join("summary.json"), r#"{"completed": false}"#).unwrap();
        assert!(matches!(ended(code(0), &dir, &log), Ended::Failed(_)), "a summary of a run stopped early is no finish");
        assert_eq!(ended(code(143), &dir, &log), Ended::CutOff("terminated (SIGTERM)".into()));
        std::fs::write(dir.join("summary.json"), r#"{"completed": true}"#).unwrap();
        assert_eq!(ended(code(0), &dir, &log), Ended::Finished);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
