//! A trained policy from Python: `cocrit_envs.load_policy` on real runs of three heads (DDPG's
//! tanh(mu) on half_cheetah, SAC's squashed Gaussian and PPO's Gaussian on the swing-up) gives,
//! for the same observations, the actions of the Rust actor (`cocrit-env act`, the actors'
//! forward pass), single and batched, from the run dir, its networks/ dir and its last
//! checkpoint; and the example rolls the half_cheetah policy out into a GIF.

use cocrit_tests::{bin_dir, fresh_run_dir, launch, wait_with_limit};
use rand::{Rng, SeedableRng};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn python() -> std::ffi::OsString {
    std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into())
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Rust actor's actions for `observations`.
fn rust_actions(run_dir: &Path, observations: &[Vec<f32>]) -> Vec<Vec<f32>> {
    let mut child = Command::new(bin_dir().join("cocrit-env")).args(["act", "--policy", run_dir.to_str().unwrap()]).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let input: String = observations.iter().map(|o| serde_json::to_string(o).unwrap() + "\n").collect();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "cocrit-env act: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Python's actions for `observations` from `path`: [batched, the first alone].
fn python_actions(path: &Path, observations: &[Vec<f32>]) -> (Vec<Vec<f32>>, Vec<f32>) {
    let script = r#"
import json, sys
import numpy as np
import cocrit_envs
policy = cocrit_envs.load_policy(sys.argv[1])
obs = np.array(json.loads(sys.stdin.read()), dtype=np.float32)
batched = policy(obs)
single = policy(obs[0])
assert batched.shape == (len(obs), policy.act_dim) and single.shape == (policy.act_dim,)
print(json.dumps([batched.tolist(), single.tolist()]))
"#;
    let mut child = Command::new(python()).args(["-c", script, path.to_str().unwrap()]).stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    child.stdin.take().unwrap().write_all(serde_json::to_string(observations).unwrap().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "load_policy({}): {}", path.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn assert_close(what: &str, a: &[Vec<f32>], b: &[Vec<f32>]) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.len(), y.len(), "{what}");
        for (u, v) in x.iter().zip(y) {
            assert!((u - v).abs() <= 1e-5, "{what}: {x:?} against {y:?}");
        }
    }
}

const TINY: [&str; 10] = ["--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--actors", "1", "--checkpoint-every", "1000"];

#[test]
fn load_policy_acts_as_the_rust_actor_for_three_heads_and_the_example_writes_a_gif() {
    let runs = [("half_cheetah", "ddpg", "1500", 26), ("inverted_pendulum_swingup", "sac", "1500", 5), ("inverted_pendulum_swingup", "ppo", "2500", 5)];
    let dirs: Vec<PathBuf> = runs.iter().map(|(_, algo, _, _)| fresh_run_dir(&format!("pypolicy-{algo}"))).collect();
    let mut children: Vec<_> = runs.iter().zip(&dirs).map(|((env, algo, steps, _), dir)| launch(dir, &[&TINY[..], &["--env", env, "--algo", algo, "--steps", steps]].concat())).collect();
    for (child, dir) in children.iter_mut().zip(&dirs) {
        assert!(wait_with_limit(child, Duration::from_secs(300)).success(), "{}", dir.display());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for ((env, algo, _, obs_dim), dir) in runs.iter().zip(&dirs) {
        let observations: Vec<Vec<f32>> = (0..16).map(|_| (0..*obs_dim).map(|_| rng.random_range(-2.0f32..2.0)).collect()).collect();
        let rust = rust_actions(dir, &observations);
        assert!(rust.iter().flatten().any(|a| a.abs() > 1e-3), "{algo}: the actor acts");
        let mut checkpoints: Vec<PathBuf> = std::fs::read_dir(dir.join("checkpoints")).unwrap().map(|e| e.unwrap().path()).collect();
        checkpoints.sort();
        for path in [dir.clone(), dir.join("networks"), checkpoints.last().unwrap().clone()] {
            let (batched, single) = python_actions(&path, &observations);
            assert_close(&format!("{algo} on {env} from {}", path.display()), &batched, &rust);
            assert_close(&format!("{algo}: one observation alone"), &[single], &rust[..1]);
        }
    }

    let gif = dirs[0].join("rollout.gif");
    let out = Command::new(python()).arg(repo().join("envs/python/examples/policy_gif.py")).args([dirs[0].to_str().unwrap(), gif.to_str().unwrap(), "--steps", "20"]).output().unwrap();
    assert!(out.status.success(), "the example: {}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("20 steps, return"), "{}", String::from_utf8_lossy(&out.stdout));
    let frames = Command::new(python()).args(["-c", "import sys; from PIL import Image; im = Image.open(sys.argv[1]); print(im.n_frames, im.size)", gif.to_str().unwrap()]).output().unwrap();
    assert!(String::from_utf8_lossy(&frames.stdout).starts_with("21 "), "{}", String::from_utf8_lossy(&frames.stdout));
    for dir in dirs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}
