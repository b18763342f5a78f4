//! Grid files: every (env, algo, variant, seed) cell of an experiment, each a whole run config.
//!
//! ```toml
//! name = "fig12-ablation"                     # runs go to RUNS_ROOT/<name>/<cell>
//! envs = ["half_cheetah"]
//! algos = ["ddpg", "ddpg-c", "ddpg-os", "ddpg-cos"]
//! seeds = [0, 1, 2]
//! [config.run]                                # every cell's overrides of the default config
//! steps = 2_000_000
//! [env_config.inverted_pendulum_swingup.d4pg]  # optional: one env's cells' overrides
//! v_min = -25.0
//! [[variants]]                                # optional: the cells once per variant, its
//! name = "lambda-0.1"                         # overrides on top (the name joins the cell's)
//! config.ddpg.compat_lambda = 0.1
//! ```
//!
//! A cell's config is the default `RunConfig` with the grid's `config`, then its env's
//! `env_config`, then its variant's, then its env, algo and seed, parsed and validated as a
//! config file is (the algorithm's section by the algorithm): an unknown field, a wrong type or
//! a value out of range is refused with the cell and the field named. An algorithm's section
//! (`[ddpg]`, `[d4pg]`, ...) applies to that algorithm's cells only.

use anyhow::{Context, Result, bail};
use cocrit_learner::algorithms::settings;
use cocrit_learner::config_file;
use cocrit_protocol::{Algo, RunConfig};
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    name: String,
    envs: Vec<String>,
    algos: Vec<String>,
    seeds: Vec<u64>,
    #[serde(default)]
    config: toml::Table,
    #[serde(default)]
    env_config: toml::Table,
    #[serde(default)]
    variants: Vec<VariantFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct VariantFile {
    name: String,
    #[serde(default)]
    config: toml::Table,
}

/// One run of a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// `<env>-<algo>[-<variant>]-s<seed>` (a plan's cells: the line's first word): its run dir's name.
    pub name: String,
    /// Its whole config: what the grid's checks and a cluster task's size are made from.
    pub config: RunConfig,
    /// How the launcher is told the config of its first start.
    pub start: Start,
    /// A pack's seeds (`--pack`): the cell is one launch of these seeds in one learner, its run
    /// dir their parent (`packing`); None for a run.
    pub seeds: Option<Vec<u64>>,
}

impl Cell {
    /// Runs the cell's launch trains.
    pub fn runs(&self) -> usize {
        self.seeds.as_ref().map_or(1, Vec::len)
    }
}

/// How a cell's first start gives the launcher its config.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// The whole config, written to `RUNS_ROOT/<grid>/.cells/<cell>.toml` (a grid file's cells).
    Config,
    /// The launcher's own flags, as a plan file's line gives them: what a frozen build of an
    /// earlier version (`COCRIT_LAUNCH`) still reads.
    Flags(Vec<String>),
}

/// A parsed grid: its name and its cells, in file order (envs, then algos, variants, seeds).
#[derive(Debug)]
pub struct Grid {
    pub name: String,
    pub cells: Vec<Cell>,
}

/// Whether `name` is usable as a file name: 1 to 64 of a-z, A-Z, 0-9, `-`, `_` and `.`.
pub fn plain(name: &str) -> bool {
    (1..=64).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b)) && !name.starts_with('.')
}

