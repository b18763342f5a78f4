//! Kuka: a 7-DoF iiwa arm with a two-finger gripper above a tray holding a small block. The
//! action nudges the gripper's target in x and y and turns it; the target also sinks 2 mm per
//! step, and once any part of the arm comes within 5 mm of the tray a scripted grasp closes the
//! fingers and lifts. The reward is minus ten times the block's distance to the wrist, plus
//! 10000 if the block ends up above z = 0.2, minus the turning cost. A rapier3d rebuild of
//! PyBullet 3.2.7's `KukaGymEnv` (`bullet/kukaGymEnv.py`, `bullet/kuka.py`; `../shared/ENVS.md`
//! §3). Differences from PyBullet are marked `[M]` where they arise.

mod control;
mod model;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::parry::bounding_volume::{Aabb, BoundingVolume};
use rapier3d::parry::query;
use rapier3d::prelude::*;

use self::control::{ARM_DOFS, ArmChain, PositionControl};
use self::model::{
    BASE_SHAPE, BLOCK_FRICTION, BLOCK_GROUP, BLOCK_HALF, BLOCK_INERTIA, BLOCK_MASS, END_EFFECTOR_LINK,
    GRIPPER_LINK, JointKind, LINK_COUNT, LINKS, PLANE_FRICTION, PLANE_Z, ROBOT_GROUP, STATIC_GROUP,
    TABLE_CENTER, TABLE_FRICTION, TABLE_HALF, TRAY_FRICTION, TRAY_PIECES, joint_rotation, rotation, shape,
    tray_piece, vector,
};
use crate::bullet::euler::euler_from_quaternion;
use crate::bullet::world::z_up_world;
use crate::world_copy::WorldCopy;
use crate::{Env, EnvError, EnvSpec, StepOutcome};

/// PyBullet: `timeStep` 1/240, `actionRepeat` 1, gravity −10.
const TIMESTEP: f32 = 1.0 / 240.0;
const GRAVITY: f32 = 10.0;
/// [M] PyBullet runs 150 PGS iterations; rapier runs one substep with this many PGS iterations,
/// enough for the motors to track and the block to rest.
const PGS_ITERATIONS: usize = 8;

/// `kuka.py`'s reset angles for joints 0–13 (the fixed joints 9 and 12 included, as 0).
const RESET_ANGLES: [f32; LINK_COUNT] = [
    0.006418, 0.413184, -0.011401, -1.589317, 0.005379, 1.137684, -0.006539, 0.000048, -0.299912, 0.0,
    -0.000043, 0.299960, 0.0, -0.000200,
];
/// The end-effector target at reset, and its clamps (z is not clamped).
const TARGET_START: [f64; 3] = [0.537, 0.0, 0.5];
const TARGET_X: [f64; 2] = [0.50, 0.65];
const TARGET_Y: [f64; 2] = [-0.17, 0.22];
/// Action scaling (`KukaGymEnv.step`): dx = 0.005·a0, dy = 0.005·a1, da = 0.05·a2, and the
/// target sinks by 2 mm per step; the fingers are held open at 0.3.
const MOVE_PER_ACTION: f64 = 0.005;
const TURN_PER_ACTION: f32 = 0.05;
const SINK_PER_STEP: f64 = -0.002;
const FINGER_OPEN: f32 = 0.3;
/// `getQuaternionFromEuler([0, −π, 0])`: the IK keeps the gripper pointing down.
const TARGET_ORIENTATION: [f32; 4] = [0.0, -1.0, 0.0, 6.123_234e-17];

/// `kuka.py`'s motors: J0–J6 with kp 0.3, force 200, maxVelocity 0.35; the rest PyBullet's
/// default kp 0.1 with no velocity clamp.
const ARM_KP: f32 = 0.3;
const DEFAULT_KP: f32 = 0.1;
const MAX_FORCE: f32 = 200.0;
const ARM_MAX_VELOCITY: f32 = 0.35;
const FINGER_A_FORCE: f32 = 2.0;
const FINGER_B_FORCE: f32 = 2.5;
const FINGER_TIP_FORCE: f32 = 2.0;
/// PyBullet links of the gripper joints.
const GRIPPER_JOINT: usize = 7;
const LEFT_FINGER: usize = 8;
const LEFT_TIP: usize = 10;
const RIGHT_FINGER: usize = 11;
const RIGHT_TIP: usize = 13;
/// The SDF's `<damping>0.5` on J0–J6, which PyBullet applies as −0.5·q̇ joint torques.
const ARM_JOINT_DAMPING: f32 = 0.5;

/// Block reset: x = 0.55 + 0.12·U, y = 0.2·U, z = −0.15, yaw = π/2 + π·U.
const BLOCK_X: [f32; 2] = [0.55, 0.12];
const BLOCK_Y: f32 = 0.2;
const BLOCK_Z: f32 = -0.15;
const BLOCK_YAW: [f32; 2] = [std::f32::consts::FRAC_PI_2, 3.141_592_5];

