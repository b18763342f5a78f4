//! The Python actors (`actors/python/cocrit_pyactor`) against the Rust side: the protocol's
//! bytes, hashes, names and policy forward compared value by value (with the Python side's own
//! tests of its env bridge, `actors/python/tests`), and a Gymnasium env
//! (Pendulum-v1) trained through the launcher with a Python actor that is killed mid-run and a
//! Python publisher of malformed batches.

use cocrit_actors::policy::Policy;
use cocrit_actors::seeds;
use cocrit_protocol::messages::{EpisodeSummary, EvalRequestHeader, EvalResultHeader, TransitionHeader, WeightsHeader};
use cocrit_protocol::services::{self, PROTOCOL_VERSION_KEY, QueueShape};
use cocrit_protocol::{ActorLayout, PROTOCOL_VERSION, PolicyHead, RunNamespace};
use cocrit_tests::*;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(240);

/// The interpreter with the Python actors' packages (`deploy/setup.sh` puts .venv first).
fn python() -> Command {
    Command::new(std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into()))
}

/// The Python tests' folder, from this crate's manifest dir.
fn python_tests() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../actors/python/tests")
}

/// The bytes of a `#[repr(C)]` header without padding, as hex.
fn hex_of<T: Copy>(value: &T) -> String {
    // SAFETY: every header is plain old data without implicit padding (messages.rs tests it).
    let bytes = unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), std::mem::size_of::<T>()) };
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn shape(s: QueueShape) -> Value {
    json!([s.max_publishers, s.max_subscribers, s.history, s.subscriber_buffer, s.subscriber_borrowed])
}

