//! A host's name is the one in its certificate. Zenoh checks each link's certificate against
//! the run's CA but does not tell which link a query came on, so the name is tied to the
//! certificate here: a joining host sends its certificate and signs its join with the
//! certificate's key, and the learner's host admits the join only if the certificate is of the
//! run's CA, the signature is by its key, and the certificate names the host (its CN, or a DNS
//! name of its subjectAltName: `deploy/certs.sh` writes both). This adds to the link's TLS
//! checks; it does not replace them.

use crate::session::Certificates;
use anyhow::{Context, Result};
use rustls::SignatureScheme;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use rustls::sign::SigningKey;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// What a joining host sends to show that its name is its certificate's.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NameProof {
    /// The host's certificate (DER).
    pub certificate: Vec<u8>,
    /// ECDSA P-256 with SHA-256 (ASN.1) of [`signed_text`], by the certificate's key.
    pub signature: Vec<u8>,
}

/// What a host signs: the run, its name and how many actors it asks for (so that a proof for
/// one join is no proof for another run or name).
fn signed_text(run: &str, host: &str, actors: u32) -> Vec<u8> {
    format!("cocrit join: run {run}, host {host}, actors {actors}").into_bytes()
}

/// A joining host's certificate and the key that signs its joins.
pub struct HostKey {
    certificate: CertificateDer<'static>,
    key: Arc<dyn SigningKey>,
    key_file: String,
}

impl HostKey {
    /// The certificate and key of `certificates` (PEM, as `deploy/certs.sh` writes them).
    pub fn load(certificates: &Certificates) -> Result<Self> {
        let certificate = CertificateDer::from_pem_file(&certificates.certificate).with_context(|| format!("{} is not a PEM certificate", certificates.certificate.display()))?;
        let key = PrivateKeyDer::from_pem_file(&certificates.key).with_context(|| format!("{} is not a PEM private key", certificates.key.display()))?;
        let key_file = certificates.key.display().to_string();
        let key = rustls::crypto::ring::sign::any_ecdsa_type(&key).map_err(|e| anyhow::anyhow!("{key_file} is not an EC key ({e}); deploy/certs.sh makes EC P-256 keys"))?;
        Ok(Self { certificate, key, key_file })
    }

    /// The proof that host `host`, asking `run` for `actors` actors, holds its certificate's key.
    pub fn prove(&self, run: &str, host: &str, actors: u32) -> Result<NameProof> {
        let signer = self.key.choose_scheme(&[SignatureScheme::ECDSA_NISTP256_SHA256]).with_context(|| format!("{} is not an EC P-256 key (what deploy/certs.sh makes)", self.key_file))?;
        let signature = signer.sign(&signed_text(run, host, actors)).map_err(|e| anyhow::anyhow!("signing the join with {}: {e}", self.key_file))?;
        Ok(NameProof { certificate: self.certificate.to_vec(), signature })
    }
}

/// The learner's host's check of a joining host's name: the run's CA certificate.
pub struct NameCheck {
    ca: CertificateDer<'static>,
}

impl NameCheck {
    /// Checks names against the CA certificate in `ca` (PEM).
    pub fn load(ca: &Path) -> Result<Self> {
        let ca = CertificateDer::from_pem_file(ca).with_context(|| format!("{} is not a PEM certificate", ca.display()))?;
        webpki::anchor_from_trusted_cert(&ca).map_err(|e| anyhow::anyhow!("the run's CA certificate cannot be a trust anchor: {e}"))?;
        Ok(Self { ca })
    }

    /// Whether `proof` shows that the host asking `run` for `actors` actors is named `host`;
    /// the refusal's reason (for the host to read) otherwise.
    pub fn check(&self, run: &str, host: &str, actors: u32, proof: Option<&NameProof>) -> Result<(), String> {
        let proof = proof.ok_or_else(|| format!("host '{host}' sent no certificate with its join (a gateway of another cocrit version?): build both hosts from the same source"))?;
        let der = CertificateDer::from(proof.certificate.as_slice());
        let certificate = webpki::EndEntityCert::try_from(&der).map_err(|e| format!("host '{host}' sent a certificate that cannot be read ({e})"))?;
        let anchor = webpki::anchor_from_trusted_cert(&self.ca).map_err(|e| format!("the run's CA certificate cannot be a trust anchor: {e}"))?;
        certificate
            .verify_for_usage(&[webpki::ring::ECDSA_P256_SHA256], &[anchor], &[], UnixTime::now(), webpki::KeyUsage::client_auth(), None, None)
            .map_err(|e| format!("host '{host}' sent a certificate the run's CA did not sign for a client ({e})"))?;
        certificate
            .verify_signature(webpki::ring::ECDSA_P256_SHA256, &signed_text(run, host, actors), &proof.signature)
            .map_err(|e| format!("host '{host}''s join is not signed by its certificate's key ({e})"))?;
        let names = names_in(&proof.certificate)?;
        if names.iter().any(|name| name == host) {
            return Ok(());
        }
        let named = names.iter().map(|n| format!("'{n}'")).collect::<Vec<_>>().join(", ");
        Err(format!("this host's certificate names {named}, not '{host}': join with --host set to the certificate's name, or make a certificate for '{host}' (deploy/certs.sh --host {host})"))
    }
}

