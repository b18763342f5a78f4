//! Why a joining host has no link to the learner's host. Zenoh retries its link in silence, so
//! the joining side makes a TCP connection and a TLS handshake of its own to the endpoint, with
//! this host's certificates, and puts what went wrong in words: the endpoint unreachable, the
//! learner's host's certificate refused here, this host's certificate refused there, or the two
//! ends speaking different protocols (TLS against plain TCP). It sends nothing past the
//! handshake, so the learner's host counts each try as one refused or dropped connection.

use crate::session::Certificates;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use rustls::{AlertDescription, CertificateError, ClientConfig, ClientConnection, RootCertStore};
use std::io::{ErrorKind, Read};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::time::Duration;

/// How long each step of a try may take: the TCP connection, the answer to the TLS hello, and
/// the learner's host's verdict on this host's certificate after the handshake.
const STEP_TIMEOUT: Duration = Duration::from_secs(3);

/// Why `endpoint` (`tls/ADDRESS:PORT`, or `tcp/...` when `certificates` is None) gives no link.
pub fn why_no_link(endpoint: &str, certificates: Option<&Certificates>) -> String {
    let Some((_, address)) = endpoint.split_once('/') else { return format!("endpoint '{endpoint}' has no protocol") };
    let Some(target) = address.to_socket_addrs().ok().and_then(|mut a| a.next()) else { return format!("cannot resolve '{address}' to an address") };
    let mut tcp = match TcpStream::connect_timeout(&target, STEP_TIMEOUT) {
        Ok(tcp) => tcp,
        Err(e) => return format!("cannot reach {address} ({e}): is the run started there with --listen?"),
    };
    if tcp.set_read_timeout(Some(STEP_TIMEOUT)).is_err() {
        return format!("connected to {address}, but cannot wait on the connection");
    }
    let host = address.rsplit_once(':').map_or(address, |(host, _)| host).trim_matches(['[', ']']);
    match certificates {
        Some(certs) => tls_verdict(&mut tcp, host, address, certs),
        None => plain_verdict(&mut tcp, target, host, address),
    }
}

/// A handshake with this host's certificates: which side refused which certificate, or that
/// the other end does not speak TLS.
fn tls_verdict(tcp: &mut TcpStream, host: &str, address: &str, certs: &Certificates) -> String {
    let mut tls = match client(host, certs) {
        Ok(tls) => tls,
        Err(e) => return e,
    };
    let ca = certs.ca.display();
    let mine = certs.certificate.display();
    while tls.is_handshaking() {
        if let Err(e) = tls.complete_io(tcp) {
            return match rustls_error(&e) {
                Some(rustls::Error::InvalidCertificate(CertificateError::NotValidForName | CertificateError::NotValidForNameContext { .. })) => {
                    format!("the learner's host's certificate is not valid for the address '{host}' this host connects to (make it with deploy/certs.sh --learner {host})")
                }
                Some(rustls::Error::InvalidCertificate(e)) => format!("this host refuses the learner's host's certificate ({e}): it is not of the CA in {ca}; copy the run's ca.pem and this host's pair from the run's deploy/certs.sh folder"),
                Some(rustls::Error::AlertReceived(alert)) => refused_there(*alert, &mine.to_string()),
                Some(rustls::Error::InvalidMessage(_) | rustls::Error::InappropriateMessage { .. } | rustls::Error::InappropriateHandshakeMessage { .. }) => not_tls(address, &e),
                None if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::UnexpectedEof | ErrorKind::ConnectionReset) => not_tls(address, &e),
                _ => format!("the TLS handshake with {address} failed: {e}"),
            };
        }
    }
    // With TLS 1.3 the learner's host judges this host's certificate once the handshake is
    // over on this side: a refusal comes as an alert, an acceptance as silence (its Zenoh
    // waits for this side to speak).
    for _ in 0..8 {
        match tls.complete_io(tcp) {
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                return format!("the learner's host at {address} accepts this host's TLS link; Zenoh's session on it is not up yet");
            }
            Err(e) => {
                return match rustls_error(&e) {
                    Some(rustls::Error::AlertReceived(alert)) => refused_there(*alert, &mine.to_string()),
                    _ => format!("the learner's host at {address} ended the TLS link after the handshake: {e}"),
                };
            }
            Ok((0, 0)) => return format!("the learner's host at {address} closed the TLS link after the handshake"),
            Ok(_) => {}
        }
    }
    format!("the learner's host at {address} accepts this host's TLS link; Zenoh's session on it is not up yet")
}

/// The other end gave no TLS answer to this host's hello.
fn not_tls(address: &str, e: &std::io::Error) -> String {
    format!("{address} gives no TLS answer ({e}): does the learner's host listen on plain TCP (--insecure)? Then connect with tcp/{address} --insecure")
}

/// What an alert from the learner's host says of this host's certificate.
fn refused_there(alert: AlertDescription, certificate: &str) -> String {
    match alert {
        // A certificate whose issuer has the name of the run's CA but is another CA fails its
        // signature check there: rustls answers that with DecryptError.
        AlertDescription::UnknownCA | AlertDescription::BadCertificate | AlertDescription::CertificateUnknown | AlertDescription::CertificateExpired | AlertDescription::CertificateRequired | AlertDescription::DecryptError => {
            format!("the learner's host refuses this host's certificate {certificate} ({alert:?}): the run's CA did not sign it; make it in the run's deploy/certs.sh folder (deploy/certs.sh --out DIR --host NAME)")
        }
        _ => format!("the learner's host ended the TLS handshake ({alert:?})"),
    }
}

