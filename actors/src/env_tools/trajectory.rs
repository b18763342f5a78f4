//! `deploy/env.sh replay`: the open-loop comparison with PyBullet. A recorded PyBullet episode
//! of a walker (its initial hinge angles, the actions it applied and what PyBullet reported after
//! every step, written by `deploy/bench/reference_policies.py record-trajectory`) is replayed on
//! ours from the same state with the same actions, and every quantity is compared step by step:
//! torso height, pitch, forward velocity, hinge angles and rates, foot contacts, and the
//! observation vector entry by entry. Says for how many steps each stays within its tolerance,
//! which is what points at the part of the physics (or of the observation) that differs.

use std::path::Path;

use anyhow::{Context, bail};
use cocrit_envs::locomotion::robots;
use cocrit_envs::{Env, LocomotionEnv, WalkerReadings};
use serde::{Deserialize, Serialize};

/// Largest difference between the two simulators' observations at the identical reset state.
pub const INITIAL_OBS_TOLERANCE: f32 = 1e-4;

/// How close ours must stay to PyBullet's to count a step as matching, per quantity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerances {
    /// Torso COM height, m.
    pub torso_z: f32,
    /// Torso pitch, rad.
    pub pitch: f32,
    /// Torso COM x velocity, m/s.
    pub forward_velocity: f32,
    /// Every hinge angle, rad.
    pub joint_positions: f32,
    /// Every hinge rate, rad/s.
    pub joint_velocities: f32,
    /// Every observation entry (they are scaled to about ±1; contacts are 0 or 1).
    pub obs: f32,
}

/// The tolerances the report states: a few percent of each quantity's range in a gait.
pub const TOLERANCES: Tolerances = Tolerances {
    torso_z: 0.02,
    pitch: 0.05,
    forward_velocity: 0.2,
    joint_positions: 0.05,
    joint_velocities: 1.0,
    obs: 0.05,
};

/// One PyBullet step as recorded: the action, what it gave, and the robot's readings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedStep {
    pub action: Vec<f32>,
    pub obs: Vec<f32>,
    pub reward: f32,
    #[serde(flatten)]
    pub readings: WalkerReadings,
    pub done: bool,
}

/// A recorded PyBullet episode of a walker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedTrajectory {
    pub env: String,
    pub seed: u64,
    pub initial_joint_positions: Vec<f32>,
    pub initial_obs: Vec<f32>,
    pub steps: Vec<RecordedStep>,
}

impl RecordedTrajectory {
    /// Reads and checks a trajectory file: sizes must fit the env it names.
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let trajectory: Self =
            serde_json::from_str(&text).with_context(|| format!("{} is not a trajectory file", path.display()))?;
        let spec = cocrit_envs::spec(&trajectory.env)?;
        let robot = robots::by_name(spec.name)
            .with_context(|| format!("{}: env '{}' is no walker; replay compares walkers only", path.display(), spec.name))?;
        let hinges = robot.hinges().count();
        let feet = robot.feet.len();
        let check = |what: &str, got: usize, expected: usize, step: Option<usize>| -> anyhow::Result<()> {
            if got != expected {
                let at = step.map(|s| format!(" at step {s}")).unwrap_or_default();
                bail!("{}: {what} has {got} entries{at}, {} needs {expected}", path.display(), spec.name);
            }
            Ok(())
        };
        check("initial_joint_positions", trajectory.initial_joint_positions.len(), hinges, None)?;
        check("initial_obs", trajectory.initial_obs.len(), spec.obs_dim, None)?;
        for (index, step) in trajectory.steps.iter().enumerate() {
            let at = Some(index + 1);
            check("action", step.action.len(), spec.act_dim, at)?;
            check("obs", step.obs.len(), spec.obs_dim, at)?;
            check("joint_positions", step.readings.joint_positions.len(), hinges, at)?;
            check("joint_velocities", step.readings.joint_velocities.len(), hinges, at)?;
            check("feet_contact", step.readings.feet_contact.len(), feet, at)?;
            if step.action.iter().any(|a| !a.is_finite()) {
                bail!("{}: non-finite action at step {}", path.display(), index + 1);
            }
        }
        Ok(trajectory)
    }
}

