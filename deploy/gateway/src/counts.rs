//! `gateway.json`: each side's counts in its run dir, written whole (through a temporary file
//! and a rename, so a reader never sees half of it) and read back by a restarted gateway.

use anyhow::{Context, Result};
use serde::{de::DeserializeOwned, Serialize};
use std::path::Path;

const FILE: &str = "gateway.json";

/// Replaces `RUN_DIR/gateway.json` with `counts`.
pub fn write<T: Serialize>(run_dir: &Path, counts: &T) -> Result<()> {
    let tmp = run_dir.join("gateway.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(counts)?).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, run_dir.join(FILE)).with_context(|| format!("replacing {}", run_dir.join(FILE).display()))?;
    Ok(())
}

/// The counts an earlier gateway of this run wrote, or None when there are none.
pub fn read<T: DeserializeOwned>(run_dir: &Path) -> Result<Option<T>> {
    let path = run_dir.join(FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok(Some(serde_json::from_str(&text).with_context(|| format!("{} is not a gateway's counts", path.display()))?)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(anyhow::anyhow!("reading {}: {e}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Sample {
        batches: u64,
    }

    #[test]
    fn counts_round_trip_and_a_missing_or_foreign_file_is_told_apart() {
        let dir = std::env::temp_dir().join(format!("cocrit-gateway-counts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(read::<Sample>(&dir).unwrap(), None, "no file: no earlier gateway");
        write(&dir, &Sample { batches: 7 }).unwrap();
        write(&dir, &Sample { batches: 9 }).unwrap();
        assert_eq!(read::<Sample>(&dir).unwrap(), Some(Sample { batches: 9 }), "the newest write is what is read");
        assert!(!dir.join("gateway.json.tmp").exists(), "the temporary file is renamed away");
        std::fs::write(dir.join(FILE), "{\"hosts\": 3}").unwrap();
        let e = read::<Sample>(&dir).unwrap_err().to_string();
        assert!(e.contains("gateway.json") && e.contains("not a gateway's counts"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