/// This side of a TLS link, as Zenoh's makes it: the run's CA, this host's certificate, the
/// endpoint's host as the name the learner's host's certificate must be valid for.
fn client(host: &str, certs: &Certificates) -> Result<ClientConnection, String> {
    let mut roots = RootCertStore::empty();
    let ca = CertificateDer::from_pem_file(&certs.ca).map_err(|e| format!("{} is not a PEM certificate ({e})", certs.ca.display()))?;
    roots.add(ca).map_err(|e| format!("{} is not a CA certificate ({e})", certs.ca.display()))?;
    let chain = vec![CertificateDer::from_pem_file(&certs.certificate).map_err(|e| format!("{} is not a PEM certificate ({e})", certs.certificate.display()))?];
    let key = PrivateKeyDer::from_pem_file(&certs.key).map_err(|e| format!("{} is not a PEM private key ({e})", certs.key.display()))?;
    let config = ClientConfig::builder_with_provider(ring())
        .with_safe_default_protocol_versions()
        .map_err(|e| format!("TLS set-up: {e}"))?
        .with_root_certificates(roots)
        .with_client_auth_cert(chain, key)
        .map_err(|e| format!("{} and {} do not make a client certificate ({e})", certs.certificate.display(), certs.key.display()))?;
    connection(config, host)
}

/// A plain TCP endpoint: a TLS hello tells whether the other end speaks TLS instead (it answers
/// with a TLS record); the connection is dropped before any certificate is judged.
fn plain_verdict(tcp: &mut TcpStream, target: SocketAddr, host: &str, address: &str) -> String {
    let config = match ClientConfig::builder_with_provider(ring()).with_safe_default_protocol_versions() {
        Ok(builder) => builder.with_root_certificates(RootCertStore::empty()).with_no_client_auth(),
        Err(e) => return format!("TLS set-up: {e}"),
    };
    let mut hello = match connection(config, host) {
        Ok(tls) => tls,
        Err(e) => return e,
    };
    let mut answer = [0u8; 2];
    let speaks_tls = hello.write_tls(tcp).is_ok() && tcp.read_exact(&mut answer).is_ok() && matches!(answer, [0x15 | 0x16, 0x03]);
    if speaks_tls {
        format!("the learner's host at {target} speaks TLS, not plain TCP: connect with tls/{address} and --certs DIR (the run's certificates, deploy/certs.sh), without --insecure")
    } else {
        format!("{address} takes TCP connections, but no Zenoh session comes up on them (not a cocrit gateway?)")
    }
}

/// The crypto of Zenoh's TLS link: rustls with ring (deprecated by rustls only for lacking
/// post-quantum key exchange, which Zenoh's link does not offer either).
#[allow(deprecated)]
fn ring() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn connection(config: ClientConfig, host: &str) -> Result<ClientConnection, String> {
    let name = ServerName::try_from(host.to_string()).map_err(|e| format!("'{host}' cannot name a TLS server ({e})"))?;
    ClientConnection::new(Arc::new(config), name).map_err(|e| format!("TLS set-up: {e}"))
}

/// The TLS error inside an I/O error from rustls, if there is one.
fn rustls_error(e: &std::io::Error) -> Option<&rustls::Error> {
    e.get_ref().and_then(|inner| inner.downcast_ref::<rustls::Error>())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;
    use std::path::Path;

    /// The run's certificates made by `deploy/certs.sh` for host `host`, or None without openssl.
    fn certificates(host: &str) -> Option<(std::path::PathBuf, Certificates)> {
        let dir = std::env::temp_dir().join(format!("cocrit-reach-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../certs.sh");
        let out = std::process::Command::new("bash").arg(script).arg("--out").arg(&dir).args(["--learner", "127.0.0.1", "--host", host]).output().ok()?;
        if !out.status.success() {
            eprintln!("skipped: deploy/certs.sh failed (openssl missing?): {}", String::from_utf8_lossy(&out.stderr));
            return None;
        }
        let certs = Certificates::in_dir(&dir, host).ok()?;
        Some((dir, certs))
    }

    #[test]
    fn an_endpoint_with_no_listener_or_a_plain_one_is_told_apart() {
        let Some((dir, certs)) = certificates("host-a") else { return };
        // A port nothing listens on: taken, then let go.
        let free = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
        let why = why_no_link(&format!("tls/{free}"), Some(&certs));
        assert!(why.starts_with(&format!("cannot reach {free}")), "{why}");

        // A plain TCP listener that reads and never answers, as Zenoh's does a TLS hello.
        let plain = TcpListener::bind("127.0.0.1:0").unwrap();
        let address = plain.local_addr().unwrap();
        std::thread::spawn(move || {
            let (mut conn, _) = plain.accept().unwrap();
            let _ = conn.read(&mut [0u8; 4096]);
            std::thread::sleep(STEP_TIMEOUT * 2);
        });
        let why = why_no_link(&format!("tls/{address}"), Some(&certs));
        assert!(why.contains("gives no TLS answer") && why.contains(&format!("tcp/{address} --insecure")), "{why}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