/// For each quantity, how many steps from the start ours stays within tolerance of PyBullet's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepsWithin {
    pub torso_z: usize,
    pub pitch: usize,
    pub forward_velocity: usize,
    pub joint_positions: usize,
    pub joint_velocities: usize,
    pub feet_contact: usize,
    /// Every observation entry at once.
    pub obs: usize,
}

/// One replayed step, ours beside PyBullet's (for `--per-step`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepComparison {
    pub step: usize,
    /// [ours, PyBullet's] for the scalar quantities.
    pub torso_z: [f32; 2],
    pub pitch: [f32; 2],
    pub forward_velocity: [f32; 2],
    pub reward: [f32; 2],
    pub joint_positions: [Vec<f32>; 2],
    pub joint_velocities: [Vec<f32>; 2],
    pub feet_contact: [Vec<f32>; 2],
    /// Per observation entry, ours − PyBullet's.
    pub obs_diff: Vec<f32>,
}

/// The comparison of one trajectory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub env: String,
    pub seed: u64,
    /// Steps compared (the recording's, or fewer if our episode ended first).
    pub steps: usize,
    /// Largest |ours − PyBullet's| over the observation entries at the reset state.
    pub initial_obs_max_abs_diff: f32,
    pub tolerances: Tolerances,
    pub steps_within: StepsWithin,
    /// Per observation entry, the steps from the start it stays within `tolerances.obs`.
    pub obs_entry_steps_within: Vec<usize>,
    /// Mean |ours − PyBullet's| over the compared steps.
    pub mean_abs_diff: MeanAbsDiff,
    /// Return over the compared steps, [ours, PyBullet's].
    pub returns: [f64; 2],
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub per_step: Vec<StepComparison>,
}

/// Mean absolute differences of the scalar quantities over the compared steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanAbsDiff {
    pub torso_z: f32,
    pub pitch: f32,
    pub forward_velocity: f32,
    /// Mean over steps of the largest hinge-angle difference.
    pub joint_positions: f32,
}

