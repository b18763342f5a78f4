//! InvertedPendulumSwingup: a cart on a ±1 m rail carrying a free pole that starts hanging
//! down; the policy pushes the cart and is paid cos θ per step for swinging the pole up and
//! holding it there. A rapier3d rebuild of PyBullet 3.2.7's `InvertedPendulumSwingupBulletEnv`
//! (`../shared/ENVS.md` §2). Differences from PyBullet are marked `[M]` where they arise.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::{Env, EnvError, EnvSpec, StepOutcome};

/// Env step = one physics step (PyBullet: timestep 0.0165, frame_skip 1).
const TIMESTEP: f32 = 0.0165;
const GRAVITY: f32 = 9.8;
/// Slider force per unit of action: 100 · clip(a, −1, 1) N.
const FORCE_PER_ACTION: f32 = 100.0;
const SLIDER_RANGE: [f32; 2] = [-1.0, 1.0];

/// Cart capsule r 0.1, half-length 0.1 along x. Its inertia never matters: the cart only slides.
const CART_MASS: f32 = 10.472;
const CART_INERTIA: [f32; 3] = [0.06981, 0.17453, 0.17453];
/// Pole capsule (0,0,0)–(0.001,0,0.6), r 0.049: PyBullet's mass, COM and COM-frame inertia.
const POLE_MASS: f32 = 5.0186;
const POLE_COM: [f32; 3] = [0.0005, 0.0, 0.3];
// [M] PyBullet's inertia frame is tilted by the 0.001 x-offset of the capsule (1.7 mrad); ours is
// axis-aligned.
const POLE_INERTIA: [f32; 3] = [0.26639, 0.26654, 0.02665];

/// PyBullet's btMultiBody drag on every link, F = −m·v·(k + k|v|) and τ = −I·ω·(k + k|ω|), with
/// k its default linear and angular damping 0.04 [M]: PyBullet's zero-action swing loses 20% of
/// its energy in 300 steps, as e^(−0.04 t) predicts.
const DRAG: f32 = 0.04;

