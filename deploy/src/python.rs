//! The Python side of a Gymnasium run: which interpreter starts the Python actors
//! (`actors/python/cocrit_pyactor`), and the env's sizes, asked of that interpreter before the
//! run dir is made so that a missing package or a non-Box space is refused up front.

use anyhow::{Context, Result, bail};
use cocrit_protocol::GymSection;
use std::ffi::OsString;

/// The environment variable naming the interpreter; unset: `python3` from PATH (the project's
/// `.venv` once `deploy/setup.sh` ran, which also puts `cocrit_pyactor` on its path).
pub const PYTHON_ENV: &str = "COCRIT_PYTHON";

/// The interpreter the Python actors run in.
pub fn interpreter() -> OsString {
    std::env::var_os(PYTHON_ENV).unwrap_or_else(|| "python3".into())
}

/// The arguments of `python -m cocrit_pyactor <command> ...`.
pub fn module_args(command: &str) -> [&str; 3] {
    ["-m", "cocrit_pyactor", command]
}

/// What `python -m cocrit_pyactor spaces` prints.
#[derive(Debug, serde::Deserialize)]
struct Spaces {
    obs_dim: usize,
    act_dim: usize,
    max_episode_steps: usize,
}

/// Makes the env once in Python and reads its sizes.
pub fn gym_section(id: &str, module: Option<&str>) -> Result<GymSection> {
    let python = interpreter();
    let mut cmd = std::process::Command::new(&python);
    cmd.args(module_args("spaces")).args(["--gym-env", id]);
    if let Some(m) = module {
        cmd.args(["--gym-module", m]);
    }
    let out = cmd.output().with_context(|| format!("starting {} (set {PYTHON_ENV} to the interpreter with gymnasium and iceoryx2; deploy/setup.sh installs them into .venv)", python.to_string_lossy()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        // A refused env is one line naming the flag; anything else (a traceback) ends in its cause.
        let why = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no message").trim_start_matches("error: ");
        if why.starts_with("--gym") {
            bail!("{why}");
        }
        bail!("--gym-env {id}: the Python actors cannot start: {why}");
    }
    let spaces: Spaces = serde_json::from_slice(&out.stdout).with_context(|| format!("--gym-env {id}: unreadable answer from cocrit_pyactor: {}", String::from_utf8_lossy(&out.stdout)))?;
    Ok(GymSection { id: id.to_string(), module: module.map(str::to_string), obs_dim: spaces.obs_dim, act_dim: spaces.act_dim, max_episode_steps: spaces.max_episode_steps })
}
