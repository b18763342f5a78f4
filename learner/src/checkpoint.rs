//! Checkpoints: everything the learner needs to continue a run as if nothing happened.
//!
//! A checkpoint is a folder `checkpoints/ckpt-<env steps>` holding the algorithm's networks as
//! safetensors under their names (`actor`, `critic`, ...: readable by PyTorch users) and
//! `state.bin`: the rest of the state, each part with its owner ([`LearnerState`]): the loop's
//! (counters, schedules, the RNG, the evaluation history), the data path's (for the replay
//! path: the buffer, Q_max, the refresh schedule, the last compatibility scores) and the
//! algorithm's (its name, named optimizers and scalars, and the CRC-32 of every network file),
//! in a versioned binary format (magic, format version, length, bincode payload, CRC-32). A
//! checkpoint is written into a temporary folder, fsynced and renamed into place, so a crash
//! mid-write leaves the previous one intact; the two newest are kept.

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

const MAGIC: &[u8; 8] = b"COCRITCK";
/// Bumped whenever [`LearnerState`] changes shape (3: replay rows carry the warm-up flag;
/// 4: the overestimation probe's figures instead of its history; 5: the algorithm's name, and
/// its networks, optimizers and scalars by name; 6: the state split by owner: the loop's, the
/// data path's, the algorithm's).
pub const FORMAT_VERSION: u32 = 6;
/// Most networks, optimizers or scalars a state may list.
const MAX_NAMED: usize = 16;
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

