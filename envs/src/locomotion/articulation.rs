//! The rapier side of a walker: builds the multibody of a [`Robot`] on a ground plane, applies
//! hinge torques and Bullet's drag, steps it substep by substep as Bullet does
//! ([`crate::bullet::integrator`], with the constraint pass for the ground contacts and joint
//! limits), and reads back the state. Differences from PyBullet are marked `[M]` where they arise.

use rapier3d::prelude::*;

use super::robot::{Robot, Root, Shape};
use crate::bullet::constraint_pass::ConstraintPass;
use crate::bullet::drag::{drag_factor, drag_force};
use crate::bullet::explicit_dynamics::InertialBody;
use crate::bullet::ground_contact::{BodyFrame, ContactShape, breaking_threshold};
use crate::bullet::integrator::Integrator;
use crate::bullet::limits::LimitSpec;
use crate::bullet::world::z_up_world;
use crate::world_copy::WorldCopy;

/// PyBullet's env step: 4 substeps of 0.004125 s, each a rapier step of the multibody alone
/// (no rapier contacts or limits) followed by Bullet's constraint pass. The contacts and limits
/// act within every substep as Bullet's do; rapier's own solver (soft contacts, limits engaged
/// after a violation, one collision pass per step) gave the reference gaits no forward progress
/// (`deploy/reports/env_fidelity.md` §4).
pub(crate) const TIMESTEP: f32 = 0.0165;
pub(crate) const SUBSTEPS: usize = 4;
const SUBSTEP: f32 = TIMESTEP / SUBSTEPS as f32;
const GRAVITY: f32 = 9.8;
/// Ground friction (`plane_stadium.sdf` after `changeDynamics`); Bullet multiplies coefficients.
const GROUND_FRICTION: f32 = 0.8;
// [M] The ground's restitution 0.5 times the MJCF geoms' 0 is 0 under Bullet's product rule too.
/// The robot's shapes are in the world for the renderer only: rapier collides nothing and the
/// ground is the constraint pass's plane z = 0 (PyBullet showed no self-contacts [M]).
const ROBOT_GROUP: Group = Group::GROUP_1;

/// One rapier body: a hinged link, or the torso, with any links welded to it.
struct Body {
    handle: RigidBodyHandle,
    /// Index of its link in the multibody.
    link_id: usize,
    mass: f32,
    /// Principal moments and the frame they are along, relative to the body frame.
    principal_inertia: Vector,
    inertia_frame: Rotation,
}

/// A torque-controlled hinge.
struct HingeJoint {
    parent_body: usize,
    child_body: usize,
    /// Unit axis in the parent body's frame.
    axis: Vector,
    range: [f32; 2],
    /// Length of the axis as the model gives it. Bullet's multibody keeps a revolute axis
    /// unnormalized [M: `getJointInfo` reports the Ant's ankles as (−1, 1, 0)]: the joint's
    /// velocity maps to the link's angular velocity through the axis as given, so the dynamics
    /// (mass matrix, contact and limit Jacobians) see the link turn at |axis|·q̇, while the
    /// coordinate q, which turns the link about the unit axis, advances by q̇ only. Here the
    /// multibody's coordinate rate is that physical rate u̇ = |axis|·q̇: a hinge torque τ acts as
    /// τ / |axis| about the unit axis, the coordinate advances by u̇ / |axis| per unit time, and
    /// q̇ reads u̇ / |axis|. Measured in free fall, the Ant's ankles reach 2.24 rad/s after one
    /// step at full torque (a unit axis gives 4.49), as here.
    axis_length: f32,
}

/// Pose and velocity of one body after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BodyState {
    /// The body frame; at the reset pose it is the world frame moved to the body's origin.
    pub pose: Pose,
    pub com: Vector,
    /// Velocity of the centre of mass.
    pub linvel: Vector,
    pub angvel: Vector,
}

impl BodyState {
    /// World velocity of the body point now at world position `point`.
    pub fn point_velocity(&self, point: Vector) -> Vector {
        self.linvel + self.angvel.cross(point - self.com)
    }

    fn is_finite(&self) -> bool {
        self.pose.translation.is_finite()
            && self.pose.rotation.is_finite()
            && self.linvel.is_finite()
            && self.angvel.is_finite()
    }
}

