//! The rail, cart and hinged poles both cart-pole envs are built of (PyBullet's `cart.urdf`
//! family of MJCF models): one world builder, the cart's and poles' capsules for the renderer and the
//! slider limit's Bullet correction, shared by [`crate::InvertedPendulumSwingup`] and
//! [`crate::InvertedDoublePendulum`].

use rapier3d::prelude::*;

use crate::bullet::limits::{limit_softness, limit_violation};
use crate::bullet::world::z_up_world;

/// Env step = one physics step (PyBullet: timestep 0.0165, frame_skip 1).
pub(crate) const TIMESTEP: f32 = 0.0165;
pub(crate) const GRAVITY: f32 = 9.8;
pub(crate) const SLIDER_RANGE: [f32; 2] = [-1.0, 1.0];
/// Cart capsule r 0.1, half-length 0.1 along x. Its inertia never matters: the cart only slides.
pub(crate) const CART_MASS: f32 = 10.472;
pub(crate) const CART_INERTIA: [f32; 3] = [0.06981, 0.17453, 0.17453];
const CART_HALF_LENGTH: f32 = 0.1;
const CART_RADIUS: f32 = 0.1;

/// One pole on a hinge about y, as PyBullet's model gives it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pole {
    /// Height of the pole's body frame at reset (its hinge, upright).
    pub base_height: f32,
    /// Mass, centre of mass in the body frame and COM-frame principal inertia.
    pub mass: f32,
    pub com: Vector,
    pub inertia: [f32; 3],
    /// The hinge's anchor in the frame of the body below (the cart, or the pole below).
    pub anchor_below: Vector,
}

/// A built cart-pole: the world and the handles of its parts.
pub(crate) struct CartPoleWorld {
    pub world: PhysicsWorld,
    pub cart: RigidBodyHandle,
    /// The poles, bottom first.
    pub poles: Vec<RigidBodyHandle>,
    pub slider: MultibodyJointHandle,
    /// The poles' hinges, bottom first.
    pub hinges: Vec<MultibodyJointHandle>,
}

/// The world of a cart-pole: a fixed rail, the cart on a slider along x limited to
/// [`SLIDER_RANGE`], and `poles` stacked on hinges about y, as one reduced-coordinate multibody
/// (PyBullet's Featherstone multibody). No colliders: nothing in these envs touches anything
/// (PyBullet: contype 0).
///
/// The step is one rapier step of [`TIMESTEP`] with a single substep. PyBullet runs 5 PGS
/// iterations; the slider limit is the only constraint, a single row either solver solves
/// exactly. No unbiased stabilization pass, so the limit's position correction stays in the
/// velocity, as in Bullet, instead of being removed at the end of the step.
pub(crate) fn build_cart_pole(poles: &[Pole]) -> CartPoleWorld {
    let parameters = IntegrationParameters {
        dt: TIMESTEP,
        num_solver_iterations: 1,
        num_internal_stabilization_iterations: 0,
        ..IntegrationParameters::default()
    };
    let mut world = z_up_world(GRAVITY, parameters);
    let body = |world: &mut PhysicsWorld, z: f32, com: Vector, mass: f32, inertia: [f32; 3]| {
        world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.0, 0.0, z))
                .additional_mass_properties(MassProperties::new(com, mass, Vector::from_array(inertia)))
                .can_sleep(false),
        )
    };
    let rail = world.insert_body(RigidBodyBuilder::fixed());
    let cart = body(&mut world, 0.0, Vector::ZERO, CART_MASS, CART_INERTIA);
    let pole_bodies: Vec<RigidBodyHandle> =
        poles.iter().map(|pole| body(&mut world, pole.base_height, pole.com, pole.mass, pole.inertia)).collect();
    for &handle in std::iter::once(&cart).chain(&pole_bodies) {
        world.bodies[handle].recompute_mass_properties_from_colliders(&world.colliders);
    }
    let mut insert = |parent, child, joint: GenericJoint| {
        world
            .insert_multibody_joint(parent, child, joint)
            .expect("each body is fresh with one parent, so no joint closes a loop")
    };
    let slider = insert(rail, cart, PrismaticJointBuilder::new(Vector::X).limits(SLIDER_RANGE).into());
    let mut below = cart;
    let hinges: Vec<MultibodyJointHandle> = poles
        .iter()
        .zip(&pole_bodies)
        .map(|(pole, &handle)| {
            let hinge = insert(below, handle, RevoluteJointBuilder::new(Vector::Y).local_anchor1(pole.anchor_below).into());
            below = handle;
            hinge
        })
        .collect();
    let (multibody, _) = world.multibody_joints.get_mut(slider).expect("just inserted");
    // Collapse the fixed root's placeholder free DoFs, so the multibody has one DoF per joint.
    multibody.forward_kinematics(&world.bodies, true);
    // PyBullet ignores the MJCF joint damping; rapier gives revolute DoFs 0.1 by default.
    multibody.damping_mut().fill(0.0);
    CartPoleWorld { world, cart, poles: pole_bodies, slider, hinges }
}

