//! Config files as users and older run dirs have them: today's format, and the one of cocrit
//! before each algorithm owned its section, when `[learner]` held the compatible critic's four
//! settings and every run dir's config.toml held every algorithm's section. [`load`] reads both,
//! turning the older into today's and saying what it moved or dropped; nothing of what applied
//! to the run is lost.

use crate::algorithms::ddpg::config::DdpgConfig;
use cocrit_protocol::{Algo, ConfigError, RunConfig};
use std::path::Path;

/// A config read from a file, with the changes made to bring it to today's format.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    pub config: RunConfig,
    /// One line per field or section moved or dropped; empty for a file in today's format.
    pub changes: Vec<String>,
}

/// Reads the config file at `path`.
pub fn load(path: &Path) -> Result<Loaded, ConfigError> {
    load_as(path, None)
}

/// Reads the config file at `path` for a run of `algo` where given (a `--algo` flag over the
/// file's `run.algo`: the file's sections are read as that algorithm's).
pub fn load_as(path: &Path, algo: Option<Algo>) -> Result<Loaded, ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Parse { path: origin.clone(), message: format!("reading it: {e}") })?;
    parse(&text, &origin, algo)
}

/// Settings added since this format's first version: a run dir's config written before them
/// lacks them by right (they take their defaults).
const ADDED_SINCE: [&str; 1] = ["run.tensorboard"];

/// Reads a run dir's `config.toml`, which the launcher wrote with every setting it resolved: one
/// that lacks any (empty, truncated, or a line deleted) is refused with the missing ones named,
/// rather than run with defaults on top of the run's checkpoint. A file of the former format is
/// held to the settings that name the run (`run.env`, `run.algo`, `run.steps`, `run.seed`), since
/// settings added since then are missing from it by right.
pub fn load_run_dir(path: &Path) -> Result<Loaded, ConfigError> {
    let loaded = load(path)?;
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Parse { path: path.display().to_string(), message: format!("reading it: {e}") })?;
    let given: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Parse { path: path.display().to_string(), message: e.to_string() })?;
    // Every setting the launcher writes: the algorithm's section and `[acting]` completed.
    let mut resolved = loaded.config.clone();
    resolved.acting = None;
    let resolved = crate::algorithms::settings::resolve(resolved).map_err(|e| ConfigError::Parse { path: path.display().to_string(), message: format!("{e:#}") })?;
    let written: toml::Table = resolved.to_toml().parse().expect("a RunConfig's TOML parses");
    let mut missing = Vec::new();
    if loaded.changes.is_empty() {
        missing_keys(&written, &given, "", &mut missing);
        missing.retain(|key| !ADDED_SINCE.contains(&key.as_str()));
    } else {
        missing.extend(["env", "algo", "steps", "seed"].into_iter().filter(|k| given.get("run").and_then(|r| r.get(*k)).is_none()).map(|k| format!("run.{k}")));
    }
    if missing.is_empty() {
        return Ok(loaded);
    }
    let shown = missing.iter().take(6).cloned().collect::<Vec<_>>().join(", ");
    let more = if missing.len() > 6 { format!(" and {} more", missing.len() - 6) } else { String::new() };
    Err(ConfigError::Parse {
        path: path.display().to_string(),
        message: format!(
            "lacks {shown}{more} ({} of the settings the launcher wrote): this run dir's config is empty, truncated or cut short by hand, and resuming with defaults in their place would change the run. Restore the file (config.toml.orig beside it, if the launcher kept one, or a copy), or start a new run",
            missing.len()
        ),
    })
}

/// The dotted keys of `written` that `given` lacks.
fn missing_keys(written: &toml::Table, given: &toml::Table, prefix: &str, missing: &mut Vec<String>) {
    for (key, value) in written {
        let dotted = format!("{prefix}{key}");
        match (value, given.get(key)) {
            (toml::Value::Table(inner), Some(toml::Value::Table(theirs))) => missing_keys(inner, theirs, &format!("{dotted}."), missing),
            (toml::Value::Table(inner), None) => missing_keys(inner, &toml::Table::new(), &format!("{dotted}."), missing),
            (_, None) => missing.push(dotted),
            _ => {}
        }
    }
}

/// Parses config text; `origin` names the file in error messages.
pub fn from_toml(text: &str, origin: &str) -> Result<Loaded, ConfigError> {
    parse(text, origin, None)
}