/// Termination: any robot shape within 5 mm of the tray starts the grasp.
const TRAY_DISTANCE: f32 = 0.005;
/// The scripted grasp: 100 steps closing the fingers from 0.3 by 0.003 while the target rises
/// 0.1 mm per step, then up to 1000 steps rising 1 mm per step until the block is above 0.23 or
/// the end effector's COM above 0.5.
const GRASP_CLOSE_STEPS: usize = 100;
const GRASP_CLOSE_RISE: f64 = 0.0001;
const GRASP_LIFT_STEPS: usize = 1000;
const GRASP_LIFT_RISE: f64 = 0.001;
const GRASP_BLOCK_HEIGHT: f32 = 0.23;
const GRASP_END_EFFECTOR_HEIGHT: f32 = 0.5;
/// Reward: −10·distance(block, end effector), +10000 once the block is above 0.2, −10·|da|.
const DISTANCE_WEIGHT: f32 = -10.0;
const GRASP_BONUS: f32 = 10000.0;
const GRASP_BONUS_HEIGHT: f32 = 0.2;
const TURN_COST_WEIGHT: f32 = -10.0;
const REWARD_TERMS: [&str; 3] = ["distance", "grasp_bonus", "gripper_angle_cost"];

/// The end-effector command of `Kuka.applyAction`: target moves, turn and finger opening.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    dx: f64,
    dy: f64,
    dz: f64,
    da: f32,
    finger: f32,
}

/// A robot collision shape: the PyBullet link carrying it (`None`: the fixed base), the shape
/// and its pose in that link's frame.
struct RobotShape {
    link: Option<usize>,
    shape: SharedShape,
    local: Pose,
}

