//! Checkpoints: everything the learner needs to continue a run as if nothing happened.
//!
//! A checkpoint is a folder `checkpoints/ckpt-<env steps>` holding the algorithm's networks as
//! safetensors under their names (`actor`, `critic`, ...: readable by PyTorch users) and
//! `state.bin`: the rest of the state, each part with its owner ([`LearnerState`]): the loop's
//! (counters, schedules, the RNG, the evaluation history), the data path's (for the replay
//! path: the buffer, Q_max, the refresh schedule, the last compatibility scores) and the
//! algorithm's (its name, named optimizers and scalars, and the CRC-32 of every network file),
//! in a versioned binary format (magic, format version, length, bincode payload, CRC-32). The
//! state opens with what the checkpoint was written for ([`WrittenFor`]: algorithm, env, network
//! sizes), which a resume compares with the run's config ([`resume`]). A checkpoint is written
//! into a temporary folder, fsynced and renamed into place, so a crash mid-write leaves the
//! previous one intact; a write that fails removes its temporary folder, and a learner's start
//! removes any a crash left ([`retention`]). The two newest checkpoints that verify are kept.

use crate::algorithms::Checkpointed;
use crate::compat::Scores;
use crate::evaluation::Evaluations;
use crate::overestimation::Overestimation;
use crate::q_max::QMax;
use crate::replay::ReplayBuffer;
use anyhow::{Context, Result, ensure};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub mod resume;
pub mod retention;
pub mod written_for;

pub use written_for::WrittenFor;

const MAGIC: &[u8; 8] = b"COCRITCK";
/// Bumped whenever [`LearnerState`] changes shape (3: replay rows carry the warm-up flag;
/// 4: the overestimation probe's figures instead of its history; 5: the algorithm's name, and
/// its networks, optimizers and scalars by name; 6: the state split by owner: the loop's, the
/// data path's, the algorithm's; 7: what the checkpoint was written for, first).
pub const FORMAT_VERSION: u32 = 7;
/// Most networks, optimizers or scalars a state may list.
const MAX_NAMED: usize = 16;

/// Counters of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub env_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub rejected_transitions: u64,
    pub lag_sum: f64,
    pub lag_batches: u64,
}

/// One optimizer's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimizerState {
    pub step: u64,
    pub exp_avg: Vec<Vec<f32>>,
    pub exp_avg_sq: Vec<Vec<f32>>,
}

/// Everything but the networks, by owner. The algorithm's part comes last, so that its list
/// of network checksums ends the payload (the fuzz-found test below forges its lengths).
#[derive(Debug, Serialize, Deserialize)]
pub struct LearnerState {
    pub written_for: WrittenFor,
    pub run: LoopState,
    pub data_path: DataPathState,
    pub algorithm: AlgorithmState,
}

/// What the learner loop itself keeps (the same for every data path).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopState {
    pub counters: Counters,
    /// Learner epoch that wrote the checkpoint.
    pub epoch: u32,
    /// Training wall time up to the checkpoint.
    pub wall_s: f64,
    pub next_log_at: u64,
    pub next_checkpoint_at: u64,
    /// The generator of the algorithm's draws (replay samples, noise, minibatch shuffles).
    pub rng: ChaCha8Rng,
    pub evaluations: Evaluations,
    pub overestimation: Overestimation,
}

/// What the data path keeps.
#[derive(Debug, Serialize, Deserialize)]
pub enum DataPathState {
    Replay(Box<ReplayState>),
    /// The segment path keeps nothing: the segments being gathered belong to one learner
    /// epoch, and a resumed learner is a new epoch whose actors send anew.
    Segments,
}

/// The replay path's state.
#[derive(Debug, Serialize, Deserialize)]
pub struct ReplayState {
    pub replay: ReplayBuffer,
    pub q_max: QMax,
    /// The next env step at which the algorithm's refresh (the compatible critic's baseline) runs.
    pub next_refresh_at: u64,
    pub last_compat: Option<Scores>,
}