/// Every value the Python side must agree on, computed by the Rust side.
fn conformance_fixture(run_dir: &Path) -> Value {
    let weights = WeightsHeader { version: 77, layout_hash: 0x0123_4567_89ab_cdef, learner_epoch: 3, param_count: 1234, acked_sequence: 9, _reserved: 0 };
    let headers = json!({
        "TransitionHeader": [hex_of(&TransitionHeader { policy_version: u64::MAX - 5, learner_epoch: 2, actor_id: 7, rows: 16, obs_dim: 26, act_dim: 6, sequence: 41 }),
            {"policy_version": u64::MAX - 5, "learner_epoch": 2, "actor_id": 7, "rows": 16, "obs_dim": 26, "act_dim": 6, "sequence": 41}],
        "EpisodeSummary": [hex_of(&EpisodeSummary { episode_return: -12.5, max_discounted_return: 3.25, policy_version: 99, actor_id: 4, length: 1000, terminated: 0, truncated: 1, blew_up: 1, from_warmup: 0, _reserved: [0; 4] }),
            {"episode_return": -12.5, "max_discounted_return": 3.25, "policy_version": 99, "actor_id": 4, "length": 1000, "terminated": 0, "truncated": 1, "blew_up": 1, "from_warmup": 0}],
        "WeightsHeader": [hex_of(&weights),
            {"version": 77, "layout_hash": 0x0123_4567_89ab_cdef_u64, "learner_epoch": 3, "param_count": 1234, "acked_sequence": 9}],
        "EvalRequestHeader": [hex_of(&EvalRequestHeader { request_id: 5, env_steps: 20_000, updates: 10_000, weights, episodes: 10, _reserved: 0 }),
            {"request_id": 5, "env_steps": 20_000, "updates": 10_000, "episodes": 10}],
        "EvalResultHeader": [hex_of(&EvalResultHeader { request_id: 5, env_steps: 20_000, updates: 10_000, mean_return: 1.5, std_return: 0.25, mean_length: 999.0, learner_epoch: 3, episodes: 10, probe_rows: 8000, _reserved: 0 }),
            {"request_id": 5, "env_steps": 20_000, "updates": 10_000, "mean_return": 1.5, "std_return": 0.25, "mean_length": 999.0, "learner_epoch": 3, "episodes": 10, "probe_rows": 8000}],
    });
    let heads = [(PolicyHead::Deterministic, "deterministic"), (PolicyHead::SquashedGaussian, "squashed-gaussian")];
    let layouts: Vec<Value> = [(5, 256, 1), (26, 256, 6), (3, 7, 2)]
        .into_iter()
        .flat_map(|(obs_dim, hidden, act_dim)| {
            heads.map(|(head, name)| {
                let l = ActorLayout::new(obs_dim, hidden, act_dim).with_head(head);
                json!({"sizes": [obs_dim, hidden, act_dim], "head": name, "hash": l.layout_hash().to_string(), "param_count": l.param_count()})
            })
        })
        .collect();
    // A policy of each head with random weights on random observations: the Rust forward's
    // actions without exploration.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let policies: Vec<Value> = heads
        .map(|(head, name)| {
            let layout = ActorLayout::new(11, 64, 3).with_head(head);
            let params: Vec<f32> = (0..layout.param_count()).map(|_| rng.random_range(-0.3..0.3)).collect();
            let mut policy = Policy::new(layout);
            policy.load_params(&params);
            let observations: Vec<Vec<f32>> = (0..8).map(|_| (0..layout.obs_dim).map(|_| rng.random_range(-3.0..3.0)).collect()).collect();
            let actions: Vec<Vec<f32>> = observations
                .iter()
                .map(|o| {
                    let mut a = vec![0.0; layout.act_dim];
                    policy.act(o, &mut a);
                    a
                })
                .collect();
            json!({"sizes": [layout.obs_dim, layout.hidden, layout.act_dim], "head": name, "params": params, "observations": observations, "actions": actions})
        })
        .to_vec();
    let seeds: Vec<Value> = [(0u64, 0u32, 0u32, 0u64), (7, 3, 2, 123), (u64::MAX, 31, 9, 1 << 40)]
        .into_iter()
        .map(|(run, actor, inc, ep)| {
            json!({"args": [run.to_string(), actor, inc, ep.to_string()],
                "actor": seeds::actor_rng_seed(run, actor, inc).to_string(),
                "training": seeds::training_episode_seed(run, actor, inc, ep).to_string(),
                "evaluation": seeds::evaluation_episode_seed(run, ep).to_string()})
        })
        .collect();
    json!({
        "protocol_version": PROTOCOL_VERSION,
        "version_key": PROTOCOL_VERSION_KEY,
        "max_nodes": services::MAX_NODES,
        "shapes": {"transitions": shape(services::TRANSITIONS), "episodes": shape(services::EPISODES), "weights": shape(services::WEIGHTS),
            "eval_requests": shape(services::EVAL_REQUESTS), "eval_results": shape(services::EVAL_RESULTS)},
        "headers": headers,
        "layouts": layouts,
        "policies": policies,
        "seeds": seeds,
        "namespace": {"run_dir": run_dir, "name": RunNamespace::for_run_dir(run_dir).unwrap().as_str()},
    })
}

