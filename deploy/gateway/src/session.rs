//! The Zenoh session between the learner's host (which listens) and the others (which
//! connect): TLS with client certificates unless `--insecure`, no scouting (only the named
//! endpoint), a short link lease so that a cut link is noticed within seconds, and on the
//! listening side access control that allows the run's keys and, of other runs, only joins
//! (which it answers with a refusal).

use crate::wire::Keys;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Zenoh's link lease: a peer that sends nothing for this long (keep-alives go 4 times per
/// lease) is taken as gone.
pub const LEASE_MS: u64 = 3000;
/// How often a remote host says it is there, and how long the learner's host waits without a
/// word before it counts the host as gone: our own liveness signal, since Zenoh's transport
/// does not always close within its lease while a link is down.
pub const HEARTBEAT_EVERY: std::time::Duration = std::time::Duration::from_millis(500);
pub const HOST_SILENCE: std::time::Duration = std::time::Duration::from_millis(LEASE_MS);

/// How long a connecting side's opening waits for its first link.
pub const FIRST_LINK_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(3);

/// How this side reaches the other.
#[derive(Debug, Clone)]
pub enum Side {
    /// The learner's host: listens on the endpoint.
    Listen(String),
    /// A remote host: connects to the endpoint (and after a cut keeps trying until it is back).
    Connect(String),
}

/// The certificates of one host, as `deploy/certs.sh` writes them: the run's CA and this
/// host's key and certificate (signed by that CA, usable by a server and a client).
#[derive(Debug, Clone)]
pub struct Certificates {
    pub ca: PathBuf,
    pub certificate: PathBuf,
    pub key: PathBuf,
}

impl Certificates {
    /// `DIR/ca.pem`, `DIR/HOST.pem` and `DIR/HOST.key`; each must exist.
    pub fn in_dir(dir: &Path, host: &str) -> Result<Self> {
        let certs = Self { ca: dir.join("ca.pem"), certificate: dir.join(format!("{host}.pem")), key: dir.join(format!("{host}.key")) };
        for file in [&certs.ca, &certs.certificate, &certs.key] {
            anyhow::ensure!(file.is_file(), "no {} (make the run's certificates with deploy/certs.sh --out {} --host {host} ..., or pass --insecure for plain TCP)", file.display(), dir.display());
        }
        Ok(certs)
    }
}

/// The endpoint `proto/address:port`, checked: `tls/...` with certificates, `tcp/...` only
/// insecure.
fn check_endpoint(endpoint: &str, secure: bool) -> Result<()> {
    let (proto, rest) = endpoint.split_once('/').with_context(|| format!("endpoint '{endpoint}' has no protocol: write e.g. tls/10.0.0.1:7447"))?;
    anyhow::ensure!(rest.rsplit_once(':').is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok()), "endpoint '{endpoint}' needs ADDRESS:PORT after '{proto}/', e.g. tls/10.0.0.1:7447");
    match (proto, secure) {
        ("tls", true) | ("tcp", false) => Ok(()),
        ("tcp", true) => anyhow::bail!("endpoint '{endpoint}' is plain TCP: use tls/... (the default), or pass --insecure to accept unauthenticated, unencrypted links"),
        ("tls", false) => anyhow::bail!("endpoint '{endpoint}' is TLS but --insecure was given: use tcp/... with --insecure, or drop --insecure"),
        _ => anyhow::bail!("endpoint '{endpoint}': protocol '{proto}' is not supported (allowed: tls, or tcp with --insecure)"),
    }
}

