//! The Slurm engine: the cells handed at once go to the cluster as one job array (`sbatch
//! --array=0-N[%parallel]`, one task a cell, named `cocrit-<grid>`, requeued by Slurm when its
//! node fails or it is preempted), each task running `cocrit-experiment run-cell` on the cell
//! its index names in the submission's cell list. The grid's jobs are recorded in
//! `RUNS_ROOT/<grid>/.slurm/jobs.jsonl`, so that a later call (or `--status`) finds the tasks
//! still queued or running instead of submitting their cells again; the tasks' own output goes
//! to `.slurm/<job>_<task>.out`, the launcher's to the cell's `.cells/<cell>.log`.
//!
//! A task asks for `--cpus-per-task` = its cell's actors + 1 (the learner) and `--mem` = its
//! replay buffer with a quarter more, plus 1 GiB for the learner's libtorch and 256 MiB for each
//! other process; one array asks for the largest of its cells.

use super::{Backend, Task};
use crate::grid::{Cell, Grid};
use anyhow::{Context, Result, bail};
use cocrit_protocol::config::ActorCount;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// What the user asked of the cluster.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub partition: Option<String>,
    /// Passed to sbatch as they are (`--slurm-arg=--gres=gpu:1`).
    pub args: Vec<String>,
    /// Tasks of one submission running at once (`%N`); none: as many as the cluster gives.
    pub parallel: Option<usize>,
}

/// One submission, as `.slurm/jobs.jsonl` records it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Job {
    pub id: String,
    /// The cells by array task index.
    pub cells: Vec<String>,
    /// Unix seconds.
    pub submitted: u64,
}

/// A task Slurm still holds.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveTask {
    pub cell: String,
    pub job: String,
    pub task: usize,
    pub state: String,
    /// Its node, or why it waits.
    pub where_or_why: String,
}

impl LiveTask {
    pub fn task(&self) -> Task {
        match self.state.as_str() {
            "RUNNING" | "COMPLETING" | "STAGE_OUT" | "SIGNALING" => Task::Running,
            _ => Task::Queued,
        }
    }
}

pub struct Slurm {
    options: Options,
    runner: PathBuf,
    root: PathBuf,
    grid: String,
    names: Vec<String>,
    /// The cells this call follows.
    followed: Vec<usize>,
    submitted: Vec<Job>,
    cells_of: BTreeMap<usize, Cell>,
}

fn slurm_dir(root: &Path) -> PathBuf {
    root.join(".slurm")
}

pub fn job_name(grid: &str) -> String {
    format!("cocrit-{grid}")
}

/// The grid's submissions, oldest first.
pub fn jobs(root: &Path) -> Vec<Job> {
    std::fs::read_to_string(slurm_dir(root).join("jobs.jsonl")).map(|t| t.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()).unwrap_or_default()
}

/// Runs one of Slurm's commands, or says it is missing and what to do.
fn slurm_command(program: &str, args: &[String]) -> Result<std::process::Output> {
    let output = Command::new(program).args(args).output().map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => anyhow::anyhow!("{program} is not installed (not on PATH): --backend slurm needs Slurm's client commands (sbatch, squeue, scancel; Debian's slurm-client) on this machine, a login node of the cluster; or run the grid here with --backend local"),
        _ => anyhow::anyhow!("running {program}: {e}"),
    })?;
    Ok(output)
}

/// Refuses, naming the fix, where Slurm's commands are not on PATH.
pub fn check_installed() -> Result<()> {
    for program in ["sbatch", "squeue", "scancel"] {
        slurm_command(program, &["--version".to_string()])?;
    }
    Ok(())
}

