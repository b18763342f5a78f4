//! InvertedDoublePendulum: a cart on a ±1 m rail carrying two poles stacked on hinges, starting
//! near upright; the policy pushes the cart and is paid 10 minus the distance of the upper
//! pole's centre from its upright spot per step, until that centre drops below 0.7 m. A rapier3d
//! rebuild of PyBullet 3.2.7's `InvertedDoublePendulumBulletEnv` (`../shared/ENVS.md` §2).
//! Differences from PyBullet are marked `[M]` where they arise.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::bullet::drag::{drag_factor, drag_force};
use crate::cart_pole::{CART_INERTIA, CART_MASS, CartPoleWorld, Pole, build_cart_pole, cart_capsule, pole_capsule, set_slider_limit_correction};
use crate::world_copy::WorldCopy;
use crate::{Env, EnvError, EnvSpec, StepOutcome};

/// Slider force per unit of action: 200 · clip(a, −1, 1) N.
const FORCE_PER_ACTION: f32 = 200.0;
/// Each pole: capsule (0,0,0)–(0,0,0.6), r 0.045, PyBullet's mass and COM-frame inertia [M].
const POLE_MASS: f32 = 4.1987;
const POLE_LENGTH: f32 = 0.6;
const POLE_INERTIA: [f32; 3] = [0.21756, 0.21756, 0.02022];
/// Reset: both hinges at U(−0.1, 0.1) rad (0 = upright), the cart at 0, all at rest.
const RESET_NOISE: f32 = 0.1;
/// Reward: 10 − (0.01·px² + (pz + 0.3 − 2)²), (px, pz) the upper pole's COM; done once
/// pz + 0.3 ≤ 1 (the +0.3 moves the COM to the pole's tip, where the MuJoCo original measured).
const ALIVE_BONUS: f32 = 10.0;
const TIP_OFFSET: f32 = 0.3;
const TARGET_HEIGHT: f32 = 2.0;
const X_PENALTY: f32 = 0.01;
const MIN_TIP_HEIGHT: f32 = 1.0;
const REWARD_TERMS: [&str; 2] = ["alive", "distance_penalty"];
/// Slider and hinge coordinates in `MultibodyJoint::coords`.
const SLIDER_COORD: usize = 0;
const HINGE_COORD: usize = 3;

/// Coordinates, rates and the upper pole's COM.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PendulumState {
    x: f32,
    x_dot: f32,
    theta: f32,
    theta_dot: f32,
    gamma: f32,
    gamma_dot: f32,
    /// Upper pole COM, x and z.
    tip: [f32; 2],
}

impl PendulumState {
    fn is_finite(&self) -> bool {
        [self.x, self.x_dot, self.theta, self.theta_dot, self.gamma, self.gamma_dot, self.tip[0], self.tip[1]]
            .iter()
            .all(|v| v.is_finite())
    }

    fn write_observation(&self, obs: &mut [f32]) {
        obs.copy_from_slice(&[
            self.x,
            self.x_dot,
            self.tip[0],
            self.theta.cos(),
            self.theta.sin(),
            self.theta_dot,
            self.gamma.cos(),
            self.gamma.sin(),
            self.gamma_dot,
        ]);
    }
}

