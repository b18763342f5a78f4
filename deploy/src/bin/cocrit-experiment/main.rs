//! `cocrit-experiment` (`deploy/experiment.sh`): runs every cell of a grid file
//! (`grid.rs`) as a whole distributed run, `--parallel` cells at a time, under
//! `RUNS_ROOT/<grid name>/<cell>`:
//!
//! - a cell whose run dir holds a `summary.json` is finished and skipped;
//! - a cell whose run dir holds a `config.toml` but no summary was interrupted: it is resumed
//!   from its newest checkpoint (`cocrit-launch --resume`, which refuses, naming why, where no
//!   checkpoint verifies), or, cut off before its first checkpoint, started over with its
//!   config (`--resume-from-scratch`, which keeps the cut-off run dir beside it);
//! - any other cell starts afresh from its config, written to `RUNS_ROOT/<grid>/.cells/`.
//!
//! A cell that fails is reported with the last error line of its logs and the grid goes on; the
//! exit status is 1 when any cell failed. `--budget STEPS` scales every cell to STEPS env steps
//! (its evaluation, warm-up, logging and checkpoint cadences in proportion); the budget is in
//! every run's `config.toml` and in `grid.json`, written at the end beside the cells.

mod grid;

use anyhow::{Context, Result, bail};
use clap::Parser;
use grid::{Cell, Grid};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(name = "experiment.sh", about = "Run every cell of a grid file, resumable, several at a time")]
struct Args {
    /// The grid file (see deploy/grids/)
    grid: PathBuf,
    /// Scale every cell to this many env steps (and its cadences in proportion)
    #[arg(long)]
    budget: Option<u64>,
    /// Where the grid's run dirs go: RUNS_ROOT/<grid name>/<cell>
    #[arg(long, default_value = "runs")]
    runs_root: PathBuf,
    /// Cells at a time [default: a core for each cell of one actor; a core for each actor and
    /// one for the learner of a larger cell; at least 1]
    #[arg(long)]
    parallel: Option<usize>,
}

/// How a cell ended.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
enum Outcome {
    /// It held a summary.json already.
    Skipped,
    /// It ran (afresh or resumed) to its summary.json.
    Finished { resumed: bool },
    /// The last error line of its logs, or what was wrong before it could start.
    Failed(String),
}

/// A cell's run in progress.
struct Running {
    index: usize,
    child: Child,
    resumed: bool,
}

/// Cells at a time when none is asked for: a core for a cell of one actor (its learner is the
/// load: the actor steps once per update, or waits while an on-policy learner updates; two
/// one-actor half_cheetah DDPG cells at once on 2 cores make 1.8x the env steps of one), else a
/// core for each of the cell's actors and one for its learner.
fn default_parallel(cells: &[Cell], cores: usize) -> usize {
    let cores_of = |cell: &Cell| match cell.config.run.actors.resolve(cores) {
        1 => 1,
        actors => actors + 1,
    };
    let per_cell = cells.iter().map(cores_of).max().unwrap_or(1);
    (cores / per_cell).max(1)
}

/// The last line of the cell's logs that reports an error (the launcher's own output first).
fn last_error(dir: &Path, launcher_log: &Path) -> Option<String> {
    let mut logs = vec![launcher_log.to_path_buf()];
    if let Ok(entries) = std::fs::read_dir(dir.join("logs")) {
        let mut more: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        more.sort();
        logs.extend(more);
    }
    logs.iter().filter_map(|p| std::fs::read_to_string(p).ok()).flat_map(|text| text.lines().filter(|l| l.contains("ERROR") || l.contains("Error") || l.contains("error:")).map(str::to_string).collect::<Vec<_>>()).last()
}

/// Starts `cell` in `dir` with `launcher`, or says why it needs no start or cannot start.
fn start(cell: &Cell, dir: &Path, cells_dir: &Path, launcher: &Path) -> Result<std::result::Result<(Child, bool), Outcome>> {
    if dir.join("summary.json").exists() {
        return Ok(Err(Outcome::Skipped));
    }
    let log = std::fs::File::create(cells_dir.join(format!("{}.log", cell.name)))?;
    let mut command = Command::new(launcher);
    let resumed = dir.join("config.toml").exists();
    if resumed {
        let checkpointed = cocrit_learner::checkpoint::list(dir).is_ok_and(|found| !found.is_empty());
        command.arg(if checkpointed { "--resume" } else { "--resume-from-scratch" }).arg(dir);
    } else if dir.exists() {
        return Ok(Err(Outcome::Failed(format!("{} exists without a config.toml: not a run this grid can resume; remove it to start the cell afresh", dir.display()))));
    } else {
        let config = cells_dir.join(format!("{}.toml", cell.name));
        std::fs::write(&config, cell.config.to_toml()).with_context(|| format!("writing {}", config.display()))?;
        command.arg("--config").arg(&config).arg("--run-dir").arg(dir);
    }
    let child = command.stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log).spawn().with_context(|| format!("starting {}", launcher.display()))?;
    Ok(Ok((child, resumed)))
}

