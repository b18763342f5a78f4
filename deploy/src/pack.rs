//! A pack launch: several runs of one shape (`--seeds`, `--sweep`) trained by one learner
//! process (`cocrit_learner::shell::pack`), each run with its own actors, evaluator and run dir
//! under one parent dir. This module turns the flags into the runs' configs and names, and
//! keeps the parent's `pack.json` (its runs, in pack order), which `--resume PARENT` reads.

use anyhow::{Context, Result, bail};
use cocrit_learner::algorithms::settings;
use cocrit_learner::shell::pack::PACKED_ALGORITHMS;
use cocrit_protocol::{Algo, RunConfig};
use std::path::Path;

/// The parent dir's list of its runs.
pub const PACK_FILE: &str = "pack.json";

/// The seeds of `--seeds`: a list (`0,1,4`), a range (`0-4`) or both (`0-2,7`), each seed once.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>> {
    let bad = |part: &str| anyhow::anyhow!("--seeds {text}: '{part}' is not a seed or a range of seeds; allowed: a list and ranges of non-negative integers, e.g. 0-4 or 0,2,5-7");
    let mut seeds = Vec::new();
    for part in text.split(',').map(str::trim) {
        let (first, last) = match part.split_once('-') {
            Some((a, b)) => (a.trim().parse::<u64>().map_err(|_| bad(part))?, b.trim().parse::<u64>().map_err(|_| bad(part))?),
            None => {
                let seed = part.parse::<u64>().map_err(|_| bad(part))?;
                (seed, seed)
            }
        };
        if last < first {
            bail!("--seeds {text}: the range {part} runs backwards; write it {last}-{first}");
        }
        for seed in first..=last {
            if seeds.contains(&seed) {
                bail!("--seeds {text}: seed {seed} is given twice");
            }
            seeds.push(seed);
        }
    }
    Ok(seeds)
}

/// `--sweep FIELD=V1,V2,...`: one float field of `[learner]`, `[actor]` or the algorithm's own
/// section, and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub section: String,
    pub key: String,
    pub values: Vec<f64>,
    /// The values as given (the runs' names).
    pub labels: Vec<String>,
}

impl Sweep {
    pub fn parse(text: &str) -> Result<Self> {
        let usage = "allowed: --sweep SECTION.FIELD=V1,V2,... e.g. --sweep ddpg.compat_lambda=0.1,0.3 or --sweep learner.critic_lr=1e-4,1e-3";
        let (field, values) = text.split_once('=').with_context(|| format!("--sweep {text}: no '='; {usage}"))?;
        let (section, key) = field.trim().split_once('.').with_context(|| format!("--sweep {text}: '{field}' names no section; {usage}"))?;
        let labels: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
        let values = labels
            .iter()
            .map(|v| v.parse::<f64>().ok().filter(|v| v.is_finite()).with_context(|| format!("--sweep {text}: '{v}' is not a finite number; {usage}")))
            .collect::<Result<Vec<_>>>()?;
        for (i, v) in values.iter().enumerate() {
            if values[..i].contains(v) {
                bail!("--sweep {text}: the value {v} is given twice");
            }
        }
        Ok(Self { section: section.into(), key: key.into(), values, labels })
    }

    /// The field as `section.key`.
    pub fn field(&self) -> String {
        format!("{}.{}", self.section, self.key)
    }

    /// `config` with the field set to `value`, checked: the field must be a float field of
    /// `[learner]`, `[actor]` or the algorithm's section (those change no tensor's shape), and
    /// the value one that field allows.
    pub fn apply(&self, config: &RunConfig, value: f64) -> Result<RunConfig> {
        let algo_section = config.run.algo.section();
        if !["learner", "actor", algo_section].contains(&self.section.as_str()) {
            bail!("--sweep {}: [{}] cannot be swept; allowed: a float field of [learner], [actor] or [{algo_section}] (the algorithm's section)", self.field(), self.section);
        }
        let mut table: toml::Table = toml::from_str(&config.to_toml()).context("the config as TOML")?;
        let section = table.get_mut(&self.section).and_then(toml::Value::as_table_mut).with_context(|| format!("--sweep {}: the config has no [{}]", self.field(), self.section))?;
        match section.get(&self.key) {
            Some(toml::Value::Float(_)) => {
                section.insert(self.key.clone(), toml::Value::Float(value));
            }
            Some(other) => bail!(
                "--sweep {}: it is a {} field; only float fields are swept (fields such as learner.hidden or learner.batch_size change the networks' or batches' shapes, which the runs of a pack share); the float fields of [{}]: {}",
                self.field(),
                other.type_str(),
                self.section,
                float_fields(section)
            ),
            None => bail!("--sweep {}: [{}] has no field `{}`; its float fields: {}", self.field(), self.section, self.key, float_fields(section)),
        }
        let text = toml::to_string(&table).context("the swept config as TOML")?;
        let mut swept = RunConfig::from_toml(&text, &format!("--sweep {}={value}", self.field()))?;
        // Computed again from the swept section.
        swept.acting = None;
        swept.validate().with_context(|| format!("--sweep {}={value}", self.field()))?;
        settings::resolve(swept).with_context(|| format!("--sweep {}={value}", self.field()))
    }
}

