//! What a host that cannot join sees, and what the learner's host counts of it, with network
//! namespaces as hosts (as in `remote.rs`) and real TLS: a host with a certificate of another
//! CA, a host whose CA is not the learner's, a plain TCP endpoint against the TLS listener and
//! a wrong `--run` each say why within seconds and keep asking, while an admitted host's run
//! goes on to its end; 300 connections of noise are counted, one log line per reason; a valid
//! certificate saved under another host's file name does not join under that name. Needs root,
//! `ip` and `openssl` (skipped with a message otherwise).

use cocrit_tests::netns::{can_make_namespaces, certs, read_json, Hosts};
use cocrit_tests::{bin_dir, fresh_run_dir, summary, wait_for_path, wait_with_limit};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

const LIMIT: Duration = Duration::from_secs(300);
const PORT: u16 = 7447;
/// How soon a host that cannot join must say why.
const SAYS_WHY_WITHIN: Duration = Duration::from_secs(20);
/// The steps of the run the refused hosts ask to join.
const RUN_STEPS: &str = "25000";

/// A learner listening with TLS in namespace 0, for hosts in namespaces 1..=`remotes`.
struct Learner {
    hosts: Hosts,
    run_dir: PathBuf,
    run: String,
    /// Certificates, the hosts' run dirs and logs.
    scratch: PathBuf,
    /// The run's certificates: the CA's, the learner's and host-a's.
    certs: PathBuf,
    launcher: Child,
}

impl Learner {
    fn start(test: &str, remotes: usize, steps: &str) -> Self {
        let hosts = Hosts::new(remotes);
        let run_dir = fresh_run_dir(test);
        let run = run_dir.file_name().unwrap().to_str().unwrap().to_string();
        let scratch = fresh_run_dir(&format!("{test}-hosts"));
        std::fs::create_dir_all(&scratch).unwrap();
        let certs_dir = scratch.join("certs");
        let learner_addresses = (1..=remotes).map(|k| format!("10.231.{k}.1")).collect::<Vec<_>>().join(",");
        certs(&["--out", certs_dir.to_str().unwrap(), "--learner", &learner_addresses, "--host", "host-a"]);
        let args = [
            "--run-dir", run_dir.to_str().unwrap(), "--env", "inverted_pendulum_swingup", "--algo", "ddpg", "--actors", "1", "--steps", steps, "--warmup", "1000",
            "--eval-every", "5000", "--eval-episodes", "1", "--seed", "3", "--listen", &format!("tls/0.0.0.0:{PORT}"), "--certs", certs_dir.to_str().unwrap(),
        ];
        let launcher = hosts.spawn(0, &bin_dir().join("cocrit-launch"), &args, &scratch.join("launcher.log"));
        wait_for_path(&run_dir.join("gateway.json"), Duration::from_secs(60));
        Self { hosts, run_dir, run, scratch, certs: certs_dir, launcher }
    }

    /// Starts a joining host named `host` in namespace `k` with `args` after the usual ones;
    /// its log and run dir are under the scratch folder, named `files`.
    fn join(&self, k: usize, files: &str, host: &str, args: &[&str]) -> Joining {
        let dir = self.scratch.join(files);
        let common = ["join", "--actors", "1", "--host", host, "--run-dir", dir.to_str().unwrap()];
        Joining(self.hosts.spawn(k, &bin_dir().join("cocrit-gateway"), &[&common[..], args].concat(), &self.log(files)))
    }

    fn log(&self, files: &str) -> PathBuf {
        self.scratch.join(format!("{files}.log"))
    }

    fn gateway(&self) -> serde_json::Value {
        read_json(&self.run_dir.join("gateway.json"))
    }

    /// Asks the run to end (SIGTERM to the launcher, as Ctrl-C does) and waits for it.
    fn stop(&mut self) {
        if matches!(self.launcher.try_wait(), Ok(None)) {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.launcher.id() as i32), nix::sys::signal::Signal::SIGTERM);
            wait_with_limit(&mut self.launcher, Duration::from_secs(60));
        }
    }
}

