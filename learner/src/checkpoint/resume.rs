//! The checkpoint a resume continues from: the newest that verifies, if it was written for the
//! run's config. Without one, the resume is refused, naming every checkpoint of the run dir and
//! why it was rejected, and what the user can do; nothing of the run is touched.

use super::{LearnerState, WrittenFor, folder, list, read};
use anyhow::{Result, bail};
use std::path::{Path, PathBuf};

/// The newest checkpoint of `run_dir` that verifies, with its state, provided it was written for
/// `ours` (the run's config); newer damaged ones are skipped with a warning. An error otherwise:
/// a valid checkpoint written for other settings is not skipped for an older one, since the
/// config, not the checkpoint, is what changed.
pub fn resume_point(run_dir: &Path, ours: &WrittenFor) -> Result<(PathBuf, LearnerState)> {
    let mut rejected = Vec::new();
    for dir in list(run_dir)? {
        match read(&dir) {
            Ok(state) => {
                let differences = state.written_for.differences(ours);
                if !differences.is_empty() {
                    bail!(
                        "{}/config.toml does not match the checkpoint it would resume from, {}:\n  {}\nPut the config back as the run had it (config.toml.orig beside it, if the launcher kept one), or start a new run with these settings",
                        run_dir.display(),
                        dir.display(),
                        differences.join("\n  ")
                    );
                }
                for (skipped, why) in &rejected {
                    tracing::warn!("skipping damaged checkpoint {skipped}: {why}");
                }
                return Ok((dir, state));
            }
            Err(e) => rejected.push((dir.display().to_string(), format!("{e:#}"))),
        }
    }
    let found = if rejected.is_empty() {
        format!("there is no checkpoint in {}", folder(run_dir).display())
    } else {
        let lines: Vec<String> = rejected.iter().map(|(dir, why)| format!("  {dir}: {why}")).collect();
        format!("no checkpoint verifies:\n{}", lines.join("\n"))
    };
    bail!(
        "cannot resume {}: {found}\nNothing was changed. Either start the run over with --resume-from-scratch {} (the run dir as it is now is kept beside the new one), or repair a checkpoint (its files from a copy) and --resume again",
        run_dir.display(),
        run_dir.display()
    )
}