#[test]
fn the_python_actors_speak_the_rust_protocol_byte_for_byte() {
    let dir = fresh_run_dir("py-conformance");
    let run_dir = dir.join("a run dir with spaces and ü");
    std::fs::create_dir_all(&run_dir).unwrap();
    let fixture = dir.join("conformance.json");
    std::fs::write(&fixture, conformance_fixture(&run_dir).to_string()).unwrap();
    let out = python()
        .args(["-m", "unittest", "discover", "-v", "-p", "test_*.py"])
        .current_dir(python_tests())
        .env("COCRIT_CONFORMANCE", &fixture)
        .env("COCRIT_TEST_NAMESPACE", format!("it-py-conformance-{}", std::process::id()))
        .output()
        .expect("starting python (deploy/setup.sh installs the Python actors' packages into .venv)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the Python actors' tests failed:\n{text}");
    assert!(text.contains("test_conformance") && text.contains("test_gym_env"), "both test files ran: {text}");
    assert!(text.contains("OK") && !text.contains("skipped"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_gymnasium_env_trains_through_python_actors_that_survive_a_kill_and_malformed_batches() {
    let run_dir = fresh_run_dir("py-pendulum");
    let args = ["--gym-env", "Pendulum-v1", "--steps", "6000", "--actors", "1", "--warmup", "1000", "--eval-every", "2000", "--eval-episodes", "2", "--seed", "3"];
    let mut launcher = launch(&run_dir, &args);
    wait_for_path(&run_dir.join("train.csv"), LIMIT);

    // A Python publisher of the same run: a NaN, foreign sizes, a row count that lies.
    let out = python()
        .args(["publish_malformed.py", run_dir.to_str().unwrap()])
        .current_dir(python_tests())
        .output()
        .expect("starting python");
    assert!(out.status.success(), "the malformed publisher failed: {}", String::from_utf8_lossy(&out.stderr));

    // Kill the Python actor once it acts with learned weights; the supervisor restarts it.
    let actor_log = run_dir.join("logs/actor-0.log");
    let actor = pids_matching(&["cocrit_pyactor", "--actor-id", run_dir.to_str().unwrap()]);
    assert_eq!(actor.len(), 1, "one Python actor runs: {actor:?}");
    let deadline = std::time::Instant::now() + LIMIT;
    while std::fs::read_to_string(run_dir.join("train.csv")).unwrap_or_default().lines().nth(2).is_none() {
        assert!(std::time::Instant::now() < deadline, "no training rows");
        std::thread::sleep(Duration::from_millis(200));
    }
    kill(Pid::from_raw(actor[0]), Signal::SIGKILL).unwrap();

    assert!(wait_with_limit(&mut launcher, LIMIT).success(), "the run finishes");
    let s = summary(&run_dir);
    assert_eq!(s["completed"], true, "{s}");
    assert_eq!(s["env"], "Pendulum-v1");
    assert_eq!((s["obs_dim"].as_u64(), s["act_dim"].as_u64()), (Some(3), Some(1)));
    assert!(s["updates"].as_u64().unwrap() > 0, "{s}");
    assert!(s["evaluations"].as_u64().unwrap() >= 3, "evaluations at 2000, 4000 and the end: {s}");
    assert!(s["batches_from_learned_policy"].as_u64().unwrap() > 0, "the learner's weights reached the Python actor: {s}");
    assert!(s["actor_restarts"].as_u64().unwrap() >= 1, "the killed actor was restarted: {s}");
    assert_eq!(s["rejected_transitions"], 12, "three malformed batches of four rows: {s}");
    let log = std::fs::read_to_string(&actor_log).unwrap();
    assert_eq!(log.matches("python actor 0 started").count(), 2, "{log}");
    let evals = csv_rows(&run_dir.join("evals.csv"));
    assert!(evals.iter().all(|r| r["mean_return"].parse::<f64>().unwrap() < 0.0), "Pendulum's returns are negative: {evals:?}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn gymnasium_envs_the_bridge_cannot_drive_are_refused_before_a_run_dir_is_made() {
    let run_dir = fresh_run_dir("py-refused");
    let refused = |args: &[&str]| {
        let out = Command::new(bin_dir().join("cocrit-launch")).args(args).args(["--run-dir", run_dir.to_str().unwrap()]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!run_dir.exists(), "a refused run leaves no run dir behind");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = refused(&["--gym-env", "CartPole-v1"]);
    assert!(e.contains("CartPole-v1") && e.contains("Discrete") && e.contains("allowed: Box"), "{e}");
    let e = refused(&["--gym-env", "Pendulum-v1", "--gym-module", "no_such_module_here"]);
    assert!(e.contains("no_such_module_here") && e.contains("cannot import"), "{e}");
    let e = refused(&["--gym-env", "NoSuchEnv-v0"]);
    assert!(e.contains("NoSuchEnv-v0") && e.contains("doesn't exist"), "{e}");
}
