//! The locomotion environment shared by the four walkers: PyBullet's `WalkerBaseBulletEnv`
//! (`gym_locomotion_envs.py`) and `WalkerBase` (`robot_locomotors.py`) on a [`Robot`]:
//! torque control, the `calc_state` observation, the alive + progress + electricity +
//! joints-at-limit reward, termination, and the reset randomisation.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::{Rotation, Vector};

use super::articulation::{Articulation, BodyState, PhysicsState, SUBSTEPS, TIMESTEP};
use super::robot::{Robot, Root};
use crate::bullet::euler::euler_from_quaternion;
use crate::{Env, EnvError, EnvSpec, StepOutcome};

/// The walk target, a kilometre down the x axis.
const WALK_TARGET: [f64; 2] = [1000.0, 0.0];
/// Observations are clipped to ±5.
const OBS_LIMIT: f32 = 5.0;
/// Scale of the torso velocity and of the joint speeds in the observation.
const VELOCITY_SCALE: f32 = 0.3;
const JOINT_SPEED_SCALE: f32 = 0.1;
const ELECTRICITY_COST: f32 = -2.0;
const STALL_TORQUE_COST: f32 = -0.1;
const JOINTS_AT_LIMIT_COST: f32 = -0.1;
/// A joint counts as at its limit when |2(q − mid)/(hi − lo)| exceeds this.
const AT_LIMIT: f32 = 0.99;
/// Reset: every hinge at U(−0.1, 0.1) rad, at rest; the torso is not randomised.
const RESET_NOISE: f32 = 0.1;
/// A body farther than this from the origin means the physics blew up.
const ARENA_RADIUS: f32 = 1000.0;

/// The reward terms, in the order PyBullet sums them (its foot-collision cost is always 0 and
/// left out).
const REWARD_TERMS: [&str; 4] = ["alive", "progress", "electricity", "joints_at_limit"];

/// What `calc_state` derives besides the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TorsoReading {
    /// Torso COM height.
    z: f32,
    pitch: f32,
    /// Mean x and y of PyBullet's `parts`, in f64 like numpy.
    parts_xy: [f64; 2],
}

/// The physical quantities the open-loop comparison with PyBullet reads after a step (the
/// observation aside), as PyBullet's robot objects report them (and its recorder writes them).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WalkerReadings {
    /// Torso COM height (`robot_body.pose().xyz()[2]`).
    pub torso_z: f32,
    /// Torso pitch from the quaternion (`robot_body.pose().rpy()[1]`).
    pub pitch: f32,
    /// World x velocity of the torso COM (`robot_body.speed()[0]`).
    pub forward_velocity: f32,
    /// Hinge angles (rad) and rates (rad/s), in action order.
    pub joint_positions: Vec<f32>,
    pub joint_velocities: Vec<f32>,
    /// Per foot, 1 if it touched the ground in the last step (`robot.feet_contact`).
    pub feet_contact: Vec<f32>,
}