/// Everything but the networks, by owner. The algorithm's part comes last, so that its list
/// of network checksums ends the payload (the fuzz-found test below forges its lengths).
#[derive(Debug, Serialize, Deserialize)]
pub struct LearnerState {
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
/// here). Returns its folder.
pub fn write(run_dir: &Path, algo: &dyn Checkpointed, state: &mut LearnerState) -> Result<PathBuf> {
    let root = folder(run_dir);
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("ckpt-{:012}", state.run.counters.env_steps);
    let tmp = root.join(format!(".tmp-{name}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    state.algorithm.network_crcs.clear();
    for (name, net) in algo.networks() {
        let path = tmp.join(format!("{name}.safetensors"));
        net.save(&path)?;
        let bytes = std::fs::read(&path)?;
        state.algorithm.network_crcs.push((name.to_string(), crc32fast::hash(&bytes)));
        File::open(&path)?.sync_all()?;
    }
    state.algorithm.optimizers = algo.optimizers().into_iter().map(|(name, opt)| (name.to_string(), optimizer_state(opt))).collect();
    state.algorithm.scalars = algo.scalars().into_iter().map(|(name, value)| (name.to_string(), value)).collect();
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
mod tests {
    use super::*;
    use crate::algorithms::{self, Algorithm, testing::random_buffer};
    use cocrit_protocol::{Algo, RunConfig};
    use rand::SeedableRng;
    use tch::Device;

    fn temp_run_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cocrit-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn state(env_steps: u64, replay: ReplayBuffer) -> LearnerState {
        let mut q_max = QMax::default();
        q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 7.5, ..Default::default() });
        LearnerState {
            run: LoopState {
                counters: Counters { env_steps, updates: env_steps / 2, episodes: 3, rejected_transitions: 1, lag_sum: 10.0, lag_batches: 2 },
                epoch: 1,
                wall_s: 12.5,
                next_log_at: 1000,
                next_checkpoint_at: 2000,
                rng: ChaCha8Rng::seed_from_u64(9),
                evaluations: Evaluations::new(1000),
                overestimation: Overestimation::default(),
            },
            data_path: DataPathState::Replay(Box::new(ReplayState { replay, q_max, next_refresh_at: 3000, last_compat: None })),
            algorithm: AlgorithmState::named("ddpg-cos"),
        }
    }

    /// The replay path's part of a state written by [`state`].
    fn replay_part(state: &LearnerState) -> &ReplayState {
        match &state.data_path {
            DataPathState::Replay(r) => r,
            DataPathState::Segments => panic!("a replay path's state"),
        }
    }

    fn config(algo: Algo) -> RunConfig {
        let mut c = RunConfig::default();
        (c.run.algo, c.learner.hidden) = (algo, 8);
        c
    }

    /// An algorithm after its refresh and two updates, and the buffer it trained on.
    fn setup(algo: Algo) -> (Box<dyn Algorithm>, ReplayBuffer) {
        tch::manual_seed(0);
        let config = config(algo);
        let mut learner = algorithms::build(Device::Cpu, config.actor_layout(3, 2), &config).unwrap();
        let replay = random_buffer(40, 3, 2, 1);
        learner.refresh(&replay);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut batch = crate::replay::Batch::new(16, 3, 2, Device::Cpu);
        for _ in 0..2 {
            replay.sample_into(&mut batch, &mut rng);
            learner.update(std::slice::from_ref(&batch), &QMax::default(), &mut rng);
        }
        (learner, replay)
    }

    fn values(algo: &dyn Algorithm) -> Vec<(&'static str, Vec<f32>)> {
        algo.networks().into_iter().map(|(n, net)| (n, Vec::<f32>::try_from(net.flat.values()).unwrap())).collect()
    }

    #[test]
    fn every_algorithm_restores_its_networks_optimizers_and_scalars_and_goes_on_identically() {
        let _generator = crate::test_generator::hold();
        for algo in [Algo::Ddpg, Algo::DdpgCos, Algo::Td3, Algo::Sac, Algo::D4pg] {
            let dir = temp_run_dir(&format!("round-trip-{algo}"));
            let (mut trained, replay) = setup(algo);
            let mut s = state(1000, replay);
            s.algorithm = AlgorithmState::named(algo.name());
            let written = write(&dir, trained.as_ref(), &mut s).unwrap();
            let (found, back) = newest_valid(&dir).unwrap().expect("a valid checkpoint");
            assert_eq!(found, written);
            assert_eq!(back.run, s.run, "{algo}");
            let (ours, theirs) = (replay_part(&s), replay_part(&back));
            assert_eq!((&theirs.q_max, theirs.replay.len(), theirs.next_refresh_at), (&ours.q_max, 40, 3000), "{algo}");
            assert_eq!(theirs.replay.get(7), ours.replay.get(7));
            let names: Vec<&str> = back.algorithm.network_crcs.iter().map(|(n, _)| n.as_str()).collect();
            assert_eq!(names, trained.networks().iter().map(|(n, _)| *n).collect::<Vec<_>>(), "{algo}");
            let optimizers = &back.algorithm.optimizers;
            assert!(optimizers.iter().all(|(_, o)| o.step > 0), "{algo}: {:?}", optimizers.iter().map(|(n, o)| (n, o.step)).collect::<Vec<_>>());

            tch::manual_seed(5);
            let config = config(algo);
            let mut fresh = algorithms::build(Device::Cpu, config.actor_layout(3, 2), &config).unwrap();
            assert_ne!(values(fresh.as_ref()), values(trained.as_ref()));
            restore(&found, fresh.as_mut(), algo.name(), &back.algorithm).unwrap();
            assert_eq!(values(fresh.as_ref()), values(trained.as_ref()), "{algo}");
            let bits = |a: &dyn Algorithm| a.scalars().into_iter().map(|(n, v)| (n, v.to_bits())).collect::<Vec<_>>();
            assert_eq!(bits(fresh.as_ref()), bits(trained.as_ref()), "{algo}: the scalars, bit for bit (a baseline may be NaN)");
            for ((name, a), (_, b)) in fresh.optimizers().iter().zip(trained.optimizers()) {
                assert_eq!((a.step, a.moments()), (b.step, b.moments()), "{algo} {name}");
            }
            // The same draws from here on give the same networks.
            let batch = replay_part(&back).replay.gather(&(0..16).collect::<Vec<_>>(), Device::Cpu);
            for learner in [&mut fresh, &mut trained] {
                learner.update(std::slice::from_ref(&batch), &QMax::default(), &mut ChaCha8Rng::seed_from_u64(2));
            }
            assert_eq!(values(fresh.as_ref()), values(trained.as_ref()), "{algo}: after one more update");
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    #[test]
    fn a_checkpoint_of_another_algorithm_is_refused_with_both_named() {
        let _generator = crate::test_generator::hold();
        let dir = temp_run_dir("other-algo");
        let (td3, replay) = setup(Algo::Td3);
        let mut s = state(1000, replay);
        s.algorithm = AlgorithmState::named("td3");
        let written = write(&dir, td3.as_ref(), &mut s).unwrap();
        let back = read(&written).unwrap();
        let config = config(Algo::Sac);
        let mut sac = algorithms::build(Device::Cpu, config.actor_layout(3, 2), &config).unwrap();
        let e = restore(&written, sac.as_mut(), "sac", &back.algorithm).unwrap_err().to_string();
        assert!(e.contains("algo td3") && e.contains("this run's algo is sac") && e.contains("--algo td3"), "{e}");
        // A state that claims the right algorithm but lists other networks is refused too.
        let e = restore(&written, sac.as_mut(), "td3", &back.algorithm).unwrap_err().to_string();
        assert!(e.contains("lists networks") && e.contains("actor_target"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn damaged_checkpoints_are_detected_and_the_previous_one_is_used() {
        let _generator = crate::test_generator::hold();
        let dir = temp_run_dir("damaged");
        let (algo, replay) = setup(Algo::DdpgCos);
        let mut s = state(1000, replay);
        let first = write(&dir, algo.as_ref(), &mut s).unwrap();
        s.run.counters.env_steps = 2000;
        let second = write(&dir, algo.as_ref(), &mut s).unwrap();
        s.run.counters.env_steps = 3000;
        let third = write(&dir, algo.as_ref(), &mut s).unwrap();
        assert!(!first.exists(), "only the two newest are kept");
        assert_eq!(list(&dir).unwrap(), vec![third.clone(), second.clone()]);

        // Truncated state file.
        let state_file = third.join("state.bin");
        let bytes = std::fs::read(&state_file).unwrap();
        std::fs::write(&state_file, &bytes[..bytes.len() - 10]).unwrap();
        assert!(read(&third).unwrap_err().to_string().contains("truncated"));
        let (found, back) = newest_valid(&dir).unwrap().unwrap();
        assert_eq!((found, back.run.counters.env_steps), (second.clone(), 2000));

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

    /// A checkpoint of format 5 (one flat state, before the split by owner) is refused before
    /// its payload is read, naming both versions and what to do.
    #[test]
    fn a_checkpoint_of_the_flat_format_5_is_refused_with_the_fix_named() {
        let mut bytes = encode_state(&state(10, ReplayBuffer::new(4, 3, 1))).unwrap();
        assert_eq!(FORMAT_VERSION, 6);
        bytes[8..12].copy_from_slice(&5u32.to_le_bytes());
        let e = decode_state(&bytes).unwrap_err().to_string();
        assert_eq!(e, "format version 5, this build reads only 6: resume it with the build that wrote it, or start a new run");
    }

    /// Found by fuzz/fuzz_targets/checkpoint.rs: bincode allocates a string of the length the
    /// payload announces before reading it, so a forged length aborted the process.
    #[test]
    fn a_forged_string_length_in_the_payload_is_an_error_not_an_allocation() {
        // The network list comes last: one entry named "x" ends the payload as [1, 1, b'x', 0]
        // (count, name length, name, CRC). Its name length becomes 2^62 (varint tag 253: a u64
        // follows) and nothing after it.
        let mut s = state(10, ReplayBuffer::new(4, 3, 1));
        s.algorithm.network_crcs = vec![("x".into(), 0)];
        let payload = encode_payload(&s).unwrap();
        assert_eq!(&payload[payload.len() - 4..], &[1, 1, b'x', 0], "the network list is no longer last: rebuild the forgery");
        let mut forged = payload[..payload.len() - 3].to_vec();
        forged.extend([253, 0, 0, 0, 0, 0, 0, 0, 64]);
        let e = format!("{:#}", decode_state(&frame(&forged)).unwrap_err());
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

    /// The network names in state.bin become file names: a name that is not plain (a path,
    /// say), twice the same name, or no network at all is refused before any file is opened.
    #[test]
    fn network_names_that_are_not_plain_and_once_each_are_refused() {
        let mut s = state(10, ReplayBuffer::new(4, 3, 1));
        s.algorithm.scalars = vec![("baseline".into(), 1.0)];
        s.algorithm.optimizers = vec![("actor".into(), OptimizerState { step: 0, exp_avg: Vec::new(), exp_avg_sq: Vec::new() })];
        s.algorithm.network_crcs = ["actor", "critic"].iter().map(|n| (n.to_string(), 0)).collect();
        decode_state(&encode_state(&s).unwrap()).unwrap();
        for (names, expected) in [
            (vec!["actor", "../../etc/passwd"], "name \"../../etc/passwd\""),
            (vec!["actor", "actor"], "name actor twice"),
            (vec![], "lists 0 networks"),
        ] {
            s.algorithm.network_crcs = names.iter().map(|n| (n.to_string(), 0)).collect();
            let e = decode_state(&encode_state(&s).unwrap()).unwrap_err().to_string();
            assert!(e.contains(expected), "{e}");
        }
    }
}
