//! Which checkpoints a run dir keeps: the two newest that verify. A damaged checkpoint is never
//! counted among them, so it can neither push out the last good one nor be kept in its place;
//! it is left where it is (named in a warning) for whoever wants to repair it. Partial folders
//! of a write that was cut off are removed when the next learner starts.

use super::{folder, list, read};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Checkpoints that verify kept in a run dir.
pub const KEEP: usize = 2;

/// The name a checkpoint folder has while it is written.
pub const PARTIAL_PREFIX: &str = ".tmp-";

/// After `written` (just written, and so known to verify): keeps the [`KEEP`] newest checkpoints
/// that verify and removes the older ones that verify; damaged ones stay, each named.
pub fn prune(run_dir: &Path, written: &Path) -> Result<()> {
    let mut kept = 0;
    for dir in list(run_dir)? {
        let verified = if dir == written { Ok(()) } else { read(&dir).map(drop) };
        match verified {
            Ok(()) if kept < KEEP => kept += 1,
            Ok(()) => std::fs::remove_dir_all(&dir).with_context(|| format!("removing the older checkpoint {}", dir.display()))?,
            Err(e) => tracing::warn!("checkpoint {} does not verify ({e:#}): left in place and not counted among the {KEEP} kept", dir.display()),
        }
    }
    Ok(())
}

/// Removes the partial folders a write that was cut off (a crash, a full disk) left in the run's
/// checkpoints folder; returns them. Only the learner that holds the run dir calls it, so no
/// write is under way.
pub fn remove_partial(run_dir: &Path) -> Result<Vec<PathBuf>> {
    let root = folder(run_dir);
    if !root.exists() {
        return Ok(Vec::new());
    }
    let partial: Vec<PathBuf> = std::fs::read_dir(&root)
        .with_context(|| format!("listing {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(PARTIAL_PREFIX)))
        .collect();
    for dir in &partial {
        std::fs::remove_dir_all(dir).with_context(|| format!("removing the partial checkpoint {}", dir.display()))?;
    }
    Ok(partial)
}
