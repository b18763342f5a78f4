//! Checkpoints: everything the learner needs to continue a run as if nothing happened.
//!
//! A checkpoint is a folder `checkpoints/ckpt-<env steps>` holding the four networks as
//! safetensors (readable by PyTorch users) and `state.bin`: counters, Q_max, the compatible
//! critic's baseline, the RNG, the evaluation history, the optimizers' moments and the replay
//! buffer, in a versioned binary format (magic, format version, length, bincode payload,
//! CRC-32) that also records the CRC-32 of every network file. A checkpoint is written into
//! a temporary folder, fsynced and renamed into place, so a crash mid-write leaves the
//! previous one intact; the two newest are kept.

use crate::compat::Scores;
use crate::ddpg::Ddpg;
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

const MAGIC: &[u8; 8] = b"COCRITCK";
/// Bumped whenever [`LearnerState`] changes shape (3: replay rows carry the warm-up flag;
/// 4: the overestimation probe's figures instead of its history).
pub const FORMAT_VERSION: u32 = 4;
const NETWORKS: [&str; 4] = ["actor", "critic", "actor_target", "critic_target"];
/// Checkpoints kept in a run dir.
const KEEP: usize = 2;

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

/// Everything but the networks.
#[derive(Debug, Serialize, Deserialize)]
pub struct LearnerState {
    pub counters: Counters,
    /// Learner epoch that wrote the checkpoint.
    pub epoch: u32,
    /// Training wall time up to the checkpoint.
    pub wall_s: f64,
    pub q_max: QMax,
    pub baseline: f64,
    pub next_baseline_at: u64,
    pub next_log_at: u64,
    pub next_checkpoint_at: u64,
    pub rng: ChaCha8Rng,
    pub evaluations: Evaluations,
    pub overestimation: Overestimation,
    pub last_compat: Option<Scores>,
    pub actor_opt: OptimizerState,
    pub critic_opt: OptimizerState,
    pub replay: ReplayBuffer,
    /// CRC-32 of each network file.
    pub network_crcs: Vec<(String, u32)>,
}