fn float_fields(section: &toml::Table) -> String {
    section.iter().filter(|(_, v)| v.is_float()).map(|(k, _)| k.as_str()).collect::<Vec<_>>().join(", ")
}

/// The runs of a pack from one base config, named as their run dirs under the parent: `s3`
/// for seed 3, `compat_lambda-0.3` for a sweep's value, `compat_lambda-0.3-s3` for both (every
/// seed for every value).
pub fn members(base: &RunConfig, seeds: Option<&[u64]>, sweep: Option<&Sweep>) -> Result<Vec<(String, RunConfig)>> {
    let algo = base.run.algo;
    if !PACKED_ALGORITHMS.contains(&algo) {
        bail!("--seeds and --sweep train a pack of runs in one learner, which {algo} does not do; allowed: --algo {}", PACKED_ALGORITHMS.map(Algo::name).join(", "));
    }
    let seeds: Vec<Option<u64>> = match seeds {
        Some(seeds) => seeds.iter().copied().map(Some).collect(),
        None => vec![None],
    };
    let values: Vec<Option<(f64, &str)>> = match sweep {
        Some(sweep) => sweep.values.iter().zip(&sweep.labels).map(|(v, l)| Some((*v, l.as_str()))).collect(),
        None => vec![None],
    };
    let mut members = Vec::new();
    for value in &values {
        for seed in &seeds {
            let mut config = match (sweep, value) {
                (Some(sweep), Some((value, _))) => sweep.apply(base, *value)?,
                _ => base.clone(),
            };
            let mut name = Vec::new();
            if let (Some(sweep), Some((_, label))) = (sweep, value) {
                name.push(format!("{}-{label}", sweep.key));
            }
            if let Some(seed) = seed {
                config.run.seed = *seed;
                name.push(format!("s{seed}"));
            }
            members.push((name.join("-"), config));
        }
    }
    if members.len() < 2 {
        bail!("a pack needs at least two runs: --seeds and --sweep give {} here", members.len());
    }
    Ok(members)
}

/// Whether the run in `run_dir` ran to its end: its summary.json says it completed.
pub fn completed(run_dir: &Path) -> bool {
    let summary = std::fs::read_to_string(run_dir.join("summary.json")).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    summary.is_some_and(|s| s["completed"].as_bool() == Some(true))
}

/// Writes the parent's list of its runs.
pub fn write_pack_file(parent: &Path, names: &[String]) -> Result<()> {
    let path = parent.join(PACK_FILE);
    std::fs::write(&path, serde_json::json!({ "runs": names }).to_string()).with_context(|| format!("writing {}", path.display()))
}