/// Writes `overrides` into `base`, table by table.
fn merge(base: &mut toml::Table, overrides: &toml::Table) {
    for (key, value) in overrides {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(over)) => merge(inner, over),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

impl Grid {
    /// A grid file, or a plan file (`.plan`, `crate::plan`).
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading grid {}", path.display()))?;
        if path.extension().is_some_and(|e| e == "plan") {
            let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
            return crate::plan::parse(&text, name, &path.display().to_string());
        }
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a grid file's text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let file: GridFile = toml::from_str(text).map_err(|e| anyhow::anyhow!("grid {origin}: {e}"))?;
        if !plain(&file.name) {
            bail!("grid {origin}: name {:?} is not allowed; allowed: 1 to 64 of a-z, A-Z, 0-9, '-', '_', '.'", file.name);
        }
        for (what, empty) in [("envs", file.envs.is_empty()), ("algos", file.algos.is_empty()), ("seeds", file.seeds.is_empty())] {
            if empty {
                bail!("grid {origin}: `{what}` is empty; allowed: a list of at least one");
            }
        }
        for env in &file.envs {
            cocrit_envs::spec(env).map_err(|e| anyhow::anyhow!("grid {origin}: envs: {e}"))?;
        }
        for (env, overrides) in &file.env_config {
            if !file.envs.contains(env) || !overrides.is_table() {
                bail!("grid {origin}: env_config.{env} is not allowed; allowed: a table for one of the grid's envs ({})", file.envs.join(", "));
            }
        }
        let algos = file.algos.iter().map(|a| Algo::parse(a).map_err(|e| anyhow::anyhow!("grid {origin}: algos: {e}"))).collect::<Result<Vec<_>>>()?;
        let mut variant_names = Vec::new();
        for v in &file.variants {
            if !plain(&v.name) || variant_names.contains(&v.name.as_str()) {
                bail!("grid {origin}: variant name {:?} is not allowed; allowed: a plain name (a-z, 0-9, '-', '_', '.'), each once", v.name);
            }
            variant_names.push(v.name.as_str());
        }
        let no_variant = [VariantFile { name: String::new(), config: toml::Table::new() }];
        let variants = if file.variants.is_empty() { &no_variant[..] } else { &file.variants[..] };
        let default = match toml::Value::try_from(RunConfig::default()) {
            Ok(toml::Value::Table(t)) => t,
            _ => unreachable!("the default config serializes as a table"),
        };
        let mut cells = Vec::new();
        for env in &file.envs {
            for algo in &algos {
                for variant in variants {
                    for &seed in &file.seeds {
                        let suffix = if variant.name.is_empty() { String::new() } else { format!("-{}", variant.name) };
                        let name = format!("{env}-{algo}{suffix}-s{seed}");
                        let mut table = default.clone();
                        merge(&mut table, &file.config);
                        if let Some(toml::Value::Table(overrides)) = file.env_config.get(env) {
                            merge(&mut table, overrides);
                        }
                        merge(&mut table, &variant.config);
                        let run = toml::Table::from_iter([("env".to_string(), toml::Value::from(env.as_str())), ("algo".into(), algo.name().into()), ("seed".into(), toml::Value::Integer(seed as i64))]);
                        merge(&mut table, &toml::Table::from_iter([("run".to_string(), toml::Value::Table(run))]));
                        for other in Algo::ALL.map(Algo::section).into_iter().filter(|s| *s != algo.section()) {
                            table.remove(other);
                        }
                        let origin = format!("grid {origin}, cell {name}");
                        let config = config_file::from_toml(&toml::to_string(&table).expect("a table serializes"), &origin).map_err(|e| anyhow::anyhow!("{e}"))?.config;
                        config.validate().map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
                        settings::resolve(config.clone()).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
                        cells.push(Cell { name, config, start: Start::Config, seeds: None });
                    }
                }
            }
        }
        Ok(Self { name: file.name, cells })
    }
}

