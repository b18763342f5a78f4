//! InvertedPendulumSwingup: a cart on a ±1 m rail carrying a free pole that starts hanging
//! down; the policy pushes the cart and is paid cos θ per step for swinging the pole up and
//! holding it there. A rapier3d rebuild of PyBullet 3.2.7's `InvertedPendulumSwingupBulletEnv`
//! (`../shared/ENVS.md` §2). Differences from PyBullet are marked `[M]` where they arise.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::bullet::drag::{drag_factor, drag_force};
use crate::cart_pole::{CART_MASS, CartPoleWorld, Pole, build_cart_pole, cart_capsule, pole_capsule, set_slider_limit_correction};
use crate::{Env, EnvError, EnvSpec, StepOutcome};

/// Slider force per unit of action: 100 · clip(a, −1, 1) N.
const FORCE_PER_ACTION: f32 = 100.0;

// The world, the slider limit (Bullet's) and the step are `crate::cart_pole`'s.

/// Pole capsule (0,0,0)–(0.001,0,0.6), r 0.049: PyBullet's mass, COM and COM-frame inertia.
const POLE_MASS: f32 = 5.0186;
const POLE_COM: [f32; 3] = [0.0005, 0.0, 0.3];
// [M] PyBullet's inertia frame is tilted by the 0.001 x-offset of the capsule (1.7 mrad); ours is
// axis-aligned.
const POLE_INERTIA: [f32; 3] = [0.26639, 0.26654, 0.02665];

// PyBullet's btMultiBody drag acts on the cart and the pole (`crate::bullet::drag`).

/// Reset angle: hanging down (θ = 0 is upright), plus U(−0.1, 0.1).
#[allow(clippy::approx_constant)] // PyBullet's literal, not π
const RESET_ANGLE: f32 = 3.1415;
const RESET_ANGLE_NOISE: f32 = 0.1;

/// The name of the reward's single term.
const REWARD_TERM: &str = "cos_theta";

/// Position of the slider and hinge coordinates in `MultibodyJoint::coords`.
const SLIDER_COORD: usize = 0;
const HINGE_COORD: usize = 3;

/// The cart-pole and the episode bookkeeping around it.
pub struct InvertedPendulumSwingup {
    world: PhysicsWorld,
    cart: RigidBodyHandle,
    pole: RigidBodyHandle,
    slider: MultibodyJointHandle,
    hinge: MultibodyJointHandle,
    /// Steps taken in the current episode.
    steps: usize,
    /// Set by truncation or a non-finite state, and before the first reset.
    episode_over: bool,
    /// The last step's reward as its single named term (empty before the first step).
    reward_terms: [(&'static str, f32); 1],
    /// The last step left a non-finite state.
    blew_up: bool,
}

/// Slider and hinge coordinates and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PendulumState {
    x: f32,
    x_dot: f32,
    theta: f32,
    theta_dot: f32,
}

impl PendulumState {
    fn is_finite(&self) -> bool {
        [self.x, self.x_dot, self.theta, self.theta_dot].iter().all(|v| v.is_finite())
    }

    fn write_observation(&self, obs: &mut [f32]) {
        obs.copy_from_slice(&[self.x, self.x_dot, self.theta.cos(), self.theta.sin(), self.theta_dot]);
    }
}

impl InvertedPendulumSwingup {
    pub const SPEC: EnvSpec =
        EnvSpec { name: "inverted_pendulum_swingup", obs_dim: 5, act_dim: 1, max_episode_steps: 1000 };

    /// Builds the cart-pole. Call [`Env::reset`] before the first step.
    pub fn new() -> Self {
        let pole = Pole {
            base_height: 0.0,
            mass: POLE_MASS,
            com: Vector::from_array(POLE_COM),
            inertia: POLE_INERTIA,
            anchor_below: Vector::ZERO,
        };
        let CartPoleWorld { world, cart, poles, slider, hinges } = build_cart_pole(&[pole]);
        let (pole, hinge) = (poles[0], hinges[0]);
        Self {
            world,
            cart,
            pole,
            slider,
            hinge,
            steps: 0,
            episode_over: true,
            reward_terms: [(REWARD_TERM, 0.0)],
            blew_up: false,
        }
    }

