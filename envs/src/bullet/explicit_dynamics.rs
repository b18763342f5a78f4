//! Bullet's unconstrained multibody substep on rapier's multibody: explicit, as Bullet's
//! articulated-body algorithm is, v* = v + dt·M⁻¹(Q − b), with Q the applied generalized forces
//! (gravity, each body's user force and torque) and b the velocity-product forces (Coriolis,
//! centrifugal, gyroscopic).
//!
//! Rapier's own step treats the Coriolis terms semi-implicitly, (M + dt·∂C/∂v)⁻¹, and switches
//! to the explicit form whenever that would add energy. At a walker's joint rates in a kick
//! (10+ rad/s) the two part by about 1 % of a joint rate per env step with no contact at all
//! [M: Walker2D's reference episode, step 4: knee rate 14.43 rad/s against PyBullet's 14.58];
//! here the multibody is never stepped by rapier, only its kinematics and mass matrix are used.

use rapier3d::na::DVector;
use rapier3d::prelude::*;

/// A body's inertia and place in the tree, as the dynamics needs them. Bodies come parents
/// first; a child's frame origin is its hinge's anchor, the root's its root joint's origin.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InertialBody {
    pub handle: RigidBodyHandle,
    pub link_id: usize,
    /// Index of the parent body (None for the root).
    pub parent: Option<usize>,
    pub mass: f32,
    /// Centre of mass in the body frame.
    pub local_com: Vector,
    /// Principal moments, along `inertia_frame` relative to the body frame.
    pub principal_inertia: Vector,
    pub inertia_frame: Rotation,
}

/// A body's motion at the current state: angular velocity, centre of mass, frame origin.
#[derive(Debug, Clone, Copy, Default)]
struct Motion {
    angvel: Vector,
    com: Vector,
    origin: Vector,
}

/// Scratch for [`ExplicitDynamics::unconstrained_velocity`].
pub(crate) struct ExplicitDynamics {
    generalized_force: DVector<f32>,
    velocity: Vec<f32>,
    motions: Vec<Motion>,
    /// Per body, (linear, angular) acceleration of its centre of mass with every coordinate's
    /// acceleration zero: J̇·v.
    bias: Vec<(Vector, Vector)>,
}

impl ExplicitDynamics {
    pub fn new(ndofs: usize, bodies: usize) -> Self {
        Self {
            generalized_force: DVector::zeros(ndofs),
            velocity: vec![0.0; ndofs],
            motions: vec![Motion::default(); bodies],
            bias: vec![(Vector::ZERO, Vector::ZERO); bodies],
        }
    }

    /// Factors the mass matrix at the current coordinates (left in the multibody's
    /// `inv_augmented_mass` for the constraint pass) and advances the generalized velocities by
    /// one unconstrained substep of `dt`.
    pub fn unconstrained_velocity(
        &mut self,
        multibody: &mut Multibody,
        bodies: &RigidBodySet,
        inertial: &[InertialBody],
        gravity: Vector,
        dt: f32,
    ) {
        // Forward kinematics and M (no dt terms) at q.
        multibody.dof_inverse_inertia(bodies);
        self.velocity.clear();
        self.velocity.extend(multibody.generalized_velocity().iter());
        self.velocity_product_accelerations(multibody, inertial);
        self.generalized_force.fill(0.0);
        for (body, (motion, (linear_bias, angular_bias))) in inertial.iter().zip(self.motions.iter().zip(&self.bias)) {
            let jacobian = multibody.body_jacobian(body.link_id);
            let rotation = multibody.link(body.link_id).expect("a body's link belongs to the multibody").local_to_world().rotation
                * body.inertia_frame;
            let world_inertia = |x: Vector| rotation * (body.principal_inertia * (rotation.inverse() * x));
            let rigid_body = &bodies[body.handle];
            let force = body.mass * gravity + rigid_body.user_force() - body.mass * *linear_bias;
            let angvel = motion.angvel;
            let torque = rigid_body.user_torque() - world_inertia(*angular_bias) - angvel.cross(world_inertia(angvel));
            let wrench = [force.x, force.y, force.z, torque.x, torque.y, torque.z];
            for (column, value) in self.generalized_force.iter_mut().enumerate() {
                *value += (0..6).map(|row| jacobian[(row, column)] * wrench[row]).sum::<f32>();
            }
        }
        multibody.inv_augmented_mass().solve_mut(&mut self.generalized_force);
        let mut velocity_out = multibody.generalized_velocity_mut();
        for (v, acceleration) in velocity_out.iter_mut().zip(self.generalized_force.iter()) {
            *v += dt * acceleration;
        }
    }

