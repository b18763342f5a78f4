//! Grids on a real Slurm cluster: `deploy/slurm/local-cluster.sh` starts munged, slurmctld and
//! slurmd on this machine (installing Debian's packages where missing), and
//! `cocrit-experiment --backend slurm` submits, follows and resumes real tiny runs through it.
//! One cluster for the whole file, its scenarios in turn (its node has this machine's cores, and
//! a one-actor cell asks for two). Skips with a message only where Slurm cannot be installed
//! (local-cluster.sh exits 3).

use cocrit_tests::{bin_dir, csv_rows, fresh_run_dir, pids_matching};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A local cluster, stopped when dropped (its files, logs among them, stay).
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn script(action: &str, dir: &Path) -> Output {
        Command::new("bash").arg(repo().join("deploy/slurm/local-cluster.sh")).args([action, dir.to_str().unwrap()]).stdin(Stdio::null()).output().unwrap()
    }

    fn start(dir: PathBuf) -> Option<Self> {
        let out = Self::script("start", &dir);
        match out.status.code() {
            Some(0) => Some(Self { dir }),
            Some(3) => {
                eprintln!("skipping: Slurm cannot be installed or run here: {}", String::from_utf8_lossy(&out.stderr).trim());
                None
            }
            _ => panic!("local-cluster.sh start failed: {}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)),
        }
    }

    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }

    fn slurm(&self, program: &str, args: &[&str]) -> String {
        let out = Command::new(program).args(args).env("SLURM_CONF", self.conf()).output().unwrap();
        assert!(out.status.success(), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.slurm_cancel_all();
        Self::script("stop", &self.dir);
    }
}

impl Cluster {
    fn slurm_cancel_all(&self) -> Option<()> {
        Command::new("scancel").args(["--user", "root"]).env("SLURM_CONF", self.conf()).output().ok().map(|_| ())
    }
}

/// `cocrit-experiment GRID --backend slurm --runs-root ROOT EXTRA...` to its end, at most 10 min.
fn experiment(cluster: &Cluster, grid: &Path, root: &Path, extra: &[&str], path: Option<&str>) -> Output {
    let mut command = Command::new(bin_dir().join("cocrit-experiment"));
    command.args([grid.to_str().unwrap(), "--backend", "slurm", "--runs-root", root.to_str().unwrap()]).args(extra).env("SLURM_CONF", cluster.conf()).stdin(Stdio::null());
    if let Some(path) = path {
        command.env("PATH", path);
    }
    let child = command.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let pid = child.id();
    let killer = std::thread::spawn(move || {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(600) {
            std::thread::sleep(Duration::from_millis(500));
            if !Path::new(&format!("/proc/{pid}")).exists() {
                return;
            }
        }
        let _ = Command::new("kill").arg(pid.to_string()).status();
    });
    let out = child.wait_with_output().unwrap();
    let _ = killer.join();
    out
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn has_checkpoint(run_dir: &Path) -> bool {
    std::fs::read_dir(run_dir.join("checkpoints")).is_ok_and(|mut entries| entries.any(|e| e.is_ok_and(|e| e.path().join("state.bin").exists())))
}

fn attempts(root: &Path, cell: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(root.join(format!(".cells/{cell}.attempts.jsonl"))).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// The array task Slurm runs `cell` as, from the grid's job record and squeue.
fn task_of(cluster: &Cluster, root: &Path, cell: &str) -> Option<String> {
    let jobs = std::fs::read_to_string(root.join(".slurm/jobs.jsonl")).ok()?;
    let listed = cluster.slurm("squeue", &["--noheader", "--array", "--format=%F_%K %T"]);
    jobs.lines().rev().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()).find_map(|job| {
        let index = job["cells"].as_array()?.iter().position(|c| c == cell)?;
        let task = format!("{}_{index}", job["id"].as_str()?);
        listed.lines().any(|l| l.starts_with(&format!("{task} RUNNING"))).then_some(task)
    })
}

fn tiny_grid(dir: &Path, name: &str, algos: &str, seeds: &str, steps: u64) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    let text = format!("name = \"{name}\"\nenvs = [\"inverted_pendulum_swingup\"]\nalgos = [{algos}]\nseeds = [{seeds}]\n[config.run]\nsteps = {steps}\nwarmup = 500\neval_every = 1000\neval_episodes = 1\nactors = 1\n[config.learner]\ncheckpoint_every = 1000\nreplay_capacity = 100000\n");
    std::fs::write(&path, text).unwrap();
    path
}

