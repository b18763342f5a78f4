//! Plan files: a grid given run by run, in the order the runs are to start, one line a run:
//!
//! ```text
//! # blank lines and lines starting with # are skipped
//! hopper-ddpg-s0      --env hopper --algo ddpg --seed 0 --steps 1000000 --actors 1
//! hopper-ddpg-cos-s0  --env hopper --algo ddpg-cos --seed 0 --steps 1000000 --actors 1
//! ```
//!
//! The first word names the cell (its run dir), the rest are `deploy/launch.sh`'s flags, checked
//! here as the launcher checks them (a path such as `--config FILE` is the caller's). The grid's
//! name is the file's stem. The launcher is given the flags themselves, so that a frozen build of
//! an earlier version (`COCRIT_LAUNCH`) runs a plan as that version would.

use crate::grid::{Cell, Grid, Start, plain};
use anyhow::{Result, bail};
use clap::Parser;
use cocrit_launch::cli::Args;

/// Flags the runner sets itself: a plan line may not give them.
const RUNNER_FLAGS: [&str; 4] = ["--run-dir", "--resume", "--resume-from-scratch", "--listen"];

/// Parses a plan's text; `name` is the grid's name, `origin` names the file in errors.
pub fn parse(text: &str, name: &str, origin: &str) -> Result<Grid> {
    if !plain(name) {
        bail!("plan {origin}: its name {name:?} (the file's stem) is not allowed; allowed: 1 to 64 of a-z, A-Z, 0-9, '-', '_', '.'");
    }
    let mut cells: Vec<Cell> = Vec::new();
    for (number, line) in text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = format!("plan {origin}, line {number}");
        if line.contains(['"', '\'', '\\']) {
            bail!("{at}: quotes and backslashes are not allowed; allowed: a name and flags separated by spaces");
        }
        let mut words = line.split_whitespace();
        let cell = words.next().unwrap_or_default().to_string();
        if !plain(&cell) {
            bail!("{at}: run name {cell:?} is not allowed; allowed: 1 to 64 of a-z, A-Z, 0-9, '-', '_', '.'");
        }
        if cells.iter().any(|c| c.name == cell) {
            bail!("{at}: run name {cell:?} is given twice; allowed: each name once");
        }
        let flags: Vec<String> = words.map(str::to_string).collect();
        if let Some(flag) = flags.iter().find(|f| RUNNER_FLAGS.iter().any(|r| f.split('=').next() == Some(r))) {
            bail!("{at}: {flag} is the runner's to set (the cell's run dir is RUNS_ROOT/{name}/{cell}); allowed: the launcher's other flags");
        }
        let args = Args::try_parse_from(std::iter::once("launch.sh".to_string()).chain(flags.iter().cloned())).map_err(|e| anyhow::anyhow!("{at} ({cell}): {}", e.to_string().lines().next().unwrap_or_default()))?;
        let config = args.fresh_config().map_err(|e| anyhow::anyhow!("{at} ({cell}): {e:#}"))?;
        cells.push(Cell { name: cell, config, start: Start::Flags(flags), seeds: None });
    }
    if cells.is_empty() {
        bail!("plan {origin} has no runs; allowed: one line a run, `NAME launch flags...`");
    }
    Ok(Grid { name: name.to_string(), cells })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::Algo;

    #[test]
    fn a_plan_gives_its_cells_in_order_with_the_launchers_flags_and_their_config() {
        let plan = "# a comment\n\nhopper-ddpg-s1 --env hopper --algo ddpg --seed 1 --steps 50000 --actors 1\nswingup-td3 --algo td3 --lockstep\n";
        let grid = parse(plan, "two", "two.plan").unwrap();
        assert_eq!(grid.name, "two");
        assert_eq!(grid.cells.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["hopper-ddpg-s1", "swingup-td3"]);
        let first = &grid.cells[0];
        assert_eq!((first.config.run.env.as_str(), first.config.run.algo, first.config.run.seed, first.config.run.steps), ("hopper", Algo::Ddpg, 1, 50000));
        assert_eq!(first.start, Start::Flags("--env hopper --algo ddpg --seed 1 --steps 50000 --actors 1".split(' ').map(String::from).collect()));
        let second = &grid.cells[1].config;
        assert_eq!((second.run.env.as_str(), second.run.lockstep, second.run.actors.resolve(8)), ("inverted_pendulum_swingup", true, 1), "the launcher's defaults and its --lockstep");
    }

    #[test]
    fn every_shipped_plan_parses() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/plans");
        let root = dir.join("../../..");
        // Their --config paths are the repository root's.
        std::env::set_current_dir(&root).unwrap();
        let mut count = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let grid = Grid::from_file(&path).unwrap_or_else(|e| panic!("{e:#}"));
            count += grid.cells.len();
        }
        assert!(count >= 100, "{count} runs in the shipped plans");
    }

    #[test]
    fn bad_lines_name_the_file_the_line_and_what_is_allowed() {
        let cases = [
            ("a --algo ppo9\n", vec!["p.plan, line 1", "(a)", "ppo9"]),
            ("a --steps 20000\na --steps 30000\n", vec!["line 2", "given twice"]),
            ("a --run-dir x\n", vec!["--run-dir is the runner's", "RUNS_ROOT/p/a"]),
            ("../a --steps 20000\n", vec!["run name \"../a\""]),
            ("a --env 'hopper'\n", vec!["quotes"]),
            ("a --eval-every 0\n", vec!["line 1", "eval_every"]),
            ("# nothing\n", vec!["has no runs"]),
        ];
        for (text, needles) in cases {
            let e = format!("{:#}", parse(text, "p", "p.plan").unwrap_err());
            for needle in needles {
                assert!(e.contains(needle), "{needle:?} not in: {e}");
            }
        }
    }
}
