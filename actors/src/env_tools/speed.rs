//! `deploy/env.sh bench`: single-thread env steps per second (random actions, resets
//! included) of ours and, side by side in the same run, of PyBullet 3.2.7's same env, measured
//! by `deploy/bench/pybullet_counterparts.py` in a throwaway venv that `deploy/env.sh` prepares.
//! PyBullet is never a build or test dependency: it is only ever a child process here.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Steps between two looks at the clock.
const CLOCK_EVERY: usize = 64;

/// Steps per second of env `env_name` on this thread over about `seconds` of wall time.
pub fn our_steps_per_second(env_name: &str, seconds: f64) -> anyhow::Result<f64> {
    let mut env = cocrit_envs::make(env_name)?;
    let spec = env.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; spec.act_dim];
    let mut episode_seed = 0;
    env.reset(episode_seed, &mut obs)?;
    let start = Instant::now();
    let mut steps = 0usize;
    loop {
        for _ in 0..CLOCK_EVERY {
            action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
            let outcome = env.step(&action, &mut obs)?;
            if outcome.terminated || outcome.truncated {
                episode_seed += 1;
                env.reset(episode_seed, &mut obs)?;
            }
        }
        steps += CLOCK_EVERY;
        let elapsed = start.elapsed().as_secs_f64();
        if elapsed >= seconds {
            return Ok(steps as f64 / elapsed);
        }
    }
}

/// How to run PyBullet's side: the venv's interpreter and our measuring script.
#[derive(Debug, Clone)]
pub struct PybulletRunner {
    pub python: PathBuf,
    pub script: PathBuf,
}

impl PybulletRunner {
    /// Steps per second of PyBullet's counterpart of `env_name`, measured the same way.
    pub fn steps_per_second(&self, env_name: &str, seconds: f64) -> anyhow::Result<f64> {
        let output = Command::new(&self.python)
            .arg(&self.script)
            .args(["speed", "--env", env_name, "--seconds", &seconds.to_string()])
            .output()
            .with_context(|| format!("running {} {}", self.python.display(), self.script.display()))?;
        if !output.status.success() {
            bail!("PyBullet {env_name}: {}", String::from_utf8_lossy(&output.stderr).trim());
        }
        // PyBullet prints its own lines on stdout before ours.
        let stdout = String::from_utf8_lossy(&output.stdout);
        let reply_line = stdout.lines().rev().find(|line| line.starts_with('{')).unwrap_or_default();
        let reply: serde_json::Value = serde_json::from_str(reply_line)
            .with_context(|| format!("PyBullet {env_name}: no JSON reply in {stdout:?}"))?;
        reply["steps_per_s"].as_f64().with_context(|| format!("PyBullet {env_name}: no steps_per_s in {reply}"))
    }
}

/// One row of the speed table.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedRow {
    pub env: String,
    pub ours: f64,
    /// PyBullet's, where it was measured and succeeded.
    pub pybullet: Option<f64>,
}

/// Measures every env of `env_names`, PyBullet's right after ours for each when `pybullet` is
/// given, so that both see the same machine load. A failing PyBullet env is reported on stderr
/// and left blank.
pub fn measure(env_names: &[&str], seconds: f64, pybullet: Option<&PybulletRunner>) -> anyhow::Result<Vec<SpeedRow>> {
    env_names
        .iter()
        .map(|&env| {
            let ours = our_steps_per_second(env, seconds)?;
            let pybullet = pybullet.and_then(|runner| {
                runner.steps_per_second(env, seconds).map_err(|error| eprintln!("bench: {error:#}")).ok()
            });
            Ok(SpeedRow { env: env.to_string(), ours, pybullet })
        })
        .collect()
}

/// The rows as a markdown table, with PyBullet's columns when `with_pybullet`.
pub fn speed_table(rows: &[SpeedRow], with_pybullet: bool) -> String {
    let mut table = String::new();
    if with_pybullet {
        table.push_str("| env | ours (steps/s) | PyBullet 3.2.7 (steps/s) | ours / PyBullet |\n|---|---:|---:|---:|\n");
    } else {
        table.push_str("| env | ours (steps/s) |\n|---|---:|\n");
    }
    for row in rows {
        let ours = thousands(row.ours);
        if with_pybullet {
            let (theirs, ratio) = match row.pybullet {
                Some(theirs) => (thousands(theirs), format!("{:.2}", row.ours / theirs)),
                None => ("n/a".to_string(), "n/a".to_string()),
            };
            table += &format!("| {} | {ours} | {theirs} | {ratio} |\n", row.env);
        } else {
            table += &format!("| {} | {ours} |\n", row.env);
        }
    }
    table
}

/// `value` rounded, with comma thousands separators (12,345).
fn thousands(value: f64) -> String {
    cocrit_protocol::logging::thousands(value.round() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_a_positive_rate_and_formats_the_table() {
        let rate = our_steps_per_second("inverted_pendulum_swingup", 0.05).expect("measures");
        assert!(rate > 0.0);
        let rows = [
            SpeedRow { env: "hopper".into(), ours: 12345.4, pybullet: Some(4357.0) },
            SpeedRow { env: "kuka".into(), ours: 999.0, pybullet: None },
        ];
        let table = speed_table(&rows, true);
        assert!(table.contains("| hopper | 12,345 | 4,357 | 2.83 |"), "{table}");
        assert!(table.contains("| kuka | 999 | n/a | n/a |"), "{table}");
        assert_eq!(speed_table(&rows[..1], false).lines().nth(2), Some("| hopper | 12,345 |"));
    }
}