/// Runs every cell with `launcher` under `root`, `parallel` at a time; returns each outcome.
fn run_cells(cells: &[Cell], root: &Path, launcher: &Path, parallel: usize, progress: &ProgressBar) -> Result<Vec<Outcome>> {
    let cells_dir = root.join(".cells");
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("creating {}", cells_dir.display()))?;
    let mut outcomes: Vec<Option<Outcome>> = vec![None; cells.len()];
    let mut running: Vec<Running> = Vec::new();
    let mut next = 0;
    let done = |index: usize, outcome: Outcome, outcomes: &mut Vec<Option<Outcome>>| {
        if let Outcome::Failed(why) = &outcome {
            progress.println(format!("cell {} failed: {why}", cells[index].name));
        }
        outcomes[index] = Some(outcome);
        progress.inc(1);
    };
    while next < cells.len() || !running.is_empty() {
        while running.len() < parallel && next < cells.len() {
            let (index, cell) = (next, &cells[next]);
            next += 1;
            match start(cell, &root.join(&cell.name), &cells_dir, launcher)? {
                Ok((child, resumed)) => {
                    progress.set_message(format!("{} {}", if resumed { "resuming" } else { "running" }, cell.name));
                    running.push(Running { index, child, resumed });
                }
                Err(outcome) => done(index, outcome, &mut outcomes),
            }
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            let Some(status) = running[k].child.try_wait()? else {
                k += 1;
                continue;
            };
            let job = running.swap_remove(k);
            let cell = &cells[job.index];
            let dir = root.join(&cell.name);
            let outcome = if status.success() && dir.join("summary.json").exists() {
                Outcome::Finished { resumed: job.resumed }
            } else {
                let why = last_error(&dir, &cells_dir.join(format!("{}.log", cell.name))).unwrap_or_else(|| format!("the launcher exited with {status} and no error line"));
                Outcome::Failed(why)
            };
            done(job.index, outcome, &mut outcomes);
        }
    }
    Ok(outcomes.into_iter().map(|o| o.expect("every cell ended")).collect())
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