/// Everything the observation and reward read, refreshed after every step and reset.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PhysicsState {
    /// Per rapier body (see [`Articulation::body_of_link`]).
    pub bodies: Vec<BodyState>,
    /// Hinge angles and rates, in action order.
    pub q: Vec<f32>,
    pub q_dot: Vec<f32>,
}

/// A robot's rapier world: the ground, its bodies and its multibody.
pub(crate) struct Articulation {
    world: PhysicsWorld,
    bodies: Vec<Body>,
    /// For every robot link, the index of the body that carries it.
    link_body: Vec<usize>,
    hinges: Vec<HingeJoint>,
    /// Bullet's substep: unconstrained dynamics, contacts and joint limits. Its coordinate
    /// rates are 1, or 1 / |axis| for a hinge on an unnormalized axis (see
    /// [`HingeJoint::axis_length`]).
    integrator: Integrator,
    /// Per body, its frame origin at the reset pose.
    origins: Vec<Vector>,
    /// Any joint of the multibody, to reach it.
    multibody_key: MultibodyJointHandle,
    /// The world as built, restored on every reset.
    pristine: WorldCopy,
}

impl Articulation {
    /// Builds `robot` at its reset pose (all hinges at 0), at rest.
    pub fn new(robot: &Robot) -> Self {
        // A world to hold the bodies and the multibody; rapier never steps it (see `step`).
        let mut world = z_up_world(GRAVITY, IntegrationParameters::default());
        // Which body carries each link: its own if hinged (or the torso), else its parent's.
        let mut link_body = Vec::with_capacity(robot.links.len());
        let mut body_links: Vec<usize> = Vec::new();
        for (index, link) in robot.links.iter().enumerate() {
            if index == 0 || link.hinge.is_some() {
                link_body.push(body_links.len());
                body_links.push(index);
            } else {
                link_body.push(link_body[link.parent]);
            }
        }
        // Each body's frame starts at its hinge anchor (the torso's at the root origin),
        // unrotated, so world coordinates at the reset pose are body coordinates plus the origin.
        let origins: Vec<Vector> = body_links
            .iter()
            .map(|&link| match &robot.links[link].hinge {
                Some(hinge) => Vector::from_array(hinge.anchor),
                None => Vector::from_array(robot.root.origin()),
            })
            .collect();
        let mut mass_properties = vec![MassProperties::default(); body_links.len()];
        for (link, &body) in robot.links.iter().zip(&link_body) {
            mass_properties[body] += MassProperties::new(
                Vector::from_array(link.com) - origins[body],
                link.mass,
                Vector::from_array(link.inertia),
            );
        }

        let mut bodies = Vec::with_capacity(body_links.len());
        for (origin, props) in origins.iter().zip(&mass_properties) {
            let handle = world.insert_body(
                RigidBodyBuilder::dynamic()
                    .translation(*origin)
                    .additional_mass_properties(*props)
                    .can_sleep(false),
            );
            bodies.push(Body {
                handle,
                link_id: 0,
                mass: props.mass(),
                principal_inertia: props.principal_inertia(),
                inertia_frame: props.principal_inertia_local_frame,
            });
        }

        // Shapes for the renderer: massless (PyBullet's masses are set on the body) and colliding
        // with nothing.
        let robot_groups = InteractionGroups::new(ROBOT_GROUP, Group::NONE, InteractionTestMode::And);
        for (link, &body) in robot.links.iter().zip(&link_body) {
            let origin = origins[body];
            for shape in &link.shapes {
                let builder = match *shape {
                    Shape::Capsule { from, to, radius } => ColliderBuilder::capsule_from_endpoints(
                        Vector::from_array(from) - origin,
                        Vector::from_array(to) - origin,
                        radius,
                    ),
                    Shape::Sphere { center, radius } => {
                        ColliderBuilder::ball(radius).translation(Vector::from_array(center) - origin)
                    }
                };
                world.insert_collider(builder.density(0.0).collision_groups(robot_groups), Some(bodies[body].handle));
            }
        }
        for body in &bodies {
            world.bodies[body.handle].recompute_mass_properties_from_colliders(&world.colliders);
        }

        let torso = bodies[0].handle;
        let torso_origin = origins[0];
        let mut multibody_key = None;
        if let Root::Planar { .. } = robot.root {
            // A fixed anchor at the root origin; the torso slides along x and z and pitches about y.
            let anchor = world.insert_body(RigidBodyBuilder::fixed().translation(torso_origin));
            let planar =
                GenericJointBuilder::new(JointAxesMask::LIN_Y | JointAxesMask::ANG_X | JointAxesMask::ANG_Z);
            multibody_key = world.insert_multibody_joint(anchor, torso, planar);
        }
        let mut hinges = Vec::new();
        for (index, link) in robot.links.iter().enumerate() {
            let Some(hinge) = &link.hinge else { continue };
            let parent_body = link_body[link.parent];
            let child_body = link_body[index];
            let axis = Vector::from_array(hinge.axis).normalize();
            let joint = RevoluteJointBuilder::new(axis)
                .local_anchor1(Vector::from_array(hinge.anchor) - origins[parent_body])
                .contacts_enabled(false);
            let handle = world
                .insert_multibody_joint(bodies[parent_body].handle, bodies[child_body].handle, joint)
                .expect("each link is a fresh body with one parent, so no hinge closes a loop");
            multibody_key = Some(handle);
            let axis_length = Vector::from_array(hinge.axis).length();
            hinges.push(HingeJoint { parent_body, child_body, axis, range: hinge.range, axis_length });
        }
        let multibody_key = multibody_key.expect("every robot has a planar root or a hinge");

        let (multibody, _) = world.multibody_joints.get_mut(multibody_key).expect("just inserted");
        // Collapse a fixed root's placeholder free DoFs; read the free root's pose.
        multibody.forward_kinematics(&world.bodies, true);
        // PyBullet ignores the MJCF joint damping; rapier gives revolute DoFs 0.1 by default.
        multibody.damping_mut().fill(0.0);

        for body in &mut bodies {
            body.link_id = world
                .multibody_joints
                .rigid_body_link(body.handle)
                .expect("every robot body belongs to the multibody")
                .id;
        }

        let constraints = Self::constraint_pass(robot, &world, multibody_key, &bodies, &link_body, &hinges, &origins);
        let ndofs = world.multibody_joints.get(multibody_key).expect("just built").0.ndofs();
        let inertial: Vec<InertialBody> = bodies
            .iter()
            .enumerate()
            .map(|(index, body)| InertialBody {
                handle: body.handle,
                link_id: body.link_id,
                parent: hinges.iter().find(|hinge| hinge.child_body == index).map(|hinge| hinge.parent_body),
                mass: body.mass,
                local_com: world.bodies[body.handle].mass_properties().local_mprops.local_com,
                principal_inertia: body.principal_inertia,
                inertia_frame: body.inertia_frame,
            })
            .collect();
        let mut coordinate_rates = vec![1.0; ndofs];
        {
            let (multibody, _) = world.multibody_joints.get(multibody_key).expect("just built");
            for hinge in &hinges {
                let link = multibody.link(bodies[hinge.child_body].link_id).expect("a hinge's link belongs to the multibody");
                coordinate_rates[link.assembly_id()] = 1.0 / hinge.axis_length;
            }
        }
        let pristine = WorldCopy::of(&world);
        Self {
            world,
            bodies,
            link_body,
            hinges,
            integrator: Integrator::new(inertial, coordinate_rates, constraints),
            origins,
            multibody_key,
            pristine,
        }
    }