/// The runs of the pack in `parent`, in pack order; None where `parent` is no pack's dir.
pub fn read_pack_file(parent: &Path) -> Result<Option<Vec<String>>> {
    let path = parent.join(PACK_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => bail!("reading {}: {e}", path.display()),
    };
    #[derive(serde::Deserialize)]
    struct PackFile {
        runs: Vec<String>,
    }
    let file: PackFile = serde_json::from_str(&text).with_context(|| format!("{} is not a pack's list of runs ({{\"runs\": [NAME, ...]}})", path.display()))?;
    for name in &file.runs {
        if name.is_empty() || name.contains('/') || name.starts_with('.') {
            bail!("{}: '{name}' names no run dir of the pack", path.display());
        }
    }
    Ok(Some(file.runs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_lists_and_ranges_and_bad_ones_are_named() {
        assert_eq!(parse_seeds("0-4").unwrap(), vec![0, 1, 2, 3, 4]);
        assert_eq!(parse_seeds("3, 0-1,9").unwrap(), vec![3, 0, 1, 9]);
        for (bad, says) in [("0-x", "'0-x'"), ("4-2", "backwards"), ("1,1", "twice"), ("", "''"), ("-3", "'-3'")] {
            let e = parse_seeds(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("--seeds"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_sweep_sets_one_float_field_checked_and_refuses_shapes_and_unknown_fields() {
        let base = settings::resolve(RunConfig::default()).unwrap();
        let sweep = Sweep::parse("ddpg.compat_lambda=0.1, 0.5").unwrap();
        assert_eq!(sweep.values, vec![0.1, 0.5]);
        let swept = sweep.apply(&base, 0.5).unwrap();
        assert_eq!(swept.algorithm["compat_lambda"].as_float(), Some(0.5));
        assert_eq!(swept.learner, base.learner, "nothing else changes");
        let lr = Sweep::parse("learner.critic_lr=1e-4").unwrap().apply(&base, 1e-4).unwrap();
        assert_eq!(lr.learner.critic_lr, 1e-4);
        let e = Sweep::parse("ddpg.compat_lambda=3").unwrap().apply(&base, 3.0).unwrap_err();
        assert!(format!("{e:#}").contains("[0, 1]"), "{e:#}");
        let e = Sweep::parse("learner.hidden=64").unwrap().apply(&base, 64.0).unwrap_err().to_string();
        assert!(e.contains("integer field") && e.contains("shapes") && e.contains("critic_lr"), "{e}");
        let e = Sweep::parse("learner.lr=1").unwrap().apply(&base, 1.0).unwrap_err().to_string();
        assert!(e.contains("no field `lr`") && e.contains("actor_lr"), "{e}");
        let e = Sweep::parse("run.steps=1").unwrap().apply(&base, 1.0).unwrap_err().to_string();
        assert!(e.contains("[run] cannot be swept") && e.contains("[ddpg]"), "{e}");
        for bad in ["ddpg.compat_lambda", "compat_lambda=1", "ddpg.compat_lambda=x", "ddpg.compat_lambda=1,1"] {
            assert!(Sweep::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_packs_runs_are_named_by_value_and_seed_and_only_packing_algorithms_pack() {
        let base = settings::resolve(RunConfig::default()).unwrap();
        let sweep = Sweep::parse("ddpg.compat_lambda=0.1,0.3").unwrap();
        let runs = members(&base, Some(&[0, 1]), Some(&sweep)).unwrap();
        let names: Vec<&str> = runs.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["compat_lambda-0.1-s0", "compat_lambda-0.1-s1", "compat_lambda-0.3-s0", "compat_lambda-0.3-s1"]);
        assert_eq!((runs[3].1.run.seed, runs[3].1.algorithm["compat_lambda"].as_float()), (1, Some(0.3)));
        let seeds = members(&base, Some(&[4, 7]), None).unwrap();
        assert_eq!(seeds.iter().map(|(n, c)| (n.as_str(), c.run.seed)).collect::<Vec<_>>(), [("s4", 4), ("s7", 7)]);
        assert!(members(&base, Some(&[4]), None).unwrap_err().to_string().contains("at least two runs"));
        let mut d4pg = RunConfig::default();
        d4pg.run.algo = Algo::D4pg;
        let e = members(&settings::resolve(d4pg).unwrap(), Some(&[0, 1]), None).unwrap_err().to_string();
        assert!(e.contains("d4pg does not") && e.contains("ddpg-cos") && e.contains("td3") && e.contains("sac"), "{e}");
    }

    #[test]
    fn the_pack_file_lists_its_runs_and_a_bad_one_is_refused() {
        let dir = std::env::temp_dir().join(format!("cocrit-packfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(read_pack_file(&dir).unwrap(), None);
        write_pack_file(&dir, &["s0".into(), "s1".into()]).unwrap();
        assert_eq!(read_pack_file(&dir).unwrap(), Some(vec!["s0".to_string(), "s1".to_string()]));
        std::fs::write(dir.join(PACK_FILE), r#"{"runs": ["../x"]}"#).unwrap();
        assert!(read_pack_file(&dir).unwrap_err().to_string().contains("names no run dir"));
        std::fs::write(dir.join(PACK_FILE), "[1,").unwrap();
        assert!(read_pack_file(&dir).unwrap_err().to_string().contains("not a pack's list"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
