//! `--pack`: the cells of a grid or plan that differ only in their seed become one cell, a pack
//! launch (`deploy/launch.sh --seeds`) whose one learner trains them together. The pack's run dir
//! is the parent of its runs (`<env>-<algo>[-<variant>]-pack/s<seed>`, each the files of a run
//! alone, so that every report reads them unchanged); it is finished when every run of it is, and
//! resumed as a whole (`--resume PARENT`: its finished runs left out, the others each from its
//! own newest checkpoint).

use crate::grid::{Cell, Start};
use anyhow::Result;
use cocrit_launch::pack::PACK_FILE;
use cocrit_learner::shell::pack::PACKED_ALGORITHMS;
use cocrit_protocol::RunConfig;
use std::path::Path;

/// The cells with those that differ only in seed packed; each pack takes the place of its
/// first cell. A cell alone of its kind, or of an algorithm that does not pack, stays a cell.
pub fn pack(cells: Vec<Cell>) -> Result<Vec<Cell>> {
    let mut groups: Vec<Vec<Cell>> = Vec::new();
    for cell in cells {
        let key = key_of(&cell);
        match groups.iter_mut().find(|g| key.is_some() && key_of(&g[0]) == key) {
            Some(group) => group.push(cell),
            None => groups.push(vec![cell]),
        }
    }
    Ok(groups.into_iter().map(|group| if group.len() < 2 { group.into_iter().next().expect("a group has a cell") } else { packed(group) }).collect())
}

/// What the cells of one pack share: the config and start without the seed, and the name
/// without its `-s<seed>`; None for a cell that does not pack.
fn key_of(cell: &Cell) -> Option<(String, String, String)> {
    let config = &cell.config;
    let stem = cell.name.strip_suffix(&format!("-s{}", config.run.seed))?;
    if !PACKED_ALGORITHMS.contains(&config.run.algo) || config.gym.is_some() || cell.seeds.is_some() {
        return None;
    }
    let mut unseeded: RunConfig = config.clone();
    unseeded.run.seed = 0;
    let start = match &cell.start {
        Start::Config => String::new(),
        Start::Flags(flags) => without_seed(flags).join(" "),
    };
    Some((stem.to_string(), unseeded.to_toml(), start))
}

/// A plan line's flags without its `--seed N`.
fn without_seed(flags: &[String]) -> Vec<String> {
    let mut out = Vec::with_capacity(flags.len());
    let mut skip = false;
    for flag in flags {
        if skip {
            skip = false;
        } else if flag == "--seed" {
            skip = true;
        } else if !flag.starts_with("--seed=") {
            out.push(flag.clone());
        }
    }
    out
}

fn packed(group: Vec<Cell>) -> Cell {
    let seeds: Vec<u64> = group.iter().map(|c| c.config.run.seed).collect();
    let first = group.into_iter().next().expect("a pack has cells");
    let stem = first.name.strip_suffix(&format!("-s{}", first.config.run.seed)).expect("packed cells end in their seed");
    let start = match first.start {
        Start::Config => Start::Config,
        Start::Flags(flags) => Start::Flags(without_seed(&flags)),
    };
    Cell { name: format!("{stem}-pack"), config: first.config, start, seeds: Some(seeds) }
}

/// The runs of the pack in `dir` (from its `pack.json`), None where `dir` is no pack's.
pub fn runs_of(dir: &Path) -> Option<Vec<std::path::PathBuf>> {
    if !dir.join(PACK_FILE).exists() {
        return None;
    }
    let names = cocrit_launch::pack::read_pack_file(dir).ok().flatten().unwrap_or_default();
    Some(names.iter().map(|n| dir.join(n)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    #[test]
    fn cells_that_differ_in_seed_alone_become_one_pack_and_the_others_stay_cells() {
        let grid = Grid::parse("name = \"t\"\nenvs = [\"hopper\"]\nalgos = [\"ddpg\", \"ddpg-cos\", \"d4pg\"]\nseeds = [0, 1, 2]\n", "t").unwrap();
        let cells = pack(grid.cells).unwrap();
        let names: Vec<&str> = cells.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["hopper-ddpg-pack", "hopper-ddpg-cos-pack", "hopper-d4pg-s0", "hopper-d4pg-s1", "hopper-d4pg-s2"], "D4PG does not pack");
        assert_eq!(cells[1].seeds, Some(vec![0, 1, 2]));
        assert_eq!((cells[1].config.run.algo.name(), cells[2].seeds.clone()), ("ddpg-cos", None));
        let plan = crate::plan::parse(
            "a-s0 --env hopper --algo ddpg --seed 0 --steps 50000\na-s1 --env hopper --algo ddpg --seed 1 --steps 50000\nb-s1 --env hopper --algo ddpg --seed 1 --steps 60000\n",
            "p",
            "p",
        )
        .unwrap();
        let cells = pack(plan.cells).unwrap();
        assert_eq!(cells.len(), 2, "b differs in more than its seed");
        assert_eq!((cells[0].name.as_str(), &cells[0].seeds), ("a-pack", &Some(vec![0, 1])));
        assert_eq!(cells[0].start, Start::Flags("--env hopper --algo ddpg --steps 50000".split(' ').map(String::from).collect()));
    }
}