/// The grid's tasks that Slurm still holds (queued, running or ending), by the jobs recorded.
pub fn live_tasks(root: &Path, grid: &str) -> Result<Vec<LiveTask>> {
    let known: BTreeMap<String, Job> = jobs(root).into_iter().map(|j| (j.id.clone(), j)).collect();
    if known.is_empty() {
        return Ok(Vec::new());
    }
    let args = ["--noheader", "--array", &format!("--name={}", job_name(grid)), "--format=%F|%K|%T|%R"].map(String::from);
    let output = slurm_command("squeue", &args)?;
    if !output.status.success() {
        bail!("squeue {}: {}", args.join(" "), String::from_utf8_lossy(&output.stderr).trim());
    }
    let mut live = Vec::new();
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        let fields: Vec<&str> = line.trim().split('|').collect();
        let [job, task, state, where_or_why] = fields[..] else { continue };
        let (Some(known), Ok(task)) = (known.get(job), task.parse::<usize>()) else { continue };
        if let Some(cell) = known.cells.get(task) {
            live.push(LiveTask { cell: cell.clone(), job: job.to_string(), task, state: state.to_string(), where_or_why: where_or_why.to_string() });
        }
    }
    Ok(live)
}

/// The CPUs and memory (MiB) a cell's task asks for.
pub fn resources(cell: &Cell) -> Result<(usize, u64)> {
    let actors = match cell.config.run.actors {
        ActorCount::Fixed(n) => n,
        ActorCount::Auto => bail!("cell {}: run.actors = \"auto\" means this machine's cores, not a cluster node's: give the cells a number of actors (their tasks get that many CPUs and one for the learner)", cell.name),
    };
    // A pack: each run its actors and replay buffer, one learner for all.
    let (runs, actors) = (cell.runs() as u64, actors * cell.runs());
    let replay = cocrit_launch::cli::replay_bytes(&cell.config)? * runs;
    let mib = 1u64 << 20;
    let memory = replay.div_ceil(mib) * 5 / 4 + 1024 + 256 * (actors as u64 + runs);
    Ok((actors + 1, memory))
}

impl Slurm {
    pub fn new(options: Options, runner: &Path, root: &Path, grid: &Grid) -> Self {
        let names = grid.cells.iter().map(|c| c.name.clone()).collect();
        let cells_of = grid.cells.iter().cloned().enumerate().collect();
        Self { options, runner: runner.to_path_buf(), root: root.to_path_buf(), grid: grid.name.clone(), names, followed: Vec::new(), submitted: Vec::new(), cells_of }
    }

    /// Follows the tasks of earlier submissions that Slurm still holds; returns their cells.
    pub fn adopt_live(&mut self) -> Result<Vec<usize>> {
        let live = live_tasks(&self.root, &self.grid)?;
        let cells: Vec<usize> = self.names.iter().enumerate().filter(|(_, n)| live.iter().any(|t| &t.cell == *n)).map(|(i, _)| i).collect();
        self.followed.extend(&cells);
        Ok(cells)
    }

    /// sbatch's arguments for an array of `cells`, with the script that runs a task.
    fn sbatch_args(&self, cells: &[usize], script: &Path) -> Result<Vec<String>> {
        let mut cpus = 1;
        let mut memory = 0;
        for index in cells {
            let (c, m) = resources(&self.cells_of[index])?;
            cpus = cpus.max(c);
            memory = memory.max(m);
        }
        let throttle = self.options.parallel.map_or_else(String::new, |p| format!("%{p}"));
        let mut args = vec![
            format!("--job-name={}", job_name(&self.grid)),
            format!("--array=0-{}{throttle}", cells.len() - 1),
            format!("--cpus-per-task={cpus}"),
            format!("--mem={memory}M"),
            format!("--output={}/%A_%a.out", slurm_dir(&self.root).display()),
            "--open-mode=append".into(),
            "--requeue".into(),
        ];
        if let Some(partition) = &self.options.partition {
            args.push(format!("--partition={partition}"));
        }
        args.extend(self.options.args.iter().cloned());
        args.push(script.display().to_string());
        Ok(args)
    }
}