fn refusals_come_before_anything_is_submitted(cluster: &Cluster, dir: &Path) {
    let root = dir.join("refused");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "name = \"bad\"\nenvs = [\"hopper\"]\nalgos = [\"ddpg\"]\nseeds = [0]\n[config.run]\nstepz = 10\nactors = 1\n").unwrap();
    let out = experiment(cluster, &bad, &root, &[], None);
    assert!(!out.status.success() && text(&out).contains("stepz"), "an unknown field is refused, named: {}", text(&out));

    let grid = tiny_grid(dir, "refused", "\"ddpg\"", "0", 2000);
    let out = experiment(cluster, &grid, &root, &["--partition", "nosuchpartition"], None);
    let said = text(&out);
    assert!(!out.status.success() && said.contains("nosuchpartition") && said.contains("nothing was submitted") && said.contains("invalid partition"), "{said}");
    let out = experiment(cluster, &grid, &root, &[], Some("/nonexistent"));
    let said = text(&out);
    assert!(!out.status.success() && said.contains("sbatch is not installed") && said.contains("slurm-client") && said.contains("--backend local"), "{said}");
    assert!(!root.join("refused/.slurm/jobs.jsonl").exists(), "no job was recorded");
    assert_eq!(cluster.slurm("squeue", &["--noheader"]).trim(), "", "nothing was submitted");
}

fn a_grid_finishes_through_slurm_and_builds_the_report(cluster: &Cluster, dir: &Path) {
    let root = dir.join("runs");
    let grid = tiny_grid(dir, "four", "\"ddpg\", \"td3\"", "0, 1", 2000);
    let out = experiment(cluster, &grid, &root, &[], None);
    let said = text(&out);
    assert!(out.status.success(), "the grid failed: {said}");
    assert!(said.contains("submitted Slurm job") && said.contains("--cpus-per-task=2") && said.contains("4 done"), "{said}");
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(root.join("four/grid.json")).unwrap()).unwrap();
    let cells = record["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4);
    for cell in cells {
        assert_eq!(cell["outcome"]["status"], "finished", "{record}");
        let run_dir = root.join("four").join(cell["cell"].as_str().unwrap());
        let slurm: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("slurm.json")).unwrap()).unwrap();
        assert!(slurm["job_id"].as_str().is_some_and(|j| !j.is_empty()) && slurm["node"].as_str().is_some_and(|n| !n.is_empty()), "{slurm}");
        assert!(slurm["end"].as_u64() >= slurm["start"].as_u64() && slurm["exit_state"]["status"] == "finished", "{slurm}");
    }
    let report = dir.join("report");
    let out = Command::new("bash").arg(repo().join("deploy/report.sh")).args(["--out", report.to_str().unwrap(), root.join("four").to_str().unwrap()]).output().unwrap();
    assert!(out.status.success(), "report: {}", text(&out));
    let table = std::fs::read_to_string(report.join("table1.md")).unwrap();
    assert!(table.contains("ddpg") && table.contains("td3"), "{table}");

    let out = experiment(cluster, &grid, &root, &[], None);
    assert!(out.status.success() && text(&out).contains("4 finished before, 0 to run"), "a finished grid submits nothing: {}", text(&out));
}

