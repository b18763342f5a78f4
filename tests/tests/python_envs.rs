//! The cocrit envs as Gymnasium envs (`envs/python`, the `cocrit_envs` package that
//! `deploy/setup.sh` builds and installs into .venv): its Python tests, run from the test
//! command (check_env on every env, the same trajectories as the Rust envs, the vector env's
//! autoreset).

use std::path::Path;
use std::process::Command;

#[test]
fn the_gymnasium_package_passes_its_python_tests() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into()))
        .args(["-m", "unittest", "discover", "-v", "-s", "envs/python/tests"])
        .current_dir(&root)
        .output()
        .expect("starting python (deploy/setup.sh installs cocrit_envs into .venv)");
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the cocrit_envs tests failed:\n{text}");
    let ran: usize = text.lines().find_map(|l| l.strip_prefix("Ran ")).and_then(|l| l.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(ran >= 10 && !text.contains("skipped"), "too few tests ran, or some were skipped:\n{text}");
}
