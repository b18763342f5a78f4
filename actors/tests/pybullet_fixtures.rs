//! The PyBullet fixtures in `tests/fixtures/`, checked without PyBullet: reference actors trained
//! on PyBullet itself (their PyBullet test figures are recorded beside them) run on ours from the
//! recorded initial states and must land within the cross-play band, load through `--policy`
//! exactly as their files hold them, and recorded PyBullet trajectories replay open-loop on ours
//! from an identical first observation.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cocrit_actors::env_tools::rollout::{EpisodeRecord, read_episode_starts, rollout_from};
use cocrit_actors::env_tools::trained_policy::{ACTOR_FILE, flat_params, load};
use cocrit_actors::env_tools::trajectory::{INITIAL_OBS_TOLERANCE, RecordedTrajectory, replay};
use cocrit_actors::env_tools::PolicyChoice;
use cocrit_protocol::ActorLayout;
use serde::Deserialize;

/// The cross-play band of issue 18: ours within this share of PyBullet's figure.
const BAND: f64 = 0.20;

fn fixtures(kind: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures").join(kind)
}

/// What a reference policy's `pybullet.json` records of its PyBullet test episodes.
#[derive(Debug, Deserialize)]
struct PybulletFigures {
    env: String,
    episodes: Vec<PybulletEpisode>,
    mean_return: f64,
    mean_components: BTreeMap<String, f64>,
}

#[derive(Debug, Deserialize)]
struct PybulletEpisode {
    #[serde(rename = "return")]
    episode_return: f64,
    reward_components: BTreeMap<String, f64>,
}

fn reference_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(fixtures("reference"))
        .expect("tests/fixtures/reference exists")
        .map(|entry| entry.expect("entry").path())
        .filter(|path| path.join("pybullet.json").is_file())
        .collect();
    dirs.sort();
    assert!(!dirs.is_empty(), "no reference policy fixtures");
    dirs
}

fn figures(dir: &Path) -> PybulletFigures {
    let text = std::fs::read_to_string(dir.join("pybullet.json")).expect("pybullet.json");
    serde_json::from_str(&text).expect("pybullet.json has the recorded figures")
}

fn our_episodes(dir: &Path, env: &str) -> Vec<EpisodeRecord> {
    let starts = read_episode_starts(&dir.join("pybullet.json")).expect("initial states");
    let mut out = Vec::new();
    rollout_from(env, &starts, &PolicyChoice::RunDir(dir.to_path_buf()), &mut out).expect("rollout");
    String::from_utf8(out).expect("utf-8").lines().map(|line| serde_json::from_str(line).expect("record")).collect()
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let values: Vec<f64> = values.collect();
    values.iter().sum::<f64>() / values.len() as f64
}

fn gap(ours: f64, theirs: f64) -> f64 {
    (ours - theirs) / theirs.abs()
}