/// One of PyBullet's locomotion environments, given by its [`Robot`].
pub struct LocomotionEnv {
    robot: Robot,
    physics: Articulation,
    state: PhysicsState,
    steps: usize,
    /// Set by termination or truncation, and before the first reset.
    episode_over: bool,
    blew_up: bool,
    initial_z: f32,
    potential: f64,
    /// Per foot, 1 if it touched the ground after the last step (seen by the next observation).
    feet_contact: Vec<f32>,
    /// Per hinge, 2(q − mid)/(hi − lo) and 0.1·q̇, unclipped (the costs read these).
    joint_positions: Vec<f32>,
    joint_speeds: Vec<f32>,
    torques: Vec<f32>,
    reward_terms: [(&'static str, f32); 4],
    /// Per robot link: the body carrying it and its COM in that body's frame.
    link_coms: Vec<(usize, Vector)>,
    /// How far behind the physics the observed link poses are: 0 after a reset, one substep
    /// after a step (see [`OBSERVATION_LAG`]).
    pose_lag: f32,
}

/// PyBullet's robot objects read link poses with `getLinkState` without
/// `computeForwardKinematics`, i.e. the transforms cached at the start of the step's last
/// substep, while joint angles and all velocities are current [M]: in free fall its torso z
/// after one step is 0.7 − 6g·dt² (cached) where the state is at 0.7 − 10g·dt² (dt = 0.004125).
/// So the observation, the alive rule, the progress term and the foot contacts see every link
/// where it was one substep earlier. Under semi-implicit Euler that pose is exactly the current
/// one moved back by the current velocity over one substep.
const OBSERVATION_LAG: f32 = TIMESTEP / SUBSTEPS as f32;

impl LocomotionEnv {
    /// Builds `robot`. Call [`Env::reset`] before the first step.
    pub fn new(robot: Robot) -> Self {
        let physics = Articulation::new(&robot);
        let state = physics.empty_state();
        let hinges = state.q.len();
        let feet = robot.feet.len();
        let link_coms = robot
            .links
            .iter()
            .enumerate()
            .map(|(index, link)| {
                let body = physics.body_of_link(index);
                (body, Vector::from_array(link.com) - physics.body_origin(body))
            })
            .collect();
        Self {
            robot,
            physics,
            state,
            steps: 0,
            episode_over: true,
            blew_up: false,
            initial_z: 0.0,
            potential: 0.0,
            feet_contact: vec![0.0; feet],
            joint_positions: vec![0.0; hinges],
            joint_speeds: vec![0.0; hinges],
            torques: vec![0.0; hinges],
            reward_terms: REWARD_TERMS.map(|name| (name, 0.0)),
            link_coms,
            pose_lag: 0.0,
        }
    }

    /// The robot this env runs.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// Starts an episode from the hinge angles `joint_positions` (action order, radians, at
    /// rest) instead of drawing them from a seed: PyBullet's reset state, to replay its episodes.
    pub fn reset_to(&mut self, joint_positions: &[f32], obs: &mut [f32]) -> Result<(), EnvError> {
        self.robot.spec.check_obs(obs)?;
        let name = self.robot.spec.name;
        if joint_positions.len() != self.state.q.len() {
            return Err(EnvError::JointCount { env: name, got: joint_positions.len(), expected: self.state.q.len() });
        }
        if let Some((index, &value)) = joint_positions.iter().enumerate().find(|(_, q)| !q.is_finite()) {
            return Err(EnvError::NonFiniteJointPosition { env: name, index, value });
        }
        self.start_episode(joint_positions, obs);
        Ok(())
    }

    fn start_episode(&mut self, joint_positions: &[f32], obs: &mut [f32]) {
        self.physics.reset(joint_positions);
        self.physics.read_state(&mut self.state);
        self.pose_lag = 0.0;
        self.feet_contact.fill(0.0);
        self.initial_z = self.torso_height();
        let reading = self.calc_state(obs);
        self.potential = Self::potential(reading.parts_xy);
        self.steps = 0;
        self.episode_over = false;
        self.blew_up = false;
        self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
    }

    /// The hinge angles now (action order, radians).
    pub fn joint_positions(&self) -> &[f32] {
        &self.state.q
    }

    /// What PyBullet's robot objects would report now.
    pub fn readings(&self) -> WalkerReadings {
        let torso = &self.state.bodies[self.physics.body_of_link(0)];
        let com = self.torso_com();
        WalkerReadings {
            torso_z: self.observed_point(0, com).z,
            pitch: euler_from_quaternion::<f32>(self.observed_rotation(0)).1,
            forward_velocity: torso.point_velocity(com).x,
            joint_positions: self.state.q.clone(),
            joint_velocities: self.state.q_dot.clone(),
            feet_contact: self.feet_contact.clone(),
        }
    }

    /// Height of the torso's centre of mass now.
    pub fn torso_height(&self) -> f32 {
        self.torso_com().z
    }

    fn torso_com(&self) -> Vector {
        self.link_com(0)
    }

    /// World COM of robot link `link` now.
    fn link_com(&self, link: usize) -> Vector {
        let (body, local_com) = self.link_coms[link];
        self.state.bodies[body].pose * local_com
    }

    /// Where PyBullet's cached transforms put the world point `point` of robot link `link`'s
    /// body (see [`OBSERVATION_LAG`]).
    fn observed_point(&self, link: usize, point: Vector) -> Vector {
        let body: &BodyState = &self.state.bodies[self.physics.body_of_link(link)];
        point - body.point_velocity(point) * self.lag_of(link)
    }

    /// The orientation PyBullet's cached transforms give robot link `link`'s body.
    fn observed_rotation(&self, link: usize) -> Rotation {
        let body = &self.state.bodies[self.physics.body_of_link(link)];
        Rotation::from_scaled_axis(-body.angvel * self.lag_of(link)) * body.pose.rotation
    }

    /// How far behind the physics PyBullet observes robot link `link`: a free root's torso is
    /// the multibody's base, read with `getBasePositionAndOrientation`, which is current [M: the
    /// Ant's zero-action drop reads 0.74833 after one step, the lagged pose 0.74900]; every
    /// other link goes through `getLinkState` (see [`OBSERVATION_LAG`]).
    fn lag_of(&self, link: usize) -> f32 {
        match self.robot.root {
            Root::Free { .. } if link == 0 => 0.0,
            _ => self.pose_lag,
        }
    }

    /// Mean x and y over PyBullet's `parts` as it observes them: link COMs, hinge anchors, the
    /// planar root's three dummies (at the root origin), and the floor at the origin [M].
    fn parts_xy(&self) -> [f64; 2] {
        let mut sum = [0.0f64; 2];
        let mut add = |point: Vector| {
            sum[0] += f64::from(point.x);
            sum[1] += f64::from(point.y);
        };
        for (index, link) in self.robot.links.iter().enumerate() {
            add(self.observed_point(index, self.link_com(index)));
            if link.hinge.is_some() {
                // A hinged link's body frame origin is its hinge anchor.
                let anchor = self.state.bodies[self.physics.body_of_link(index)].pose.translation;
                add(self.observed_point(index, anchor));
            }
        }
        if let Root::Planar { .. } = self.robot.root {
            let root = self.state.bodies[self.physics.body_of_link(0)].pose.translation;
            let root = self.observed_point(0, root);
            (0..3).for_each(|_| add(root));
        }
        let count = self.robot.parts_count() as f64;
        [sum[0] / count, sum[1] / count]
    }

    /// PyBullet's `calc_state`: writes the observation and the unclipped joint terms.
    fn calc_state(&mut self, obs: &mut [f32]) -> TorsoReading {
        let torso_state = self.state.bodies[self.physics.body_of_link(0)];
        let com = self.torso_com();
        let observed_com = self.observed_point(0, com);
        let (roll, pitch, yaw) = euler_from_quaternion::<f32>(self.observed_rotation(0));
        let parts_xy = self.parts_xy();
        let to_target = (WALK_TARGET[1] - parts_xy[1]).atan2(WALK_TARGET[0] - parts_xy[0]) as f32;
        let angle_to_target = to_target - yaw;
        let velocity = torso_state.point_velocity(com);
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let forward = cos_yaw * velocity.x + sin_yaw * velocity.y;
        let sideways = -sin_yaw * velocity.x + cos_yaw * velocity.y;

        let more = [
            observed_com.z - self.initial_z,
            angle_to_target.sin(),
            angle_to_target.cos(),
            VELOCITY_SCALE * forward,
            VELOCITY_SCALE * sideways,
            VELOCITY_SCALE * velocity.z,
            roll,
            pitch,
        ];
        let (head, rest) = obs.split_at_mut(more.len());
        head.copy_from_slice(&more);
        let (joints, feet) = rest.split_at_mut(2 * self.joint_positions.len());
        for (index, hinge) in self.robot.hinges().enumerate() {
            let [lo, hi] = hinge.range;
            let position = 2.0 * (self.state.q[index] - 0.5 * (lo + hi)) / (hi - lo);
            let speed = JOINT_SPEED_SCALE * self.state.q_dot[index];
            self.joint_positions[index] = position;
            self.joint_speeds[index] = speed;
            joints[2 * index] = position;
            joints[2 * index + 1] = speed;
        }
        feet.copy_from_slice(&self.feet_contact);
        obs.iter_mut().for_each(|value| *value = value.clamp(-OBS_LIMIT, OBS_LIMIT));
        TorsoReading { z: observed_com.z, pitch, parts_xy }
    }

    /// PyBullet's `calc_potential`: minus the distance to the target, per env step.
    fn potential(parts_xy: [f64; 2]) -> f64 {
        let dx = WALK_TARGET[0] - parts_xy[0];
        let dy = WALK_TARGET[1] - parts_xy[1];
        -(dx * dx + dy * dy).sqrt() / f64::from(TIMESTEP)
    }

    fn alive_bonus(&self, reading: &TorsoReading) -> f32 {
        let rule = &self.robot.alive;
        let alive = reading.z > rule.min_z
            && reading.pitch.abs() < rule.max_abs_pitch
            && rule.forbidden_contacts.iter().all(|&foot| self.feet_contact[foot] == 0.0);
        if alive { 1.0 } else { -1.0 }
    }

    /// Ends the episode on a blown-up state: zeros instead of NaN, as PyBullet's `calc_state`.
    fn blow_up(&mut self, obs: &mut [f32]) -> StepOutcome {
        obs.fill(0.0);
        self.episode_over = true;
        self.blew_up = true;
        self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
        StepOutcome { reward: 0.0, terminated: true, truncated: false }
    }
}

impl Env for LocomotionEnv {
    fn spec(&self) -> EnvSpec {
        self.robot.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
        self.robot.spec.check_obs(obs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let q: Vec<f32> = self.robot.hinges().map(|_| rng.random_range(-RESET_NOISE..RESET_NOISE)).collect();
        self.start_episode(&q, obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.robot.spec.check_step(action, obs, self.episode_over, self.steps)?;

        for ((torque, hinge), &a) in self.torques.iter_mut().zip(self.robot.hinges()).zip(action) {
            *torque = self.robot.power * hinge.power_coef * a.clamp(-1.0, 1.0);
        }
        self.physics.apply_forces(&self.state, &self.torques);
        self.physics.step();
        self.steps += 1;
        self.physics.read_state(&mut self.state);
        self.pose_lag = OBSERVATION_LAG;
        if !self.state.is_sane(ARENA_RADIUS) {
            return Ok(self.blow_up(obs));
        }

        let reading = self.calc_state(obs);
        let alive = self.alive_bonus(&reading);
        let terminated = self.robot.terminates && alive < 0.0;
        let potential = Self::potential(reading.parts_xy);
        let progress = (potential - self.potential) as f32;
        self.potential = potential;
        for (contact, &foot) in self.feet_contact.iter_mut().zip(&self.robot.feet) {
            *contact = if self.physics.touches_ground(foot) { 1.0 } else { 0.0 };
        }
        // With the raw action, as PyBullet: actions beyond ±1 move no harder but cost more.
        let count = action.len() as f32;
        let power_use: f32 = action.iter().zip(&self.joint_speeds).map(|(a, speed)| (a * speed).abs()).sum();
        let stall: f32 = action.iter().map(|a| a * a).sum();
        let electricity = ELECTRICITY_COST * power_use / count + STALL_TORQUE_COST * stall / count;
        let at_limit = self.joint_positions.iter().filter(|position| position.abs() > AT_LIMIT).count();
        let joints_at_limit = JOINTS_AT_LIMIT_COST * at_limit as f32;

        let terms = [alive, progress, electricity, joints_at_limit];
        self.reward_terms = std::array::from_fn(|i| (REWARD_TERMS[i], terms[i]));
        let reward = terms.iter().sum();
        let truncated = !terminated && self.steps >= self.robot.spec.max_episode_steps;
        self.episode_over = terminated || truncated;
        Ok(StepOutcome { reward, terminated, truncated })
    }

    fn reward_components(&self) -> &[(&'static str, f32)] {
        &self.reward_terms
    }

    fn blew_up(&self) -> bool {
        self.blew_up
    }

    fn shapes(&self) -> Vec<crate::Shape> {
        crate::shapes_of(self.physics.world())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::locomotion::robot::Hinge;
    use crate::locomotion::robots;
    use crate::rollout::trajectory_bits;
    use crate::{Policy, registry, rollout_stats};

    fn all_robots() -> [Robot; 4] {
        [robots::hopper(), robots::walker2d(), robots::half_cheetah(), robots::ant()]
    }

    fn reset_env(robot: Robot, seed: u64) -> (LocomotionEnv, Vec<f32>) {
        let mut env = LocomotionEnv::new(robot);
        let mut obs = vec![0.0; env.spec().obs_dim];
        env.reset(seed, &mut obs).expect("reset");
        (env, obs)
    }

    #[test]
    fn the_drawn_shapes_follow_the_bodies_the_bullet_layer_moves() {
        for robot in all_robots() {
            let (mut env, mut obs) = reset_env(robot, 3);
            let name = env.spec().name;
            let before = format!("{:?}", env.shapes());
            let action = vec![0.5; env.spec().act_dim];
            for _ in 0..10 {
                env.step(&action, &mut obs).expect("a step");
            }
            assert_ne!(format!("{:?}", env.shapes()), before, "{name}: the links moved, so must their shapes");
        }
    }

    fn random_actions(seed: u64, steps: usize, act_dim: usize) -> Vec<Vec<f32>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..steps).map(|_| (0..act_dim).map(|_| rng.random_range(-1.0..1.0)).collect()).collect()
    }

    fn rollout(env: &mut LocomotionEnv, actions: &[Vec<f32>]) -> Vec<Vec<u32>> {
        trajectory_bits(env, actions)
    }

    /// Steps `env` with zero action until the episode ends; returns the steps taken and the
    /// last outcome.
    fn run_zero_action(env: &mut LocomotionEnv) -> (usize, StepOutcome) {
        let mut obs = vec![0.0; env.spec().obs_dim];
        let zeros = vec![0.0; env.spec().act_dim];
        for step in 1.. {
            let outcome = env.step(&zeros, &mut obs).expect("step");
            if outcome.terminated || outcome.truncated {
                return (step, outcome);
            }
        }
        unreachable!("episodes end within 1000 steps")
    }

    #[test]
    fn specs_match_pybullet() {
        let expected =
            [("hopper", 15, 3, 11), ("walker2d", 22, 6, 17), ("half_cheetah", 26, 6, 17), ("ant", 28, 8, 22)];
        for (robot, (name, obs_dim, act_dim, parts)) in all_robots().into_iter().zip(expected) {
            let spec = robot.spec;
            assert_eq!(
                (spec.name, spec.obs_dim, spec.act_dim, spec.max_episode_steps),
                (name, obs_dim, act_dim, 1000)
            );
            assert_eq!(robot.obs_dim(), obs_dim, "{name}");
            assert_eq!(robot.hinges().count(), act_dim, "{name}");
            assert_eq!(robot.parts_count(), parts, "{name}");
            assert_eq!(registry::spec(name), Ok(spec));
            assert_eq!(registry::make(name).expect("registered").spec(), spec);
            assert!(registry::names().contains(&name));
        }
    }

    #[test]
    fn masses_and_torques_match_pybullet() {
        let total = |robot: &Robot| robot.links.iter().map(|link| link.mass).sum::<f32>();
        assert!((total(&robots::ant()) - 182.176).abs() < 0.01);
        assert!((total(&robots::half_cheetah()) - 38.1879).abs() < 0.001);
        assert!((total(&robots::walker2d()) - 23.6771).abs() < 0.001);
        let max_torques =
            |robot: Robot| robot.hinges().map(|h| robot.power * h.power_coef).collect::<Vec<_>>();
        assert_eq!(max_torques(robots::hopper()), [75.0; 3]);
        assert_eq!(max_torques(robots::walker2d()), [40.0, 40.0, 12.0, 40.0, 40.0, 12.0]);
        assert_eq!(max_torques(robots::half_cheetah()), [108.0, 81.0, 54.0, 126.0, 54.0, 27.0]);
        assert_eq!(max_torques(robots::ant()), [250.0; 8]);
    }

    #[test]
    fn reset_observation_is_pybullets() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let hinges: Vec<Hinge> = robot.hinges().copied().collect();
            let feet = robot.feet.len();
            let (env, mut obs) = reset_env(robot, 3);
            // Height change 0, facing the target (sin 0, cos 1), at rest, level.
            // (The Ant's random hip angles move its parts' mean off the axis by microns.)
            assert!(obs[1].abs() < 1e-4, "{name}: sin {}", obs[1]);
            obs[1] = 0.0;
            assert_eq!(&obs[..8], &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], "{name}");
            for (index, hinge) in hinges.iter().enumerate() {
                let q = env.state.q[index];
                assert!(q.abs() <= RESET_NOISE, "{name}: q {q}");
                let [lo, hi] = hinge.range;
                let expected: f32 = 2.0 * (q - 0.5 * (lo + hi)) / (hi - lo);
                assert!((obs[8 + 2 * index] - expected.clamp(-5.0, 5.0)).abs() < 1e-5, "{name}");
                assert_eq!(obs[9 + 2 * index], 0.0, "{name}: at rest");
            }
            assert_eq!(&obs[obs.len() - feet..], &vec![0.0; feet][..], "{name}: no contacts yet");
            let initial_z = [1.25, 1.25, 0.7, 0.75]
                [all_robots().iter().position(|r| r.spec.name == name).expect("known")];
            assert!((env.initial_z - initial_z).abs() < 1e-5, "{name}: initial z {}", env.initial_z);
        }
    }

    #[test]
    fn same_seed_gives_bit_identical_trajectories() {
        for robot in all_robots() {
            let act_dim = robot.spec.act_dim;
            let actions = random_actions(11, 200, act_dim);
            let (mut fresh, fresh_obs) = reset_env(robot.clone(), 7);
            // The second env reaches seed 7 after episodes of its own: nothing may carry over.
            let (mut reused, _) = reset_env(robot, 8);
            rollout(&mut reused, &random_actions(12, 300, act_dim));
            let mut reused_obs = vec![0.0; act_dim];
            reused_obs.resize(fresh_obs.len(), 0.0);
            reused.reset(7, &mut reused_obs).expect("reset");
            assert_eq!(fresh_obs, reused_obs);
            assert_eq!(
                rollout(&mut fresh, &actions),
                rollout(&mut reused, &actions),
                "{}",
                fresh.spec().name
            );
        }
    }

    #[test]
    fn reset_to_the_seeded_hinge_angles_is_the_seeded_reset() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let actions = random_actions(4, 100, robot.spec.act_dim);
            let (mut seeded, seeded_obs) = reset_env(robot.clone(), 13);
            let q = seeded.joint_positions().to_vec();
            let (mut replayed, _) = reset_env(robot, 2);
            rollout(&mut replayed, &actions);
            let mut obs = vec![0.0; seeded_obs.len()];
            replayed.reset_to(&q, &mut obs).expect("reset_to");
            assert_eq!(obs, seeded_obs, "{name}");
            assert_eq!(replayed.readings(), seeded.readings(), "{name}");
            assert_eq!(rollout(&mut replayed, &actions), rollout(&mut seeded, &actions), "{name}");
        }
    }

    #[test]
    fn observations_see_the_links_one_substep_late_as_pybullet_does() {
        // Free fall from rest, no torque: four semi-implicit substeps put the torso at
        // z0 − 10 g·dt² while PyBullet's cached transforms (and so its observation) report
        // z0 − 6 g·dt² [M: 0.69900 and 0.69833 after one step from 0.7].
        let (mut env, mut obs) = reset_env(robots::half_cheetah(), 0);
        env.reset_to(&[0.0; 6], &mut obs).expect("reset");
        let z0 = env.torso_height();
        assert_eq!(obs[0], 0.0);
        env.step(&[0.0; 6], &mut obs).expect("step");
        let dt = TIMESTEP / SUBSTEPS as f32;
        let g_dt2 = 9.8 * dt * dt;
        assert!((env.torso_height() - (z0 - 10.0 * g_dt2)).abs() < 2e-5, "state z {}", env.torso_height());
        assert!((obs[0] - (-6.0 * g_dt2)).abs() < 2e-5, "observed height change {}", obs[0]);
        assert!((env.readings().torso_z - (z0 - 6.0 * g_dt2)).abs() < 2e-5);
        // Velocities and joint angles are current: vz = −4 g·dt.
        assert!((obs[5] - 0.3 * (-4.0 * 9.8 * dt)).abs() < 1e-4, "vz {}", obs[5] / 0.3);
    }

    #[test]
    fn reset_to_refuses_wrong_counts_and_non_finite_angles() {
        let (mut env, mut obs) = reset_env(robots::hopper(), 0);
        assert_eq!(
            env.reset_to(&[0.0; 4], &mut obs),
            Err(EnvError::JointCount { env: "hopper", got: 4, expected: 3 })
        );
        let error = env.reset_to(&[0.0, f32::NAN, 0.0], &mut obs).expect_err("NaN");
        assert!(matches!(error, EnvError::NonFiniteJointPosition { index: 1, .. }), "{error:?}");
        assert!(error.to_string().contains("hopper"), "{error}");
    }

    #[test]
    fn readings_follow_the_state() {
        let (mut env, mut obs) = reset_env(robots::half_cheetah(), 1);
        let at_rest = env.readings();
        assert_eq!((at_rest.forward_velocity, at_rest.pitch), (0.0, 0.0));
        assert_eq!(at_rest.joint_positions, env.joint_positions());
        for action in random_actions(2, 30, 6) {
            env.step(&action, &mut obs).expect("step");
        }
        let readings = env.readings();
        // The observed torso height trails the state by its vertical speed over one substep.
        assert!((readings.torso_z - (obs[0] + env.initial_z)).abs() < 1e-5);
        assert!((readings.torso_z - env.torso_height()).abs() < 0.05);
        assert!((readings.pitch - obs[7]).abs() < 1e-6, "pitch is observation entry 7");
        assert!((0.3 * readings.forward_velocity - obs[3]).abs() < 1e-5, "planar: no yaw");
        assert_eq!(readings.feet_contact, env.feet_contact);
        for (index, (&q, &rate)) in readings.joint_positions.iter().zip(&readings.joint_velocities).enumerate() {
            let [lo, hi] = env.robot.hinges().nth(index).expect("hinge").range;
            let scaled = (2.0 * (q - 0.5 * (lo + hi)) / (hi - lo)).clamp(-5.0, 5.0);
            assert!((obs[8 + 2 * index] - scaled).abs() < 1e-5);
            assert!((obs[9 + 2 * index] - (0.1 * rate).clamp(-5.0, 5.0)).abs() < 1e-5);
        }
    }

    #[test]
    fn different_seeds_differ() {
        for robot in all_robots() {
            let actions = random_actions(11, 20, robot.spec.act_dim);
            let (mut a, obs_a) = reset_env(robot.clone(), 1);
            let (mut b, obs_b) = reset_env(robot, 2);
            assert_ne!(obs_a, obs_b);
            assert_ne!(rollout(&mut a, &actions), rollout(&mut b, &actions));
        }
    }

    #[test]
    fn reward_components_sum_to_the_reward() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let actions = random_actions(5, 100, robot.spec.act_dim);
            let (mut env, mut obs) = reset_env(robot, 5);
            for action in &actions {
                let outcome = env.step(action, &mut obs).expect("step");
                let components = env.reward_components();
                let names: Vec<&str> = components.iter().map(|(name, _)| *name).collect();
                assert_eq!(names, REWARD_TERMS, "{name}");
                let sum: f32 = components.iter().map(|(_, value)| value).sum();
                assert_eq!(sum.to_bits(), outcome.reward.to_bits(), "{name}");
                let alive = components[0].1;
                assert!(alive == 1.0 || alive == -1.0, "{name}: alive {alive}");
                assert!(components[2].1 <= 0.0 && components[3].1 <= 0.0, "{name}: costs {components:?}");
                if outcome.terminated || outcome.truncated {
                    env.reset(6, &mut obs).expect("reset");
                }
            }
        }
    }

    #[test]
    fn progress_is_the_parts_mean_speed_toward_the_target() {
        let (mut env, mut obs) = reset_env(robots::half_cheetah(), 2);
        for action in random_actions(3, 50, 6) {
            let before = env.parts_xy();
            env.step(&action, &mut obs).expect("step");
            let after = env.parts_xy();
            let progress = env.reward_components()[1].1;
            // Straight at a target 1 km away the distance shrinks by the x advance.
            let expected = ((after[0] - before[0]) / f64::from(TIMESTEP)) as f32;
            assert!((progress - expected).abs() < 1e-3, "progress {progress}, dx/dt {expected}");
        }
    }

    #[test]
    fn hopper_and_walker_fall_and_terminate_under_zero_and_random_action() {
        for robot in [robots::hopper(), robots::walker2d()] {
            let name = robot.spec.name;
            let act_dim = robot.spec.act_dim;
            let (mut env, _) = reset_env(robot.clone(), 0);
            let (steps, outcome) = run_zero_action(&mut env);
            // PyBullet, zero action: 28–41 steps.
            assert!(
                outcome.terminated && (20..=80).contains(&steps),
                "{name}: zero action ended after {steps}"
            );
            let (mut env, _) = reset_env(robot, 1);
            let trace = rollout(&mut env, &random_actions(1, 1000, act_dim));
            // PyBullet, random actions: 12–15 steps on average.
            assert!(env.episode_over && trace.len() < 100, "{name}: random actions lasted {}", trace.len());
        }
    }

    #[test]
    fn half_cheetah_never_terminates_and_truncates_at_1000() {
        let (mut env, _) = reset_env(robots::half_cheetah(), 0);
        let (steps, outcome) = run_zero_action(&mut env);
        assert_eq!((steps, outcome.terminated, outcome.truncated), (1000, false, true));
        // PyBullet lies down on its feet and shins, torso at 0.31 m.
        let z = env.torso_height();
        assert!(z > 0.2 && z < 0.4, "torso z {z}");
        let mut obs = vec![0.0; 26];
        assert_eq!(env.step(&[0.0; 6], &mut obs), Err(EnvError::EpisodeOver { env: "half_cheetah" }));
        env.reset(1, &mut obs).expect("reset");
        let trace = rollout(&mut env, &random_actions(2, 1000, 6));
        assert_eq!(trace.len(), 1000);
        assert!(env.episode_over && !env.blew_up());
    }

    #[test]
    fn ant_falls_onto_its_torso_from_pybullets_reset_and_stands_with_ankles_in_range() {
        // PyBullet's reset leaves the ankles at 0, outside their [30°, 100°] ranges, with the legs
        // level with the torso centre: under zero action PyBullet's Ant drops onto its sphere
        // (z = 0.25) and terminates at step 20.
        let (mut env, _) = reset_env(robots::ant(), 0);
        let (steps, outcome) = run_zero_action(&mut env);
        assert!(outcome.terminated && (15..=30).contains(&steps), "ended after {steps}");
        assert!((env.torso_height() - 0.25).abs() < 0.02, "z {}", env.torso_height());

        // With the ankles at their range's edge it stands on its feet at PyBullet's 0.36 m.
        let (mut env, mut obs) = reset_env(robots::ant(), 0);
        let q: Vec<f32> = env
            .robot
            .hinges()
            .map(|h| {
                if h.range[0] > 0.0 {
                    h.range[0]
                } else if h.range[1] < 0.0 {
                    h.range[1]
                } else {
                    0.0
                }
            })
            .collect();
        env.physics.reset(&q);
        env.physics.read_state(&mut env.state);
        for step in 1..=300 {
            let outcome = env.step(&[0.0; 8], &mut obs).expect("step");
            assert!(!outcome.terminated, "fell at step {step}");
        }
        let z = env.torso_height();
        assert!((z - 0.363).abs() < 0.02, "standing z {z}");
        assert_eq!(&obs[24..], &[1.0; 4], "standing on its four feet");
    }

    #[test]
    fn ant_ankles_answer_torque_as_bullets_unnormalized_axes_do() {
        // PyBullet 3.2.7 [M]: from these hinge angles, one step of full torque on ankles 1 and 2
        // (axes (−1, 1, 0) and (1, 1, 0)) in free fall gives them 2.24 and −2.25 rad/s; a unit
        // axis would give twice that.
        let (mut env, mut obs) = reset_env(robots::ant(), 0);
        let q = [0.0273923, -0.0460427, -0.0918053, -0.0966945, 0.062654, 0.0825511, 0.0213272, 0.0458993];
        env.reset_to(&q, &mut obs).expect("reset");
        env.step(&[0.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0, -1.0], &mut obs).expect("step");
        let rates = &env.state.q_dot;
        assert!((rates[1] - 2.24).abs() < 0.05 && (rates[3] + 2.25).abs() < 0.05, "ankle rates {rates:?}");
        // Ankles 3 and 4 start outside their ranges and are pushed further out: they stay put.
        assert!(rates[5].abs() < 0.05 && rates[7].abs() < 0.05, "{rates:?}");
    }

    #[test]
    fn random_actions_give_no_non_finite_values() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let mut env = LocomotionEnv::new(robot);
            let stats = rollout_stats(&mut env, Policy::Random, 10_000, 0).expect("rollout");
            assert!(!stats.saw_non_finite && stats.blow_ups == 0, "{name}: {stats:?}");
            assert!(stats.obs_min.iter().chain(&stats.obs_max).all(|v| v.abs() <= OBS_LIMIT), "{name}");
        }
    }

    #[test]
    fn bad_actions_are_refused_or_clipped() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let act_dim = robot.spec.act_dim;
            let actions = random_actions(3, 10, act_dim);
            let (mut env, mut obs) = reset_env(robot.clone(), 4);
            let (mut twin, _) = reset_env(robot.clone(), 4);
            rollout(&mut env, &actions[..5]);
            rollout(&mut twin, &actions[..5]);
            let before = env.state.clone();
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut action = vec![0.0; act_dim];
                action[act_dim - 1] = bad;
                let err = env.step(&action, &mut obs).expect_err("non-finite action");
                assert!(
                    matches!(err, EnvError::NonFiniteAction { env: e, step: 6, .. } if e == name),
                    "{err:?}"
                );
                assert!(err.to_string().contains(name) && err.to_string().contains("step 6"));
            }
            assert_eq!(env.state, before);
            assert_eq!(rollout(&mut env, &actions[5..]), rollout(&mut twin, &actions[5..]), "{name}");
            assert_eq!(
                env.step(&vec![0.0; act_dim + 1], &mut obs),
                Err(EnvError::ActionSize { env: name, got: act_dim + 1, expected: act_dim })
            );
            let mut short = vec![0.0; obs.len() - 1];
            assert!(matches!(env.reset(0, &mut short), Err(EnvError::ObsSize { .. })));

            // Beyond ±1 moves exactly as ±1 (only the electricity cost sees the raw action).
            let (mut clipped, _) = reset_env(robot.clone(), 9);
            let (mut unit, _) = reset_env(robot, 9);
            let observations = |env: &mut LocomotionEnv, a: f32| {
                let trace = rollout(env, &vec![vec![a; act_dim]; 30]);
                trace
                    .into_iter()
                    .map(|mut bits| {
                        bits.pop();
                        bits
                    })
                    .collect::<Vec<_>>()
            };
            assert_eq!(observations(&mut clipped, 5.0), observations(&mut unit, 1.0), "{name}");
        }
    }

    #[test]
    fn blow_ups_terminate_and_reset_recovers() {
        for robot in all_robots() {
            let name = robot.spec.name;
            let act_dim = robot.spec.act_dim;
            let (mut env, mut obs) = reset_env(robot.clone(), 6);
            env.physics.multibody_mut().generalized_velocity_mut().fill(f32::NAN);
            let outcome = env.step(&vec![0.0; act_dim], &mut obs).expect("step");
            assert!(outcome.terminated && !outcome.truncated && env.blew_up(), "{name}");
            assert!(obs.iter().all(|&v| v == 0.0));
            assert_eq!(env.step(&vec![0.0; act_dim], &mut obs), Err(EnvError::EpisodeOver { env: name }));
            env.reset(6, &mut obs).expect("reset");
            assert!(!env.blew_up());
            let (mut fresh, fresh_obs) = reset_env(robot.clone(), 6);
            assert_eq!(obs, fresh_obs);
            let actions = random_actions(1, 50, act_dim);
            assert_eq!(rollout(&mut env, &actions), rollout(&mut fresh, &actions), "{name}");

            // A body thrown far outside the arena also counts as a blow-up: the root's first
            // coordinate (the planar root's x slider, the free root's x) moved 5 km.
            let (mut env, mut obs) = reset_env(robot, 6);
            let mut displacement = vec![0.0; env.physics.multibody_mut().ndofs()];
            displacement[0] = 5000.0;
            env.physics.multibody_mut().apply_displacements(&displacement);
            let outcome = env.step(&vec![0.0; act_dim], &mut obs).expect("step");
            assert!(outcome.terminated && env.blew_up(), "{name}: thrown away");
        }
    }
}
