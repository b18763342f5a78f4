//! A run's TensorBoard event files (`RUN_DIR/tb/`), read back with TensorBoard's own reader
//! (`tensorboard`'s `EventFileLoader`, installed by the set-up): every train.csv and evals.csv
//! figure is a scalar under `train/<column>` / `eval/<column>` at its row's env steps with the
//! row's value; a record cut short (a killed run) is passed over; a run whose learner was killed
//! and resumed from its checkpoint continues the same curves without a duplicate step.

use cocrit_tests::{csv_rows, fresh_run_dir, kill_learners_after_first_checkpoint, launch, wait_with_limit};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// Every scalar of the run's event files in file order, as TensorBoard's reader gives them:
/// (file, tag, step, value).
fn scalars(tb: &Path) -> Vec<(String, String, u64, f64)> {
    let script = r#"
import json, os, sys
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard.util import tensor_util
out = []
for name in sorted(os.listdir(sys.argv[1])):
    # The loader gives a scalar as TensorBoard's scalars plugin reads it: a 0-d tensor.
    for event in EventFileLoader(os.path.join(sys.argv[1], name)).Load():
        for value in event.summary.value:
            out.append([name, value.tag, event.step, float(tensor_util.make_ndarray(value.tensor))])
print(json.dumps(out))
"#;
    let python = std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into());
    let out = Command::new(python).args(["-c", script, tb.to_str().unwrap()]).output().expect("python (deploy/setup.sh installs tensorboard into .venv)");
    assert!(out.status.success(), "reading {}: {}", tb.display(), String::from_utf8_lossy(&out.stderr));
    let rows: Vec<(String, String, u64, f64)> = serde_json::from_slice(&out.stdout).unwrap();
    rows
}

/// tag -> (step -> value), checking that no tag has a step twice.
fn curves(rows: &[(String, String, u64, f64)]) -> BTreeMap<String, BTreeMap<u64, f64>> {
    let mut curves: BTreeMap<String, BTreeMap<u64, f64>> = BTreeMap::new();
    for (file, tag, step, value) in rows {
        let previous = curves.entry(tag.clone()).or_default().insert(*step, *value);
        assert!(previous.is_none(), "{tag} has step {step} twice (the second in {file})");
    }
    curves
}

/// The CSV's column as (env steps -> value) where finite.
fn column(path: &Path, name: &str) -> BTreeMap<u64, f64> {
    csv_rows(path).iter().filter_map(|r| Some((r["env_steps"].parse().ok()?, r[name].parse::<f64>().ok().filter(|v| v.is_finite())?))).collect()
}

fn assert_same(tag: &str, tb: &BTreeMap<u64, f64>, csv: &BTreeMap<u64, f64>) {
    assert!(!csv.is_empty(), "{tag}: no CSV rows");
    assert_eq!(tb.keys().collect::<Vec<_>>(), csv.keys().collect::<Vec<_>>(), "{tag}: the event files' steps are the CSV's");
    for (step, value) in csv {
        let got = tb[step];
        assert!((got - value).abs() <= 1e-6 * value.abs().max(1.0), "{tag} at {step}: {got} in the event file, {value} in the CSV");
    }
}

const RUN: [&str; 12] = ["--algo", "ddpg-cos", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--actors", "1", "--checkpoint-every", "1000"];

#[test]
fn the_event_files_hold_every_csv_figure_survive_a_cut_record_and_continue_after_a_resume() {
    let run_dir = fresh_run_dir("tensorboard");
    let mut child = launch(&run_dir, &[&RUN[..], &["--steps", "4000"]].concat());
    // The learner killed after its first checkpoint: the supervisor restarts it from there,
    // after the rows it wrote past the checkpoint.
    kill_learners_after_first_checkpoint(&[&run_dir], Duration::from_secs(120));
    assert!(wait_with_limit(&mut child, Duration::from_secs(300)).success());
    let resumes = std::fs::read_to_string(run_dir.join("resumes.jsonl")).unwrap_or_default();
    assert!(!resumes.trim().is_empty(), "the learner resumed from its checkpoint");

    let tb = run_dir.join("tb");
    let files = std::fs::read_dir(&tb).unwrap().count();
    assert!(files >= 2, "a file for the run and one after its resume: {files}");
    let rows = scalars(&tb);
    let curves = curves(&rows);
    for name in ["critic_loss", "actor_loss", "mean_q", "env_steps_per_s", "updates_per_s", "policy_lag", "baseline", "rate_mean", "q_max"] {
        assert_same(&format!("train/{name}"), &curves[&format!("train/{name}")], &column(&run_dir.join("train.csv"), name));
    }
    for name in ["mean_return", "std_return", "mean_q", "overestimation_ratio"] {
        assert_same(&format!("eval/{name}"), &curves[&format!("eval/{name}")], &column(&run_dir.join("evals.csv"), name));
    }
    assert_same("compat/cka", &curves["compat/cka"], &column(&run_dir.join("compat.csv"), "cka"));

    // A record cut short, as a killed run leaves one: the reader gives every event before it.
    let mut names: Vec<_> = std::fs::read_dir(&tb).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    let last = names.last().unwrap();
    let bytes = std::fs::read(last).unwrap();
    std::fs::write(last, &bytes[..bytes.len() - 5]).unwrap();
    let cut = scalars(&tb);
    assert!(cut.len() < rows.len() && cut[..] == rows[..cut.len()], "all but the cut event: {} of {} scalars", cut.len(), rows.len());
    let last_name = last.file_name().unwrap().to_str().unwrap();
    assert!(rows[cut.len()..].iter().all(|r| r.0 == last_name), "what is lost is the last file's last event");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn tensorboard_false_writes_no_event_files() {
    let run_dir = fresh_run_dir("tensorboard-off");
    let config = run_dir.with_extension("toml");
    std::fs::write(&config, "[run]\ntensorboard = false\n").unwrap();
    let mut child = launch(&run_dir, &[&RUN[..], &["--steps", "1500", "--config", config.to_str().unwrap()]].concat());
    assert!(wait_with_limit(&mut child, Duration::from_secs(300)).success());
    assert!(!run_dir.join("tb").exists() && run_dir.join("train.csv").exists());
    std::fs::remove_dir_all(&run_dir).unwrap();
    std::fs::remove_file(&config).unwrap();
}