#[test]
fn reference_actors_load_through_policy_exactly_as_their_files_hold_them() {
    for dir in reference_dirs() {
        let recorded = figures(&dir);
        let spec = cocrit_envs::spec(&recorded.env).expect("a registered env");
        let mut policy = load(&dir, &spec).expect("loads as a run dir");
        let layout = ActorLayout::new(spec.obs_dim, 256, spec.act_dim);
        let bytes = std::fs::read(dir.join(ACTOR_FILE)).expect("actor file");
        let params = flat_params(&bytes, layout).expect("paper's layout");
        // The paper's actor written out by hand from the file: ReLU, tanh, tanh.
        let (obs_dim, hidden, act_dim) = (spec.obs_dim, 256, spec.act_dim);
        let dense = |params: &[f32], x: &[f32], outputs: usize, squash: fn(f32) -> f32| -> Vec<f32> {
            let (weights, bias) = params.split_at(outputs * x.len());
            (0..outputs)
                .map(|o| squash(bias[o] + weights[o * x.len()..(o + 1) * x.len()].iter().zip(x).map(|(w, v)| w * v).sum::<f32>()))
                .collect()
        };
        let (first, rest) = params.split_at(hidden * obs_dim + hidden);
        let (second, third) = rest.split_at(hidden * hidden + hidden);
        for k in 0..5 {
            let obs: Vec<f32> = (0..obs_dim).map(|i| ((i * 7 + k * 13) % 11) as f32 / 5.0 - 1.0).collect();
            let h1 = dense(first, &obs, hidden, |v| v.max(0.0));
            let h2 = dense(second, &h1, hidden, f32::tanh);
            let expected = dense(third, &h2, act_dim, f32::tanh);
            let mut action = vec![0.0; act_dim];
            policy.act(&obs, &mut action);
            for (a, e) in action.iter().zip(&expected) {
                assert!((a - e).abs() < 1e-5, "{}: {action:?} vs {expected:?}", recorded.env);
            }
        }
        // The recorded figures are self-consistent: terms add up to each return.
        for episode in &recorded.episodes {
            let sum: f64 = episode.reward_components.values().sum();
            assert!((sum - episode.episode_return).abs() < 1e-3 * episode.episode_return.abs().max(1.0));
        }
        let recorded_mean = mean(recorded.episodes.iter().map(|e| e.episode_return));
        assert!((recorded_mean - recorded.mean_return).abs() < 1e-6 * recorded_mean.abs().max(1.0));
    }
}

/// Issue 18's target (deploy/reports/env_fidelity.md, "Cross-play"): every reference gait,
/// trained on PyBullet, runs on ours from the same initial states with its mean return and its
/// progress term within the band of its PyBullet figures.
#[test]
fn reference_policies_on_ours_land_within_the_band_of_their_pybullet_figures() {
    let mut outside = Vec::new();
    for dir in reference_dirs() {
        let recorded = figures(&dir);
        let env = recorded.env.as_str();
        let ours = our_episodes(&dir, env);
        assert_eq!(ours.len(), recorded.episodes.len(), "{env}: one of ours per PyBullet episode");
        let our_return = mean(ours.iter().map(|r| r.episode_return));
        let our_progress = mean(ours.iter().map(|r| r.reward_components["progress"]));
        let their_progress = recorded.mean_components["progress"];
        println!(
            "{env}: return ours {our_return:.1} PyBullet {:.1} ({:+.0}%), progress ours {our_progress:.1} PyBullet {their_progress:.1} ({:+.0}%)",
            recorded.mean_return,
            100.0 * gap(our_return, recorded.mean_return),
            100.0 * gap(our_progress, their_progress)
        );
        if gap(our_return, recorded.mean_return).abs() > BAND || gap(our_progress, their_progress).abs() > BAND {
            outside.push(env.to_string());
        }
    }
    assert!(outside.is_empty(), "outside the {:.0}% band: {outside:?}", 100.0 * BAND);
}

#[test]
fn recorded_pybullet_trajectories_replay_from_an_identical_first_observation() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(fixtures("trajectories"))
        .expect("tests/fixtures/trajectories exists")
        .map(|entry| entry.expect("entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "json"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no trajectory fixtures");
    for file in files {
        let recorded = RecordedTrajectory::from_file(&file).expect("a trajectory");
        let report = replay(&recorded, false).expect("replays");
        let env = &report.env;
        assert!(
            report.initial_obs_max_abs_diff <= INITIAL_OBS_TOLERANCE,
            "{env}: first observations differ by {}",
            report.initial_obs_max_abs_diff
        );
        println!("{env}: steps within tolerance {:?}", report.steps_within);
        // Before the first ground contact both simulators integrate the same torques: the
        // first steps agree everywhere.
        assert!(report.steps_within.joint_positions >= 2, "{env}: {:?}", report.steps_within);
        assert!(report.steps_within.torso_z >= 5, "{env}: {:?}", report.steps_within);
    }
}