/// The algorithm's state besides its network files. Its lists are filled by [`write`] from
/// the algorithm itself.
#[derive(Debug, Serialize, Deserialize)]
pub struct AlgorithmState {
    /// The `run.algo` of the run that wrote it.
    pub name: String,
    /// The algorithm's scalars by name.
    pub scalars: Vec<(String, f64)>,
    /// The algorithm's optimizers by name.
    pub optimizers: Vec<(String, OptimizerState)>,
    /// CRC-32 of each network file, by network name (the last field, so that the fuzz-found
    /// test below can forge its lengths).
    pub network_crcs: Vec<(String, u32)>,
}

impl AlgorithmState {
    /// The state of algorithm `name` before [`write`] fills its lists.
    pub fn named(name: &str) -> Self {
        Self { name: name.into(), scalars: Vec::new(), optimizers: Vec::new(), network_crcs: Vec::new() }
    }
}

/// The checkpoints folder of a run.
pub fn folder(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

fn optimizer_state(opt: &crate::adam::Adam) -> OptimizerState {
    let (exp_avg, exp_avg_sq) = opt.moments();
    OptimizerState { step: opt.step, exp_avg, exp_avg_sq }
}

/// Writes a checkpoint of `algo` and `state` (the lists of its algorithm's part are filled
/// here), then lets [`retention`] remove the checkpoints no longer kept. Returns its folder.
/// Every error names the file and what was being done to it; a write that fails leaves no
/// partial folder behind (it would hold the space a full disk needs back).
pub fn write(run_dir: &Path, algo: &dyn Checkpointed, state: &mut LearnerState) -> Result<PathBuf> {
    let root = folder(run_dir);
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("ckpt-{:012}", state.run.counters.env_steps);
    let tmp = root.join(format!("{}{name}", retention::PARTIAL_PREFIX));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing the partial checkpoint {}", tmp.display()))?;
    }
    if let Err(e) = write_files(&tmp, algo, state) {
        if let Err(removing) = std::fs::remove_dir_all(&tmp) {
            tracing::warn!("removing the partial checkpoint {}: {removing}", tmp.display());
        }
        return Err(e);
    }
    let target = root.join(&name);
    if target.exists() {
        std::fs::remove_dir_all(&target).with_context(|| format!("removing {} to write it anew", target.display()))?;
    }
    std::fs::rename(&tmp, &target).with_context(|| format!("renaming {} to {}", tmp.display(), target.display()))?;
    File::open(&root).and_then(|f| f.sync_all()).with_context(|| format!("syncing {}", root.display()))?;
    retention::prune(run_dir, &target)?;
    Ok(target)
}

/// The checkpoint's files, each fsynced, in the folder `dir`.
fn write_files(dir: &Path, algo: &dyn Checkpointed, state: &mut LearnerState) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    state.algorithm.network_crcs.clear();
    for (name, net) in algo.networks() {
        let path = dir.join(format!("{name}.safetensors"));
        net.save(&path)?;
        let bytes = std::fs::read(&path).with_context(|| format!("reading back {}", path.display()))?;
        state.algorithm.network_crcs.push((name.to_string(), crc32fast::hash(&bytes)));
        File::open(&path).and_then(|f| f.sync_all()).with_context(|| format!("syncing {}", path.display()))?;
    }
    state.algorithm.optimizers = algo.optimizers().into_iter().map(|(name, opt)| (name.to_string(), optimizer_state(opt))).collect();
    state.algorithm.scalars = algo.scalars().into_iter().map(|(name, value)| (name.to_string(), value)).collect();
    let path = dir.join("state.bin");
    let bytes = encode_state(state)?;
    let mut file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
    file.write_all(&bytes).with_context(|| format!("writing {} ({} bytes)", path.display(), bytes.len()))?;
    file.sync_all().with_context(|| format!("syncing {}", path.display()))?;
    Ok(())
}