/// Scales a cell down (or up) to `budget` env steps: its steps, and in proportion its
/// evaluation, warm-up, logging and checkpoint cadences (the algorithms' own settings stay).
pub fn with_budget(config: &RunConfig, budget: u64) -> RunConfig {
    let mut c = config.clone();
    let factor = budget as f64 / config.run.steps as f64;
    let scaled = |v: u64| ((v as f64 * factor).round() as u64).max(1);
    c.run.steps = budget;
    c.run.eval_every = scaled(config.run.eval_every);
    c.run.warmup = ((config.run.warmup as f64 * factor).round() as u64).min(budget.saturating_sub(1));
    c.learner.log_every = scaled(config.learner.log_every);
    c.learner.checkpoint_every = scaled(config.learner.checkpoint_every);
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
name = "ablation"
envs = ["half_cheetah", "inverted_pendulum_swingup"]
algos = ["ddpg", "ddpg-cos"]
seeds = [0, 1]
[config.run]
steps = 200000
eval_every = 10000
[env_config.inverted_pendulum_swingup.run]
eval_episodes = 3
[[variants]]
name = "lambda-0.1"
config.ddpg.compat_lambda = 0.1
[[variants]]
name = "lambda-1"
config.ddpg.compat_lambda = 1.0
"#;

    /// `[ddpg]`'s compat_lambda of a cell.
    fn lambda(config: &RunConfig) -> f64 {
        config.algorithm["compat_lambda"].as_float().unwrap()
    }

    #[test]
    fn cells_cross_envs_algos_variants_and_seeds_with_their_overrides() {
        let grid = Grid::parse(GRID, "g.toml").unwrap();
        assert_eq!(grid.name, "ablation");
        assert_eq!(grid.cells.len(), 2 * 2 * 2 * 2);
        let first = &grid.cells[0];
        assert_eq!(first.name, "half_cheetah-ddpg-lambda-0.1-s0");
        assert_eq!((first.config.run.env.as_str(), first.config.run.algo, first.config.run.seed), ("half_cheetah", Algo::Ddpg, 0));
        assert_eq!((first.config.run.steps, lambda(&first.config)), (200_000, 0.1));
        let last = grid.cells.last().unwrap();
        assert_eq!(last.name, "inverted_pendulum_swingup-ddpg-cos-lambda-1-s1");
        assert_eq!((lambda(&last.config), last.config.learner.hidden), (1.0, 256), "the rest stays the default");
        assert_eq!((first.config.run.eval_episodes, last.config.run.eval_episodes), (10, 3), "one env's overrides");
        let plain = Grid::parse("name = \"t\"\nenvs = [\"hopper\"]\nalgos = [\"td3\"]\nseeds = [4]\n", "t.toml").unwrap();
        assert_eq!(plain.cells.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["hopper-td3-s4"]);
    }

    #[test]
    fn a_former_grid_with_the_compatible_critic_in_learner_still_parses() {
        let former = Grid::parse(&GRID.replace("config.ddpg.", "config.learner."), "g.toml").unwrap();
        assert_eq!(former.cells.iter().map(|c| lambda(&c.config)).collect::<Vec<_>>(), Grid::parse(GRID, "g.toml").unwrap().cells.iter().map(|c| lambda(&c.config)).collect::<Vec<_>>());
    }

    #[test]
    fn errors_name_the_grid_the_cell_and_the_field() {
        let cases = [
            (GRID.replace("\"half_cheetah\",", "\"cheetah\","), vec!["g.toml", "envs", "cheetah", "half_cheetah"]),
            (GRID.replace("\"ddpg-cos\"", "\"ppo9\""), vec!["algos", "ppo9", "td3"]),
            (GRID.replace("compat_lambda = 1.0", "compat_lambda = 1.5"), vec!["cell half_cheetah-ddpg-lambda-1-s0", "ddpg.compat_lambda", "[0, 1]"]),
            (GRID.replace("compat_lambda = 0.1", "compat_lambada = 0.1"), vec!["cell half_cheetah-ddpg-lambda-0.1-s0", "compat_lambada"]),
            (GRID.replace("eval_every = 10000", "eval_every = \"often\""), vec!["cell", "eval_every"]),
            (GRID.replace("seeds = [0, 1]", "seeds = []"), vec!["`seeds` is empty"]),
            (GRID.replace("name = \"ablation\"", "name = \"../x\""), vec!["name \"../x\""]),
            (GRID.replace("name = \"lambda-1\"", "name = \"lambda-0.1\""), vec!["variant name \"lambda-0.1\"", "each once"]),
            (format!("{GRID}\nbudget = 3\n"), vec!["g.toml", "budget"]),
            (GRID.replace("[env_config.inverted_pendulum_swingup.run]", "[env_config.hopper.run]"), vec!["env_config.hopper", "half_cheetah, inverted_pendulum_swingup"]),
        ];
        for (text, needles) in cases {
            let e = format!("{:#}", Grid::parse(&text, "g.toml").unwrap_err());
            for needle in needles {
                assert!(e.contains(needle), "{needle:?} not in: {e}");
            }
        }
    }

    #[test]
    fn every_shipped_grid_parses_into_valid_cells() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("grids");
        let mut counts = std::collections::BTreeMap::new();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let grid = Grid::from_file(&path).unwrap_or_else(|e| panic!("{e:#}"));
            assert_eq!(path.file_stem().unwrap().to_str().unwrap(), grid.name, "a grid is named as its file");
            counts.insert(grid.name, grid.cells.len());
        }
        let expected = [("fig10-f", 15), ("fig12-ablation", 12), ("fig13-learning-rates", 12), ("fig3-random-policy", 6), ("fig4-critic-steps", 12), ("fig9-lambda", 15), ("table1", 189)];
        assert_eq!(counts, expected.map(|(n, c)| (n.to_string(), c)).into_iter().collect());
        let table = Grid::from_file(&dir.join("table1.toml")).unwrap();
        let swingup_d4pg = table.cells.iter().find(|c| c.name == "inverted_pendulum_swingup-d4pg-s0").unwrap();
        assert_eq!((swingup_d4pg.config.algorithm["v_min"].as_float(), swingup_d4pg.config.run.steps), (Some(-25.0), 2_000_000));
        let swingup_ddpg = table.cells.iter().find(|c| c.name == "inverted_pendulum_swingup-ddpg-s0").unwrap();
        assert!(swingup_ddpg.config.algorithm.is_empty(), "[d4pg] applies to the d4pg cells only");
    }

    #[test]
    fn a_budget_scales_steps_and_cadences_but_not_the_algorithms_settings() {
        let grid = Grid::parse(GRID, "g.toml").unwrap();
        let c = with_budget(&grid.cells[0].config, 20_000);
        assert_eq!((c.run.steps, c.run.eval_every, c.run.warmup, c.learner.log_every, c.learner.checkpoint_every), (20_000, 1000, 1000, 100, 10_000));
        assert_eq!((c.algorithm.get("baseline_every"), lambda(&c)), (None, 0.1), "the section as the grid gave it");
        c.validate().unwrap();
        let tiny = with_budget(&grid.cells[0].config, 3);
        assert_eq!((tiny.run.steps, tiny.run.eval_every, tiny.run.warmup), (3, 1, 0));
        tiny.validate().unwrap();
    }
}