/// Sets Bullet's limit correction ([`limit_softness`]) on `slider` for the violation at slider
/// position `x`: a small bounce, and no correction of violations deeper than 0.04 m (pushed at
/// full force, the cart rests at x = 1.05).
pub(crate) fn set_slider_limit_correction(world: &mut PhysicsWorld, slider: MultibodyJointHandle, x: f32) {
    let (multibody, cart_link) = world.multibody_joints.get_mut(slider).expect("the slider lives as long as the env");
    let cart = multibody.link_mut(cart_link).expect("a joint's link belongs to its multibody");
    cart.joint.data.softness = limit_softness(limit_violation(x, SLIDER_RANGE), TIMESTEP);
}

/// The cart (`cart.urdf`'s 0.2 m capsule along x, radius 0.1) at `pose`, drawn by the renderer
/// (these worlds have no colliders to read shapes from).
pub(crate) fn cart_capsule(pose: &Pose) -> crate::Shape {
    crate::Shape::Capsule {
        a: (pose * Vector::new(-CART_HALF_LENGTH, 0.0, 0.0)).to_array(),
        b: (pose * Vector::new(CART_HALF_LENGTH, 0.0, 0.0)).to_array(),
        radius: CART_RADIUS,
    }
}

/// A pole's capsule from its hinge (the body frame's origin, at `pose`) to `top` in its body
/// frame, of radius `radius`, drawn by the renderer.
pub(crate) fn pole_capsule(pose: &Pose, top: Vector, radius: f32) -> crate::Shape {
    crate::Shape::Capsule { a: pose.translation.to_array(), b: (pose * top).to_array(), radius }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pole(base_height: f32) -> Pole {
        Pole { base_height, mass: 4.0, com: Vector::new(0.0, 0.0, 0.3), inertia: [0.2, 0.2, 0.02], anchor_below: Vector::new(0.0, 0.0, base_height) }
    }

    #[test]
    fn a_cart_pole_is_one_multibody_of_one_dof_per_joint() {
        for count in [1, 2, 3] {
            let poles: Vec<Pole> = (0..count).map(|k| pole(0.6 * k as f32)).collect();
            let built = build_cart_pole(&poles);
            assert_eq!((built.poles.len(), built.hinges.len()), (count, count));
            let (multibody, _) = built.world.multibody_joints.get(built.slider).expect("built");
            assert_eq!(multibody.ndofs(), 1 + count);
            assert!(multibody.damping().iter().all(|&d| d == 0.0));
            assert_eq!(built.world.bodies[built.cart].mass(), CART_MASS);
            assert_eq!(built.world.gravity, Vector::new(0.0, 0.0, -GRAVITY));
        }
    }

    #[test]
    fn the_slider_limit_is_bullets_on_either_side() {
        let mut built = build_cart_pole(&[pole(0.0)]);
        let softness = |built: &CartPoleWorld| {
            let (multibody, link) = built.world.multibody_joints.get(built.slider).expect("built");
            multibody.link(link).expect("the cart").joint.data.softness
        };
        set_slider_limit_correction(&mut built.world, built.slider, 1.02);
        assert!((softness(&built).erp(TIMESTEP) - 0.2).abs() < 1e-5);
        set_slider_limit_correction(&mut built.world, built.slider, -1.05);
        assert_eq!(softness(&built).erp(TIMESTEP), 0.0);
    }
}