/// Checkpoint folders of a run, newest first.
pub fn list(run_dir: &Path) -> Result<Vec<PathBuf>> {
    let root = folder(run_dir);
    if !root.exists() {
        return Ok(Vec::new());
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root)
        .with_context(|| format!("listing {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("ckpt-")))
        .collect();
    dirs.sort();
    dirs.reverse();
    Ok(dirs)
}

/// Reads and verifies one checkpoint's state (format, checksum, network file checksums).
pub fn read(dir: &Path) -> Result<LearnerState> {
    let path = dir.join("state.bin");
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let state = decode_state(&bytes).map_err(|e| anyhow::anyhow!("{}: {e:#}", path.display()))?;
    for (file, expected) in &state.algorithm.network_crcs {
        let net = dir.join(format!("{file}.safetensors"));
        let bytes = std::fs::read(&net).with_context(|| format!("reading {}", net.display()))?;
        ensure!(crc32fast::hash(&bytes) == *expected, "{} fails its checksum", net.display());
    }
    Ok(state)
}

/// The bytes of `state.bin`: [`frame`] around [`encode_payload`].
pub fn encode_state(state: &LearnerState) -> Result<Vec<u8>> {
    Ok(frame(&encode_payload(state)?))
}

/// The bincode payload of `state.bin`.
pub fn encode_payload(state: &LearnerState) -> Result<Vec<u8>> {
    bincode::serde::encode_to_vec(state, bincode::config::standard()).context("encoding the learner state")
}

/// Frames a payload as `state.bin`: magic, format version, payload length (u64), the payload,
/// its CRC-32 (all little-endian).
pub fn frame(payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER + payload.len() + 4);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(payload);
    bytes.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    bytes
}

/// Magic, format version and payload length.
const HEADER: usize = 8 + 4 + 8;

/// Decodes the bytes of `state.bin` ([`encode_state`]'s inverse), checking magic, version,
/// length, checksum and the list of networks. Any bytes give a state or an error: no panic,
/// and no allocation beyond a small multiple of the bytes given.
pub fn decode_state(bytes: &[u8]) -> Result<LearnerState> {
    ensure!(bytes.len() >= HEADER + 4 && &bytes[..8] == MAGIC, "not a cocrit checkpoint");
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    ensure!(
        version == FORMAT_VERSION,
        "format version {version}, this build reads only {FORMAT_VERSION}: resume it with the build that wrote it, or start a new run"
    );
    let len = u64::from_le_bytes(bytes[12..HEADER].try_into().expect("8 bytes"));
    let (payload, crc) = bytes[HEADER..].split_at(bytes.len() - HEADER - 4);
    ensure!(len == payload.len() as u64, "truncated ({} bytes, header says {})", bytes.len(), len.saturating_add(HEADER as u64 + 4));
    ensure!(crc32fast::hash(payload) == u32::from_le_bytes(crc.try_into().expect("4 bytes")), "fails its checksum");
    let state = decode_payload(payload).context("decoding the learner state")?;
    // The network names become file names in `read`: plain names, each once.
    let algorithm = &state.algorithm;
    check_names("networks", 1, algorithm.network_crcs.iter().map(|(n, _)| n.as_str()))?;
    check_names("optimizers", 0, algorithm.optimizers.iter().map(|(n, _)| n.as_str()))?;
    check_names("scalars", 0, algorithm.scalars.iter().map(|(n, _)| n.as_str()))?;
    Ok(state)
}

/// A state's list of names: `min` to 16 of them, each 1 to 32 of [a-z0-9_], none twice.
fn check_names<'a>(what: &str, min: usize, names: impl Iterator<Item = &'a str>) -> Result<()> {
    let names: Vec<&str> = names.collect();
    ensure!((min..=MAX_NAMED).contains(&names.len()), "lists {} {what} (allowed: {min} to {MAX_NAMED})", names.len());
    for (k, name) in names.iter().enumerate() {
        let plain = (1..=32).contains(&name.len()) && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
        ensure!(plain, "lists {what} name {name:?} (allowed: 1 to 32 of a-z, 0-9 and _)");
        ensure!(!names[..k].contains(name), "lists {what} name {name} twice");
    }
    Ok(())
}

