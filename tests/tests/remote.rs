//! Actors on other hosts, with network namespaces as hosts: a learner in one namespace, actor
//! hosts in two others, each on its own veth link, over TLS with client certificates made by
//! `deploy/certs.sh`. The run finishes with both remote hosts' transitions and the learner's
//! weights at both, those of the restarted learner too (it is killed after its first
//! checkpoint); one link goes down mid-run and comes back (counted both ways); the gateway is
//! killed and restarted with the hosts it had admitted; a host
//! with a certificate of another CA gets nothing in; malformed samples sent over the network
//! by a host with a valid certificate are refused and counted. Needs root, `ip` and `openssl`
//! (skipped with a message otherwise).

use cocrit_tests::netns::{can_make_namespaces, certs, read_json, Hosts};
use cocrit_tests::{bin_dir, fresh_run_dir, kill_learners_after_first_checkpoint, pids_matching, summary, wait_for_path, wait_with_limit};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

const LIMIT: Duration = Duration::from_secs(300);
const PORT: u16 = 7447;

/// Sends `payload` to the run's upstream key over TLS as host `host` from namespace `k`, with
/// a throwaway Zenoh client in a child process (`ip netns exec` this test binary is not
/// possible), and returns the reply's text.
fn send_raw(hosts: &Hosts, k: usize, run: &str, certs: &Path, host: &str, payload_hex: &str, log: &Path) -> String {
    // The client is the gateway binary itself, in its diagnostic mode.
    let gateway = bin_dir().join("cocrit-gateway");
    let args = ["send-raw", "--connect", &format!("tls/10.231.{k}.1:{PORT}"), "--run", run, "--host", host, "--certs", certs.to_str().unwrap(), "--payload-hex", payload_hex];
    let mut child = hosts.spawn(k, &gateway, &args, log);
    let status = wait_with_limit(&mut child, Duration::from_secs(30));
    let text = std::fs::read_to_string(log).unwrap();
    assert!(status.success(), "send-raw failed: {text}");
    text.lines().last().unwrap_or_default().to_string()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn remote_hosts_over_tls_feed_the_learner_survive_a_cut_link_and_let_no_stranger_in() {
    if let Err(why) = can_make_namespaces() {
        eprintln!("skipped: network namespaces are not available here ({why})");
        return;
    }
    let hosts = Hosts::new(2);
    let run_dir = fresh_run_dir("remote");
    let run = run_dir.file_name().unwrap().to_str().unwrap().to_string();
    let scratch: PathBuf = fresh_run_dir("remote-hosts");
    std::fs::create_dir_all(&scratch).unwrap();
    let (good, foreign) = (scratch.join("certs"), scratch.join("foreign-certs"));
    certs(&["--out", good.to_str().unwrap(), "--learner", "10.231.1.1,10.231.2.1", "--host", "host-a", "--host", "host-b"]);
    certs(&["--out", foreign.to_str().unwrap(), "--learner", "10.231.1.1", "--host", "intruder"]);

    let launch = bin_dir().join("cocrit-launch");
    let learner_args = [
        "--run-dir", run_dir.to_str().unwrap(), "--env", "inverted_pendulum_swingup", "--algo", "ddpg", "--actors", "1", "--steps", "14000", "--warmup", "1000",
        "--eval-every", "5000", "--eval-episodes", "1", "--seed", "2", "--checkpoint-every", "5000", "--listen", &format!("tls/0.0.0.0:{PORT}"), "--certs", good.to_str().unwrap(),
    ];
    let mut learner = hosts.spawn(0, &launch, &learner_args, &scratch.join("launcher.log"));
    wait_for_path(&run_dir.join("gateway.json"), Duration::from_secs(60));
    let gateway = bin_dir().join("cocrit-gateway");
    let mut remotes: Vec<Child> = (1..=2)
        .map(|k| {
            let name = if k == 1 { "host-a" } else { "host-b" };
            let dir = scratch.join(name);
            let args = ["join", "--connect", &format!("tls/10.231.{k}.1:{PORT}"), "--run", &run, "--actors", "1", "--host", name, "--certs", good.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()];
            hosts.spawn(k, &gateway, &args, &scratch.join(format!("{name}.log")))
        })
        .collect();

    // A stranger: a certificate of another CA, from host a's namespace. It keeps trying to join.
    let mut intruder = hosts.spawn(
        1,
        &gateway,
        &["join", "--connect", &format!("tls/10.231.1.1:{PORT}"), "--run", &run, "--actors", "1", "--host", "intruder", "--certs", foreign.to_str().unwrap(), "--run-dir", scratch.join("intruder").to_str().unwrap()],
        &scratch.join("intruder.log"),
    );

    // Both hosts in and sending; then host b's link goes down for 3 leases and comes back.
    let started = Instant::now();
    loop {
        let g = read_json(&run_dir.join("gateway.json"));
        if g["hosts_joined"] == 2 && g["transition_batches"].as_u64().unwrap() > 20 {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(120), "the remote hosts did not join: {g}");
        std::thread::sleep(Duration::from_millis(200));
    }
    // A learner restart reaches the remote actors as it does local ones: the new epoch's weights.
    kill_learners_after_first_checkpoint(&[&run_dir], LIMIT);
    // Malformed samples from a host with a valid certificate: refused with the reason, counted.
    let reply = send_raw(&hosts, 2, &run, &good, "host-b", &hex(b"not an envelope"), &scratch.join("raw-1.log"));
    assert!(reply.contains("refused") && reply.contains("not a cocrit envelope"), "{reply}");
    let mut nan_batch = Vec::new();
    nan_batch.extend_from_slice(b"CCRT");
    nan_batch.extend_from_slice(&cocrit_protocol::PROTOCOL_VERSION.to_le_bytes());
    nan_batch.extend_from_slice(&[1, 0, 0, 0]);
    nan_batch.extend_from_slice(&0u64.to_le_bytes());
    let header = cocrit_protocol::messages::TransitionHeader { actor_id: 2, rows: 1, obs_dim: 5, act_dim: 1, sequence: 1, ..Default::default() };
    nan_batch.extend_from_slice(bytemuck::bytes_of(&header));
    let width = cocrit_protocol::messages::TransitionRow::width(5, 1);
    nan_batch.extend((0..width).flat_map(|_| f32::NAN.to_le_bytes()));
    let reply = send_raw(&hosts, 2, &run, &good, "host-b", &hex(&nan_batch), &scratch.join("raw-2.log"));
    assert!(reply.contains("refused") && reply.contains("non-finite"), "{reply}");

    // Host b's link goes down: noticed within a few leases; it comes back once the link is up.
    let wait_for = |what: &str, field: &str, limit: Duration| {
        let t0 = Instant::now();
        loop {
            let g = read_json(&run_dir.join("gateway.json"));
            if g[field].as_u64().unwrap() >= 1 {
                eprintln!("{what} after {:.1} s", t0.elapsed().as_secs_f64());
                return;
            }
            assert!(t0.elapsed() < limit, "{what}: not within {limit:?}: {g}");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    hosts.set_link(2, false);
    wait_for("the cut link was noticed", "host_disconnects", Duration::from_secs(20));
    hosts.set_link(2, true);
    wait_for("the host came back", "host_returns", Duration::from_secs(30));

    // The gateway dies: the launcher restarts it, and it keeps the hosts it had admitted.
    let gateway_pids = pids_matching(&["cocrit-gateway", "serve", run_dir.to_str().unwrap()]);
    assert_eq!(gateway_pids.len(), 1, "one gateway of the run");
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(gateway_pids[0]), nix::sys::signal::Signal::SIGKILL).unwrap();

    assert!(wait_with_limit(&mut learner, LIMIT).success(), "logs in {} and {}", run_dir.display(), scratch.display());
    for remote in &mut remotes {
        assert!(wait_with_limit(remote, Duration::from_secs(30)).success(), "a remote host did not end with the run: {}", scratch.display());
    }
    let _ = intruder.kill();
    let _ = intruder.wait();

    let s = summary(&run_dir);
    assert_eq!((s["completed"].as_bool(), s["actors"].as_u64(), s["remote_actors"].as_u64(), s["learner_restarts"].as_u64()), (Some(true), Some(1), Some(2), Some(1)), "{s}");
    let remote_steps = s["remote_env_steps"].as_u64().unwrap();
    assert!(remote_steps > 0 && remote_steps < s["env_steps"].as_u64().unwrap(), "{s}");
    assert_eq!(s["rejected_transitions"], 0, "nothing malformed reached the learner: {s}");
    let g = read_json(&run_dir.join("gateway.json"));
    assert_eq!(g["hosts_joined"], 2, "{g}");
    assert!(g["hosts"].get("intruder").is_none(), "a host without a certificate of the run's CA joined: {g}");
    assert_eq!(g["rejected_samples"], 2, "{g}");
    assert_eq!(g["unknown_actor_samples"], 0, "the restarted gateway forgot an admitted host: {g}");
    assert_eq!(read_json(&run_dir.join("supervisor.json"))["gateway_restarts"], 1);
    assert!(g["host_disconnects"].as_u64().unwrap() >= 1 && g["host_returns"].as_u64().unwrap() >= 1, "the restarted gateway lost the cut and the return: {g}");
    for name in ["host-a", "host-b"] {
        let r = read_json(&scratch.join(name).join("gateway.json"));
        assert!(r["policy_version"].as_u64().unwrap() > 0 && r["learner_epoch"] == 2, "{name} did not get the restarted learner's weights: {r}");
        assert!(r["transition_batches_acknowledged"].as_u64().unwrap() > 0, "{name}: {r}");
        assert_eq!(r["refused_samples"], 0, "{name}: {r}");
    }
    let intruder_log = std::fs::read_to_string(scratch.join("intruder.log")).unwrap();
    assert!(!intruder_log.contains("joined the run"), "{intruder_log}");
    let _ = std::fs::remove_dir_all(&run_dir);
    let _ = std::fs::remove_dir_all(&scratch);
}
