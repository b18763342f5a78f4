//! Where a grid's cells run: the `Backend` trait (hand it cells, ask each cell's state, cancel
//! what it still holds) with its two engines, `local` (child processes on this machine) and
//! `slurm` (one job array on a Slurm cluster), and `follow`, which waits for every handed cell
//! to end, printing a progress line with an ETA, the same for every engine. Each engine runs a
//! cell as `cocrit-experiment run-cell` (`crate::cell::run_once`), so a cell runs, resumes and
//! is recorded alike wherever it runs.

pub mod local;
pub mod slurm;

use crate::cell::{self, Ended};
use crate::grid::Grid;
use anyhow::Result;
use cocrit_protocol::logging::{human_duration as duration, thousands};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// A handed cell's state now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// Waiting for room (a local slot, or a Slurm node).
    Queued,
    Running,
    Ended,
}

/// An engine that runs cells (by their index in the grid).
pub trait Backend {
    /// Hands it these cells: they start now or when it has room.
    fn submit(&mut self, cells: &[usize]) -> Result<()>;
    /// The state of every cell it was handed.
    fn poll(&mut self) -> Result<Vec<(usize, Task)>>;
    /// Stops every cell it still runs or holds queued (a running one stops at a checkpoint).
    fn cancel(&mut self) -> Result<()>;
}

/// How often `follow` asks the backend.
const POLL_EVERY: Duration = Duration::from_millis(500);
/// The longest a progress line waits when nothing changes.
const LINE_EVERY: Duration = Duration::from_secs(60);

/// Waits until every cell of `cells` has ended, printing a progress line when the counts change
/// (and once a minute); returns how each ended, or None when this process was asked to stop
/// (`cell::stop_asked`) first. `since` (unix seconds) is when they were handed: an attempt
/// recorded before it is an earlier one's.
pub fn follow(backend: &mut dyn Backend, grid: &Grid, root: &Path, cells: &[usize], since: u64, what: &str) -> Result<Option<BTreeMap<usize, Ended>>> {
    let steps = |index: usize| steps_done(&root.join(&grid.cells[index].name), grid.cells[index].config.run.steps);
    let total: u64 = cells.iter().map(|&i| grid.cells[i].config.run.steps).sum();
    let first_steps: u64 = cells.iter().map(|&i| steps(i)).sum();
    let begun = Instant::now();
    let mut ended: BTreeMap<usize, Ended> = BTreeMap::new();
    let mut last_line: Option<(String, Instant)> = None;
    loop {
        let states = backend.poll()?;
        for &(index, task) in &states {
            if task != Task::Ended {
                // A task Slurm requeued runs again.
                ended.remove(&index);
            } else if let std::collections::btree_map::Entry::Vacant(entry) = ended.entry(index) {
                let how = ending(root, &grid.cells[index].name, since);
                if let Ended::Failed(why) | Ended::CutOff(why) = &how {
                    eprintln!("cell {}: {}: {why}", grid.cells[index].name, if matches!(how, Ended::Failed(_)) { "failed" } else { "cut off" });
                }
                entry.insert(how);
            }
        }
        let count = |t: Task| states.iter().filter(|(_, s)| *s == t).count();
        let finished = ended.values().filter(|e| **e == Ended::Finished).count();
        let counts = format!("{what}: {} queued, {} running, {finished} done, {} failed or cut off", count(Task::Queued), count(Task::Running), ended.len() - finished);
        let quiet_for = last_line.as_ref().map(|(_, at)| at.elapsed());
        if last_line.as_ref().is_none_or(|(line, _)| *line != counts) || quiet_for.is_some_and(|q| q >= LINE_EVERY) {
            let done: u64 = cells.iter().map(|&i| steps(i)).sum();
            eprintln!("{counts}; {}", eta(total, first_steps, done, begun.elapsed()));
            last_line = Some((counts, Instant::now()));
        }
        if cells.iter().all(|i| ended.contains_key(i)) {
            return Ok(Some(ended));
        }
        if cell::stop_asked() {
            return Ok(None);
        }
        std::thread::sleep(POLL_EVERY);
    }
}

/// How the cell's task ended, from its newest attempt since `since`: none recorded means the
/// task died with its runner (a kill, or its node went down).
fn ending(root: &Path, name: &str, since: u64) -> Ended {
    if cell::finished(&root.join(name)) {
        return Ended::Finished;
    }
    match cell::attempts(root, name).into_iter().rev().find(|a| a.started >= since) {
        Some(attempt) => attempt.ended,
        None => Ended::CutOff("its task ended with no record of the run (killed, or its node went down)".into()),
    }
}

/// "~1 h 5 min left (1,234 env steps/s)" from the env steps made since following began.
fn eta(total: u64, first: u64, done: u64, elapsed: Duration) -> String {
    let rate = done.saturating_sub(first) as f64 / elapsed.as_secs_f64().max(1e-9);
    let left = total.saturating_sub(done);
    if left == 0 {
        return "nothing left".into();
    }
    if rate <= 0.0 || elapsed < Duration::from_secs(5) {
        return format!("{} of {} env steps made", thousands(done), thousands(total));
    }
    format!("{} of {} env steps, ~{} left at {:.0} env steps/s", thousands(done), thousands(total), duration(left as f64 / rate), rate)
}

/// The env steps a cell has made: all of them once finished, else the newest train.csv row's.
fn steps_done(dir: &Path, steps: u64) -> u64 {
    if cell::finished(dir) {
        return steps;
    }
    cocrit_learner::metrics::newest_train_rate(dir).map_or(0, |(made, _)| made.min(steps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eta_follows_the_rate_since_following_began() {
        assert_eq!(eta(10_000, 0, 0, Duration::from_secs(1)), "0 of 10,000 env steps made");
        assert_eq!(eta(4_000_000, 1_000_000, 1_600_000, Duration::from_secs(600)), "1,600,000 of 4,000,000 env steps, ~40 min left at 1000 env steps/s");
        assert_eq!(eta(100, 0, 100, Duration::from_secs(10)), "nothing left");
    }

    #[test]
    fn a_cells_steps_are_its_newest_train_rows() {
        let dir = std::env::temp_dir().join(format!("cocrit-steps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(steps_done(&dir, 5000), 0);
        std::fs::write(dir.join("train.csv"), "env_steps,updates,wall_s,env_steps_per_s\n1000,0,1.0,500.0\n2000,10,2.0,500.0\n30").unwrap();
        assert_eq!(steps_done(&dir, 5000), 2000, "a row being written is passed over");
        std::fs::write(dir.join("summary.json"), r#"{"completed": true}"#).unwrap();
        assert_eq!(steps_done(&dir, 5000), 5000);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