    /// Bullet's constraint pass for `robot` as built: every shape with its link's breaking
    /// threshold, every hinge's limits.
    fn constraint_pass(
        robot: &Robot,
        world: &PhysicsWorld,
        multibody_key: MultibodyJointHandle,
        bodies: &[Body],
        link_body: &[usize],
        hinges: &[HingeJoint],
        origins: &[Vector],
    ) -> ConstraintPass {
        let (multibody, _) = world.multibody_joints.get(multibody_key).expect("just built");
        let mut shapes = Vec::new();
        for (index, link) in robot.links.iter().enumerate() {
            let body = link_body[index];
            let spheres: Vec<(Vector, f32)> = link
                .shapes
                .iter()
                .flat_map(|shape| match *shape {
                    Shape::Capsule { from, to, radius } => {
                        vec![(Vector::from_array(from), radius), (Vector::from_array(to), radius)]
                    }
                    Shape::Sphere { center, radius } => vec![(Vector::from_array(center), radius)],
                })
                .collect();
            let threshold = breaking_threshold(&spheres, Vector::from_array(link.com));
            let origin = origins[body];
            shapes.extend(link.shapes.iter().map(|shape| {
                let (from, to, radius) = match *shape {
                    Shape::Capsule { from, to, radius } => (from, to, radius),
                    Shape::Sphere { center, radius } => (center, center, radius),
                };
                ContactShape {
                    link: index,
                    body,
                    from: Vector::from_array(from) - origin,
                    to: Vector::from_array(to) - origin,
                    radius,
                    threshold,
                }
            }));
        }
        let limits = hinges
            .iter()
            .map(|hinge| LimitSpec {
                link_id: bodies[hinge.child_body].link_id,
                range: hinge.range,
                coordinate_rate: 1.0 / hinge.axis_length,
            })
            .collect();
        let frames = bodies
            .iter()
            .map(|body| BodyFrame {
                link_id: body.link_id,
                local_com: world.bodies[body.handle].mass_properties().local_mprops.local_com,
            })
            .collect();
        ConstraintPass::new(shapes, limits, frames, robot.friction * GROUND_FRICTION, multibody.ndofs())
    }