fn max_abs_diff(ours: &[f32], theirs: &[f32]) -> f32 {
    ours.iter().zip(theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
}

/// Counts steps from the start while `within` holds.
#[derive(Debug, Default)]
struct Streak {
    count: usize,
    broken: bool,
}

impl Streak {
    fn record(&mut self, within: bool) {
        if !within {
            self.broken = true;
        } else if !self.broken {
            self.count += 1;
        }
    }
}

/// Replays `trajectory` on ours; keeps every step's comparison if `per_step`.
pub fn replay(trajectory: &RecordedTrajectory, per_step: bool) -> anyhow::Result<ReplayReport> {
    let robot = robots::by_name(&trajectory.env).with_context(|| format!("'{}' is no walker", trajectory.env))?;
    let mut env = LocomotionEnv::new(robot);
    let spec = env.spec();
    let mut obs = vec![0.0; spec.obs_dim];
    env.reset_to(&trajectory.initial_joint_positions, &mut obs)?;
    let initial_obs_max_abs_diff = max_abs_diff(&obs, &trajectory.initial_obs);
    let tol = TOLERANCES;
    let mut streaks: [Streak; 7] = Default::default();
    let mut entry_streaks: Vec<Streak> = (0..spec.obs_dim).map(|_| Streak::default()).collect();
    let mut sums = [0.0f64; 4];
    let mut returns = [0.0f64; 2];
    let mut comparisons = Vec::new();
    let mut steps = 0;
    for (index, step) in trajectory.steps.iter().enumerate() {
        let recorded = &step.readings;
        let outcome = env.step(&step.action, &mut obs)?;
        steps += 1;
        let ours: WalkerReadings = env.readings();
        let obs_diff: Vec<f32> = obs.iter().zip(&step.obs).map(|(a, b)| a - b).collect();
        let joint_gap = max_abs_diff(&ours.joint_positions, &recorded.joint_positions);
        let gaps = [
            (ours.torso_z - recorded.torso_z).abs(),
            (ours.pitch - recorded.pitch).abs(),
            (ours.forward_velocity - recorded.forward_velocity).abs(),
            joint_gap,
        ];
        streaks[0].record(gaps[0] <= tol.torso_z);
        streaks[1].record(gaps[1] <= tol.pitch);
        streaks[2].record(gaps[2] <= tol.forward_velocity);
        streaks[3].record(gaps[3] <= tol.joint_positions);
        streaks[4].record(max_abs_diff(&ours.joint_velocities, &recorded.joint_velocities) <= tol.joint_velocities);
        streaks[5].record(ours.feet_contact == recorded.feet_contact);
        streaks[6].record(obs_diff.iter().all(|d| d.abs() <= tol.obs));
        for (streak, diff) in entry_streaks.iter_mut().zip(&obs_diff) {
            streak.record(diff.abs() <= tol.obs);
        }
        for (sum, gap) in sums.iter_mut().zip(gaps) {
            *sum += f64::from(gap);
        }
        returns[0] += f64::from(outcome.reward);
        returns[1] += f64::from(step.reward);
        if per_step {
            comparisons.push(StepComparison {
                step: index + 1,
                torso_z: [ours.torso_z, recorded.torso_z],
                pitch: [ours.pitch, recorded.pitch],
                forward_velocity: [ours.forward_velocity, recorded.forward_velocity],
                reward: [outcome.reward, step.reward],
                joint_positions: [ours.joint_positions, recorded.joint_positions.clone()],
                joint_velocities: [ours.joint_velocities, recorded.joint_velocities.clone()],
                feet_contact: [ours.feet_contact, recorded.feet_contact.clone()],
                obs_diff,
            });
        }
        if outcome.terminated || outcome.truncated || step.done {
            break;
        }
    }
    let mean = |sum: f64| if steps == 0 { 0.0 } else { (sum / steps as f64) as f32 };
    let count = |streak: &Streak| streak.count;
    Ok(ReplayReport {
        env: trajectory.env.clone(),
        seed: trajectory.seed,
        steps,
        initial_obs_max_abs_diff,
        tolerances: tol,
        steps_within: StepsWithin {
            torso_z: count(&streaks[0]),
            pitch: count(&streaks[1]),
            forward_velocity: count(&streaks[2]),
            joint_positions: count(&streaks[3]),
            joint_velocities: count(&streaks[4]),
            feet_contact: count(&streaks[5]),
            obs: count(&streaks[6]),
        },
        obs_entry_steps_within: entry_streaks.iter().map(count).collect(),
        mean_abs_diff: MeanAbsDiff {
            torso_z: mean(sums[0]),
            pitch: mean(sums[1]),
            forward_velocity: mean(sums[2]),
            joint_positions: mean(sums[3]),
        },
        returns,
        per_step: comparisons,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Records `steps` random-action steps of our own `env` from seed `seed`, as PyBullet's
    /// recorder would write them.
    fn record_ours(env_name: &str, seed: u64, steps: usize) -> RecordedTrajectory {
        let mut env = LocomotionEnv::new(robots::by_name(env_name).expect("walker"));
        let spec = env.spec();
        let mut obs = vec![0.0; spec.obs_dim];
        env.reset(seed, &mut obs).expect("reset");
        let initial_joint_positions = env.joint_positions().to_vec();
        let initial_obs = obs.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut recorded = Vec::new();
        for _ in 0..steps {
            let action: Vec<f32> = (0..spec.act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let outcome = env.step(&action, &mut obs).expect("step");
            recorded.push(RecordedStep {
                action,
                obs: obs.clone(),
                reward: outcome.reward,
                readings: env.readings(),
                done: outcome.terminated || outcome.truncated,
            });
            if outcome.terminated || outcome.truncated {
                break;
            }
        }
        RecordedTrajectory { env: env_name.into(), seed, initial_joint_positions, initial_obs, steps: recorded }
    }

    fn write(dir: &tempfile::TempDir, trajectory: &RecordedTrajectory, name: &str) -> std::path::PathBuf {
        let path = dir.path().join(format!("{name}.json"));
        std::fs::write(&path, serde_json::to_string(trajectory).expect("json")).expect("write");
        path
    }

    #[test]
    fn our_own_episode_replays_within_tolerance_at_every_step() {
        let dir = tempfile::tempdir().expect("a temporary dir");
        for env in ["half_cheetah", "ant"] {
            let recorded = record_ours(env, 3, 150);
            let read = RecordedTrajectory::from_file(&write(&dir, &recorded, env)).expect("read back");
            let report = replay(&read, true).expect("replay");
            assert_eq!(report.steps, 150, "{env}");
            assert_eq!(report.initial_obs_max_abs_diff, 0.0, "{env}");
            let all = StepsWithin {
                torso_z: 150,
                pitch: 150,
                forward_velocity: 150,
                joint_positions: 150,
                joint_velocities: 150,
                feet_contact: 150,
                obs: 150,
            };
            assert_eq!(report.steps_within, all, "{env}");
            assert!(report.obs_entry_steps_within.iter().all(|&n| n == 150), "{env}");
            assert_eq!(report.returns[0], report.returns[1], "{env}");
            assert_eq!(report.per_step.len(), 150);
        }
    }

    #[test]
    fn a_gap_breaks_only_its_quantitys_streak_from_that_step() {
        let mut recorded = record_ours("half_cheetah", 4, 60);
        recorded.steps[9].readings.torso_z += 0.1;
        recorded.steps[19].obs[5] += 1.0;
        let contact = &mut recorded.steps[29].readings.feet_contact[0];
        *contact = 1.0 - *contact;
        let report = replay(&recorded, false).expect("replay");
        assert_eq!(report.steps_within.torso_z, 9);
        assert_eq!(report.steps_within.obs, 19);
        assert_eq!(report.steps_within.feet_contact, 29);
        assert_eq!(report.steps_within.pitch, 60);
        assert_eq!(report.obs_entry_steps_within[5], 19);
        assert_eq!(report.obs_entry_steps_within[4], 60);
        assert!((report.mean_abs_diff.torso_z - 0.1 / 60.0).abs() < 1e-4);
        assert!(report.per_step.is_empty());
    }

    #[test]
    fn a_pybullet_episode_ends_the_comparison_where_it_ended() {
        let mut recorded = record_ours("hopper", 5, 1000);
        let length = recorded.steps.len();
        assert!(length < 100, "random hopper episodes are short: {length}");
        recorded.steps.truncate(5);
        recorded.steps[4].done = true;
        assert_eq!(replay(&recorded, false).expect("replay").steps, 5);
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let dir = tempfile::tempdir().expect("a temporary dir");
        let mut recorded = record_ours("hopper", 6, 3);
        recorded.steps[1].readings.joint_positions.pop();
        let error = RecordedTrajectory::from_file(&write(&dir, &recorded, "short")).expect_err("short joints");
        let message = format!("{error:#}");
        assert!(message.contains("joint_positions has 2 entries at step 2, hopper needs 3"), "{message}");

        let mut pendulum = record_ours("hopper", 6, 3);
        pendulum.env = "inverted_double_pendulum".into();
        let error = RecordedTrajectory::from_file(&write(&dir, &pendulum, "pendulum")).expect_err("no walker");
        assert!(format!("{error:#}").contains("no walker"), "{error:#}");

        let path = dir.path().join("garbage.json");
        std::fs::write(&path, "{\"env\": 3}").expect("write");
        let error = RecordedTrajectory::from_file(&path).expect_err("garbage");
        assert!(format!("{error:#}").contains("is not a trajectory file"), "{error:#}");
        assert!(RecordedTrajectory::from_file(Path::new("/no/such/file.json")).is_err());
    }
}