    /// J̇·v per body, by the recursion of Featherstone's velocity-product terms: the root's
    /// coordinates are its frame origin's velocity and its angular velocity, so with them
    /// constant its centre of mass accelerates by ω × (ω × r) only; a hinged child adds, about
    /// its anchor (its frame origin), the parent's rotation of the hinge axis and the
    /// centripetal terms of both links.
    fn velocity_product_accelerations(&mut self, multibody: &Multibody, inertial: &[InertialBody]) {
        for (index, body) in inertial.iter().enumerate() {
            let pose = *multibody.link(body.link_id).expect("a body's link belongs to the multibody").local_to_world();
            let jacobian = multibody.body_jacobian(body.link_id);
            let angular: [f32; 3] =
                std::array::from_fn(|row| (0..self.velocity.len()).map(|c| jacobian[(3 + row, c)] * self.velocity[c]).sum());
            let motion = Motion { angvel: Vector::from_array(angular), com: pose * body.local_com, origin: pose.translation };
            let to_com = motion.com - motion.origin;
            let w = motion.angvel;
            self.bias[index] = match body.parent {
                None => (w.cross(w.cross(to_com)), Vector::ZERO),
                Some(parent) => {
                    let (parent_linear, parent_angular) = self.bias[parent];
                    let p = self.motions[parent];
                    let from_parent = motion.origin - p.com;
                    let angular = parent_angular + p.angvel.cross(w - p.angvel);
                    let linear = parent_linear
                        + p.angvel.cross(p.angvel.cross(from_parent))
                        + parent_angular.cross(from_parent)
                        + w.cross(w.cross(to_com))
                        + angular.cross(to_com);
                    (linear, angular)
                }
            };
            self.motions[index] = motion;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::locomotion::articulation::Articulation;
    use crate::locomotion::robots;

    /// J·v of every body after the coordinates move by `h·v`.
    fn twists_after(multibody: &Multibody, bodies: &RigidBodySet, inertial: &[InertialBody], velocity: &[f32], h: f32) -> Vec<[f32; 6]> {
        let mut moved = multibody.clone();
        let displacement: Vec<f32> = velocity.iter().map(|v| h * v).collect();
        moved.apply_displacements(&displacement);
        moved.forward_kinematics(bodies, false);
        inertial
            .iter()
            .map(|body| {
                let jacobian = moved.body_jacobian(body.link_id);
                std::array::from_fn(|row| (0..velocity.len()).map(|c| jacobian[(row, c)] * velocity[c]).sum())
            })
            .collect()
    }

    #[test]
    fn velocity_product_accelerations_are_the_rate_of_change_of_the_jacobians_along_the_motion() {
        // Every walker (planar and free roots), thrown into a fast tumble with every joint
        // turning: the recursion's J̇·v equals the central difference of J(q ± h·v)·v.
        for robot in [robots::hopper(), robots::walker2d(), robots::half_cheetah(), robots::ant()] {
            let name = robot.spec.name;
            let mut articulation = Articulation::new(&robot);
            let (multibody, bodies, inertial) = articulation.dynamics_parts();
            let n = multibody.ndofs();
            for (i, v) in multibody.generalized_velocity_mut().iter_mut().enumerate() {
                *v = 3.0 * ((i as f32 * 1.7).sin() + 0.5);
            }
            multibody.forward_kinematics(bodies, false);
            let velocity: Vec<f32> = multibody.generalized_velocity().iter().copied().collect();
            let mut dynamics = ExplicitDynamics::new(n, inertial.len());
            dynamics.velocity = velocity.clone();
            dynamics.velocity_product_accelerations(multibody, inertial);
            let h = 1e-3;
            let ahead = twists_after(multibody, bodies, inertial, &velocity, h);
            let behind = twists_after(multibody, bodies, inertial, &velocity, -h);
            for (index, (linear, angular)) in dynamics.bias.iter().enumerate() {
                let numeric: [f32; 6] = std::array::from_fn(|k| (ahead[index][k] - behind[index][k]) / (2.0 * h));
                let analytic = [linear.x, linear.y, linear.z, angular.x, angular.y, angular.z];
                let scale = numeric.iter().fold(1.0f32, |m, x| m.max(x.abs()));
                for k in 0..6 {
                    assert!(
                        (analytic[k] - numeric[k]).abs() < 2e-3 * scale,
                        "{name} body {index} component {k}: recursion {} difference {}",
                        analytic[k],
                        numeric[k]
                    );
                }
            }
        }
    }
}
