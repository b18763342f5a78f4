//! `cocrit-env` (run it as `deploy/env.sh`): the environment commands. `list` the registry,
//! `rollout` episodes as JSON lines, `render` an episode to a GIF, `bench` steps per second
//! (beside PyBullet 3.2.7 with `--with-pybullet`), `replay` a recorded PyBullet episode open-loop,
//! `act`: a trained actor's actions for given observations.
//! The work is in `cocrit_actors::env_tools`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use cocrit_actors::env_tools::render::{RenderSettings, render_episode};
use cocrit_actors::env_tools::speed::{PybulletRunner, measure, speed_table};
use cocrit_actors::env_tools::{PolicyChoice, listing, rollout, trajectory};

/// Where `deploy/env.sh` puts the interpreter of its throwaway PyBullet venv.
const PYBULLET_PYTHON_VAR: &str = "COCRIT_PYBULLET_PYTHON";

#[derive(Parser, Debug)]
#[command(about = "The cocrit environments: list, roll out, render, benchmark")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Every environment with its observation and action sizes and episode limit.
    List,
    /// Episodes under a policy, one JSON line each; episode k resets with seed S + k.
    Rollout {
        #[arg(long)]
        env: String,
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// `random`, `zero`, or a run dir (its trained actor, acting without noise).
        #[arg(long, default_value = "random")]
        policy: PolicyChoice,
        /// Walkers: start one episode from each recorded state of this file (a reference
        /// policy's pybullet.json, or rollout JSON lines) instead of --episodes seeded resets.
        #[arg(long)]
        initial_states: Option<PathBuf>,
    },
    /// Replays a recorded PyBullet walker episode open-loop on ours (same state, same actions)
    /// and prints, as one JSON object, how many steps each quantity stays within tolerance.
    Replay {
        /// The trajectory file (`deploy/bench/reference_policies.sh record-trajectory`).
        #[arg(long)]
        trajectory: PathBuf,
        /// Also print every step, ours beside PyBullet's.
        #[arg(long)]
        per_step: bool,
    },
    /// One episode drawn to an animated GIF.
    Render {
        #[arg(long)]
        env: String,
        /// `random`, `zero`, or a run dir (its trained actor, acting without noise).
        #[arg(long, default_value = "random")]
        policy: PolicyChoice,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stop after this many steps (default: the env's episode limit).
        #[arg(long)]
        steps: Option<usize>,
        /// The GIF to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// A run's trained actor acting without noise (mu(s), SAC's tanh(mean), a Gaussian's clipped
    /// mean), as the actors and the evaluator act: one observation a line on stdin (a JSON array
    /// of numbers), its action a line on stdout.
    Act {
        /// The run dir.
        #[arg(long)]
        policy: PathBuf,
    },
    /// Single-thread steps per second, random actions, resets included.
    Bench {
        /// Only this env (default: every one).
        #[arg(long)]
        env: Option<String>,
        /// Measure PyBullet 3.2.7's same env right after ours (needs `deploy/env.sh`'s venv).
        #[arg(long)]
        with_pybullet: bool,
        /// Wall time per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
}

fn main() -> ExitCode {
    match run(Args::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    match command {
        Command::List => write!(stdout, "{}", listing::env_table()?)?,
        Command::Rollout { env, episodes, seed, policy, initial_states: None } => {
            rollout::rollout(&env, episodes, seed, &policy, &mut stdout)?
        }
        Command::Rollout { env, policy, initial_states: Some(path), .. } => {
            let starts = rollout::read_episode_starts(&path)?;
            rollout::rollout_from(&env, &starts, &policy, &mut stdout)?
        }
        Command::Act { policy } => {
            let mut policy = cocrit_actors::env_tools::trained_policy::load_for_its_env(&policy)?;
            let layout = policy.layout();
            let mut action = vec![0.0f32; layout.act_dim];
            for (number, line) in std::io::stdin().lines().enumerate() {
                let line = line?;
                let obs: Vec<f32> = serde_json::from_str(&line).with_context(|| format!("stdin line {}: not a JSON array of numbers", number + 1))?;
                anyhow::ensure!(obs.len() == layout.obs_dim, "stdin line {}: {} numbers, the policy's observations have {}", number + 1, obs.len(), layout.obs_dim);
                policy.act(&obs, &mut action);
                writeln!(stdout, "{}", serde_json::to_string(&action)?)?;
            }
        }
        Command::Replay { trajectory, per_step } => {
            let recorded = trajectory::RecordedTrajectory::from_file(&trajectory)?;
            let report = trajectory::replay(&recorded, per_step)?;
            writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
        }
        Command::Render { env, policy, seed, steps, out } => {
            let rendered = render_episode(&env, &policy, seed, steps, &out, RenderSettings::default())?;
            let record = &rendered.record;
            let ending = if record.terminated { "terminated" } else if record.truncated { "truncated" } else { "stopped" };
            writeln!(
                stdout,
                "wrote {}: {} frames of {} steps ({ending}), return {:.2}",
                out.display(),
                rendered.frames,
                record.length,
                record.episode_return
            )?;
        }
        Command::Bench { env, with_pybullet, seconds } => {
            let names: Vec<&str> = match &env {
                Some(name) => {
                    cocrit_envs::spec(name)?;
                    vec![name.as_str()]
                }
                None => cocrit_envs::names().to_vec(),
            };
            let pybullet = with_pybullet.then(pybullet_runner).transpose()?;
            let rows = measure(&names, seconds, pybullet.as_ref())?;
            write!(stdout, "{}", speed_table(&rows, with_pybullet))?;
        }
    }
    Ok(())
}

/// The PyBullet venv's interpreter (from `deploy/env.sh`) and `deploy/bench/pybullet_counterparts.py`.
fn pybullet_runner() -> anyhow::Result<PybulletRunner> {
    let python = std::env::var_os(PYBULLET_PYTHON_VAR)
        .map(PathBuf::from)
        .with_context(|| format!("--with-pybullet needs {PYBULLET_PYTHON_VAR}: run it as `deploy/env.sh bench --with-pybullet`"))?;
    let repo_root = std::env::var_os("COCRIT_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")));
    Ok(PybulletRunner { python, script: repo_root.join("deploy/bench/pybullet_counterparts.py") })
}
