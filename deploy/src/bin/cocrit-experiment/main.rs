//! `cocrit-experiment` (`deploy/experiment.sh`): runs every cell of a grid file (`grid.rs`) or a
//! plan file (`plan.rs`) as a whole distributed run under `RUNS_ROOT/<grid name>/<cell>`, on this
//! machine (`--backend local`, `--parallel` cells at a time) or on a Slurm cluster (`--backend
//! slurm`: one job array), resumable alike (`cell.rs`):
//!
//! - a cell whose run dir holds a `summary.json` that says it completed is finished and skipped;
//! - a cell whose run dir holds a `config.toml` but did not complete was interrupted: it is resumed
//!   from its newest checkpoint, or, cut off before its first one, started over with the cut-off
//!   run dir kept beside it;
//! - a cell whose last two attempts failed with the same error is held back (`--retry-failed`
//!   tries it again);
//! - any other cell starts afresh.
//!
//! It follows the cells until each has ended (a progress line with an ETA) and exits 0 only when
//! every cell finished; `grid.json`, written at the end beside the cells, says how each ended.
//! `--status` shows the grid's cells from the run dirs (and Slurm), `--no-wait` submits to Slurm
//! and returns, `--cancel` cancels the grid's Slurm tasks. `--budget STEPS` scales every cell to
//! STEPS env steps (its evaluation, warm-up, logging and checkpoint cadences in proportion).
//! `--pack` trains the cells that differ only in seed as one pack launch each (`packing`).
//! `cocrit-experiment run-cell` runs one cell: what each engine starts.

mod backend;
mod cell;
mod grid;
mod packing;
mod plan;
mod status;

