//! The run namespace: the prefix of every service name of one run, derived from its run dir.
//!
//! Two runs on one machine have different run dirs and so never open each other's services;
//! the same run dir (a resumed run) always maps to the same namespace.

use std::path::Path;

/// The service-name prefix of one run, e.g. `cocrit/swingup-3f2a9c1e`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunNamespace(String);

impl RunNamespace {
    /// The namespace of the run living in `run_dir` (which must exist, so that it can be
    /// canonicalized and two spellings of one folder agree).
    pub fn for_run_dir(run_dir: &Path) -> std::io::Result<Self> {
        let canonical = run_dir.canonicalize()?;
        let base: String = canonical
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
            .take(24)
            .collect();
        let hash = fnv1a64(canonical.as_os_str().as_encoded_bytes());
        Ok(Self(format!("cocrit/{base}-{:08x}", hash as u32)))
    }

    /// A namespace with an explicit name (tests, tools).
    pub fn named(name: &str) -> Self {
        Self(format!("cocrit/{name}"))
    }

    /// The full service name of `service` in this namespace.
    pub fn service(&self, service: &str) -> String {
        format!("{}/{service}", self.0)
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// FNV-1a, 64 bit: a stable hash for names and layouts (std's hasher is not stable across
/// builds, and both sides of a channel must agree).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_dir_same_namespace_and_different_dirs_differ() {
        let base = std::env::temp_dir().join(format!("cocrit-ns-{}", std::process::id()));
        let a = base.join("run-a");
        let b = base.join("run-b");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&b).unwrap();
        let a1 = RunNamespace::for_run_dir(&a).unwrap();
        let a2 = RunNamespace::for_run_dir(&base.join("run-b/../run-a")).unwrap();
        let b1 = RunNamespace::for_run_dir(&b).unwrap();
        assert_eq!(a1, a2);
        assert_ne!(a1, b1);
        assert!(a1.as_str().starts_with("cocrit/run-a-"));
        assert_eq!(a1.service("weights"), format!("{}/weights", a1.as_str()));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn fnv_matches_reference_values() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }
}