/// A test that fails leaves no run behind.
impl Drop for Learner {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A joining host's process, killed when dropped (a failed test leaves none behind).
struct Joining(Child);

impl Drop for Joining {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits until the log of each host, `(files, what it must say)`, all started at `t0`, says
/// why it cannot join, while it keeps running; returns when each said it.
fn each_says_why(learner: &Learner, hosts: &mut [Joining], whys: &[(&str, &str)], t0: Instant) -> Vec<Duration> {
    let mut said = vec![None; whys.len()];
    while said.iter().any(Option::is_none) {
        for (((files, why), Joining(child)), said) in whys.iter().zip(hosts.iter_mut()).zip(&mut said) {
            if said.is_some() {
                continue;
            }
            let text = std::fs::read_to_string(learner.log(files)).unwrap_or_default();
            if text.contains(why) {
                *said = Some(t0.elapsed());
                continue;
            }
            assert!(t0.elapsed() < SAYS_WHY_WITHIN, "{files} did not say '{why}' within {SAYS_WHY_WITHIN:?}:\n{text}");
            assert!(child.try_wait().unwrap().is_none(), "{files} ended instead of asking again:\n{text}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    said.into_iter().flatten().collect()
}

/// Checks that the host with files `files`, which said `why`, keeps asking: alive, its
/// `gateway.json` giving the same reason after two more tries.
fn keeps_asking(learner: &Learner, Joining(child): &mut Joining, files: &str, why: &str) {
    let t0 = Instant::now();
    let counts = learner.scratch.join(files).join("gateway.json");
    let attempts = read_json(&counts)["join_attempts"].as_u64().unwrap();
    loop {
        let g = read_json(&counts);
        if g["join_attempts"].as_u64().unwrap() >= attempts + 2 {
            assert!(g["cannot_join"].as_str().unwrap().contains(why), "{files}: {g}");
            break;
        }
        assert!(t0.elapsed() < SAYS_WHY_WITHIN, "{files} stopped asking: {g}");
        assert!(child.try_wait().unwrap().is_none(), "{files} ended instead of asking again");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Both: a host says why it cannot join, and keeps asking.
fn says_why_and_keeps_asking(learner: &Learner, host: &mut Joining, files: &str, why: &str) {
    let said = each_says_why(learner, std::slice::from_mut(host), &[(files, why)], Instant::now());
    keeps_asking(learner, host, files, why);
    eprintln!("{files} said why after {:.1} s: {why}", said[0].as_secs_f64());
}

#[test]
fn a_host_that_cannot_join_says_why_within_seconds_and_keeps_asking() {
    if let Err(why) = can_make_namespaces() {
        eprintln!("skipped: network namespaces are not available here ({why})");
        return;
    }
    // Long enough to outlast the four refused hosts below (they ask at once, about 10 s), short
    // enough to end on its own: 25,000 steps are about 60 s on a 2-core machine.
    let mut learner = Learner::start("refusals-why", 1, RUN_STEPS);
    let foreign = learner.scratch.join("foreign-certs");
    certs(&["--out", foreign.to_str().unwrap(), "--learner", "10.231.1.1", "--host", "intruder"]);
    // The run's ca.pem beside a certificate of another CA: only the learner's host can refuse.
    let mixed = learner.scratch.join("mixed-certs");
    std::fs::create_dir_all(&mixed).unwrap();
    std::fs::copy(learner.certs.join("ca.pem"), mixed.join("ca.pem")).unwrap();
    for file in ["intruder.pem", "intruder.key"] {
        std::fs::copy(foreign.join(file), mixed.join(file)).unwrap();
    }
    let tls = format!("tls/10.231.1.1:{PORT}");
    let (good, foreign, mixed) = (learner.certs.to_str().unwrap().to_string(), foreign.to_str().unwrap().to_string(), mixed.to_str().unwrap().to_string());
    let run = learner.run.clone();

    // An admitted host that feeds the run the whole time.
    let mut host_a = learner.join(1, "host-a", "host-a", &["--connect", &tls, "--run", &run, "--certs", &good]);
    let plain = format!("tcp/10.231.1.1:{PORT}");
    let lost = format!("no run named 'no-such-run' here: this learner's host serves run '{run}'");
    // (files, host name, arguments, what it must say)
    let cases = [
        ("stranger", "intruder", vec!["--connect", &tls, "--run", &run, "--certs", &foreign], "this host refuses the learner's host's certificate"),
        ("intruder", "intruder", vec!["--connect", &tls, "--run", &run, "--certs", &mixed], "the learner's host refuses this host's certificate"),
        ("plain", "plain", vec!["--connect", &plain, "--run", &run, "--insecure"], "speaks TLS, not plain TCP"),
        // host-a's own certificate, and a run name the learner's host does not serve.
        ("lost", "host-a", vec!["--connect", &tls, "--run", "no-such-run", "--certs", &good], lost.as_str()),
    ];
    let started = Instant::now();
    let mut refused: Vec<Joining> = cases.iter().map(|(files, host, args, _)| learner.join(1, files, host, args)).collect();
    let whys: Vec<(&str, &str)> = cases.iter().map(|(files, _, _, why)| (*files, *why)).collect();
    let said = each_says_why(&learner, &mut refused, &whys, started);
    for ((files, why), (child, said)) in whys.iter().zip(refused.iter_mut().zip(said)) {
        keeps_asking(&learner, child, files, why);
        eprintln!("{files} said why after {:.1} s: {why}", said.as_secs_f64());
    }
    assert!(
        matches!(learner.launcher.try_wait(), Ok(None)),
        "the run ended before the refused hosts were all seen ({:.0} s): raise RUN_STEPS",
        started.elapsed().as_secs_f64()
    );

    let g = learner.gateway();
    assert!(g["unknown_run_joins"].as_u64().unwrap() >= 2, "the wrong run's joins are counted: {g}");
    for reason in [
        "the host's certificate is not signed by the run's CA",
        "the host refused the learner's host's certificate (another CA in its ca.pem, or not valid for the address it connects to)",
        "not a TLS hello (a plain tcp/ endpoint, or not a cocrit host)",
    ] {
        assert!(g["handshake_refusals"][reason].as_u64().unwrap_or(0) >= 1, "no refused handshake counted for '{reason}': {g}");
    }
    assert_eq!(g["hosts"].as_object().unwrap().keys().collect::<Vec<_>>(), ["host-a"], "{g}");

    // Nothing of the run is lost to them: it ends with every sample of host-a's in.
    assert!(wait_with_limit(&mut learner.launcher, LIMIT).success(), "logs in {} and {}", learner.run_dir.display(), learner.scratch.display());
    assert!(wait_with_limit(&mut host_a.0, Duration::from_secs(30)).success(), "host-a did not end with the run");
    drop(refused);
    let s = summary(&learner.run_dir);
    assert_eq!((s["completed"].as_bool(), s["remote_actors"].as_u64()), (Some(true), Some(1)), "{s}");
    assert!(s["remote_env_steps"].as_u64().unwrap() > 0, "{s}");
    let a = read_json(&learner.scratch.join("host-a").join("gateway.json"));
    assert!(a["transition_batches_acknowledged"].as_u64().unwrap() > 0 && a["refused_samples"] == 0 && a["cannot_join"].is_null(), "{a}");
    let g = learner.gateway();
    assert_eq!((g["rejected_samples"].as_u64(), g["unknown_actor_samples"].as_u64()), (Some(0), Some(0)), "{g}");
    for (files, ..) in &cases {
        let text = std::fs::read_to_string(learner.log(files)).unwrap();
        assert!(!text.contains("joined the run"), "{files} joined: {text}");
    }
    let _ = std::fs::remove_dir_all(&learner.run_dir);
    let _ = std::fs::remove_dir_all(&learner.scratch);
}

#[test]
fn the_learners_host_counts_refused_handshakes_and_logs_each_reason_once() {
    if let Err(why) = can_make_namespaces() {
        eprintln!("skipped: network namespaces are not available here ({why})");
        return;
    }
    let mut learner = Learner::start("refusals-noise", 1, "1000000");
    // 300 connections from host 1, each 64 random bytes and closed.
    let noise = format!("ok=0; for i in $(seq 300); do if head -c 64 /dev/urandom 2>/dev/null >/dev/tcp/10.231.1.1/{PORT}; then ok=$((ok+1)); fi; done; echo $ok");
    let log = learner.scratch.join("noise.log");
    let mut child = learner.hosts.spawn(1, Path::new("/bin/bash"), &["-c", &noise], &log);
    assert!(wait_with_limit(&mut child, Duration::from_secs(120)).success(), "the noise did not end");
    let sent: u64 = std::fs::read_to_string(&log).unwrap().trim().parse().unwrap();
    assert!(sent >= 290, "only {sent} of 300 connections were made");

    // Zenoh's listener takes one failed handshake every 0.1 s: 30 s for all of them.
    let t0 = Instant::now();
    let g = loop {
        let g = learner.gateway();
        if g["refused_handshakes"].as_u64().unwrap_or(0) >= sent {
            break g;
        }
        assert!(t0.elapsed() < Duration::from_secs(90), "{sent} connections made, not all counted: {g}");
        std::thread::sleep(Duration::from_millis(500));
    };
    assert_eq!(g["refused_handshakes"].as_u64(), Some(sent), "one refusal per connection: {g}");
    let reasons = g["handshake_refusals"].as_object().unwrap();
    assert_eq!(reasons.values().map(|n| n.as_u64().unwrap()).sum::<u64>(), sent, "{g}");
    eprintln!("{sent} connections refused after {:.1} s: {reasons:?}", t0.elapsed().as_secs_f64());

    learner.stop();
    let text = std::fs::read_to_string(learner.run_dir.join("logs").join("gateway.log")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| l.contains("TLS handshake")).collect();
    assert_eq!(lines.len(), reasons.len(), "one line per reason within a minute:\n{}", lines.join("\n"));
    assert!(!text.contains("Hint: increase the system open file limit"), "Zenoh's own warnings are in the log:\n{text}");
    let g = learner.gateway();
    assert_eq!(g["refused_handshakes"].as_u64(), Some(sent), "the final counts keep them: {g}");
    let _ = std::fs::remove_dir_all(&learner.run_dir);
    let _ = std::fs::remove_dir_all(&learner.scratch);
}

#[test]
fn a_host_joins_only_under_the_name_in_its_certificate() {
    if let Err(why) = can_make_namespaces() {
        eprintln!("skipped: network namespaces are not available here ({why})");
        return;
    }
    let mut learner = Learner::start("refusals-name", 1, "1000000");
    // host-a's valid certificate and key, saved as host-c's.
    for ext in ["pem", "key"] {
        std::fs::copy(learner.certs.join(format!("host-a.{ext}")), learner.certs.join(format!("host-c.{ext}"))).unwrap();
    }
    let tls = format!("tls/10.231.1.1:{PORT}");
    let good = learner.certs.to_str().unwrap().to_string();
    let run = learner.run.clone();
    let mut host_c = learner.join(1, "host-c", "host-c", &["--connect", &tls, "--run", &run, "--certs", &good]);
    says_why_and_keeps_asking(&learner, &mut host_c, "host-c", "this host's certificate names 'host-a', not 'host-c'");
    let g = learner.gateway();
    assert!(g["refused_joins"].as_u64().unwrap() >= 2, "{g}");
    assert!(g["last_join_refusal"].as_str().unwrap().contains("not 'host-c'"), "{g}");
    assert!(g["hosts"].as_object().unwrap().is_empty() && g["hosts_joined"] == 0, "a host joined under a name not its certificate's: {g}");

    // Under its certificate's name the same files join.
    drop(host_c);
    let mut host_a = learner.join(1, "host-a", "host-a", &["--connect", &tls, "--run", &run, "--certs", &good]);
    let t0 = Instant::now();
    while learner.gateway()["hosts"].get("host-a").is_none() {
        assert!(t0.elapsed() < SAYS_WHY_WITHIN, "host-a did not join: {}", std::fs::read_to_string(learner.log("host-a")).unwrap());
        std::thread::sleep(Duration::from_millis(200));
    }
    learner.stop();
    assert!(wait_with_limit(&mut host_a.0, Duration::from_secs(30)).success(), "host-a did not end with the run");
    let g = learner.gateway();
    assert_eq!((g["hosts_joined"].as_u64(), g["hosts"].as_object().unwrap().len()), (Some(1), 1), "{g}");
    let _ = std::fs::remove_dir_all(&learner.run_dir);
    let _ = std::fs::remove_dir_all(&learner.scratch);
}