/// The checkpoints folder of a run.
pub fn folder(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

fn optimizer_state(opt: &crate::adam::Adam) -> OptimizerState {
    let (exp_avg, exp_avg_sq) = opt.moments();
    OptimizerState { step: opt.step, exp_avg, exp_avg_sq }
}

/// Writes a checkpoint of `ddpg` and `state` (its optimizer and CRC fields are filled here).
/// Returns its folder.
pub fn write(run_dir: &Path, ddpg: &Ddpg, state: &mut LearnerState) -> Result<PathBuf> {
    let root = folder(run_dir);
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("ckpt-{:012}", state.counters.env_steps);
    let tmp = root.join(format!(".tmp-{name}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    let nets = [&ddpg.actor.mlp, &ddpg.critic.mlp, &ddpg.actor_target.mlp, &ddpg.critic_target.mlp];
    state.network_crcs.clear();
    for (net, file) in nets.into_iter().zip(NETWORKS) {
        let path = tmp.join(format!("{file}.safetensors"));
        net.save(&path)?;
        let bytes = std::fs::read(&path)?;
        state.network_crcs.push((file.to_string(), crc32fast::hash(&bytes)));
        File::open(&path)?.sync_all()?;
    }
    state.actor_opt = optimizer_state(&ddpg.actor_opt);
    state.critic_opt = optimizer_state(&ddpg.critic_opt);
    let mut file = File::create(tmp.join("state.bin"))?;
    file.write_all(&encode_state(state)?)?;
    file.sync_all()?;
    let target = root.join(&name);
    if target.exists() {
        std::fs::remove_dir_all(&target)?;
    }
    std::fs::rename(&tmp, &target).with_context(|| format!("renaming {} into place", tmp.display()))?;
    File::open(&root)?.sync_all()?;
    for old in list(run_dir)?.into_iter().skip(KEEP) {
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(target)
}

/// Checkpoint folders of a run, newest first.
pub fn list(run_dir: &Path) -> Result<Vec<PathBuf>> {
    let root = folder(run_dir);
    if !root.exists() {
        return Ok(Vec::new());
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root)?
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
    for (file, expected) in &state.network_crcs {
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
    ensure!(state.network_crcs.len() == NETWORKS.len(), "lists {} networks", state.network_crcs.len());
    // The names become file names in `read`: only the four known ones, each once.
    for name in NETWORKS {
        ensure!(state.network_crcs.iter().filter(|(n, _)| n == name).count() == 1, "does not list network {name} exactly once");
    }
    Ok(state)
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

/// The newest valid checkpoint, skipping (and reporting) damaged ones.
pub fn newest_valid(run_dir: &Path) -> Result<Option<(PathBuf, LearnerState)>> {
    for dir in list(run_dir)? {
        match read(&dir) {
            Ok(state) => return Ok(Some((dir, state))),
            Err(e) => tracing::warn!("skipping damaged checkpoint {}: {e:#}", dir.display()),
        }
    }
    Ok(None)
}

/// Loads the checkpoint's networks and optimizer moments into `ddpg`.
pub fn restore_networks(dir: &Path, ddpg: &mut Ddpg, state: &LearnerState) -> Result<()> {
    let nets = [&mut ddpg.actor.mlp, &mut ddpg.critic.mlp, &mut ddpg.actor_target.mlp, &mut ddpg.critic_target.mlp];
    for (net, file) in nets.into_iter().zip(NETWORKS) {
        net.load(&dir.join(format!("{file}.safetensors")))?;
    }
    let (a, c) = (&state.actor_opt, &state.critic_opt);
    ddpg.actor_opt.restore(a.step, &a.exp_avg, &a.exp_avg_sq).context("actor optimizer")?;
    ddpg.critic_opt.restore(c.step, &c.exp_avg, &c.exp_avg_sq).context("critic optimizer")?;
    ddpg.baseline = state.baseline;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::config::LearnerSection;
    use cocrit_protocol::messages::TransitionRow;
    use cocrit_protocol::{ActorLayout, Algo};
    use rand::SeedableRng;
    use tch::Device;

    fn temp_run_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cocrit-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn state(env_steps: u64, replay: ReplayBuffer) -> LearnerState {
        let empty = OptimizerState { step: 0, exp_avg: Vec::new(), exp_avg_sq: Vec::new() };
        let mut q_max = QMax::default();
        q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 7.5, ..Default::default() });
        LearnerState {
            counters: Counters { env_steps, updates: env_steps / 2, episodes: 3, rejected_transitions: 1, lag_sum: 10.0, lag_batches: 2 },
            epoch: 1,
            wall_s: 12.5,
            q_max,
            baseline: 2.25,
            next_baseline_at: 3000,
            next_log_at: 1000,
            next_checkpoint_at: 2000,
            rng: ChaCha8Rng::seed_from_u64(9),
            evaluations: Evaluations::new(1000),
            overestimation: Overestimation::default(),
            last_compat: None,
            actor_opt: empty.clone(),
            critic_opt: empty,
            replay,
            network_crcs: Vec::new(),
        }
    }

    fn setup() -> (Ddpg, ReplayBuffer) {
        tch::manual_seed(0);
        let layout = ActorLayout { obs_dim: 3, hidden: 8, act_dim: 1 };
        let mut ddpg = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), Algo::DdpgCos).unwrap();
        let mut replay = ReplayBuffer::new(64, 3, 1);
        let mut row = Vec::new();
        for k in 0..40 {
            row.clear();
            let x = k as f32 / 40.0;
            TransitionRow { obs: &[x, 1.0, -x], action: &[x], reward: x, next_obs: &[x, 0.0, 0.0], terminated: false, from_warmup: k < 10 }.append_to(&mut row);
            replay.push_row(&row);
        }
        ddpg.recompute_baseline(&replay);
        let mut batch = crate::replay::Batch::new(16, 3, 1, Device::Cpu);
        replay.sample_into(&mut batch, &mut ChaCha8Rng::seed_from_u64(1));
        ddpg.update(std::slice::from_ref(&batch), &QMax::default());
        (ddpg, replay)
    }

    #[test]
    fn a_checkpoint_restores_networks_optimizers_and_state() {
        let dir = temp_run_dir("round-trip");
        let (ddpg, replay) = setup();
        let mut s = state(1000, replay);
        let written = write(&dir, &ddpg, &mut s).unwrap();
        let (found, back) = newest_valid(&dir).unwrap().expect("a valid checkpoint");
        assert_eq!(found, written);
        assert_eq!(back.counters, s.counters);
        assert_eq!(back.q_max, s.q_max);
        assert_eq!(back.baseline, 2.25);
        assert_eq!(back.replay.len(), 40);
        assert_eq!(back.replay.get(7), s.replay.get(7));
        assert_eq!(back.rng, s.rng);
        assert_eq!(back.actor_opt, s.actor_opt);
        assert_eq!(back.actor_opt.step, 1);

        tch::manual_seed(5);
        let layout = ActorLayout { obs_dim: 3, hidden: 8, act_dim: 1 };
        let mut fresh = Ddpg::new(Device::Cpu, layout, &LearnerSection::default(), Algo::DdpgCos).unwrap();
        assert_ne!(fresh.actor.flatten(), ddpg.actor.flatten());
        restore_networks(&found, &mut fresh, &back).unwrap();
        assert_eq!(fresh.actor.flatten(), ddpg.actor.flatten());
        assert_eq!(fresh.actor_target.flatten(), ddpg.actor_target.flatten());
        assert_eq!(fresh.critic_opt.moments(), ddpg.critic_opt.moments());
        assert_eq!(fresh.baseline, 2.25, "the baseline comes from the checkpoint");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn damaged_checkpoints_are_detected_and_the_previous_one_is_used() {
        let dir = temp_run_dir("damaged");
        let (ddpg, replay) = setup();
        let mut s = state(1000, replay);
        let first = write(&dir, &ddpg, &mut s).unwrap();
        s.counters.env_steps = 2000;
        let second = write(&dir, &ddpg, &mut s).unwrap();
        s.counters.env_steps = 3000;
        let third = write(&dir, &ddpg, &mut s).unwrap();
        assert!(!first.exists(), "only the two newest are kept");
        assert_eq!(list(&dir).unwrap(), vec![third.clone(), second.clone()]);

        // Truncated state file.
        let state_file = third.join("state.bin");
        let bytes = std::fs::read(&state_file).unwrap();
        std::fs::write(&state_file, &bytes[..bytes.len() - 10]).unwrap();
        assert!(read(&third).unwrap_err().to_string().contains("truncated"));
        let (found, back) = newest_valid(&dir).unwrap().unwrap();
        assert_eq!((found, back.counters.env_steps), (second.clone(), 2000));

        // A flipped byte in the payload, and a damaged network file.
        let mut flipped = std::fs::read(second.join("state.bin")).unwrap();
        flipped[40] ^= 0xff;
        std::fs::write(second.join("state.bin"), &flipped).unwrap();
        assert!(read(&second).unwrap_err().to_string().contains("checksum"));
        flipped[40] ^= 0xff;
        std::fs::write(second.join("state.bin"), &flipped).unwrap();
        let net = second.join("critic.safetensors");
        let mut bytes = std::fs::read(&net).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&net, &bytes).unwrap();
        assert!(read(&second).unwrap_err().to_string().contains("critic.safetensors"));
        assert!(newest_valid(&dir).unwrap().is_none());

        // Not a checkpoint at all, and another format version.
        std::fs::write(third.join("state.bin"), b"hello").unwrap();
        assert!(read(&third).unwrap_err().to_string().contains("not a cocrit checkpoint"));
        let mut other = bytes.clone();
        other.splice(0..other.len(), MAGIC.iter().copied().chain(99u32.to_le_bytes()).chain([0u8; 12]));
        std::fs::write(third.join("state.bin"), &other).unwrap();
        assert!(read(&third).unwrap_err().to_string().contains("format version 99"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Found by fuzz/fuzz_targets/checkpoint.rs: bincode allocates a string of the length the
    /// payload announces before reading it, so a forged length aborted the process.
    #[test]
    fn a_forged_string_length_in_the_payload_is_an_error_not_an_allocation() {
        // A minimal state (counters 0, Q_max +inf at 28..30, next evaluation id 1 at 77, the
        // overestimation figures at 81..99, replay width 2 at 108) whose network list (at 113)
        // holds one name announcing 2^62 bytes (varint tag 253: a u64 follows).
        #[rustfmt::skip]
        let payload: [u8; 123] = [
            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 240, 127,
            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
            0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0,
            1, 253, 0, 0, 0, 0, 0, 0, 0, 64,
        ];
        let mut no_networks = payload[..113].to_vec();
        no_networks.push(0);
        let e = format!("{:#}", decode_state(&frame(&no_networks)).unwrap_err());
        assert!(e.contains("lists 0 networks"), "the literal no longer fits LearnerState's layout, rebuild it: {e}");
        let e = format!("{:#}", decode_state(&frame(&payload)).unwrap_err());
        assert!(e.contains("a length inside the payload asks for more bytes"), "{e}");
    }

    /// A payload length near u64::MAX overflowed the length check: a panic where overflow is
    /// checked (debug and fuzz builds), a wrapped figure in the message otherwise.
    #[test]
    fn a_payload_length_near_u64_max_is_refused_as_truncated() {
        let bytes = [MAGIC.as_slice(), &FORMAT_VERSION.to_le_bytes(), &[0xff; 8], &[0; 4]].concat();
        let e = decode_state(&bytes).unwrap_err().to_string();
        assert_eq!(e, "truncated (24 bytes, header says 18446744073709551615)");
    }

    /// The network names in state.bin become file names: a name outside the four known ones
    /// (a path, say) is refused before any file is opened.
    #[test]
    fn network_names_other_than_the_four_known_ones_are_refused() {
        let mut s = state(10, ReplayBuffer::new(4, 3, 1));
        s.network_crcs = NETWORKS.iter().map(|n| (n.to_string(), 0)).collect();
        decode_state(&encode_state(&s).unwrap()).unwrap();
        s.network_crcs[1].0 = "../../etc/passwd".into();
        let e = decode_state(&encode_state(&s).unwrap()).unwrap_err().to_string();
        assert!(e.contains("does not list network critic exactly once"), "{e}");
    }
}
