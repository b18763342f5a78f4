//! The checkpoint format's tests: round trips of every algorithm, damage, forged lengths.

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
        written_for: WrittenFor::of(&config(Algo::DdpgCos), &env()),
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

/// The env of the tests' networks: 3 observations, 2 actions.
fn env() -> cocrit_protocol::EnvShape {
    cocrit_protocol::EnvShape { name: "test".into(), obs_dim: 3, act_dim: 2, max_episode_steps: 100 }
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
        s.written_for = WrittenFor::of(&config(algo), &env());
        let written = write(&dir, trained.as_ref(), &mut s).unwrap();
        let (found, back) = resume::resume_point(&dir, &s.written_for).unwrap();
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
    let ours = s.written_for.clone();
    let (found, back) = resume::resume_point(&dir, &ours).unwrap();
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
    let e = resume::resume_point(&dir, &ours).unwrap_err().to_string();
    assert!(e.contains("no checkpoint verifies") && e.contains("ckpt-000000003000: ") && e.contains("ckpt-000000002000: ") && e.contains("critic.safetensors"), "{e}");
    assert!(e.contains("--resume-from-scratch") && e.contains("Nothing was changed"), "{e}");

    // Not a checkpoint at all, and another format version.
    std::fs::write(third.join("state.bin"), b"hello").unwrap();
    assert!(read(&third).unwrap_err().to_string().contains("not a cocrit checkpoint"));
    let mut other = bytes.clone();
    other.splice(0..other.len(), MAGIC.iter().copied().chain(99u32.to_le_bytes()).chain([0u8; 12]));
    std::fs::write(third.join("state.bin"), &other).unwrap();
    assert!(read(&third).unwrap_err().to_string().contains("format version 99"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A checkpoint of format 5 (one flat state, before the split by owner) or 6 (before the
/// record of what it was written for) is refused before its payload is read, naming both
/// versions and what to do.
#[test]
fn checkpoints_of_formats_5_and_6_are_refused_with_the_fix_named() {
    let mut bytes = encode_state(&state(10, ReplayBuffer::new(4, 3, 1))).unwrap();
    assert_eq!(FORMAT_VERSION, 7);
    for older in [5u32, 6] {
        bytes[8..12].copy_from_slice(&older.to_le_bytes());
        let e = decode_state(&bytes).unwrap_err().to_string();
        assert_eq!(e, format!("format version {older}, this build reads only 7: resume it with the build that wrote it, or start a new run"));
    }
}

fn names(dirs: &[PathBuf]) -> Vec<String> {
    dirs.iter().map(|d| d.file_name().unwrap().to_string_lossy().into_owned()).collect()
}

fn damage(dir: &Path) {
    let file = dir.join("state.bin");
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..100]).unwrap();
}

/// Retention counts only checkpoints that verify: a damaged newest one neither pushes out the
/// last good one nor is kept in its place, and it stays where it is for a repair.
#[test]
fn retention_keeps_the_two_newest_that_verify_and_never_the_damaged_in_their_place() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("retention");
    let (algo, replay) = setup(Algo::DdpgCos);
    let mut s = state(1000, replay);
    let at = |s: &mut LearnerState, steps: u64| {
        s.run.counters.env_steps = steps;
        write(&dir, algo.as_ref(), s).unwrap()
    };
    at(&mut s, 1000);
    let second = at(&mut s, 2000);
    damage(&second);
    // A resume from 1000, stopped at 1500: both good ones are kept beside the damaged one.
    at(&mut s, 1500);
    assert_eq!(names(&list(&dir).unwrap()), ["ckpt-000000002000", "ckpt-000000001500", "ckpt-000000001000"]);
    at(&mut s, 3000);
    assert_eq!(names(&list(&dir).unwrap()), ["ckpt-000000003000", "ckpt-000000002000", "ckpt-000000001500"], "the oldest good one goes, the damaged one stays");
    // Both good ones damaged: the new one is kept, and no damaged one counts.
    for d in list(&dir).unwrap() {
        damage(&d);
    }
    let fourth = at(&mut s, 4000);
    assert_eq!(list(&dir).unwrap().len(), 4);
    let (found, _) = resume::resume_point(&dir, &s.written_for).unwrap();
    assert_eq!(found, fourth);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A write cut off (a crash, a full disk) leaves a partial folder, which is never read as a
/// checkpoint and is removed at the next learner start.
#[test]
fn partial_checkpoint_folders_are_never_listed_and_are_removed() {
    let dir = temp_run_dir("partial");
    let partial = folder(&dir).join(format!("{}ckpt-000000005000", retention::PARTIAL_PREFIX));
    std::fs::create_dir_all(&partial).unwrap();
    std::fs::write(partial.join("actor.safetensors"), b"half").unwrap();
    assert!(list(&dir).unwrap().is_empty());
    assert_eq!(retention::remove_partial(&dir).unwrap(), std::slice::from_ref(&partial));
    assert!(!partial.exists());
    assert!(retention::remove_partial(&dir).unwrap().is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A config changed to another env or network size is refused with both named, not skipped
/// for an older checkpoint.
#[test]
fn a_resume_under_a_config_the_checkpoint_was_not_written_for_is_refused_with_both_named() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("written-for");
    let (algo, replay) = setup(Algo::DdpgCos);
    let mut s = state(1000, replay);
    write(&dir, algo.as_ref(), &mut s).unwrap();
    let mut wider = config(Algo::DdpgCos);
    wider.learner.hidden = 16;
    let e = resume::resume_point(&dir, &WrittenFor::of(&wider, &env())).unwrap_err().to_string();
    assert!(e.contains("does not match the checkpoint") && e.contains("learner.hidden: 8 in the checkpoint, 16 in config.toml"), "{e}");
    let e = resume::resume_point(&temp_run_dir("none"), &s.written_for).unwrap_err().to_string();
    assert!(e.contains("there is no checkpoint in") && e.contains("--resume-from-scratch"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A network file of other sizes is refused by name and shape before libtorch copies it.
#[test]
fn a_network_file_of_other_sizes_is_refused_with_both_shapes() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("shapes");
    let (algo, replay) = setup(Algo::Ddpg);
    let mut s = state(1000, replay);
    s.algorithm = AlgorithmState::named("ddpg");
    let written = write(&dir, algo.as_ref(), &mut s).unwrap();
    let back = read(&written).unwrap();
    let mut wider = config(Algo::Ddpg);
    wider.learner.hidden = 16;
    let mut other = algorithms::build(Device::Cpu, wider.actor_layout(3, 2), &wider).unwrap();
    let e = format!("{:#}", restore(&written, other.as_mut(), "ddpg", &back.algorithm).unwrap_err());
    assert!(e.contains("actor.safetensors holds l1.bias of shape [8], and this run's network has [16]"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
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