use anyhow::{Context, Result, bail};
use backend::{Backend, local::Local, slurm::Slurm};
use cell::{Ended, Progress};
use clap::{Parser, ValueEnum};
use grid::{Cell, Grid};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(name = "experiment.sh", about = "Run every cell of a grid or plan file, resumable, on this machine or a Slurm cluster")]
struct Args {
    /// The grid file (deploy/grids/*.toml) or plan file (deploy/experiments/plans/*.plan)
    grid: PathBuf,
    /// Scale every cell to this many env steps (and its cadences in proportion)
    #[arg(long)]
    budget: Option<u64>,
    /// Where the grid's run dirs go: RUNS_ROOT/<grid name>/<cell>
    #[arg(long, default_value = "runs")]
    runs_root: PathBuf,
    /// Cells at a time. Local [default: a core for each cell of one actor; a core for each actor
    /// and one for the learner of a larger cell; at least 1]; Slurm: tasks running at once
    /// (--array=...%N) [default: as many as the cluster gives]
    #[arg(long)]
    parallel: Option<usize>,
    /// Where the cells run
    #[arg(long, value_enum, default_value_t = BackendKind::Local)]
    backend: BackendKind,
    /// Slurm: the partition to submit to [default: the cluster's default]
    #[arg(long)]
    partition: Option<String>,
    /// Slurm: one more sbatch argument, as it is (e.g. --slurm-arg=--gres=gpu:1 --slurm-arg=--time=4:00:00); repeatable
    #[arg(long = "slurm-arg", value_name = "ARG", allow_hyphen_values = true)]
    slurm_args: Vec<String>,
    /// Slurm: submit and return (the same command without it follows the tasks, `--status` reports them)
    #[arg(long)]
    no_wait: bool,
    /// Show the grid's cells (finished, running, queued, failed, not started) and exit
    #[arg(long, conflicts_with_all = ["no_wait", "cancel"])]
    status: bool,
    /// Slurm: cancel the grid's queued and running tasks (a running cell stops at a checkpoint and is resumed by the next call)
    #[arg(long, conflicts_with = "no_wait")]
    cancel: bool,
    /// Start the cells held back for failing twice the same way again
    #[arg(long)]
    retry_failed: bool,
    /// Train the cells that differ only in seed as one pack each (`deploy/launch.sh --seeds`: one
    /// learner, each run its own actors, evaluator and run dir), under RUNS_ROOT/<grid>/<cell stem>-pack/s<seed>
    #[arg(long)]
    pack: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BackendKind {
    /// Child processes on this machine
    Local,
    /// A Slurm job array (sbatch, squeue and scancel on PATH)
    Slurm,
}

/// `cocrit-experiment run-cell RUNS_ROOT/<grid> CELL` or `... RUNS_ROOT/<grid> --cells-file FILE`
/// (the cell on line `$SLURM_ARRAY_TASK_ID`, from 0): runs one cell to its end.
#[derive(Parser, Debug)]
#[command(name = "cocrit-experiment run-cell")]
struct RunCellArgs {
    root: PathBuf,
    cell: Option<String>,
    #[arg(long, conflicts_with = "cell")]
    cells_file: Option<PathBuf>,
}

/// How a cell ended in this call.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
enum Outcome {
    /// It had finished before.
    Skipped,
    /// It ran (afresh or resumed) to its end.
    Finished { resumed: bool },
    /// Stopped from outside before its end: the next call resumes it.
    CutOff(String),
    /// The last error line of its logs, or what was wrong before it could start.
    Failed(String),
}

/// Cells at a time when none is asked for: a core for a cell of one actor (its learner is the
/// load: the actor steps once per update, or waits while an on-policy learner updates; two
/// one-actor half_cheetah DDPG cells at once on 2 cores make 1.8x the env steps of one), else a
/// core for each of the cell's actors and one for its learner.
fn default_parallel(cells: &[Cell], cores: usize) -> usize {
    let cores_of = |cell: &Cell| match cell.config.run.actors.resolve(cores) * cell.runs() {
        1 => 1,
        actors => actors + 1,
    };
    let per_cell = cells.iter().map(cores_of).max().unwrap_or(1);
    (cores / per_cell).max(1)
}

/// `cocrit-launch` beside this binary, or `COCRIT_LAUNCH`.
fn launcher() -> Result<PathBuf> {
    if let Some(path) = std::env::var_os("COCRIT_LAUNCH") {
        return Ok(PathBuf::from(path));
    }
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name("cocrit-launch");
    if !path.exists() {
        bail!("no cocrit-launch beside {}: build it (cargo build --release --bins) or set COCRIT_LAUNCH", exe.display());
    }
    Ok(path)
}

fn run_cell(args: RunCellArgs) -> Result<i32> {
    let name = match (&args.cell, &args.cells_file) {
        (Some(name), _) => name.clone(),
        (None, Some(file)) => {
            let index: usize = std::env::var("SLURM_ARRAY_TASK_ID").context("--cells-file needs SLURM_ARRAY_TASK_ID (a Slurm array task's index)")?.parse().context("SLURM_ARRAY_TASK_ID is not a number")?;
            let text = std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
            text.lines().nth(index).with_context(|| format!("{} has no line {index}", file.display()))?.to_string()
        }
        (None, None) => bail!("run-cell needs a CELL or --cells-file FILE"),
    };
    Ok(match cell::run_once(&args.root, &name)? {
        Ended::Finished => 0,
        Ended::CutOff(_) => 143,
        Ended::Failed(_) => 1,
    })
}

/// Cells by index: those to hand a backend, and those it need not run with their outcome.
type Triage = (Vec<usize>, Vec<(usize, Outcome)>);

/// The cells to hand a backend, and the outcome of those it need not run.
fn triage(grid: &Grid, root: &Path, retry_failed: bool) -> Result<Triage> {
    let mut pending = Vec::new();
    let mut settled = Vec::new();
    for (index, cell) in grid.cells.iter().enumerate() {
        let dir = root.join(&cell.name);
        if retry_failed {
            cell::forget_failures(root, &cell.name)?;
        }
        match cell::progress(&dir) {
            Progress::Finished => settled.push((index, Outcome::Skipped)),
            Progress::Foreign => settled.push((index, Outcome::Failed(format!("{} exists without a config.toml: not a run this grid can resume; remove it to start the cell afresh", dir.display())))),
            _ if cocrit_launch::ownership::is_held(&dir) => settled.push((index, Outcome::Failed(cocrit_launch::ownership::in_use(&dir)))),
            _ => match cell::failed_twice(root, &cell.name) {
                Some(why) => settled.push((index, Outcome::Failed(format!("failed twice the same way, not started again: {why} (fix it, then add --retry-failed)")))),
                None => pending.push(index),
            },
        }
    }
    Ok((pending, settled))
}

/// A refusal (bad input, a missing tool, a cluster that refuses the job) is one line and exit
/// status 2, as the launcher's; cells that did not finish make it 1.
fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

fn run() -> Result<()> {
    let mut argv: Vec<String> = std::env::args().collect();
    if argv.get(1).map(String::as_str) == Some("run-cell") {
        argv.remove(1);
        let code = run_cell(RunCellArgs::parse_from(argv))?;
        std::process::exit(code);
    }
    let args = Args::parse();
    let slurm = args.backend == BackendKind::Slurm;
    let mut grid = Grid::from_file(&args.grid)?;
    if let Some(budget) = args.budget {
        if budget == 0 {
            bail!("--budget 0 is not allowed; allowed: an integer > 0");
        }
        for cell in &mut grid.cells {
            cell.config = grid::with_budget(&cell.config, budget);
        }
    }
    if args.pack {
        grid.cells = packing::pack(grid.cells)?;
    }
    if args.parallel == Some(0) {
        bail!("--parallel 0 is not allowed; allowed: an integer > 0");
    }
    let root = args.runs_root.join(&grid.name);
    if args.status {
        return status::print(&grid, &root);
    }
    if args.backend == BackendKind::Local && (args.partition.is_some() || !args.slurm_args.is_empty() || args.no_wait || args.cancel) {
        bail!("--partition, --slurm-arg, --no-wait and --cancel are for --backend slurm");
    }
    let launcher = launcher()?;
    let runner = std::env::current_exe()?;
    cell::note_stop_signals()?;
    let (mut backend, what, adopted): (Box<dyn Backend>, String, Vec<usize>) = match args.backend {
        BackendKind::Local => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let parallel = args.parallel.unwrap_or_else(|| default_parallel(&grid.cells, cores));
            let names = grid.cells.iter().map(|c| c.name.clone()).collect();
            (Box::new(Local::new(&runner, &root, names, parallel)), format!("grid {} ({parallel} at a time)", grid.name), Vec::new())
        }
        BackendKind::Slurm => {
            backend::slurm::check_installed()?;
            let options = backend::slurm::Options { partition: args.partition.clone(), args: args.slurm_args.clone(), parallel: args.parallel };
            let mut slurm = Slurm::new(options, &runner, &root, &grid);
            if args.cancel {
                slurm.cancel()?;
                eprintln!("cancelled the grid's Slurm tasks; `deploy/experiment.sh {} --backend slurm` resumes them", args.grid.display());
                return Ok(());
            }
            let adopted = slurm.adopt_live()?;
            (Box::new(slurm), format!("grid {} on Slurm", grid.name), adopted)
        }
    };
    let (pending, settled) = triage(&grid, &root, args.retry_failed)?;
    let to_submit: Vec<usize> = pending.iter().copied().filter(|i| !adopted.contains(i)).collect();
    if slurm {
        for &index in &to_submit {
            backend::slurm::resources(&grid.cells[index])?;
        }
    }
    for (index, outcome) in &settled {
        if let Outcome::Failed(why) = outcome {
            eprintln!("cell {}: {why}", grid.cells[*index].name);
        }
    }
    let budget = args.budget.map_or_else(|| "the grid's own steps".to_string(), |b| format!("{b} env steps a cell"));
    eprintln!(
        "grid {} ({}): {} cells, {} finished before, {} to run{}, {budget}, under {}",
        grid.name,
        args.grid.display(),
        grid.cells.len(),
        settled.iter().filter(|(_, o)| *o == Outcome::Skipped).count(),
        to_submit.len(),
        if adopted.is_empty() { String::new() } else { format!(" and {} queued or running already", adopted.len()) },
        root.display()
    );
    for &index in &to_submit {
        cell::write_start(&root, &grid.cells[index], &launcher)?;
    }
    let since = cell::unix_now();
    backend.submit(&to_submit)?;
    if args.no_wait {
        eprintln!("not waiting: `deploy/experiment.sh {} --backend slurm` follows the tasks (and submits only what is not queued), `--status` reports them", args.grid.display());
        return Ok(());
    }
    let followed: Vec<usize> = adopted.iter().chain(&to_submit).copied().collect();
    let Some(ended) = backend::follow(backend.as_mut(), &grid, &root, &followed, since, &what)? else {
        if slurm {
            eprintln!("stopped following; the Slurm tasks go on: `deploy/experiment.sh {} --backend slurm` follows them again, `--cancel` cancels them", args.grid.display());
        } else {
            backend.cancel()?;
            eprintln!("interrupted: the running cells stopped at a checkpoint; the same command resumes them");
        }
        std::process::exit(130);
    };
    let mut outcomes: Vec<Option<Outcome>> = vec![None; grid.cells.len()];
    for (index, outcome) in settled {
        outcomes[index] = Some(outcome);
    }
    for (index, how) in ended {
        let resumed = cell::attempts(&root, &grid.cells[index].name).last().is_some_and(|a| a.resumed);
        outcomes[index] = Some(match how {
            Ended::Finished => Outcome::Finished { resumed },
            Ended::CutOff(why) => Outcome::CutOff(why),
            Ended::Failed(why) => Outcome::Failed(why),
        });
    }
    let outcomes: Vec<Outcome> = outcomes.into_iter().map(|o| o.expect("every cell settled or followed")).collect();
    let record: Vec<_> = grid.cells.iter().zip(&outcomes).map(|(c, o)| serde_json::json!({"cell": c.name, "run_dir": root.join(&c.name), "steps": c.config.run.steps, "outcome": o})).collect();
    let summary = serde_json::json!({"grid": grid.name, "file": args.grid, "budget": args.budget, "backend": format!("{:?}", args.backend).to_lowercase(), "cells": record});
    std::fs::create_dir_all(&root)?;
    std::fs::write(root.join("grid.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
    let count = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    let unfinished = count(|o| matches!(o, Outcome::Failed(_) | Outcome::CutOff(_)));
    eprintln!(
        "grid {}: {} finished ({} resumed), {} skipped (finished before), {} failed, {} cut off; {}",
        grid.name,
        count(|o| matches!(o, Outcome::Finished { .. })),
        count(|o| matches!(o, Outcome::Finished { resumed: true })),
        count(|o| *o == Outcome::Skipped),
        count(|o| matches!(o, Outcome::Failed(_))),
        count(|o| matches!(o, Outcome::CutOff(_))),
        root.join("grid.json").display()
    );
    if unfinished > 0 {
        std::process::exit(1);
    }
    eprintln!("report: deploy/report.sh --out {} {}", root.join("report").display(), root.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_parallelism_gives_a_one_actor_cell_a_core_and_a_larger_one_a_core_per_process() {
        let mut grid = Grid::parse("name = \"t\"\nenvs = [\"hopper\"]\nalgos = [\"ddpg\", \"ppo\"]\nseeds = [0]\n[config.run]\nactors = 1\n", "t").unwrap();
        assert_eq!((default_parallel(&grid.cells, 1), default_parallel(&grid.cells, 2), default_parallel(&grid.cells, 16)), (1, 2, 16));
        grid.cells[1].config.run.actors = cocrit_protocol::config::ActorCount::Fixed(3);
        assert_eq!((default_parallel(&grid.cells, 2), default_parallel(&grid.cells, 16)), (1, 4), "the largest cell sets the pace");
        grid.cells[1].config.run.actors = cocrit_protocol::config::ActorCount::Auto;
        assert_eq!(default_parallel(&grid.cells, 16), 1, "auto takes every core");
    }
}