/// The session's configuration. `certificates` None means plain TCP (`--insecure`); on the
/// listening side access control admits the keys of `keys`' run, and queries for the join key
/// of any run.
pub fn config(side: &Side, certificates: Option<&Certificates>, keys: &Keys) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let json = |v: serde_json::Value| v.to_string();
    let mut set = |key: &str, value: serde_json::Value| c.insert_json5(key, &json(value)).map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"));
    let endpoint = match side {
        Side::Listen(e) | Side::Connect(e) => e,
    };
    check_endpoint(endpoint, certificates.is_some())?;
    set("scouting/multicast/enabled", false.into())?;
    set("scouting/gossip/enabled", false.into())?;
    set("transport/link/tx/lease", LEASE_MS.into())?;
    set("transport/link/protocols", serde_json::json!([if certificates.is_some() { "tls" } else { "tcp" }]))?;
    match side {
        Side::Listen(e) => {
            set("mode", "peer".into())?;
            set("listen/endpoints", serde_json::json!([e]))?;
        }
        Side::Connect(e) => {
            set("mode", "client".into())?;
            set("connect/endpoints", serde_json::json!([e]))?;
            // A first link that is not up within FIRST_LINK_TIMEOUT fails the opening (the
            // joining side says why and opens again); a link cut later Zenoh retries for as
            // long as it takes.
            set("connect/exit_on_failure", false.into())?;
            set("connect/timeout_ms", (FIRST_LINK_TIMEOUT.as_millis() as u64).into())?;
        }
    }
    if let Some(certs) = certificates {
        let path = |p: &Path| -> Result<serde_json::Value> { Ok(p.canonicalize().with_context(|| format!("{}", p.display()))?.to_string_lossy().into_owned().into()) };
        set("transport/link/tls/root_ca_certificate", path(&certs.ca)?)?;
        set("transport/link/tls/enable_mtls", true.into())?;
        match side {
            Side::Listen(_) => {
                set("transport/link/tls/listen_certificate", path(&certs.certificate)?)?;
                set("transport/link/tls/listen_private_key", path(&certs.key)?)?;
            }
            Side::Connect(_) => {
                set("transport/link/tls/connect_certificate", path(&certs.certificate)?)?;
                set("transport/link/tls/connect_private_key", path(&certs.key)?)?;
            }
        }
    }
    if matches!(side, Side::Listen(_)) {
        set(
            "access_control",
            serde_json::json!({
                "enabled": true,
                "default_permission": "deny",
                "rules": [
                    {
                        "id": "the-run",
                        "messages": ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable"],
                        "flows": ["egress", "ingress"],
                        "permission": "allow",
                        "key_exprs": [keys.all()],
                    },
                    {
                        "id": "joins-of-other-runs-in",
                        "messages": ["query"],
                        "flows": ["ingress"],
                        "permission": "allow",
                        "key_exprs": [Keys::joins_of_any_run()],
                    },
                    {
                        "id": "joins-of-other-runs-out",
                        "messages": ["reply", "declare_queryable"],
                        "flows": ["egress"],
                        "permission": "allow",
                        "key_exprs": [Keys::joins_of_any_run()],
                    },
                ],
                "subjects": [{ "id": "every-peer" }],
                "policies": [{ "rules": ["the-run", "joins-of-other-runs-in", "joins-of-other-runs-out"], "subjects": ["every-peer"] }],
            }),
        )?;
    }
    Ok(c)
}

/// Turns a Zenoh error into one that says what was being done (`zenoh::Error` is a boxed
/// error that `?` does not convert by itself).
pub fn zenoh_error(what: &str) -> impl Fn(zenoh::Error) -> anyhow::Error {
    let what = what.to_string();
    move |e| anyhow::anyhow!("{what}: {e}")
}

/// Opens the session.
pub fn open(config: zenoh::Config) -> Result<zenoh::Session> {
    use zenoh::Wait;
    zenoh::open(config).wait().map_err(zenoh_error("opening the Zenoh session"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_must_match_the_security_mode() {
        assert!(check_endpoint("tls/10.0.0.1:7447", true).is_ok());
        assert!(check_endpoint("tcp/127.0.0.1:7447", false).is_ok());
        let e = check_endpoint("tcp/10.0.0.1:7447", true).unwrap_err().to_string();
        assert!(e.contains("--insecure"), "{e}");
        let e = check_endpoint("tls/10.0.0.1:7447", false).unwrap_err().to_string();
        assert!(e.contains("drop --insecure"), "{e}");
        for bad in ["10.0.0.1:7447", "tls/10.0.0.1", "tls/:7447", "udp/10.0.0.1:7447", "tls/10.0.0.1:99999"] {
            assert!(check_endpoint(bad, true).is_err(), "{bad}");
        }
    }

    #[test]
    fn an_insecure_listener_configures_and_a_missing_certificate_is_named() {
        assert!(config(&Side::Listen("tcp/127.0.0.1:7447".into()), None, &Keys::new("r").unwrap()).is_ok());
        let dir = std::env::temp_dir().join(format!("cocrit-no-certs-{}", std::process::id()));
        let e = Certificates::in_dir(&dir, "learner").unwrap_err().to_string();
        assert!(e.contains("ca.pem") && e.contains("deploy/certs.sh"), "{e}");
    }
}