impl Backend for Slurm {
    /// Checks the submission with `sbatch --test-only` (a partition that does not exist, a bad
    /// `--slurm-arg`, more CPUs or memory than any node has), then submits it.
    fn submit(&mut self, cells: &[usize]) -> Result<()> {
        if cells.is_empty() {
            return Ok(());
        }
        let dir = std::path::absolute(slurm_dir(&self.root))?;
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S%.3f");
        let list = dir.join(format!("{stamp}.cells"));
        let names: Vec<String> = cells.iter().map(|&i| self.names[i].clone()).collect();
        std::fs::write(&list, names.join("\n") + "\n").with_context(|| format!("writing {}", list.display()))?;
        let script = dir.join(format!("{stamp}.sbatch"));
        let root = std::path::absolute(&self.root)?;
        for path in [&self.runner, &root, &list] {
            if path.to_string_lossy().contains('\'') {
                bail!("{} holds a single quote, which the task's script cannot pass on; allowed: a path without one", path.display());
            }
        }
        let text = format!(
            "#!/bin/sh\n# Grid {}: one task a cell, the cell named by the task's line of {}.\nexec '{}' run-cell '{}' --cells-file '{}'\n",
            self.grid,
            list.display(),
            self.runner.display(),
            root.display(),
            list.display()
        );
        std::fs::write(&script, text).with_context(|| format!("writing {}", script.display()))?;
        let args = self.sbatch_args(cells, &script)?;
        let test = slurm_command("sbatch", &[vec!["--test-only".to_string()], args.clone()].concat())?;
        if !test.status.success() {
            bail!("Slurm refuses the grid's job ({}); nothing was submitted. sbatch said: {}", args[..args.len() - 1].join(" "), String::from_utf8_lossy(&test.stderr).trim().replace('\n', "; "));
        }
        let output = slurm_command("sbatch", &[vec!["--parsable".to_string()], args.clone()].concat())?;
        if !output.status.success() {
            bail!("sbatch failed: {}", String::from_utf8_lossy(&output.stderr).trim());
        }
        let id = String::from_utf8_lossy(&output.stdout).trim().split(';').next().unwrap_or_default().to_string();
        let job = Job { id: id.clone(), cells: names, submitted: crate::cell::unix_now() };
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("jobs.jsonl"))?;
        std::io::Write::write_all(&mut file, (serde_json::to_string(&job)? + "\n").as_bytes())?;
        eprintln!("submitted Slurm job {id}: {} cells as array tasks 0-{} ({}), script {}", cells.len(), cells.len() - 1, args[1..4].join(" "), script.display());
        self.submitted.push(job);
        self.followed.extend(cells);
        Ok(())
    }

    fn poll(&mut self) -> Result<Vec<(usize, Task)>> {
        let live = live_tasks(&self.root, &self.grid)?;
        Ok(self
            .followed
            .iter()
            .map(|&index| {
                let state = live.iter().find(|t| t.cell == self.names[index]).map_or(Task::Ended, LiveTask::task);
                (index, state)
            })
            .collect())
    }

    /// Cancels every task of the grid that Slurm still holds (a running one gets SIGTERM and
    /// stops at a checkpoint, as after a timeout).
    fn cancel(&mut self) -> Result<()> {
        let live = live_tasks(&self.root, &self.grid)?;
        let mut ids: Vec<String> = live.iter().map(|t| t.job.clone()).collect();
        ids.dedup();
        if ids.is_empty() {
            return Ok(());
        }
        let output = slurm_command("scancel", &ids)?;
        if !output.status.success() {
            bail!("scancel {}: {}", ids.join(" "), String::from_utf8_lossy(&output.stderr).trim());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_asks_for_a_core_an_actor_and_one_for_the_learner_and_its_replay_with_a_margin() {
        let grid = Grid::parse("name = \"t\"\nenvs = [\"hopper\"]\nalgos = [\"ddpg\", \"ppo\"]\nseeds = [0]\n[config.run]\nactors = 3\n[config.learner]\nreplay_capacity = 1000000\n", "t").unwrap();
        let (cpus, memory) = resources(&grid.cells[0]).unwrap();
        let replay_mib = cocrit_launch::cli::replay_bytes(&grid.cells[0].config).unwrap().div_ceil(1 << 20);
        assert!(replay_mib > 50, "hopper's 1e6 rows: {replay_mib} MiB");
        assert_eq!((cpus, memory), (4, replay_mib * 5 / 4 + 1024 + 1024));
        assert_eq!(resources(&grid.cells[1]).unwrap(), (4, 2048), "an on-policy cell keeps no replay buffer");
        let auto = Grid::parse("name = \"t\"\nenvs = [\"hopper\"]\nalgos = [\"ddpg\"]\nseeds = [0]\n", "t").unwrap();
        assert!(format!("{:#}", resources(&auto.cells[0]).unwrap_err()).contains("run.actors = \"auto\""));
    }
}