/// Reset angle: hanging down (θ = 0 is upright), plus U(−0.1, 0.1).
const RESET_ANGLE: f32 = 3.1415;
const RESET_ANGLE_NOISE: f32 = 0.1;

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
    pub const SPEC: EnvSpec = EnvSpec {
        name: "inverted_pendulum_swingup",
        obs_dim: 5,
        act_dim: 1,
        max_episode_steps: 1000,
    };

    /// Builds the cart-pole. Call [`Env::reset`] before the first step.
    pub fn new() -> Self {
        let mut world = PhysicsWorld::default();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters.dt = TIMESTEP;
        // [M] One TGS substep with one velocity iteration; PyBullet runs 5 PGS iterations, which
        // only the slider limit (the sole constraint) sees.
        world.integration_parameters.num_solver_iterations = 1;

        // No colliders: nothing in this env touches anything (PyBullet: contype 0).
        let rail = world.insert_body(RigidBodyBuilder::fixed());
        let cart = world.insert_body(
            RigidBodyBuilder::dynamic()
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    CART_MASS,
                    Vector::from_array(CART_INERTIA),
                ))
                .can_sleep(false),
        );
        let pole = world.insert_body(
            RigidBodyBuilder::dynamic()
                .additional_mass_properties(MassProperties::new(
                    Vector::from_array(POLE_COM),
                    POLE_MASS,
                    Vector::from_array(POLE_INERTIA),
                ))
                .can_sleep(false),
        );
        for body in [cart, pole] {
            world.bodies[body].recompute_mass_properties_from_colliders(&world.colliders);
        }

        // Reduced coordinates, as PyBullet's Featherstone multibody: rail (fixed root) → slider
        // along x → cart → unlimited hinge about y at the cart origin → pole.
        let slider = world
            .insert_multibody_joint(rail, cart, {
                let mut j = PrismaticJointBuilder::new(Vector::X).limits(SLIDER_RANGE);
                if let Ok(v) = std::env::var("TMP_SOFT") { let v: Vec<f32> = v.split(',').map(|x| x.parse().unwrap()).collect(); j = j.softness(SpringCoefficients::new(v[0], v[1])); }
                j
            })
            .expect("the rail and the cart are fresh bodies, so the slider closes no loop");
        let hinge = world
            .insert_multibody_joint(cart, pole, RevoluteJointBuilder::new(Vector::Y))
            .expect("the pole is a fresh body, so the hinge closes no loop");
        let (multibody, _) = world
            .multibody_joints
            .get_mut(hinge)
            .expect("the hinge was just inserted");
        // Collapse the fixed root's placeholder free DoFs, so the multibody has exactly 2 DoFs.
        multibody.forward_kinematics(&world.bodies, true);
        // PyBullet ignores the MJCF joint damping; rapier gives revolute DoFs 0.1 by default.
        multibody.damping_mut().fill(0.0);

        Self { world, cart, pole, slider, hinge, steps: 0, episode_over: true }
    }

    /// Puts the pendulum at slider position `x` and hinge angle `theta`, at rest.
    fn place_at_rest(&mut self, x: f32, theta: f32) {
        let slider_dof = self.dof_index(self.slider);
        let hinge_dof = self.dof_index(self.hinge);
        let current = self.state();
        let (multibody, _) = self
            .world
            .multibody_joints
            .get_mut(self.hinge)
            .expect("the hinge lives as long as the env");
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
    fn apply_forces(&mut self, slider_force: f32) {
        let state = self.state();
        // TORQUE_CONTROL on the slider is a force on the cart along the rail; its reaction would
        // act on the rail, the fixed root, which nothing moves.
        let cart_drag = -CART_MASS * state.x_dot * (DRAG + DRAG * state.x_dot.abs());
        let cart = &mut self.world.bodies[self.cart];
        cart.reset_forces(false);
        cart.add_force(Vector::new(slider_force + cart_drag, 0.0, 0.0), true);

        // The pole's COM velocity is the cart's plus θ̇ ŷ × r, with r the hinge-to-COM arm rotated
        // by θ about y (rapier's link velocities lag a step behind the generalized ones).
        let (sin, cos) = state.theta.sin_cos();
        let arm_x = POLE_COM[0] * cos + POLE_COM[2] * sin;
        let arm_z = -POLE_COM[0] * sin + POLE_COM[2] * cos;
        let pole_velocity = Vector::new(state.x_dot + state.theta_dot * arm_z, 0.0, -state.theta_dot * arm_x);
        let pole_drag = -POLE_MASS * pole_velocity * (DRAG + DRAG * pole_velocity.length());
        let pole_drag_torque =
            -POLE_INERTIA[1] * state.theta_dot * (DRAG + DRAG * state.theta_dot.abs());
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

    fn state(&self) -> PendulumState {
        let (x, x_dot) = self.joint_position_and_velocity(self.slider, SLIDER_COORD);
        let (theta, theta_dot) = self.joint_position_and_velocity(self.hinge, HINGE_COORD);
        PendulumState { x, x_dot, theta, theta_dot }
    }

    fn check_obs_len(obs: &[f32]) -> Result<(), EnvError> {
        if obs.len() == Self::SPEC.obs_dim {
            Ok(())
        } else {
            Err(EnvError::ObsSize { env: Self::SPEC.name, got: obs.len(), expected: Self::SPEC.obs_dim })
        }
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
        Self::check_obs_len(obs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let theta = RESET_ANGLE + rng.random_range(-RESET_ANGLE_NOISE..RESET_ANGLE_NOISE);
        self.place_at_rest(0.0, theta);
        self.steps = 0;
        self.episode_over = false;
        self.state().write_observation(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        let env = Self::SPEC.name;
        if action.len() != Self::SPEC.act_dim {
            return Err(EnvError::ActionSize { env, got: action.len(), expected: Self::SPEC.act_dim });
        }
        Self::check_obs_len(obs)?;
        if self.episode_over {
            return Err(EnvError::EpisodeOver { env });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            // `step` counts from 1: the first step after reset is step 1.
            return Err(EnvError::NonFiniteAction { env, index, value, step: self.steps + 1 });
        }

        let slider_force = FORCE_PER_ACTION * action[0].clamp(-1.0, 1.0);
        self.apply_forces(slider_force);
        self.world.step();
        self.steps += 1;

        let state = self.state();
        if !state.is_finite() {
            // Should not happen; zeros instead of NaN as PyBullet's `calc_state`, and stop.
            obs.fill(0.0);
            self.episode_over = true;
            return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
        }
        state.write_observation(obs);
        let truncated = self.steps >= Self::SPEC.max_episode_steps;
        self.episode_over = truncated;
        Ok(StepOutcome { reward: state.theta.cos(), terminated: false, truncated })
    }
}