/// The cart with its two poles and the episode bookkeeping around it.
pub struct InvertedDoublePendulum {
    world: PhysicsWorld,
    pristine: WorldCopy,
    /// Cart, lower pole, upper pole; their masses and COM-frame inertias.
    bodies: [RigidBodyHandle; 3],
    masses: [f32; 3],
    inertias: [Vector; 3],
    /// Slider, hinge, hinge2.
    joints: [MultibodyJointHandle; 3],
    steps: usize,
    episode_over: bool,
    blew_up: bool,
    reward_terms: [(&'static str, f32); 2],
}

impl InvertedDoublePendulum {
    pub const SPEC: EnvSpec =
        EnvSpec { name: "inverted_double_pendulum", obs_dim: 9, act_dim: 1, max_episode_steps: 1000 };

    /// Builds the pendulum. Call [`Env::reset`] before the first step.
    pub fn new() -> Self {
        let pole_com = Vector::new(0.0, 0.0, 0.5 * POLE_LENGTH);
        let pole = |base_height: f32| Pole {
            base_height,
            mass: POLE_MASS,
            com: pole_com,
            inertia: POLE_INERTIA,
            anchor_below: Vector::new(0.0, 0.0, base_height),
        };
        let CartPoleWorld { world, cart, poles, slider, hinges } = build_cart_pole(&[pole(0.0), pole(POLE_LENGTH)]);
        let (pole, pole2, hinge, hinge2) = (poles[0], poles[1], hinges[0], hinges[1]);
        let pristine = WorldCopy::of(&world);
        let pole_inertia = Vector::from_array(POLE_INERTIA);
        Self {
            world,
            pristine,
            bodies: [cart, pole, pole2],
            masses: [CART_MASS, POLE_MASS, POLE_MASS],
            inertias: [Vector::from_array(CART_INERTIA), pole_inertia, pole_inertia],
            joints: [slider, hinge, hinge2],
            steps: 0,
            episode_over: true,
            blew_up: false,
            reward_terms: REWARD_TERMS.map(|name| (name, 0.0)),
        }
    }

    fn multibody(&self) -> &Multibody {
        self.world.multibody_joints.get(self.joints[0]).expect("the joints live as long as the env").0
    }

    fn link(&self, joint: usize) -> &MultibodyLink {
        let (multibody, link_id) =
            self.world.multibody_joints.get(self.joints[joint]).expect("the joints live as long as the env");
        multibody.link(link_id).expect("a joint's link belongs to its multibody")
    }

    fn state(&self) -> PendulumState {
        let multibody = self.multibody();
        let coordinate = |joint: usize, coord: usize| {
            let link = self.link(joint);
            (link.joint().coords()[coord], multibody.joint_velocity(link)[0])
        };
        let (x, x_dot) = coordinate(0, SLIDER_COORD);
        let (theta, theta_dot) = coordinate(1, HINGE_COORD);
        let (gamma, gamma_dot) = coordinate(2, HINGE_COORD);
        let tip = *self.link(2).local_to_world() * Vector::new(0.0, 0.0, 0.5 * POLE_LENGTH);
        PendulumState { x, x_dot, theta, theta_dot, gamma, gamma_dot, tip: [tip.x, tip.z] }
    }

    /// Sets this step's forces, replacing the last step's: the slider force on the cart and
    /// Bullet's drag on every body, explicit at the current velocities. Rapier's body
    /// velocities lag a step behind, so they come from the body Jacobians.
    fn apply_forces(&mut self, slider_force: f32) {
        let multibody = self.multibody();
        let velocities = multibody.generalized_velocity();
        let mut twists = [[0.0f32; 6]; 3];
        for (joint, twist) in twists.iter_mut().enumerate() {
            let jacobian = multibody.body_jacobian(self.link(joint).link_id());
            for (column, &rate) in velocities.iter().enumerate() {
                for (row, value) in twist.iter_mut().enumerate() {
                    *value += jacobian[(row, column)] * rate;
                }
            }
        }
        for (index, twist) in twists.iter().enumerate() {
            let linvel = Vector::new(twist[0], twist[1], twist[2]);
            let angvel = Vector::new(twist[3], twist[4], twist[5]);
            let body = &mut self.world.bodies[self.bodies[index]];
            body.reset_forces(false);
            body.reset_torques(false);
            body.add_force(drag_force(self.masses[index], linvel), false);
            // The poles only turn about y, a principal axis at every angle.
            body.add_torque(-self.inertias[index] * angvel * drag_factor(angvel.length()), false);
        }
        // TORQUE_CONTROL on the slider: its reaction acts on the fixed rail, which nothing moves.
        self.world.bodies[self.bodies[0]].add_force(Vector::new(slider_force, 0.0, 0.0), false);
    }
}

impl Default for InvertedDoublePendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for InvertedDoublePendulum {
    fn spec(&self) -> EnvSpec {
        Self::SPEC
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
        Self::SPEC.check_obs(obs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let theta = rng.random_range(-RESET_NOISE..RESET_NOISE);
        let gamma = rng.random_range(-RESET_NOISE..RESET_NOISE);
        self.pristine.restore(&mut self.world);
        let dofs = [1, 2].map(|joint| self.link(joint).assembly_id());
        let (multibody, _) =
            self.world.multibody_joints.get_mut(self.joints[0]).expect("the joints live as long as the env");
        // All coordinates are 0 in the copy, so one displacement lands on the angles exactly.
        let mut displacement = [0.0; 3];
        displacement[dofs[0]] = theta;
        displacement[dofs[1]] = gamma;
        multibody.apply_displacements(&displacement);
        multibody.forward_kinematics(&self.world.bodies, true);
        multibody.update_rigid_bodies(&mut self.world.bodies, true);
        self.steps = 0;
        self.episode_over = false;
        self.blew_up = false;
        self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
        self.state().write_observation(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        Self::SPEC.check_step(action, obs, self.episode_over, self.steps)?;
        let x = self.state().x;
        self.apply_forces(FORCE_PER_ACTION * action[0].clamp(-1.0, 1.0));
        set_slider_limit_correction(&mut self.world, self.joints[0], x);
        self.world.step();
        self.steps += 1;

        let state = self.state();
        if !state.is_finite() || !self.world.quarantine().is_empty() {
            // Zeros instead of NaN, as PyBullet's `calc_state`; reset restores the world.
            obs.fill(0.0);
            self.episode_over = true;
            self.blew_up = true;
            self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
            return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
        }
        state.write_observation(obs);
        let [tip_x, tip_z] = state.tip;
        let distance_penalty = -(X_PENALTY * tip_x * tip_x + (tip_z + TIP_OFFSET - TARGET_HEIGHT).powi(2));
        self.reward_terms = [(REWARD_TERMS[0], ALIVE_BONUS), (REWARD_TERMS[1], distance_penalty)];
        let terminated = tip_z + TIP_OFFSET <= MIN_TIP_HEIGHT;
        let truncated = !terminated && self.steps >= Self::SPEC.max_episode_steps;
        self.episode_over = terminated || truncated;
        Ok(StepOutcome { reward: ALIVE_BONUS + distance_penalty, terminated, truncated })
    }

    fn reward_components(&self) -> &[(&'static str, f32)] {
        &self.reward_terms
    }

    fn blew_up(&self) -> bool {
        self.blew_up
    }

    /// The cart and the two pole capsules at the bodies' poses (this world has no colliders).
    fn shapes(&self) -> Vec<crate::Shape> {
        const POLE_RADIUS: f32 = 0.045;
        let [cart, poles @ ..] = self.bodies.map(|handle| *self.world.bodies[handle].position());
        let pole_shapes = poles.map(|pole| pole_capsule(&pole, Vector::new(0.0, 0.0, POLE_LENGTH), POLE_RADIUS));
        std::iter::once(cart_capsule(&cart)).chain(pole_shapes).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::trajectory_bits;
    use crate::{Policy, registry, rollout_stats};

    const ENV: &str = InvertedDoublePendulum::SPEC.name;

    fn reset_env(seed: u64) -> (InvertedDoublePendulum, [f32; 9]) {
        let mut env = InvertedDoublePendulum::new();
        let mut obs = [0.0; 9];
        env.reset(seed, &mut obs).expect("reset");
        (env, obs)
    }

    fn random_actions(seed: u64, n: usize) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    fn rollout(env: &mut InvertedDoublePendulum, actions: &[f32]) -> Vec<Vec<u32>> {
        trajectory_bits(env, actions.iter().map(std::slice::from_ref))
    }

    #[test]
    fn spec_reset_and_reward_at_the_start() {
        let spec = InvertedDoublePendulum::SPEC;
        assert_eq!((spec.obs_dim, spec.act_dim, spec.max_episode_steps), (9, 1, 1000));
        assert_eq!(registry::spec(ENV), Ok(spec));
        assert_eq!(registry::make(ENV).expect("registered").spec(), spec);
        let (mut env, obs) = reset_env(3);
        assert_eq!(env.multibody().ndofs(), 3);
        assert_eq!((obs[0], obs[1], obs[5], obs[8]), (0.0, 0.0, 0.0, 0.0));
        let (theta, gamma) = (obs[4].atan2(obs[3]), obs[7].atan2(obs[6]));
        assert!(theta.abs() <= RESET_NOISE && gamma.abs() <= RESET_NOISE);
        // The upper pole's COM sits 0.9 m up, leaning by both angles.
        let expected_x = 0.6 * theta.sin() + 0.3 * (theta + gamma).sin();
        assert!((obs[2] - expected_x).abs() < 1e-5, "px {} vs {expected_x}", obs[2]);
        let mut next = [0.0; 9];
        let outcome = env.step(&[0.0], &mut next).expect("step");
        let components = env.reward_components();
        assert_eq!(components[0], ("alive", 10.0));
        assert_eq!((components[0].1 + components[1].1).to_bits(), outcome.reward.to_bits());
        // Near upright the reward is close to its maximum 10 − 0.8² = 9.36.
        assert!(outcome.reward > 9.3 && outcome.reward <= 9.36, "reward {}", outcome.reward);
    }

    #[test]
    fn same_seed_gives_bit_identical_trajectories() {
        let actions = random_actions(11, 300);
        let (mut fresh, fresh_obs) = reset_env(7);
        let (mut reused, _) = reset_env(8);
        rollout(&mut reused, &random_actions(12, 500));
        let mut reused_obs = [0.0; 9];
        reused.reset(7, &mut reused_obs).expect("reset");
        assert_eq!(fresh_obs, reused_obs);
        assert_eq!(rollout(&mut fresh, &actions), rollout(&mut reused, &actions));
        let (mut other, _) = reset_env(9);
        assert_ne!(rollout(&mut other, &actions), rollout(&mut reset_env(7).0, &actions));
    }

    #[test]
    fn falls_and_terminates_under_zero_and_random_action() {
        for actions in [vec![0.0; 1000], random_actions(2, 1000)] {
            let (mut env, _) = reset_env(1);
            let trace = rollout(&mut env, &actions);
            // PyBullet: 32 steps per episode under random actions, 35–38 under zero action.
            assert!(env.episode_over && trace.len() < 200, "lasted {}", trace.len());
            let state = env.state();
            assert!(state.tip[1] + TIP_OFFSET <= MIN_TIP_HEIGHT, "tip z {}", state.tip[1]);
        }
    }

    #[test]
    fn bad_actions_are_refused_or_clipped() {
        let (mut env, mut obs) = reset_env(4);
        let (mut twin, _) = reset_env(4);
        for bad in [f32::NAN, f32::INFINITY] {
            let err = env.step(&[bad], &mut obs).expect_err("non-finite");
            assert!(matches!(err, EnvError::NonFiniteAction { env: ENV, index: 0, step: 1, .. }), "{err:?}");
        }
        assert_eq!(rollout(&mut env, &[0.3; 5]), rollout(&mut twin, &[0.3; 5]));
        let (mut clipped, _) = reset_env(5);
        let (mut unit, _) = reset_env(5);
        assert_eq!(rollout(&mut clipped, &[-4.0; 50]), rollout(&mut unit, &[-1.0; 50]));
    }

    #[test]
    fn non_finite_state_terminates_and_reset_recovers() {
        let (mut env, _) = reset_env(6);
        let (multibody, _) = env.world.multibody_joints.get_mut(env.joints[2]).expect("hinge2");
        multibody.generalized_velocity_mut().fill(f32::NAN);
        let mut obs = [1.0; 9];
        let outcome = env.step(&[0.0], &mut obs).expect("step");
        assert!(outcome.terminated && env.blew_up() && obs == [0.0; 9]);
        env.reset(6, &mut obs).expect("reset");
        let (mut fresh, fresh_obs) = reset_env(6);
        assert_eq!(obs, fresh_obs);
        let actions = random_actions(1, 100);
        assert_eq!(rollout(&mut env, &actions), rollout(&mut fresh, &actions));
    }

    #[test]
    fn random_actions_give_no_non_finite_values() {
        let mut env = InvertedDoublePendulum::new();
        let stats = rollout_stats(&mut env, Policy::Random, 10_000, 0).expect("rollout");
        assert!(!stats.saw_non_finite && stats.blow_ups == 0, "{stats:?}");
    }
}