    /// Index into [`PhysicsState::bodies`] of the body that carries robot link `link`.
    pub fn body_of_link(&self, link: usize) -> usize {
        self.link_body[link]
    }

    /// World position at the reset pose of body `body`'s frame origin.
    pub fn body_origin(&self, body: usize) -> Vector {
        self.origins[body]
    }

    /// A state buffer of the right sizes, for [`Self::read_state`].
    pub fn empty_state(&self) -> PhysicsState {
        let rest =
            BodyState { pose: Pose::IDENTITY, com: Vector::ZERO, linvel: Vector::ZERO, angvel: Vector::ZERO };
        PhysicsState {
            bodies: vec![rest; self.bodies.len()],
            q: vec![0.0; self.hinges.len()],
            q_dot: vec![0.0; self.hinges.len()],
        }
    }

    fn multibody(&self) -> &Multibody {
        self.world
            .multibody_joints
            .get(self.multibody_key)
            .expect("the multibody lives as long as the world")
            .0
    }

    /// Reads poses, COM velocities and hinge coordinates. Rapier's body velocities lag a substep
    /// behind and its world COMs skip the last substep, so both come from the multibody's own
    /// state: link poses, and body Jacobians times generalized velocities.
    pub fn read_state(&self, state: &mut PhysicsState) {
        let multibody = self.multibody();
        let velocities = multibody.generalized_velocity();
        for (body, out) in self.bodies.iter().zip(&mut state.bodies) {
            let link = multibody.link(body.link_id).expect("a body's link belongs to the multibody");
            let pose = *link.local_to_world();
            let local_com = self.world.bodies[body.handle].mass_properties().local_mprops.local_com;
            let jacobian = multibody.body_jacobian(body.link_id);
            let mut twist = [0.0f32; 6];
            for (column, &rate) in velocities.iter().enumerate() {
                for (row, value) in twist.iter_mut().enumerate() {
                    *value += jacobian[(row, column)] * rate;
                }
            }
            *out = BodyState {
                pose,
                com: pose * local_com,
                linvel: Vector::new(twist[0], twist[1], twist[2]),
                angvel: Vector::new(twist[3], twist[4], twist[5]),
            };
        }
        for (index, hinge) in self.hinges.iter().enumerate() {
            let link = self.hinge_link(multibody, hinge);
            state.q[index] = link.joint().coords()[3];
            state.q_dot[index] = multibody.joint_velocity(link)[0] / hinge.axis_length;
        }
    }