fn main() -> Result<()> {
    let args = Args::parse();
    let mut grid = Grid::from_file(&args.grid)?;
    if let Some(budget) = args.budget {
        if budget == 0 {
            bail!("--budget 0 is not allowed; allowed: an integer > 0");
        }
        for cell in &mut grid.cells {
            cell.config = grid::with_budget(&cell.config, budget);
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let parallel = args.parallel.unwrap_or_else(|| default_parallel(&grid.cells, cores));
    if parallel == 0 {
        bail!("--parallel 0 is not allowed; allowed: an integer > 0");
    }
    let root = args.runs_root.join(&grid.name);
    let launcher = launcher()?;
    let budget = args.budget.map_or_else(|| "the grid's own steps".to_string(), |b| format!("{b} env steps a cell"));
    eprintln!("grid {} ({}): {} cells, {parallel} at a time, {budget}, under {}", grid.name, args.grid.display(), grid.cells.len(), root.display());
    let progress = ProgressBar::new(grid.cells.len() as u64);
    progress.set_style(ProgressStyle::with_template("{bar:30} {pos}/{len} cells, {elapsed} elapsed, ~{eta} left  {msg}").expect("a valid template"));
    let outcomes = run_cells(&grid.cells, &root, &launcher, parallel, &progress)?;
    progress.finish_and_clear();
    let record: Vec<_> = grid.cells.iter().zip(&outcomes).map(|(c, o)| serde_json::json!({"cell": c.name, "run_dir": root.join(&c.name), "steps": c.config.run.steps, "outcome": o})).collect();
    let summary = serde_json::json!({"grid": grid.name, "file": args.grid, "budget": args.budget, "cells": record});
    std::fs::write(root.join("grid.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
    let count = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    let failed = count(|o| matches!(o, Outcome::Failed(_)));
    eprintln!(
        "grid {}: {} finished ({} resumed), {} skipped (finished before), {failed} failed; {}",
        grid.name,
        count(|o| matches!(o, Outcome::Finished { .. })),
        count(|o| matches!(o, Outcome::Finished { resumed: true })),
        count(|o| *o == Outcome::Skipped),
        root.join("grid.json").display()
    );
    if failed > 0 {
        std::process::exit(1);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    /// A launcher that records its arguments and acts as told by the cell's name: cells named
    /// `*-fail-*` fail with an error line, the others write a summary.json into their run dir.
    fn fake_launcher(dir: &Path) -> PathBuf {
        let path = dir.join("fake-launch.sh");
        let script = r#"#!/usr/bin/env bash
echo "$@" >> "$(dirname "$0")/calls.txt"
if [[ "$1" == --resume ]]; then run="$2"; else run="$4"; mkdir -p "$run"; cp "$2" "$run/config.toml"; fi
case "$run" in *fail*) echo "2026-12-17T00:00:00Z ERROR cocrit_launch: learner died: out of cheese"; exit 3;; esac
sleep 0.3
echo '{}' > "$run/summary.json"
"#;
        std::fs::write(&path, script).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        path
    }

    #[test]
    fn cells_are_skipped_resumed_started_and_failed_as_their_run_dirs_say() {
        let dir = std::env::temp_dir().join(format!("cocrit-experiment-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let launcher = fake_launcher(&dir);
        let text = "name = \"t\"\nenvs = [\"inverted_pendulum_swingup\"]\nalgos = [\"ddpg\", \"td3\"]\nseeds = [0, 1]\n[[variants]]\nname = \"ok\"\n[[variants]]\nname = \"fail\"\n";
        let grid = Grid::parse(text, "t.toml").unwrap();
        assert_eq!(grid.cells.len(), 8);
        let root = dir.join("runs").join(&grid.name);
        // One finished before, one interrupted (config, no summary), one without a config.
        let finished = root.join("inverted_pendulum_swingup-ddpg-ok-s0");
        std::fs::create_dir_all(&finished).unwrap();
        std::fs::write(finished.join("summary.json"), "{}").unwrap();
        let interrupted = root.join("inverted_pendulum_swingup-ddpg-ok-s1");
        std::fs::create_dir_all(&interrupted).unwrap();
        std::fs::write(interrupted.join("config.toml"), "").unwrap();
        std::fs::create_dir_all(root.join("inverted_pendulum_swingup-td3-ok-s0")).unwrap();

        let outcomes = run_cells(&grid.cells, &root, &launcher, 3, &ProgressBar::hidden()).unwrap();
        let by_name: Vec<(&str, &Outcome)> = grid.cells.iter().map(|c| c.name.as_str()).zip(&outcomes).collect();
        assert_eq!(by_name[0], ("inverted_pendulum_swingup-ddpg-ok-s0", &Outcome::Skipped));
        assert_eq!(by_name[1], ("inverted_pendulum_swingup-ddpg-ok-s1", &Outcome::Finished { resumed: true }));
        assert!(matches!(by_name[2].1, Outcome::Failed(why) if why.contains("learner died: out of cheese")), "{by_name:?}");
        assert!(matches!(by_name[4].1, Outcome::Failed(why) if why.contains("exists without a config.toml")), "{by_name:?}");
        assert_eq!(by_name[5], ("inverted_pendulum_swingup-td3-ok-s1", &Outcome::Finished { resumed: false }));
        assert_eq!(outcomes.iter().filter(|o| matches!(o, Outcome::Failed(_))).count(), 5, "four fail cells and the one without a config");
        // The fresh cells got their whole config; the interrupted one was resumed, not restarted.
        let calls = std::fs::read_to_string(dir.join("calls.txt")).unwrap();
        assert!(calls.lines().any(|l| l == format!("--resume {}", interrupted.display())), "{calls}");
        assert_eq!(calls.lines().count(), 6, "every cell but the finished one and the one without a config: {calls}");
        let written = cocrit_protocol::RunConfig::from_file(&root.join("inverted_pendulum_swingup-td3-ok-s1/config.toml")).unwrap();
        assert_eq!(written, grid.cells[5].config);
        std::fs::remove_dir_all(&dir).unwrap();
    }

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
