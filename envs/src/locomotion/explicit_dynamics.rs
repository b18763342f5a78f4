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

use rapier3d::na::{DVector, Matrix6xX};
use rapier3d::prelude::*;

/// A body's inertia as the dynamics needs it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InertialBody {
    pub handle: RigidBodyHandle,
    pub link_id: usize,
    pub mass: f32,
    /// Principal moments, along `inertia_frame` relative to the body frame.
    pub principal_inertia: Vector,
    pub inertia_frame: Rotation,
}

/// Relative size of the coordinate step of the central difference that gives J̇·v: the largest
/// coordinate moves by this many radians (or metres) either way. Error ~1e-5 of J̇·v from
/// truncation, ~1e-5 from f32 rounding.
const DIFFERENCE_STEP: f32 = 1e-2;

/// Scratch for [`unconstrained_velocity`].
pub(crate) struct ExplicitDynamics {
    generalized_force: DVector<f32>,
    displacement: Vec<f32>,
}

impl ExplicitDynamics {
    pub fn new(ndofs: usize) -> Self {
        Self { generalized_force: DVector::zeros(ndofs), displacement: vec![0.0; ndofs] }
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
        let velocity: Vec<f32> = multibody.generalized_velocity().iter().copied().collect();
        let fastest = velocity.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        // J(q ± h·v): the Jacobians' rate of change along the motion.
        let probes = (fastest > 0.0).then(|| {
            let h = DIFFERENCE_STEP / fastest;
            let probe = |sign: f32, displacement: &mut Vec<f32>| {
                let mut moved = multibody.clone();
                displacement.iter_mut().zip(&velocity).for_each(|(d, v)| *d = sign * h * v);
                moved.apply_displacements(displacement);
                moved.forward_kinematics(bodies, false);
                moved
            };
            (probe(1.0, &mut self.displacement), probe(-1.0, &mut self.displacement), h)
        });

        let twist_of = |jacobian: &Matrix6xX<f32>| -> [f32; 6] {
            std::array::from_fn(|row| (0..velocity.len()).map(|c| jacobian[(row, c)] * velocity[c]).sum())
        };
        self.generalized_force.fill(0.0);
        for body in inertial {
            let jacobian = multibody.body_jacobian(body.link_id);
            let twist = twist_of(jacobian);
            let angvel = Vector::new(twist[3], twist[4], twist[5]);
            let rotation = multibody.link(body.link_id).expect("a body's link belongs to the multibody").local_to_world().rotation
                * body.inertia_frame;
            let world_inertia = |x: Vector| rotation * (body.principal_inertia * (rotation.inverse() * x));
            // J̇·v: the body's acceleration when every coordinate's acceleration is zero.
            let (linear_bias, angular_bias) = match &probes {
                Some((plus, minus, h)) => {
                    let ahead = twist_of(plus.body_jacobian(body.link_id));
                    let behind = twist_of(minus.body_jacobian(body.link_id));
                    let rate: [f32; 6] = std::array::from_fn(|i| (ahead[i] - behind[i]) / (2.0 * h));
                    (Vector::new(rate[0], rate[1], rate[2]), Vector::new(rate[3], rate[4], rate[5]))
                }
                None => (Vector::ZERO, Vector::ZERO),
            };
            let rigid_body = &bodies[body.handle];
            let force = body.mass * gravity + rigid_body.user_force() - body.mass * linear_bias;
            let torque = rigid_body.user_torque() - world_inertia(angular_bias) - angvel.cross(world_inertia(angvel));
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
}