    fn hinge_link<'a>(&self, multibody: &'a Multibody, hinge: &HingeJoint) -> &'a MultibodyLink {
        multibody
            .link(self.bodies[hinge.child_body].link_id)
            .expect("a hinge's link belongs to the multibody")
    }

    /// Sets this step's forces from the state at its start (rapier keeps user forces until
    /// reset): Bullet's drag on every body, and each hinge torque as equal and opposite torques
    /// on child and parent (TORQUE_CONTROL), kept over the step's substeps as PyBullet keeps them.
    // [M] Bullet recomputes the drag every substep, and applies it per link where we apply it per
    // body (the Ant's welded hip stubs share the torso's); here it is constant over the 4 substeps.
    pub fn apply_forces(&mut self, state: &PhysicsState, torques: &[f32]) {
        for (body, body_state) in self.bodies.iter().zip(&state.bodies) {
            let rigid_body = &mut self.world.bodies[body.handle];
            rigid_body.reset_forces(false);
            rigid_body.reset_torques(false);
            let velocity = body_state.linvel;
            rigid_body.add_force(drag_force(body.mass, velocity), false);
            let to_principal = body_state.pose.rotation * body.inertia_frame;
            let angvel_principal = to_principal.inverse() * body_state.angvel;
            let drag_torque =
                -body.principal_inertia * angvel_principal * drag_factor(body_state.angvel.length());
            rigid_body.add_torque(to_principal * drag_torque, false);
        }
        for (hinge, &torque) in self.hinges.iter().zip(torques) {
            let torque = torque / hinge.axis_length;
            let axis = state.bodies[hinge.parent_body].pose.rotation * hinge.axis;
            self.world.bodies[self.bodies[hinge.child_body].handle].add_torque(torque * axis, false);
            self.world.bodies[self.bodies[hinge.parent_body].handle].add_torque(-torque * axis, false);
        }
    }

    /// Advances one env step: [`SUBSTEPS`] of Bullet's substeps ([`Integrator::substep`]).
    pub fn step(&mut self) {
        let gravity = self.world.gravity;
        for _ in 0..SUBSTEPS {
            let (multibody, _) = self
                .world
                .multibody_joints
                .get_mut(self.multibody_key)
                .expect("the multibody lives as long as the world");
            self.integrator.substep(multibody, &mut self.world.bodies, gravity, SUBSTEP);
        }
    }

    /// Puts the robot back at its reset pose with the hinges at `q` (action order), all at rest.
    /// The world returns to the copy taken when it was built, contacts, warm-start impulses and
    /// quarantine included, so a seed fixes the trajectory bit for bit whatever came before.
    pub fn reset(&mut self, q: &[f32]) {
        self.pristine.restore(&mut self.world);
        self.integrator.clear_contacts();
        let (multibody, _) = self
            .world
            .multibody_joints
            .get_mut(self.multibody_key)
            .expect("the multibody lives as long as the world");
        // All coordinates are 0 in the copy, so one displacement lands on `q` exactly.
        let mut displacement = vec![0.0; multibody.ndofs()];
        for (hinge, &target) in self.hinges.iter().zip(q) {
            let link = multibody
                .link(self.bodies[hinge.child_body].link_id)
                .expect("a hinge's link belongs to the multibody");
            displacement[link.assembly_id()] = target;
        }
        multibody.apply_displacements(&displacement);
        multibody.forward_kinematics(&self.world.bodies, true);
        multibody.update_rigid_bodies(&mut self.world.bodies, true);
    }

    /// Whether robot link `link` has a contact point with the ground (a point of its manifolds,
    /// within its breaking threshold, as PyBullet's `getContactPoints` reports them).
    pub fn touches_ground(&self, link: usize) -> bool {
        self.integrator.constraints().touches_ground(link)
    }

    /// The rapier world, read-only (the renderer draws its colliders).
    pub fn world(&self) -> &PhysicsWorld {
        &self.world
    }

    /// The multibody, the bodies and their inertia, for the dynamics' tests.
    #[cfg(test)]
    pub fn dynamics_parts(&mut self) -> (&mut Multibody, &RigidBodySet, &[InertialBody]) {
        let (multibody, _) =
            self.world.multibody_joints.get_mut(self.multibody_key).expect("the multibody lives as long as the world");
        (multibody, &self.world.bodies, self.integrator.inertial())
    }

    /// The multibody, for tests that break the state on purpose.
    #[cfg(test)]
    pub fn multibody_mut(&mut self) -> &mut Multibody {
        self.world
            .multibody_joints
            .get_mut(self.multibody_key)
            .expect("the multibody lives as long as the world")
            .0
    }
}

impl PhysicsState {
    /// Whether every value is finite and every body within `radius` of the origin.
    pub fn is_sane(&self, radius: f32) -> bool {
        self.bodies.iter().all(|body| body.is_finite() && body.com.length() < radius)
            && self.q.iter().chain(&self.q_dot).all(|value| value.is_finite())
    }
}