fn cancelled_and_killed_tasks_resume_from_their_checkpoints(cluster: &Cluster, dir: &Path) {
    let root = dir.join("runs");
    let grid = tiny_grid(dir, "cut", "\"ddpg\"", "0, 1, 2", 5000);
    let cells = ["inverted_pendulum_swingup-ddpg-s0", "inverted_pendulum_swingup-ddpg-s1", "inverted_pendulum_swingup-ddpg-s2"];
    let run_dir = |k: usize| root.join("cut").join(cells[k]);
    let out = experiment(cluster, &grid, &root, &["--no-wait"], None);
    assert!(out.status.success() && text(&out).contains("not waiting"), "{}", text(&out));

    // The first cell: scancel of its task (SIGTERM, then SIGKILL after KillWait) once it has
    // a checkpoint.
    wait_until("the first cell's checkpoint", Duration::from_secs(180), || has_checkpoint(&run_dir(0)));
    let task = task_of(cluster, &root.join("cut"), cells[0]).unwrap_or_else(|| panic!("the first cell runs as a task: {}", cluster.slurm("squeue", &["--array"])));
    cluster.slurm("scancel", &[&task]);
    wait_until("the cancelled task's record", Duration::from_secs(60), || attempts(&root.join("cut"), cells[0]).len() == 1);
    assert_eq!(attempts(&root.join("cut"), cells[0])[0]["ended"]["status"], "cut_off");

    // The second: every process of its task SIGKILLed on the node (its runner, launcher,
    // learner, actor and evaluator; the one task running, the node's CPUs being taken).
    wait_until("the second cell's checkpoint", Duration::from_secs(180), || has_checkpoint(&run_dir(1)));
    task_of(cluster, &root.join("cut"), cells[1]).unwrap_or_else(|| panic!("the second cell runs as a task: {}", cluster.slurm("squeue", &["--array"])));
    let root_text = root.join("cut").display().to_string();
    let run_text = run_dir(1).display().to_string();
    let doomed = || [pids_matching(&["run-cell", &root_text]), pids_matching(&[&run_text])].concat();
    for pid in doomed() {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL);
    }
    wait_until("the killed task's end", Duration::from_secs(60), || doomed().is_empty() && task_of(cluster, &root.join("cut"), cells[1]).is_none());
    assert!(attempts(&root.join("cut"), cells[1]).is_empty(), "a killed runner records nothing");

    // The same command again: the third cell (queued or running still) is followed, not
    // submitted again; the first two resume from their checkpoints.
    let out = experiment(cluster, &grid, &root, &[], None);
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    assert!(said.contains("2 to run") || said.contains("queued or running already") || said.contains("1 finished before"), "{said}");
    for (k, cell) in cells.iter().enumerate().take(2) {
        let tries = attempts(&root.join("cut"), cell);
        let last = tries.last().unwrap();
        assert!(last["resumed"] == true && last["ended"]["status"] == "finished", "cell {k}: {tries:?}");
        let steps: Vec<u64> = csv_rows(&run_dir(k).join("evals.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect();
        assert!(steps.windows(2).all(|w| w[0] < w[1]) && *steps.last().unwrap() >= 5000, "cell {k}'s evaluations strictly increase to the end: {steps:?}");
    }
    let third = attempts(&root.join("cut"), cells[2]);
    assert_eq!(third.len(), 1, "the third cell ran once: {third:?}");
    let out = experiment(cluster, &grid, &root, &["--status"], None);
    assert!(text(&out).contains("3 cells: 3 finished"), "{}", text(&out));
}

#[test]
fn grids_are_refused_run_and_resumed_on_a_real_slurm_cluster() {
    let dir = fresh_run_dir("slurm");
    std::fs::create_dir_all(&dir).unwrap();
    let Some(cluster) = Cluster::start(dir.join("cluster")) else { return };
    refusals_come_before_anything_is_submitted(&cluster, &dir);
    a_grid_finishes_through_slurm_and_builds_the_report(&cluster, &dir);
    cancelled_and_killed_tasks_resume_from_their_checkpoints(&cluster, &dir);
    drop(cluster);
    std::fs::remove_dir_all(&dir).unwrap();
}