/// The arm, the scene and the episode bookkeeping.
pub struct Kuka {
    world: PhysicsWorld,
    pristine: WorldCopy,
    /// Any joint of the arm's multibody, to reach it.
    multibody_key: MultibodyJointHandle,
    /// Per PyBullet link: its multibody link id and (for hinges) its generalized coordinate.
    link_ids: [usize; LINK_COUNT],
    dofs: [Option<usize>; LINK_COUNT],
    block: RigidBodyHandle,
    block_shape: SharedShape,
    robot_shapes: Vec<RobotShape>,
    tray_shapes: Vec<(SharedShape, Pose)>,
    /// The tray's bounding box grown by the termination distance.
    tray_reach: Aabb,
    arm: ArmChain,
    /// Per PyBullet link, its frame in the frame of the body carrying it.
    in_body: [Pose; LINK_COUNT],
    target_orientation: Rotation,
    /// `Kuka.endEffectorPos` and `endEffectorAngle` (Python floats: f64).
    target: [f64; 3],
    angle: f32,
    steps: usize,
    episode_over: bool,
    blew_up: bool,
    reward_terms: [(&'static str, f32); 3],
}

impl Kuka {
    pub const SPEC: EnvSpec = EnvSpec { name: "kuka", obs_dim: 9, act_dim: 3, max_episode_steps: 1000 };

    /// Builds the scene with the arm at its reset pose. Call [`Env::reset`] before the first step.
    pub fn new() -> Self {
        let integration_parameters = IntegrationParameters {
            dt: TIMESTEP,
            num_solver_iterations: 1,
            num_internal_pgs_iterations: PGS_ITERATIONS,
            max_ccd_substeps: 0,
            ..IntegrationParameters::default()
        };
        let mut world = z_up_world(GRAVITY, integration_parameters);
        let statics =
            InteractionGroups::new(STATIC_GROUP, ROBOT_GROUP | BLOCK_GROUP, InteractionTestMode::And);
        let robot_groups =
            InteractionGroups::new(ROBOT_GROUP, BLOCK_GROUP | STATIC_GROUP, InteractionTestMode::And);
        let block_groups = InteractionGroups::new(BLOCK_GROUP, Group::ALL, InteractionTestMode::And);
        let collider = |shape: SharedShape, friction: f32, groups: InteractionGroups| {
            ColliderBuilder::new(shape)
                .density(0.0)
                .friction(friction)
                .friction_combine_rule(CoefficientCombineRule::Multiply)
                .restitution(0.0)
                .restitution_combine_rule(CoefficientCombineRule::Multiply)
                .collision_groups(groups)
        };

        // The static scene: plane, table, tray.
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(
            collider(SharedShape::cuboid(100.0, 100.0, 5.0), PLANE_FRICTION, statics)
                .translation(Vector::new(0.0, 0.0, PLANE_Z - 5.0)),
            Some(ground),
        );
        world.insert_collider(
            collider(
                SharedShape::cuboid(TABLE_HALF[0], TABLE_HALF[1], TABLE_HALF[2]),
                TABLE_FRICTION,
                statics,
            )
            .translation(vector(TABLE_CENTER)),
            Some(ground),
        );
        let tray_shapes: Vec<(SharedShape, Pose)> = TRAY_PIECES.iter().map(tray_piece).collect();
        let mut tray_reach = tray_shapes[0].0.compute_aabb(&tray_shapes[0].1);
        for (tray_shape, pose) in &tray_shapes {
            tray_reach.merge(&tray_shape.compute_aabb(pose));
            world.insert_collider(
                collider(tray_shape.clone(), TRAY_FRICTION, statics).position(*pose),
                Some(ground),
            );
        }
        let tray_reach = tray_reach.loosened(TRAY_DISTANCE);

        // The block; reset moves it to its random pose.
        let block_shape = SharedShape::cuboid(BLOCK_HALF[0], BLOCK_HALF[1], BLOCK_HALF[2]);
        let block = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.6, 0.1, BLOCK_Z))
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    BLOCK_MASS,
                    vector(BLOCK_INERTIA),
                ))
                .can_sleep(false),
        );
        world.insert_collider(collider(block_shape.clone(), BLOCK_FRICTION, block_groups), Some(block));

        // The arm: the fixed base at the world origin, then links 0–13 at their q = 0 poses.
        // A link on a fixed joint (the finger bases) joins its parent's body, so the multibody
        // has 12 links for its 12 hinges.
        let base = world.insert_body(RigidBodyBuilder::fixed());
        let mut robot_shapes = Vec::new();
        let (base_shape, base_local) = shape(&BASE_SHAPE);
        world.insert_collider(
            collider(base_shape.clone(), LINKS[0].friction, robot_groups).position(base_local),
            Some(base),
        );
        robot_shapes.push(RobotShape { link: None, shape: base_shape, local: base_local });
        let mut poses = [Pose::IDENTITY; LINK_COUNT];
        // Per link: the index of the link whose body carries it, and its frame in that body.
        let mut carrier = [0; LINK_COUNT];
        let mut in_body = [Pose::IDENTITY; LINK_COUNT];
        let mut bodies = [base; LINK_COUNT];
        let mut mass_properties = [MassProperties::default(); LINK_COUNT];
        let mut joints = Vec::with_capacity(LINK_COUNT);
        for (index, link) in LINKS.iter().enumerate() {
            let parent_pose = link.parent.map_or(Pose::IDENTITY, |parent| poses[parent]);
            let joint_frame = Pose::from_parts(vector(link.origin), joint_rotation(link));
            poses[index] = parent_pose * joint_frame;
            let own_mass = MassProperties::new(vector(link.com), link.mass, vector(link.inertia));
            let parent_in_body = link.parent.map_or(Pose::IDENTITY, |parent| in_body[parent]);
            let parent_body = link.parent.map_or(base, |parent| bodies[carrier[parent]]);
            match link.joint {
                JointKind::Fixed => {
                    let parent = link.parent.expect("only finger bases are fixed, and they have parents");
                    carrier[index] = carrier[parent];
                    in_body[index] = parent_in_body * joint_frame;
                    mass_properties[carrier[index]] += own_mass.transform_by(&in_body[index]);
                }
                JointKind::Revolute { axis, limits } => {
                    carrier[index] = index;
                    mass_properties[index] = own_mass;
                    bodies[index] =
                        world.insert_body(RigidBodyBuilder::dynamic().pose(poses[index]).can_sleep(false));
                    // The joint's x axis is the hinge axis; frame 1 adds the parent-to-child turn.
                    let to_axis = Rotation::from_rotation_arc(Vector::X, vector(axis));
                    let frame1 = parent_in_body
                        * Pose::from_parts(vector(link.origin), joint_rotation(link) * to_axis);
                    let builder = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                        .local_frame1(frame1)
                        .local_frame2(Pose::from_rotation(to_axis))
                        .contacts_enabled(false);
                    let joint = match limits {
                        Some(range) => builder.limits(JointAxis::AngX, range),
                        None => builder,
                    };
                    let handle = world
                        .insert_multibody_joint(parent_body, bodies[index], joint.build())
                        .expect("each link is a fresh body with one parent, so no joint closes a loop");
                    joints.push(handle);
                }
            }
            for spec in link.shapes {
                let (link_shape, local) = shape(spec);
                world.insert_collider(
                    collider(link_shape.clone(), link.friction, robot_groups)
                        .position(in_body[index] * local),
                    Some(bodies[carrier[index]]),
                );
                robot_shapes.push(RobotShape { link: Some(index), shape: link_shape, local });
            }
        }
        for (index, props) in mass_properties.iter().enumerate() {
            if carrier[index] == index {
                let body = &mut world.bodies[bodies[index]];
                body.set_additional_mass_properties(*props, false);
                body.recompute_mass_properties_from_colliders(&world.colliders);
            }
        }
        world.bodies[block].recompute_mass_properties_from_colliders(&world.colliders);
        let multibody_key = joints[0];
        let mut link_ids = [0; LINK_COUNT];
        for (index, &carrying) in carrier.iter().enumerate() {
            link_ids[index] = world
                .multibody_joints
                .rigid_body_link(bodies[carrying])
                .expect("every arm body is a multibody link")
                .id;
        }
        let (multibody, _) = world.multibody_joints.get_mut(multibody_key).expect("just inserted");
        // Collapse the fixed root's placeholder free DoFs.
        multibody.forward_kinematics(&world.bodies, true);
        let mut dofs = [None; LINK_COUNT];
        for (index, link) in LINKS.iter().enumerate() {
            if let JointKind::Revolute { .. } = link.joint {
                dofs[index] = Some(multibody.link(link_ids[index]).expect("a joint's link").assembly_id());
            }
        }
        // Rapier gives revolute DoFs a default damping of 0.1; PyBullet has the SDF's 0.5 on the
        // arm and none on the gripper (rapier's is implicit, PyBullet's explicit [M]).
        multibody.damping_mut().fill(0.0);
        let mut displacement = vec![0.0; multibody.ndofs()];
        for (index, dof) in dofs.iter().enumerate() {
            if let Some(dof) = *dof {
                displacement[dof] = RESET_ANGLES[index];
                if index < ARM_DOFS {
                    multibody.damping_mut()[dof] = ARM_JOINT_DAMPING;
                }
            }
        }
        multibody.apply_displacements(&displacement);
        multibody.forward_kinematics(&world.bodies, true);
        multibody.update_rigid_bodies(&mut world.bodies, true);
        let arm = ArmChain::new(std::array::from_fn(|index| {
            (vector(LINKS[index].origin), joint_rotation(&LINKS[index]))
        }));
        let pristine = WorldCopy::of(&world);
        Self {
            world,
            pristine,
            multibody_key,
            link_ids,
            dofs,
            block,
            block_shape,
            robot_shapes,
            tray_shapes,
            tray_reach,
            arm,
            in_body,
            target_orientation: rotation(TARGET_ORIENTATION),
            target: TARGET_START,
            angle: 0.0,
            steps: 0,
            episode_over: true,
            blew_up: false,
            reward_terms: REWARD_TERMS.map(|name| (name, 0.0)),
        }
    }

    fn multibody(&self) -> &Multibody {
        self.world.multibody_joints.get(self.multibody_key).expect("the multibody lives as long as the env").0
    }

    /// World pose of PyBullet link `link`'s frame (its COM frame shifted back to the joint).
    fn link_pose(&self, link: usize) -> Pose {
        *self.multibody().link(self.link_ids[link]).expect("a link of the multibody").local_to_world()
            * self.in_body[link]
    }

    /// Angle and rate of the hinge of PyBullet link `link`.
    fn joint_state(&self, link: usize) -> (f32, f32) {
        let multibody = self.multibody();
        let joint = multibody.link(self.link_ids[link]).expect("a link of the multibody");
        (joint.joint().coords()[3], multibody.joint_velocity(joint)[0])
    }

    fn block_pose(&self) -> Pose {
        *self.world.bodies[self.block].position()
    }

    /// Sets `control` on the hinge of PyBullet link `link`, from its state now.
    fn set_motor(&mut self, link: usize, control: PositionControl) {
        let (q, q_dot) = self.joint_state(link);
        let (multibody, _) = self
            .world
            .multibody_joints
            .get_mut(self.multibody_key)
            .expect("the multibody lives as long as the env");
        let joint = multibody.link_mut(self.link_ids[link]).expect("a link of the multibody");
        control.apply(joint, q, q_dot, TIMESTEP);
    }

    /// `kuka.reset`'s motors: every joint held at its reset angle with force 200.
    fn hold_reset_pose(&mut self) {
        for (link, &angle) in RESET_ANGLES.iter().enumerate() {
            if self.dofs[link].is_some() {
                let hold = PositionControl {
                    target: angle,
                    kp: DEFAULT_KP,
                    max_force: MAX_FORCE,
                    max_velocity: None,
                };
                self.set_motor(link, hold);
            }
        }
    }

    /// `Kuka.applyAction`: moves and clamps the end-effector target, solves the IK from the
    /// current angles and sets every motor.
    fn apply_command(&mut self, command: Command) {
        self.target[0] = (self.target[0] + command.dx).clamp(TARGET_X[0], TARGET_X[1]);
        self.target[1] = (self.target[1] + command.dy).clamp(TARGET_Y[0], TARGET_Y[1]);
        self.target[2] += command.dz;
        self.angle += command.da;
        let q: [f32; ARM_DOFS] = std::array::from_fn(|link| self.joint_state(link).0);
        let solution = self.arm.solve(&q, self.target, self.target_orientation);
        for (link, &target) in solution.iter().enumerate() {
            let arm = PositionControl {
                target,
                kp: ARM_KP,
                max_force: MAX_FORCE,
                max_velocity: Some(ARM_MAX_VELOCITY),
            };
            self.set_motor(link, arm);
        }
        let gripper = |target: f32, max_force: f32| PositionControl {
            target,
            kp: DEFAULT_KP,
            max_force,
            max_velocity: None,
        };
        self.set_motor(GRIPPER_JOINT, gripper(self.angle, MAX_FORCE));
        self.set_motor(LEFT_FINGER, gripper(-command.finger, FINGER_A_FORCE));
        self.set_motor(RIGHT_FINGER, gripper(command.finger, FINGER_B_FORCE));
        self.set_motor(LEFT_TIP, gripper(0.0, FINGER_TIP_FORCE));
        self.set_motor(RIGHT_TIP, gripper(0.0, FINGER_TIP_FORCE));
    }

    /// World pose of robot shape `shape`.
    fn shape_pose(&self, shape: &RobotShape) -> Pose {
        match shape.link {
            Some(link) => self.link_pose(link) * shape.local,
            None => shape.local,
        }
    }

    /// `getClosestPoints(tray, kuka, 0.005)` is not empty.
    fn near_tray(&self) -> bool {
        self.robot_shapes.iter().any(|robot| {
            let pose = self.shape_pose(robot);
            let aabb = robot.shape.compute_aabb(&pose);
            aabb.intersects(&self.tray_reach)
                && self.tray_shapes.iter().any(|(tray, tray_pose)| {
                    query::distance(&pose, robot.shape.as_ref(), tray_pose, tray.as_ref())
                        .is_ok_and(|separation| separation.distance <= TRAY_DISTANCE)
                })
        })
    }

    /// `getClosestPoints(block, kuka, 1000, −1, 6)[0][8]`: the signed distance from the block to
    /// the end effector's (flange's) shape, negative when they overlap.
    fn block_distance(&self) -> f32 {
        let block = self.block_pose();
        self.robot_shapes
            .iter()
            .filter(|robot| robot.link == Some(END_EFFECTOR_LINK))
            .filter_map(|robot| {
                let pose = self.shape_pose(robot);
                query::contact(&block, self.block_shape.as_ref(), &pose, robot.shape.as_ref(), 1000.0)
                    .ok()
                    .flatten()
                    .map(|contact| contact.dist)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// The scripted grasp of `_termination`: close the fingers over 100 steps, then lift.
    fn grasp(&mut self) {
        let mut finger = FINGER_OPEN;
        for _ in 0..GRASP_CLOSE_STEPS {
            self.apply_command(Command { dx: 0.0, dy: 0.0, dz: GRASP_CLOSE_RISE, da: 0.0, finger });
            self.world.step();
            finger = (finger - FINGER_OPEN / GRASP_CLOSE_STEPS as f32).max(0.0);
        }
        for _ in 0..GRASP_LIFT_STEPS {
            self.apply_command(Command { dx: 0.0, dy: 0.0, dz: GRASP_LIFT_RISE, da: 0.0, finger });
            self.world.step();
            if self.block_pose().translation.z > GRASP_BLOCK_HEIGHT {
                break;
            }
            let end_effector_com = self.link_pose(END_EFFECTOR_LINK) * vector(LINKS[END_EFFECTOR_LINK].com);
            if end_effector_com.z > GRASP_END_EFFECTOR_HEIGHT || !self.state_is_finite() {
                break;
            }
        }
    }

    fn state_is_finite(&self) -> bool {
        let block = self.block_pose();
        block.translation.is_finite()
            && block.rotation.is_finite()
            && self.multibody().generalized_velocity().iter().all(|v| v.is_finite())
            && (0..LINK_COUNT).all(|link| {
                let pose = self.link_pose(link);
                pose.translation.is_finite() && pose.rotation.is_finite()
            })
    }

    /// `getExtendedObservation`: the gripper's position and Euler angles, then the block's x, y
    /// and yaw in the gripper's frame.
    fn write_observation(&self, obs: &mut [f32]) {
        let gripper = self.link_pose(GRIPPER_LINK);
        let block_in_gripper = gripper.inverse() * self.block_pose();
        let (roll, pitch, yaw) = euler_from_quaternion::<f64>(gripper.rotation);
        let (_, _, block_yaw) = euler_from_quaternion::<f64>(block_in_gripper.rotation);
        let p = gripper.translation;
        let b = block_in_gripper.translation;
        obs.copy_from_slice(&[p.x, p.y, p.z, roll, pitch, yaw, b.x, b.y, block_yaw]);
    }

}

impl Default for Kuka {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for Kuka {
    fn spec(&self) -> EnvSpec {
        Self::SPEC
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
        Self::SPEC.check_obs(obs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let uniforms: [f32; 3] = std::array::from_fn(|_| rng.random::<f32>());
        self.reset_block_at(uniforms, obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.step_action(action, obs)
    }

    fn reward_components(&self) -> &[(&'static str, f32)] {
        &self.reward_terms
    }

    fn blew_up(&self) -> bool {
        self.blew_up
    }

    /// The boxes and capsules of the scene (the finger prisms, the flange and base cylinders
    /// are not drawn), without the 200 m ground box: a renderer draws its own ground.
    fn shapes(&self) -> Vec<crate::Shape> {
        crate::shapes_of(&self.world)
            .into_iter()
            .filter(|shape| !matches!(shape, crate::Shape::Cuboid { half_extents, .. } if half_extents[0] >= 100.0))
            .collect()
    }
}

impl Kuka {
    /// Starts an episode with the block placed by the three U(0, 1) draws `uniforms` (x, y, yaw)
    /// and writes the first observation.
    fn reset_block_at(&mut self, uniforms: [f32; 3], obs: &mut [f32]) {
        let x = BLOCK_X[0] + BLOCK_X[1] * uniforms[0];
        let y = BLOCK_Y * uniforms[1];
        let yaw = BLOCK_YAW[0] + BLOCK_YAW[1] * uniforms[2];
        self.pristine.restore(&mut self.world);
        let block = &mut self.world.bodies[self.block];
        block
            .set_position(Pose::from_parts(Vector::new(x, y, BLOCK_Z), Rotation::from_rotation_z(yaw)), true);
        self.target = TARGET_START;
        self.angle = 0.0;
        // `KukaGymEnv.reset` steps once with the reset motors before the first observation.
        self.hold_reset_pose();
        self.world.step();
        self.steps = 0;
        self.episode_over = false;
        self.blew_up = false;
        self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
        self.write_observation(obs);
    }

    fn step_action(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        Self::SPEC.check_step(action, obs, self.episode_over, self.steps)?;
        let a = [0, 1, 2].map(|i| action[i].clamp(-1.0, 1.0));
        let da = TURN_PER_ACTION * a[2];
        self.apply_command(Command {
            dx: MOVE_PER_ACTION * f64::from(a[0]),
            dy: MOVE_PER_ACTION * f64::from(a[1]),
            dz: SINK_PER_STEP,
            da,
            finger: FINGER_OPEN,
        });
        self.world.step();
        self.steps += 1;

        let mut terminated = false;
        if self.state_is_finite() && self.near_tray() {
            self.grasp();
            terminated = true;
        }
        if !self.state_is_finite() {
            // Zeros instead of NaN; reset restores the world.
            obs.fill(0.0);
            self.episode_over = true;
            self.blew_up = true;
            self.reward_terms = REWARD_TERMS.map(|name| (name, 0.0));
            return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
        }
        self.write_observation(obs);
        let distance = DISTANCE_WEIGHT * self.block_distance();
        let bonus = if self.block_pose().translation.z > GRASP_BONUS_HEIGHT { GRASP_BONUS } else { 0.0 };
        let turn_cost = TURN_COST_WEIGHT * da.abs();
        self.reward_terms =
            [(REWARD_TERMS[0], distance), (REWARD_TERMS[1], bonus), (REWARD_TERMS[2], turn_cost)];
        let truncated = !terminated && self.steps >= Self::SPEC.max_episode_steps;
        self.episode_over = terminated || truncated;
        Ok(StepOutcome { reward: distance + bonus + turn_cost, terminated, truncated })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::trajectory_bits;
    use crate::{Policy, registry, rollout_stats};

    const ENV: &str = Kuka::SPEC.name;
    /// PyBullet 3.2.7's first observation: the gripper's position and Euler angles (the arm's
    /// reset pose after one step), and with `random.random` returning 0.5 the block's x, y and yaw
    /// in the gripper frame [M].
    const PYBULLET_RESET_GRIPPER: [f32; 6] =
        [0.532_117, -0.001_107, 0.452_298, 3.141_29, 0.001_438, -3.141_371];
    const PYBULLET_RESET_BLOCK: [f32; 3] = [-0.077_04, 0.100_91, 0.001_02];

    fn reset_env(seed: u64) -> (Kuka, [f32; 9]) {
        let mut env = Kuka::new();
        let mut obs = [0.0; 9];
        env.reset(seed, &mut obs).expect("reset");
        (env, obs)
    }

    fn random_actions(seed: u64, n: usize) -> Vec<[f32; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))).collect()
    }

    fn rollout(env: &mut Kuka, actions: &[[f32; 3]]) -> Vec<Vec<u32>> {
        trajectory_bits(env, actions)
    }

    #[test]
    fn spec_registry_and_model() {
        let spec = Kuka::SPEC;
        assert_eq!((spec.obs_dim, spec.act_dim, spec.max_episode_steps), (9, 3, 1000));
        assert_eq!(registry::spec(ENV), Ok(spec));
        assert_eq!(registry::make(ENV).expect("registered").spec(), spec);
        let (env, _) = reset_env(0);
        // J0–J6, the gripper hinge and four finger hinges; the finger bases ride on the fingers.
        assert_eq!(env.multibody().ndofs(), 12);
        assert_eq!(env.multibody().num_links(), 13);
        assert!(!env.shapes().is_empty());
        // The IK's own chain lands where the multibody puts the end effector.
        let q = std::array::from_fn(|link| f64::from(env.joint_state(link).0));
        let (position, orientation, _) = env.arm.forward(&q);
        let pose = env.link_pose(END_EFFECTOR_LINK);
        for i in 0..3 {
            assert!((position[i] as f32 - pose.translation[i]).abs() < 1e-5, "{position:?} vs {pose:?}");
        }
        let rotation = Rotation::from_xyzw(
            orientation[0] as f32,
            orientation[1] as f32,
            orientation[2] as f32,
            orientation[3] as f32,
        );
        assert!(rotation.angle_between(pose.rotation) < 1e-4);
    }

    #[test]
    fn reset_matches_pybullet_and_randomises_the_block() {
        let mut env = Kuka::new();
        let mut obs = [0.0; 9];
        env.reset_block_at([0.5; 3], &mut obs);
        // Positions within 0.1 mm, angles within 1 mrad; the block (one step into its fall) within 1 mm.
        for (i, (&ours, &theirs)) in obs.iter().zip(&PYBULLET_RESET_GRIPPER).enumerate() {
            let tolerance = if i < 3 { 1e-4 } else { 1e-3 };
            assert!((ours - theirs).abs() < tolerance, "obs[{i}] {ours} vs PyBullet {theirs}");
        }
        for (i, (&ours, &theirs)) in obs[6..].iter().zip(&PYBULLET_RESET_BLOCK).enumerate() {
            assert!((ours - theirs).abs() < 1e-3, "obs[{}] {ours} vs PyBullet {theirs}", i + 6);
        }
        // Seeds move the block over x ∈ [0.55, 0.67], y ∈ [0, 0.2], yaw ∈ [π/2, 3π/2) and only it.
        let mut seen_x = Vec::new();
        for seed in 0..20 {
            let (env, obs) = reset_env(seed);
            assert_eq!(obs[..6], reset_env(seed + 100).1[..6]);
            let block = env.block_pose();
            assert!(
                (0.549..0.671).contains(&block.translation.x)
                    && (-0.001..0.201).contains(&block.translation.y)
            );
            let (_, _, yaw) = euler_from_quaternion::<f64>(block.rotation);
            let yaw = if yaw < 0.0 { yaw + std::f32::consts::TAU } else { yaw };
            assert!((1.57..4.72).contains(&yaw), "yaw {yaw}");
            seen_x.push(block.translation.x);
        }
        seen_x.sort_by(f32::total_cmp);
        assert!(seen_x[19] - seen_x[0] > 0.06, "block x barely varies: {seen_x:?}");
    }

    #[test]
    fn zero_action_descends_like_pybullet_and_ends_at_the_tray() {
        let mut env = Kuka::new();
        let mut obs = [0.0; 9];
        env.reset_block_at([0.5; 3], &mut obs);
        // PyBullet's gripper positions under zero action at steps 50 and 300, and its length 571.
        let pybullet = [(50, [0.5271, 0.0001, 0.3947]), (300, [0.6172, 0.0121, 0.2373])];
        let mut last_z = obs[2];
        let mut length = 0;
        for step in 1..=1000 {
            let outcome = env.step(&[0.0; 3], &mut obs).expect("step");
            length = step;
            if outcome.terminated || outcome.truncated {
                assert!(outcome.terminated, "ends at the tray, not by the time limit");
                break;
            }
            // The target sinks 2 mm per step; the gripper follows at the joints' speed limit.
            assert!((env.target[2] - (TARGET_START[2] + step as f64 * SINK_PER_STEP)).abs() < 1e-9);
            if step > 5 && step < 400 {
                assert!(obs[2] < last_z, "step {step}: z {} after {last_z}", obs[2]);
            }
            last_z = obs[2];
            for (at, position) in pybullet {
                if step == at {
                    for i in 0..3 {
                        assert!(
                            (obs[i] - position[i]).abs() < 0.005,
                            "step {at}: obs {obs:?} vs PyBullet {position:?}"
                        );
                    }
                }
            }
        }
        assert!((560..=590).contains(&length), "PyBullet's episode lasts 571 steps, ours {length}");
    }

    #[test]
    fn end_effector_tracks_ik_targets() {
        let (mut env, _) = reset_env(1);
        for target in [[0.55, 0.05, 0.35], [0.62, -0.1, 0.25], [0.5, 0.15, 0.4]] {
            env.target = target;
            for _ in 0..400 {
                env.apply_command(Command { dx: 0.0, dy: 0.0, dz: 0.0, da: 0.0, finger: FINGER_OPEN });
                env.world.step();
            }
            // Settled within 2 mm of the target, pointing down within 0.01 rad [M].
            let pose = env.link_pose(END_EFFECTOR_LINK);
            let error =
                (0..3).map(|i| (f64::from(pose.translation[i]) - target[i]).powi(2)).sum::<f64>().sqrt();
            assert!(error < 2e-3, "target {target:?}: end effector at {:?}, {error} off", pose.translation);
            assert!(pose.rotation.angle_between(env.target_orientation) < 0.01);
        }
    }

    #[test]
    fn same_seed_gives_bit_identical_trajectories() {
        let actions = random_actions(11, 200);
        let (mut fresh, fresh_obs) = reset_env(7);
        let (mut reused, _) = reset_env(8);
        rollout(&mut reused, &random_actions(12, 300));
        let mut reused_obs = [0.0; 9];
        reused.reset(7, &mut reused_obs).expect("reset");
        assert_eq!(fresh_obs, reused_obs);
        let trace = rollout(&mut fresh, &actions);
        assert_eq!(trace.len(), 200);
        assert_eq!(trace, rollout(&mut reused, &actions));
        assert_ne!(rollout(&mut reset_env(9).0, &actions), rollout(&mut reset_env(7).0, &actions));
    }

    #[test]
    fn reward_components_sum_to_the_reward() {
        let (mut env, mut obs) = reset_env(3);
        assert!(env.reward_components().iter().all(|&(_, value)| value == 0.0));
        for action in random_actions(3, 100) {
            let outcome = env.step(&action, &mut obs).expect("step");
            let terms = env.reward_components();
            assert_eq!(terms.iter().map(|&(name, _)| name).collect::<Vec<_>>(), REWARD_TERMS);
            assert_eq!((terms[0].1 + terms[1].1 + terms[2].1).to_bits(), outcome.reward.to_bits());
            assert!((terms[2].1 + 10.0 * 0.05 * action[2].abs()).abs() < 1e-6);
            // The block rests far below the wrist: −10 × 0.3–0.7 m.
            assert!((-8.0..-2.0).contains(&terms[0].1) && terms[1].1 == 0.0, "{terms:?}");
        }
    }

    #[test]
    fn bad_actions_are_refused_or_clipped() {
        let (mut env, mut obs) = reset_env(4);
        let (mut twin, _) = reset_env(4);
        for (index, bad) in [(0, f32::NAN), (2, f32::INFINITY), (1, f32::NEG_INFINITY)] {
            let mut action = [0.1; 3];
            action[index] = bad;
            let err = env.step(&action, &mut obs).expect_err("non-finite");
            assert!(
                matches!(err, EnvError::NonFiniteAction { env: ENV, index: i, step: 1, .. } if i == index),
                "{err:?}"
            );
        }
        assert!(matches!(env.step(&[0.0; 2], &mut obs), Err(EnvError::ActionSize { .. })));
        assert_eq!(rollout(&mut env, &[[0.3, -0.2, 0.5]; 5]), rollout(&mut twin, &[[0.3, -0.2, 0.5]; 5]));
        let (mut clipped, _) = reset_env(5);
        let (mut unit, _) = reset_env(5);
        assert_eq!(
            rollout(&mut clipped, &[[-4.0, 7.0, -2.0]; 60]),
            rollout(&mut unit, &[[-1.0, 1.0, -1.0]; 60])
        );
    }

    #[test]
    fn non_finite_state_terminates_and_reset_recovers() {
        let (mut env, _) = reset_env(6);
        let (multibody, _) = env.world.multibody_joints.get_mut(env.multibody_key).expect("arm");
        multibody.generalized_velocity_mut().fill(f32::NAN);
        let mut obs = [1.0; 9];
        let outcome = env.step(&[0.0; 3], &mut obs).expect("step");
        assert!(outcome.terminated && env.blew_up() && obs == [0.0; 9]);
        assert!(matches!(env.step(&[0.0; 3], &mut obs), Err(EnvError::EpisodeOver { .. })));
        env.reset(6, &mut obs).expect("reset");
        assert!(!env.blew_up());
        let (mut fresh, fresh_obs) = reset_env(6);
        assert_eq!(obs, fresh_obs);
        let actions = random_actions(1, 50);
        assert_eq!(rollout(&mut env, &actions), rollout(&mut fresh, &actions));
    }

    #[test]
    fn random_actions_give_no_non_finite_values() {
        let mut env = Kuka::new();
        let stats = rollout_stats(&mut env, Policy::Random, 2000, 0).expect("rollout");
        assert!(!stats.saw_non_finite && stats.blow_ups == 0, "{stats:?}");
        // Every episode ended at the tray (PyBullet: 585 steps on average under random actions).
        assert!(
            !stats.lengths.is_empty() && stats.lengths.iter().all(|&length| (400..1000).contains(&length)),
            "{:?}",
            stats.lengths
        );
    }
}