/// bincode with a byte limit, so that a forged length inside the payload (of a string, say)
/// is an error instead of an allocation of that size. The limit is a constant of bincode's
/// config type: take the smallest of a few that covers what a valid payload of this size
/// claims (bincode claims up to 16 bytes per byte it reads: a varint counts as its integer's
/// full width), so a forged length can ask for at most 256 times the payload's size.
fn decode_payload(payload: &[u8]) -> Result<LearnerState> {
    fn limited<const LIMIT: usize>(payload: &[u8]) -> Result<LearnerState> {
        let config = bincode::config::standard().with_limit::<LIMIT>();
        match bincode::serde::decode_from_slice(payload, config) {
            Ok((state, _)) => Ok(state),
            Err(bincode::error::DecodeError::LimitExceeded) => {
                anyhow::bail!("a length inside the payload asks for more bytes than a payload of {} bytes can hold", payload.len())
            }
            Err(e) => Err(e.into()),
        }
    }
    match payload.len().saturating_mul(16) {
        n if n <= 1 << 20 => limited::<{ 1 << 20 }>(payload),
        n if n <= 1 << 24 => limited::<{ 1 << 24 }>(payload),
        n if n <= 1 << 28 => limited::<{ 1 << 28 }>(payload),
        n if n <= 1 << 32 => limited::<{ 1 << 32 }>(payload),
        n if n <= 1 << 36 => limited::<{ 1 << 36 }>(payload),
        n if n <= 1 << 40 => limited::<{ 1 << 40 }>(payload),
        _ => anyhow::bail!("a payload of {} bytes is larger than any checkpoint", payload.len()),
    }
}

/// Loads the checkpoint's networks, optimizer moments and scalars (`state`, the checkpoint's
/// algorithm part) into `algo`, the algorithm `algo_name` names; refuses a checkpoint of
/// another algorithm, or one whose names are not exactly the algorithm's.
pub fn restore(dir: &Path, algo: &mut dyn Checkpointed, algo_name: &str, state: &AlgorithmState) -> Result<()> {
    ensure!(
        state.name == algo_name,
        "{} was written by a run of algo {}, and this run's algo is {algo_name}: resume it with --algo {}, or start a new run",
        dir.display(),
        state.name,
        state.name
    );
    let same = |what: &str, ours: Vec<&str>, theirs: Vec<&str>| {
        let (mut a, mut b) = (ours.clone(), theirs.clone());
        a.sort_unstable();
        b.sort_unstable();
        ensure!(a == b, "{} lists {what} {theirs:?}; {algo_name} has {ours:?}", dir.display());
        Ok(())
    };
    same("networks", algo.networks().iter().map(|(n, _)| *n).collect(), state.network_crcs.iter().map(|(n, _)| n.as_str()).collect())?;
    same("optimizers", algo.optimizers().iter().map(|(n, _)| *n).collect(), state.optimizers.iter().map(|(n, _)| n.as_str()).collect())?;
    same("scalars", algo.scalars().iter().map(|(n, _)| *n).collect(), state.scalars.iter().map(|(n, _)| n.as_str()).collect())?;
    for (name, net) in algo.networks_mut() {
        net.load(&dir.join(format!("{name}.safetensors")))?;
    }
    for (name, opt) in algo.optimizers_mut() {
        let s = &state.optimizers.iter().find(|(n, _)| n == name).expect("checked above").1;
        opt.restore(s.step, &s.exp_avg, &s.exp_avg_sq).with_context(|| format!("{name} optimizer"))?;
    }
    for (name, value) in &state.scalars {
        algo.set_scalar(name, *value)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
