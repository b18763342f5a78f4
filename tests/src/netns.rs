//! Network namespaces as hosts for the tests of actors on other hosts: a learner's namespace
//! and remote ones, each remote joined to the learner's by a veth pair of its own, and the
//! run's certificates made by `deploy/certs.sh`. Needs root, `ip` and `openssl`.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// Runs a command, panicking with its output if it fails.
fn sh(args: &[&str]) {
    let out = Command::new(args[0]).args(&args[1..]).output().unwrap_or_else(|e| panic!("{args:?}: {e}"));
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Tells apart the namespaces of the tests that run at once in one process.
static NEXT_SET: AtomicU32 = AtomicU32::new(0);
/// Tells apart their probes of whether namespaces can be made.
static NEXT_PROBE: AtomicU32 = AtomicU32::new(0);

/// Network namespaces joined to the first (the learner's host) by one veth pair each, removed
/// on drop.
pub struct Hosts {
    tag: String,
    names: Vec<String>,
}

impl Hosts {
    /// The learner's namespace and `remotes` others; remote k reaches the learner at
    /// 10.231.k.1 and is 10.231.k.2.
    pub fn new(remotes: usize) -> Self {
        let tag = format!("{}{}", std::process::id() % 10_000, NEXT_SET.fetch_add(1, Ordering::Relaxed) % 10);
        let names: Vec<String> = (0..=remotes).map(|k| format!("ccr{tag}h{k}")).collect();
        let hosts = Self { tag, names };
        for name in &hosts.names {
            sh(&["ip", "netns", "add", name]);
            sh(&["ip", "-n", name, "link", "set", "lo", "up"]);
        }
        for k in 1..=remotes {
            let (l, r) = (hosts.learner_link(k), format!("ccr{}r{k}", hosts.tag));
            sh(&["ip", "link", "add", &l, "netns", &hosts.names[0], "type", "veth", "peer", "name", &r, "netns", &hosts.names[k]]);
            sh(&["ip", "-n", &hosts.names[0], "addr", "add", &format!("10.231.{k}.1/24"), "dev", &l]);
            sh(&["ip", "-n", &hosts.names[k], "addr", "add", &format!("10.231.{k}.2/24"), "dev", &r]);
            sh(&["ip", "-n", &hosts.names[0], "link", "set", &l, "up"]);
            sh(&["ip", "-n", &hosts.names[k], "link", "set", &r, "up"]);
        }
        hosts
    }

    fn learner_link(&self, k: usize) -> String {
        format!("ccr{}l{k}", self.tag)
    }

    /// Starts `program args` inside namespace `k`, its output into `log`.
    pub fn spawn(&self, k: usize, program: &Path, args: &[&str], log: &Path) -> Child {
        let log = std::fs::File::create(log).unwrap();
        Command::new("ip")
            .args(["netns", "exec", &self.names[k]])
            .arg(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap()
    }

    /// Takes remote `k`'s link down (`up` false) or up again, on the learner's side.
    pub fn set_link(&self, k: usize, up: bool) {
        sh(&["ip", "-n", &self.names[0], "link", "set", &self.learner_link(k), if up { "up" } else { "down" }]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for name in &self.names {
            let _ = Command::new("ip").args(["netns", "del", name]).status();
        }
    }
}

/// Whether namespaces can be made here (and certificates), or why not.
pub fn can_make_namespaces() -> Result<(), String> {
    if !Command::new("openssl").arg("version").output().is_ok_and(|o| o.status.success()) {
        return Err("no `openssl` command for deploy/certs.sh (apt-get install openssl)".into());
    }
    let probe = format!("ccrprobe{}-{}", std::process::id(), NEXT_PROBE.fetch_add(1, Ordering::Relaxed));
    match Command::new("ip").args(["netns", "add", &probe]).output() {
        Ok(out) if out.status.success() => {
            let _ = Command::new("ip").args(["netns", "del", &probe]).status();
            Ok(())
        }
        Ok(out) => Err(format!("`ip netns add` failed: {}", String::from_utf8_lossy(&out.stderr).trim())),
        Err(e) => Err(format!("no `ip` command: {e}")),
    }
}

/// A JSON file the run wrote (`gateway.json`, `summary.json`).
pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// `deploy/certs.sh` with these arguments.
pub fn certs(args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/certs.sh");
    let out = Command::new("bash").arg(script).args(args).output().unwrap();
    assert!(out.status.success(), "certs.sh {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}
