//! Shared-memory isolation between runs: cleaning up after a crash touches only the crashed
//! run's own stale resources.

use cocrit_protocol::services::clean_dead_nodes;
use cocrit_protocol::{ActingSection, RunConfig, RunNamespace};
use cocrit_tests::{bin_dir, fresh_run_dir};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn cleaning_a_crashed_run_leaves_other_runs_dead_nodes_alone() {
    // Two runs whose only process, an actor, dies by SIGKILL and leaves its node behind.
    let dirs = [fresh_run_dir("iso-a"), fresh_run_dir("iso-b")];
    let mut children = Vec::new();
    for dir in &dirs {
        std::fs::create_dir_all(dir).unwrap();
        let config = RunConfig { acting: Some(ActingSection::SINGLE_STEPS), ..Default::default() };
        std::fs::write(dir.join("config.toml"), config.to_toml()).unwrap();
        let child = Command::new(bin_dir().join("cocrit-actor"))
            .args(["--run-dir", dir.to_str().unwrap(), "--actor-id", "0"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        children.push(child);
    }
    std::thread::sleep(Duration::from_secs(2));
    for child in &mut children {
        child.kill().unwrap();
        child.wait().unwrap();
    }
    let [a, b] = dirs.each_ref().map(|d| RunNamespace::for_run_dir(d).unwrap());

    assert_eq!(clean_dead_nodes(&a).unwrap(), ["actor-0"], "run a's dead actor node is found and removed");
    assert!(clean_dead_nodes(&a).unwrap().is_empty(), "and only once");
    assert_eq!(clean_dead_nodes(&b).unwrap().len(), 1, "run b's dead node was left alone by a's cleanup");
    for dir in &dirs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}
