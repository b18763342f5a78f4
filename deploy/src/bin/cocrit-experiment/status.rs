//! `--status`: every cell of a grid with its state, from its run dir, its attempts and, where the
//! grid was submitted to Slurm, the tasks Slurm still holds, for either backend:
//! finished, running, queued, failed (with why), cut off or interrupted (resumable), not started.

use crate::backend::slurm::{self, LiveTask};
use crate::backend::Task;
use cocrit_protocol::logging::thousands;
use crate::cell::{self, Ended, Progress};
use crate::grid::Grid;
use anyhow::Result;
use std::collections::BTreeMap;
use std::path::Path;

/// One cell's state for the table.
fn state(root: &Path, name: &str, live: Option<&LiveTask>) -> (&'static str, String) {
    let dir = root.join(name);
    if let Some(task) = live {
        let at = format!("Slurm {}_{} {}", task.job, task.task, task.where_or_why);
        return match task.task() {
            Task::Running => ("running", at),
            _ => ("queued", at),
        };
    }
    let last = cell::attempts(root, name).pop();
    match cell::progress(&dir) {
        Progress::Finished => ("finished", String::new()),
        Progress::Foreign => ("failed", format!("{} is not a run dir", dir.display())),
        _ if cocrit_launch::ownership::is_held(&dir) => ("running", "here (its launcher holds the run dir)".into()),
        progress => match (last.map(|a| a.ended), progress) {
            (Some(Ended::Failed(why)), _) => ("failed", why),
            (Some(Ended::CutOff(why)), _) => ("cut off", format!("{why}; resumes on the next call")),
            (_, Progress::Interrupted { checkpointed }) => ("interrupted", if checkpointed { "resumes from its checkpoint on the next call" } else { "starts over on the next call" }.into()),
            _ => ("not started", String::new()),
        },
    }
}

pub fn print(grid: &Grid, root: &Path) -> Result<()> {
    let live = if slurm::jobs(root).is_empty() {
        Vec::new()
    } else {
        slurm::live_tasks(root, &grid.name).unwrap_or_else(|e| {
            eprintln!("(Slurm not asked: {e:#})");
            Vec::new()
        })
    };
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let width = grid.cells.iter().map(|c| c.name.len()).max().unwrap_or(0);
    println!("grid {} under {}", grid.name, root.display());
    for cell in &grid.cells {
        let (what, detail) = state(root, &cell.name, live.iter().find(|t| t.cell == cell.name));
        *counts.entry(what).or_default() += 1;
        println!("  {:width$}  {what:<11}  {detail}", cell.name);
    }
    let total: u64 = grid.cells.iter().map(|c| c.config.run.steps).sum();
    let line: Vec<String> = counts.iter().map(|(what, n)| format!("{n} {what}")).collect();
    println!("{} cells: {} ({} env steps in all)", grid.cells.len(), line.join(", "), thousands(total));
    Ok(())
}