/// The names a certificate gives its holder: its subject's CNs, then its subjectAltName's DNS
/// names (each once).
fn names_in(der: &[u8]) -> Result<Vec<String>, String> {
    let (_, certificate) = x509_parser::parse_x509_certificate(der).map_err(|e| format!("a certificate that cannot be read ({e})"))?;
    let mut names: Vec<String> = certificate.subject().iter_common_name().filter_map(|cn| cn.as_str().ok()).map(str::to_string).collect();
    if let Ok(Some(san)) = certificate.subject_alternative_name() {
        for name in &san.value.general_names {
            if let x509_parser::extensions::GeneralName::DNSName(dns) = name
                && !names.iter().any(|n| n == dns)
            {
                names.push(dns.to_string());
            }
        }
    }
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;
    use std::process::Command;

    /// A folder of certificates made by `deploy/certs.sh` with `args`, or None without openssl.
    fn certs(tag: &str, args: &[&str]) -> Option<PathBuf> {
        let dir = std::env::temp_dir().join(format!("cocrit-identity-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../certs.sh");
        let out = Command::new("bash").arg(script).arg("--out").arg(&dir).args(args).output().ok()?;
        if !out.status.success() {
            eprintln!("skipped: deploy/certs.sh failed (openssl missing?): {}", String::from_utf8_lossy(&out.stderr));
            return None;
        }
        Some(dir)
    }

    fn key(dir: &Path, host: &str) -> HostKey {
        HostKey::load(&Certificates::in_dir(dir, host).unwrap()).unwrap()
    }

    #[test]
    fn a_join_is_admitted_only_under_its_certificates_name_and_run_ca_and_key() {
        let (Some(run), Some(other)) = (certs("run", &["--learner", "10.0.0.1", "--host", "host-a", "--host", "host-b"]), certs("other", &["--learner", "10.0.0.1", "--host", "host-a"])) else { return };
        let check = NameCheck::load(&run.join("ca.pem")).unwrap();
        let a = key(&run, "host-a");
        assert_eq!(check.check("r1", "host-a", 2, Some(&a.prove("r1", "host-a", 2).unwrap())), Ok(()));
        assert_eq!(names_in(&a.certificate).unwrap(), ["host-a"], "certs.sh writes the name as the CN and the DNS name");

        // host-a's certificate and key saved as host-c's: the name is the certificate's.
        std::fs::copy(run.join("host-a.pem"), run.join("host-c.pem")).unwrap();
        std::fs::copy(run.join("host-a.key"), run.join("host-c.key")).unwrap();
        let e = check.check("r1", "host-c", 2, Some(&key(&run, "host-c").prove("r1", "host-c", 2).unwrap())).unwrap_err();
        assert!(e.contains("names 'host-a', not 'host-c'") && e.contains("deploy/certs.sh --host host-c"), "{e}");

        // A proof is for its run, name and actor count only.
        let proof = a.prove("r1", "host-a", 2).unwrap();
        for (run_name, host, actors) in [("r2", "host-a", 2), ("r1", "host-b", 2), ("r1", "host-a", 3)] {
            let e = check.check(run_name, host, actors, Some(&proof)).unwrap_err();
            assert!(e.contains("not signed by its certificate's key"), "{run_name} {host} {actors}: {e}");
        }
        // host-b's certificate with host-a's signature.
        let b = key(&run, "host-b");
        let forged = NameProof { certificate: b.certificate.to_vec(), signature: proof.signature.clone() };
        assert!(check.check("r1", "host-b", 2, Some(&forged)).unwrap_err().contains("not signed by its certificate's key"));

        // A certificate of another CA, under the right name and signed by its own key.
        let stranger = key(&other, "host-a");
        let e = check.check("r1", "host-a", 2, Some(&stranger.prove("r1", "host-a", 2).unwrap())).unwrap_err();
        assert!(e.contains("the run's CA did not sign"), "{e}");
        let e = check.check("r1", "host-a", 2, None).unwrap_err();
        assert!(e.contains("sent no certificate"), "{e}");
        let e = check.check("r1", "host-a", 2, Some(&NameProof { certificate: b"not DER".to_vec(), signature: vec![] })).unwrap_err();
        assert!(e.contains("cannot be read"), "{e}");
        for dir in [run, other] {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }
}