fn parse(text: &str, origin: &str, algo: Option<Algo>) -> Result<Loaded, ConfigError> {
    let refused = |message: String| ConfigError::Parse { path: origin.to_string(), message };
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| refused(e.to_string()))?;
    if let Some(algo) = algo {
        let run = table.entry("run").or_insert_with(|| toml::Value::Table(toml::Table::new()));
        run.as_table_mut().ok_or_else(|| refused("`run` must be a section ([run])".into()))?.insert("algo".into(), algo.name().into());
    }
    let changes = upgrade(&mut table).map_err(refused)?;
    let text = toml::to_string(&table).map_err(|e| refused(e.to_string()))?;
    Ok(Loaded { config: RunConfig::from_toml(&text, origin)?, changes })
}

/// The sections every run dir's config.toml held before the algorithms owned theirs.
const FORMER_SECTIONS: [&str; 5] = ["td3", "sac", "d4pg", "ppo", "a2c"];

/// Brings a config table of the former format to today's: `[learner]`'s compatible critic
/// settings move to `[ddpg]` (or are dropped where the algorithm has no compatible critic: they
/// never applied to it), and a former run dir's sections of the other algorithms are dropped
/// (they never applied either). Returns what changed; an error where a setting is given twice.
pub fn upgrade(table: &mut toml::Table) -> Result<Vec<String>, String> {
    let algo = match table.get("run").and_then(|r| r.get("algo")).and_then(toml::Value::as_str) {
        Some(name) => match Algo::parse(name) {
            Ok(algo) => algo,
            // Left for the parser, which names what is allowed.
            Err(_) => return Ok(Vec::new()),
        },
        None => RunConfig::default().run.algo,
    };
    let own = algo.section();
    let mut changes = Vec::new();
    let ddpg_fields: Vec<String> = toml::Table::try_from(DdpgConfig::default()).expect("DdpgConfig serializes").keys().cloned().collect();
    let moved: Vec<(String, toml::Value)> = match table.get_mut("learner").and_then(toml::Value::as_table_mut) {
        Some(learner) => ddpg_fields.iter().filter_map(|f| learner.remove(f).map(|v| (f.clone(), v))).collect(),
        None => Vec::new(),
    };
    for (field, value) in moved {
        if own != "ddpg" {
            changes.push(format!("dropped learner.{field} (a compatible critic setting: algo = {algo} has none)"));
            continue;
        }
        let section = table.entry("ddpg").or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let section = section.as_table_mut().ok_or("`ddpg` must be a section ([ddpg])")?;
        if section.contains_key(&field) {
            return Err(format!("learner.{field} and ddpg.{field} both given: keep ddpg.{field} only (the compatible critic's settings are [ddpg]'s)"));
        }
        section.insert(field.clone(), value);
        changes.push(format!("moved learner.{field} to ddpg.{field}"));
    }
    if FORMER_SECTIONS.iter().all(|s| table.contains_key(*s)) {
        for section in FORMER_SECTIONS.into_iter().filter(|s| *s != own) {
            table.remove(section);
            changes.push(format!("dropped [{section}] (a former run config held every algorithm's section; algo = {algo} reads [{own}] only)"));
        }
    }
    Ok(changes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::settings::AlgorithmSettings;

    /// A run dir's config.toml as the launcher wrote it before the algorithms owned their
    /// sections (abridged to the fields that moved; the rest is unchanged).
    const FORMER_RUN_CONFIG: &str = "[run]\nenv = \"hopper\"\nalgo = \"ALGO\"\nseed = 3\n\n[learner]\nhidden = 64\ncompat_lambda = 0.4\nbaseline_every = 500\nenergy_reduction = \"mean\"\nwarmup_rows_in_baseline = true\ncheckpoint_every = 100000\n\n[actor]\nnoise_sigma = 0.2\n\n[td3]\npolicy_delay = 3\n\n[sac]\nalpha_lr = 0.001\n\n[d4pg]\nn_step = 3\n\n[ppo]\nepochs = 4\n\n[a2c]\nsegment_steps = 8\n";

    fn former(algo: &str) -> Loaded {
        from_toml(&FORMER_RUN_CONFIG.replace("ALGO", algo), "config.toml").unwrap()
    }

    #[test]
    fn a_former_run_config_loads_with_every_setting_that_applied_and_says_what_changed() {
        let cos = former("ddpg-cos");
        let AlgorithmSettings::Ddpg(c) = AlgorithmSettings::of(&cos.config).unwrap() else { panic!("ddpg") };
        assert_eq!((c.compat_lambda, c.baseline_every, c.warmup_rows_in_baseline), (0.4, 500, true));
        assert_eq!(format!("{:?}", c.energy_reduction), "Mean");
        assert_eq!((cos.config.run.seed, cos.config.learner.hidden, cos.config.actor.noise_sigma), (3, 64, 0.2), "the rest as it was");
        assert_eq!(cos.changes.iter().filter(|c| c.starts_with("moved learner.")).count(), 4, "{:?}", cos.changes);
        assert_eq!(cos.changes.iter().filter(|c| c.starts_with("dropped [")).count(), 5, "{:?}", cos.changes);
        let td3 = former("td3");
        assert_eq!(AlgorithmSettings::of(&td3.config).unwrap(), AlgorithmSettings::Td3(crate::algorithms::td3::config::Td3Config { policy_delay: 3, ..Default::default() }));
        assert!(td3.changes.iter().any(|c| c.contains("dropped learner.compat_lambda")) && td3.changes.iter().any(|c| c.contains("dropped [sac]")), "{:?}", td3.changes);
        let d4pg = former("d4pg");
        assert_eq!(AlgorithmSettings::of(&d4pg.config).unwrap().acting().n_step, 3, "[d4pg] kept for D4PG");
        let ppo = former("ppo");
        assert_eq!(AlgorithmSettings::of(&ppo.config).unwrap().acting().segment_steps, 2048, "[ppo] kept, [a2c] dropped");
    }

    #[test]
    fn a_former_user_config_with_the_compatible_critic_in_learner_still_loads() {
        let loaded = from_toml("[learner]\ncompat_lambda = 0.1\n", "lambda-0.1.toml").unwrap();
        let AlgorithmSettings::Ddpg(c) = AlgorithmSettings::of(&loaded.config).unwrap() else { panic!("ddpg") };
        assert_eq!(c.compat_lambda, 0.1);
        assert_eq!(loaded.changes, ["moved learner.compat_lambda to ddpg.compat_lambda"]);
    }

    #[test]
    fn todays_format_loads_unchanged_and_what_is_wrong_is_refused_with_the_fix_named() {
        let today = from_toml("[run]\nalgo = \"sac\"\n[sac]\nalpha_lr = 0.0\n", "x").unwrap();
        assert!(today.changes.is_empty());
        assert_eq!(today.config, RunConfig::from_toml("[run]\nalgo = \"sac\"\n[sac]\nalpha_lr = 0.0\n", "x").unwrap());
        let e = from_toml("[learner]\ncompat_lambda = 0.1\n[ddpg]\ncompat_lambda = 0.2\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("cfg.toml") && e.contains("both given") && e.contains("keep ddpg.compat_lambda"), "{e}");
        let e = from_toml("[run]\nalgo = \"td3\"\n[sac]\nalpha_lr = 0.0\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("[sac] is another algorithm's section"), "a stray section of today's format is refused: {e}");
        let e = from_toml("[run\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("cfg.toml"), "{e}");
        let e = load(Path::new("/no/such/config.toml")).unwrap_err().to_string();
        assert!(e.contains("/no/such/config.toml") && e.contains("reading it"), "{e}");
    }

    #[test]
    fn a_run_dirs_config_that_lacks_a_setting_is_refused_with_the_missing_ones_named() {
        let dir = std::env::temp_dir().join(format!("cocrit-config-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("config.toml");
        let complete = crate::algorithms::settings::resolve(RunConfig::default()).unwrap().to_toml();
        std::fs::write(&path, &complete).unwrap();
        assert_eq!(load_run_dir(&path).unwrap().config.to_toml(), complete);
        std::fs::write(&path, "").unwrap();
        let e = load_run_dir(&path).unwrap_err().to_string();
        assert!(e.contains("config.toml") && e.contains("lacks acting.") && e.contains(" more (") && e.contains("empty, truncated"), "{e}");
        let without_section = &complete[..complete.find("[ddpg]").unwrap()];
        std::fs::write(&path, without_section).unwrap();
        let e = load_run_dir(&path).unwrap_err().to_string();
        assert!(e.contains("lacks ddpg.baseline_every"), "the algorithm's section, written last, is missed too: {e}");
        let cut = &complete[..complete.find("[actor]").unwrap()];
        std::fs::write(&path, cut).unwrap();
        let e = load_run_dir(&path).unwrap_err().to_string();
        assert!(e.contains("actor.batch_rows") && !e.contains("run.env"), "a file cut short lacks what came after the cut: {e}");
        std::fs::write(&path, complete.replace("hidden = 256\n", "")).unwrap();
        let e = load_run_dir(&path).unwrap_err().to_string();
        assert!(e.contains("lacks learner.hidden (1 of"), "{e}");
        // A former run dir's config is held to the settings that name the run.
        std::fs::write(&path, FORMER_RUN_CONFIG.replace("ALGO", "ddpg")).unwrap();
        let e = load_run_dir(&path).unwrap_err().to_string();
        assert!(e.contains("lacks run.steps (1 of"), "{e}");
        std::fs::write(&path, FORMER_RUN_CONFIG.replace("ALGO", "ddpg").replace("seed = 3", "seed = 3\nsteps = 50000")).unwrap();
        load_run_dir(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