    /// Puts the pendulum at slider position `x` and hinge angle `theta`, at rest.
    fn place_at_rest(&mut self, x: f32, theta: f32) {
        let slider_dof = self.dof_index(self.slider);
        let hinge_dof = self.dof_index(self.hinge);
        let current = self.state();
        let (multibody, _) =
            self.world.multibody_joints.get_mut(self.hinge).expect("the hinge lives as long as the env");
        // Two displacements, to 0 and then to the target, land on the target bit-exactly
        // whatever the previous episode left, so a seed fixes the whole trajectory.
        let mut displacement = [0.0; 2];
        displacement[slider_dof] = -current.x;
        displacement[hinge_dof] = -current.theta;
        multibody.apply_displacements(&displacement);
        displacement[slider_dof] = x;
        displacement[hinge_dof] = theta;
        multibody.apply_displacements(&displacement);
        multibody.generalized_velocity_mut().fill(0.0);
        multibody.forward_kinematics(&self.world.bodies, true);
        multibody.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// Sets this step's forces, replacing the last step's (rapier keeps user forces until reset):
    /// the slider force, and the drag, explicit at the current velocities as in Bullet.
    fn apply_forces(&mut self, state: &PendulumState, slider_force: f32) {
        // TORQUE_CONTROL on the slider is a force on the cart along the rail; its reaction would
        // act on the rail, the fixed root, which nothing moves.
        let cart_drag = -CART_MASS * state.x_dot * drag_factor(state.x_dot.abs());
        let cart = &mut self.world.bodies[self.cart];
        cart.reset_forces(false);
        cart.add_force(Vector::new(slider_force + cart_drag, 0.0, 0.0), true);

        // The pole's COM velocity is the cart's plus θ̇ ŷ × r, with r the hinge-to-COM arm rotated
        // by θ about y (rapier's link velocities lag a step behind the generalized ones).
        let (sin, cos) = state.theta.sin_cos();
        let arm_x = POLE_COM[0] * cos + POLE_COM[2] * sin;
        let arm_z = -POLE_COM[0] * sin + POLE_COM[2] * cos;
        let pole_velocity =
            Vector::new(state.x_dot + state.theta_dot * arm_z, 0.0, -state.theta_dot * arm_x);
        let pole_drag = drag_force(POLE_MASS, pole_velocity);
        let pole_drag_torque = -POLE_INERTIA[1] * state.theta_dot * drag_factor(state.theta_dot.abs());
        let pole = &mut self.world.bodies[self.pole];
        pole.reset_forces(false);
        pole.reset_torques(false);
        pole.add_force(pole_drag, true);
        pole.add_torque(Vector::new(0.0, pole_drag_torque, 0.0), true);
    }

    /// Index of `joint`'s single DoF in the multibody's generalized coordinates.
    fn dof_index(&self, joint: MultibodyJointHandle) -> usize {
        let (multibody, link_id) = self
            .world
            .multibody_joints
            .get(joint)
            .expect("the pendulum's joints live as long as the env");
        multibody.link(link_id).expect("a joint's link belongs to its multibody").assembly_id()
    }

    fn joint_position_and_velocity(&self, joint: MultibodyJointHandle, coord: usize) -> (f32, f32) {
        let (multibody, link_id) = self
            .world
            .multibody_joints
            .get(joint)
            .expect("the pendulum's joints live as long as the env");
        let link = multibody.link(link_id).expect("a joint's link belongs to its multibody");
        (link.joint().coords()[coord], multibody.joint_velocity(link)[0])
    }

    /// True if the last step left a non-finite state, which rapier quarantines.
    fn is_broken(&self) -> bool {
        !self.state().is_finite() || !self.world.quarantine().is_empty()
    }

    fn state(&self) -> PendulumState {
        let (x, x_dot) = self.joint_position_and_velocity(self.slider, SLIDER_COORD);
        let (theta, theta_dot) = self.joint_position_and_velocity(self.hinge, HINGE_COORD);
        PendulumState { x, x_dot, theta, theta_dot }
    }

}

impl Default for InvertedPendulumSwingup {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for InvertedPendulumSwingup {
    fn spec(&self) -> EnvSpec {
        Self::SPEC
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
        Self::SPEC.check_obs(obs)?;
        if self.is_broken() {
            *self = Self::new();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let theta = RESET_ANGLE + rng.random_range(-RESET_ANGLE_NOISE..RESET_ANGLE_NOISE);
        self.place_at_rest(0.0, theta);
        self.steps = 0;
        self.episode_over = false;
        self.blew_up = false;
        self.reward_terms = [(REWARD_TERM, 0.0)];
        self.state().write_observation(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        Self::SPEC.check_step(action, obs, self.episode_over, self.steps)?;

        let slider_force = FORCE_PER_ACTION * action[0].clamp(-1.0, 1.0);
        let state = self.state();
        self.apply_forces(&state, slider_force);
        set_slider_limit_correction(&mut self.world, self.slider, state.x);
        self.world.step();
        self.steps += 1;

        let state = self.state();
        if self.is_broken() {
            // Should not happen. Zeros instead of NaN, as PyBullet's `calc_state`; reset rebuilds.
            obs.fill(0.0);
            self.episode_over = true;
            self.blew_up = true;
            self.reward_terms = [(REWARD_TERM, 0.0)];
            return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
        }
        state.write_observation(obs);
        let truncated = self.steps >= Self::SPEC.max_episode_steps;
        self.episode_over = truncated;
        let reward = state.theta.cos();
        self.reward_terms = [(REWARD_TERM, reward)];
        Ok(StepOutcome { reward, terminated: false, truncated })
    }

    fn reward_components(&self) -> &[(&'static str, f32)] {
        &self.reward_terms
    }

    fn blew_up(&self) -> bool {
        self.blew_up
    }

    /// The cart and pole capsules at the bodies' poses (this world has no colliders to read).
    fn shapes(&self) -> Vec<crate::Shape> {
        const POLE_TOP: [f32; 3] = [0.001, 0.0, 0.6];
        const POLE_RADIUS: f32 = 0.049;
        let cart = self.world.bodies[self.cart].position();
        let pole = self.world.bodies[self.pole].position();
        vec![cart_capsule(cart), pole_capsule(pole, Vector::from_array(POLE_TOP), POLE_RADIUS)]
    }
}

#[cfg(test)]
mod tests {
    use std::f32::consts::PI;

    use super::*;
    use crate::bullet::drag::DRAG;
    use crate::cart_pole::{GRAVITY, SLIDER_RANGE, TIMESTEP};
    use crate::registry;
    use crate::rollout::trajectory_bits;

    const ENV: &str = InvertedPendulumSwingup::SPEC.name;

    fn reset_env(seed: u64) -> (InvertedPendulumSwingup, [f32; 5]) {
        let mut env = InvertedPendulumSwingup::new();
        let mut obs = [0.0; 5];
        env.reset(seed, &mut obs).expect("reset");
        (env, obs)
    }

    /// An env at rest at hinge angle `theta`, ready to step.
    fn env_at(theta: f32) -> InvertedPendulumSwingup {
        let (mut env, _) = reset_env(0);
        env.place_at_rest(0.0, theta);
        env
    }

    fn rollout(env: &mut InvertedPendulumSwingup, actions: impl IntoIterator<Item = f32>) -> Vec<Vec<u32>> {
        trajectory_bits(env, actions.into_iter().map(|a| [a]))
    }

    fn random_actions(seed: u64, n: usize) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Kinetic plus potential energy (zero with the COM at the hinge height), in joules.
    fn mechanical_energy(state: &PendulumState) -> f32 {
        let (sin, cos) = state.theta.sin_cos();
        let arm_x = POLE_COM[0] * cos + POLE_COM[2] * sin;
        let arm_z = -POLE_COM[0] * sin + POLE_COM[2] * cos;
        let pole_vx = state.x_dot + state.theta_dot * arm_z;
        let pole_vz = -state.theta_dot * arm_x;
        0.5 * CART_MASS * state.x_dot.powi(2)
            + 0.5 * POLE_MASS * (pole_vx.powi(2) + pole_vz.powi(2))
            + 0.5 * POLE_INERTIA[1] * state.theta_dot.powi(2)
            + POLE_MASS * GRAVITY * arm_z
    }

    #[test]
    fn spec_and_dims() {
        let spec = InvertedPendulumSwingup::SPEC;
        assert_eq!((spec.name, spec.obs_dim, spec.act_dim, spec.max_episode_steps), (ENV, 5, 1, 1000));
        assert_eq!(InvertedPendulumSwingup::new().spec(), spec);
        assert_eq!(registry::spec(ENV), Ok(spec));
        assert_eq!(registry::make(ENV).expect("registered").spec(), spec);

        let (env, obs) = reset_env(3);
        assert_eq!(env.world.multibody_joints.get(env.hinge).expect("hinge").0.ndofs(), 2);
        assert_eq!((obs[0], obs[1], obs[4]), (0.0, 0.0, 0.0));
        let theta = obs[3].atan2(obs[2]).rem_euclid(2.0 * PI);
        assert!((theta - RESET_ANGLE).abs() <= RESET_ANGLE_NOISE, "reset angle {theta}");
    }

    #[test]
    fn buffer_sizes_are_checked() {
        let mut env = InvertedPendulumSwingup::new();
        let mut short = [0.0; 4];
        let err = env.reset(0, &mut short).expect_err("short obs");
        assert_eq!(err, EnvError::ObsSize { env: ENV, got: 4, expected: 5 });
        let (mut env, mut obs) = reset_env(0);
        assert_eq!(
            env.step(&[0.0, 0.0], &mut obs),
            Err(EnvError::ActionSize { env: ENV, got: 2, expected: 1 })
        );
        assert_eq!(
            env.step(&[0.0], &mut short),
            Err(EnvError::ObsSize { env: ENV, got: 4, expected: 5 })
        );
        assert_eq!(env.steps, 0);
    }

    #[test]
    fn same_seed_gives_bit_identical_trajectories() {
        let actions = random_actions(11, 300);
        let (mut fresh, fresh_obs) = reset_env(7);
        // The second env reaches seed 7 after an episode of its own: nothing may carry over.
        let (mut reused, _) = reset_env(8);
        rollout(&mut reused, random_actions(12, 500));
        let mut reused_obs = [0.0; 5];
        reused.reset(7, &mut reused_obs).expect("reset");
        assert_eq!(fresh_obs.map(f32::to_bits), reused_obs.map(f32::to_bits));
        assert_eq!(rollout(&mut fresh, actions.clone()), rollout(&mut reused, actions));
    }

    #[test]
    fn different_seeds_differ() {
        let actions = random_actions(11, 50);
        let (mut a, obs_a) = reset_env(1);
        let (mut b, obs_b) = reset_env(2);
        assert_ne!(obs_a, obs_b);
        assert_ne!(rollout(&mut a, actions.clone()), rollout(&mut b, actions));
    }

    #[test]
    fn truncates_at_step_1000_and_never_terminates() {
        let mut env = InvertedPendulumSwingup::new();
        let mut obs = [0.0; 5];
        assert_eq!(env.step(&[0.0], &mut obs), Err(EnvError::EpisodeOver { env: ENV }), "before reset");
        env.reset(5, &mut obs).expect("reset");
        for (i, a) in random_actions(5, 1000).into_iter().enumerate() {
            let outcome = env.step(&[a], &mut obs).expect("step");
            assert!(!outcome.terminated);
            assert_eq!(outcome.truncated, i + 1 == 1000, "step {}", i + 1);
            assert!((outcome.reward - obs[2]).abs() < 1e-6, "reward is cos theta");
            assert_eq!(env.reward_components(), &[(REWARD_TERM, outcome.reward)]);
        }
        assert_eq!(env.step(&[0.0], &mut obs), Err(EnvError::EpisodeOver { env: ENV }));
        env.reset(5, &mut obs).expect("reset");
        assert!(env.step(&[0.0], &mut obs).is_ok());
    }

    #[test]
    fn non_finite_action_is_refused_without_touching_the_state() {
        let actions = random_actions(3, 10);
        let (mut env, _) = reset_env(4);
        let (mut twin, _) = reset_env(4);
        rollout(&mut env, actions[..5].iter().copied());
        rollout(&mut twin, actions[..5].iter().copied());
        let before = env.state();
        let mut obs = [0.0; 5];
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let err = env.step(&[bad], &mut obs).expect_err("non-finite action");
            assert!(
                matches!(err, EnvError::NonFiniteAction { env: ENV, index: 0, step: 6, .. }),
                "{err:?}"
            );
            let message = err.to_string();
            assert!(message.contains(ENV) && message.contains("step 6"), "{message}");
        }
        assert_eq!(env.state(), before);
        assert_eq!(env.steps, 5);
        assert_eq!(
            rollout(&mut env, actions[5..].iter().copied()),
            rollout(&mut twin, actions[5..].iter().copied())
        );
    }

    #[test]
    fn out_of_range_actions_are_clipped() {
        let (mut clipped, _) = reset_env(9);
        let (mut unit, _) = reset_env(9);
        assert_eq!(rollout(&mut clipped, [5.0; 100]), rollout(&mut unit, [1.0; 100]));
        assert_eq!(rollout(&mut clipped, [-7.0; 100]), rollout(&mut unit, [-1.0; 100]));
    }

    #[test]
    fn pole_hanging_straight_down_stays_down() {
        let mut env = env_at(PI);
        let mut obs = [0.0; 5];
        for step in 1..=1000 {
            env.step(&[0.0], &mut obs).expect("step");
            assert!(obs[2] < -1.0 + 1e-4, "cos theta {} at step {step}", obs[2]);
        }
    }

    #[test]
    fn small_swing_loses_energy_only_to_the_drag() {
        let mut env = env_at(PI + 0.05);
        let bottom = -POLE_MASS * GRAVITY * POLE_COM[2];
        let initial = mechanical_energy(&env.state()) - bottom;
        let mut previous = initial;
        let mut obs = [0.0; 5];
        for step in 1..=300 {
            env.step(&[0.0], &mut obs).expect("step");
            let energy = mechanical_energy(&env.state()) - bottom;
            assert!(
                energy <= previous + 0.01 * initial,
                "energy grew at step {step}: {previous} -> {energy}"
            );
            previous = energy;
        }
        // Drag 0.04·(m v² + I ω²) = 0.08·KE, half the energy on average: E(t) ≈ E(0)·e^(−0.04 t).
        // PyBullet, same start: 0.803.
        let expected = (-DRAG * 300.0 * TIMESTEP).exp();
        let ratio = previous / initial;
        assert!((ratio - expected).abs() < 0.04, "energy ratio {ratio}, expected {expected}");
    }

    #[test]
    fn full_push_drives_the_cart_to_the_limit_and_holds_it_there() {
        let (mut env, _) = reset_env(2);
        let theta_before = env.state().theta;
        let mut obs = [0.0; 5];
        env.step(&[1.0], &mut obs).expect("step");
        assert!(obs[0] > 0.0 && obs[1] > 0.0, "cart moves toward +x: {obs:?}");
        // The hanging pole lags behind the cart: θ grows (PyBullet: the same sign).
        assert!(env.state().theta > theta_before);
        let mut max_x: f32 = 0.0;
        let mut x_past_limit: Option<f32> = None;
        for step in 2..=300 {
            env.step(&[1.0], &mut obs).expect("step");
            let x = obs[0];
            max_x = max_x.max(x);
            assert!(x > SLIDER_RANGE[0], "step {step}: x {x}");
            // Past the limit the cart never moves further out, whatever the pole does.
            if let Some(previous) = x_past_limit {
                assert!(x <= previous + 1e-6, "step {step}: x {previous} -> {x}");
            }
            x_past_limit = (x > SLIDER_RANGE[1]).then_some(x);
        }
        // It crosses the limit within the step it arrives in (≤ v·dt ≈ 0.06 m), as in PyBullet.
        assert!(max_x > 0.99 && max_x < SLIDER_RANGE[1] + 0.07, "max x {max_x}");
    }

    #[test]
    fn first_push_accelerates_cart_and_free_pole_as_the_closed_form_says() {
        // From rest, hanging straight down, the hinge is free: the cart sees the effective mass
        // M + m − (m·l)²/(I + m·l²) = 12.33 kg, so ẍ = 8.11 m/s² (PyBullet: 8.10). The rigid
        // approximation 100/(M + m) = 6.46 m/s² ignores that the pole starts to rotate at once.
        let mut env = env_at(PI);
        let mut obs = [0.0; 5];
        env.step(&[1.0], &mut obs).expect("step");
        let arm = POLE_COM[2];
        let hinge_inertia = POLE_INERTIA[1] + POLE_MASS * arm * arm;
        let effective_mass = CART_MASS + POLE_MASS - (POLE_MASS * arm).powi(2) / hinge_inertia;
        let expected = FORCE_PER_ACTION / effective_mass;
        let x_ddot = obs[1] / TIMESTEP;
        assert!((x_ddot - expected).abs() < 0.01 * expected, "xddot {x_ddot}, expected {expected}");
        // The pole's angular acceleration balances: (I + m·l²)·θ̈ = m·l·ẍ (cos θ = −1).
        let theta_ddot = obs[4] / TIMESTEP;
        let expected_theta_ddot = POLE_MASS * arm * expected / hinge_inertia;
        assert!(
            (theta_ddot - expected_theta_ddot).abs() < 0.02 * expected_theta_ddot,
            "thetaddot {theta_ddot}"
        );
    }

    #[test]
    fn non_finite_state_terminates_and_reset_recovers() {
        let (mut env, _) = reset_env(6);
        let (multibody, _) = env.world.multibody_joints.get_mut(env.hinge).expect("hinge");
        multibody.generalized_velocity_mut().fill(f32::NAN);
        let mut obs = [1.0; 5];
        let outcome = env.step(&[0.0], &mut obs).expect("step");
        assert!(outcome.terminated && !outcome.truncated);
        assert!(env.blew_up());
        assert_eq!(obs, [0.0; 5]);
        assert_eq!(env.step(&[0.0], &mut obs), Err(EnvError::EpisodeOver { env: ENV }));

        let mut reset_obs = [0.0; 5];
        env.reset(6, &mut reset_obs).expect("reset");
        assert!(!env.blew_up());
        let (mut fresh, fresh_obs) = reset_env(6);
        assert_eq!(reset_obs, fresh_obs);
        let actions = random_actions(1, 100);
        assert_eq!(rollout(&mut env, actions.clone()), rollout(&mut fresh, actions));
    }

    /// Steps per second, resets included: `cargo test --release -p cocrit-envs -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, not a check"]
    fn speed() {
        let (mut env, mut obs) = reset_env(0);
        let actions = random_actions(0, 1000);
        let steps = 300_000;
        let start = std::time::Instant::now();
        for i in 0..steps {
            let outcome = env.step(&[actions[i % 1000]], &mut obs).expect("step");
            if outcome.truncated {
                env.reset(i as u64, &mut obs).expect("reset");
            }
        }
        let rate = steps as f64 / start.elapsed().as_secs_f64();
        println!("{ENV}: {rate:.0} steps/s (one thread, random actions, resets included)");
    }
}
