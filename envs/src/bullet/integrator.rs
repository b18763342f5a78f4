//! Bullet's multibody substep, as PyBullet steps its walkers: the contacts and limits at the
//! substep's start ([`ConstraintPass::prepare`]), the explicit unconstrained velocity update
//! ([`ExplicitDynamics`]), the constraint impulses ([`ConstraintPass::solve`]), then the
//! coordinates advance with the new velocities (semi-implicit Euler, as Bullet's integration
//! after its solve). Rapier supplies the multibody's kinematics and mass matrix only; it never
//! steps the multibody itself.

use rapier3d::prelude::*;

use super::constraint_pass::ConstraintPass;
use super::explicit_dynamics::{ExplicitDynamics, InertialBody};

/// One multibody's dynamics, constraints and scratch.
pub(crate) struct Integrator {
    dynamics: ExplicitDynamics,
    inertial: Vec<InertialBody>,
    /// Per generalized velocity, the rate at which its coordinate advances with it: 1, or
    /// 1 / |axis| for a Bullet hinge on an unnormalized axis.
    coordinate_rates: Vec<f32>,
    constraints: ConstraintPass,
    /// Scratch: a substep's coordinate change.
    displacement: Vec<f32>,
}

impl Integrator {
    /// The integrator of a multibody with `inertial` bodies (parents first), coordinate rates
    /// `coordinate_rates` (one per DoF) and constraint pass `constraints`.
    pub fn new(inertial: Vec<InertialBody>, coordinate_rates: Vec<f32>, constraints: ConstraintPass) -> Self {
        let ndofs = coordinate_rates.len();
        Self {
            dynamics: ExplicitDynamics::new(ndofs, inertial.len()),
            inertial,
            coordinate_rates,
            constraints,
            displacement: Vec::with_capacity(ndofs),
        }
    }

    /// Advances `multibody` (whose bodies are `bodies`, with the user forces and torques of this
    /// step set on them) by one substep of `dt` seconds under `gravity`.
    pub fn substep(&mut self, multibody: &mut Multibody, bodies: &mut RigidBodySet, gravity: Vector, dt: f32) {
        self.constraints.prepare(multibody);
        self.dynamics.unconstrained_velocity(multibody, bodies, &self.inertial, gravity, dt);
        self.constraints.solve(multibody, dt);
        self.displacement.clear();
        self.displacement.extend(
            multibody.generalized_velocity().iter().zip(&self.coordinate_rates).map(|(v, rate)| v * rate * dt),
        );
        multibody.apply_displacements(&self.displacement);
        multibody.forward_kinematics(bodies, false);
        multibody.update_rigid_bodies(bodies, true);
    }

    /// The contacts and limits, read-only.
    pub fn constraints(&self) -> &ConstraintPass {
        &self.constraints
    }

    /// Forgets every contact (a reset).
    pub fn clear_contacts(&mut self) {
        self.constraints.clear();
    }

    /// The bodies and their inertia, for the dynamics' tests.
    #[cfg(test)]
    pub fn inertial(&self) -> &[InertialBody] {
        &self.inertial
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bullet::drag::{DRAG, drag_force};
    use crate::bullet::ground_contact::BodyFrame;
    use crate::bullet::limits::LimitSpec;
    use crate::bullet::world::z_up_world;

    const DT: f32 = 0.004125;
    const MASS: f32 = 2.0;
    const INERTIA: Vector = Vector::new(0.1, 0.2, 0.3);

    /// A rod of two bodies on a hinge about y, in a world with gravity `gravity`: either free
    /// (`fixed_root` false: both bodies dynamic, the first the multibody's free root) or on a
    /// fixed anchor (only the hinged body moves, within `range`).
    struct Rig {
        world: PhysicsWorld,
        key: MultibodyJointHandle,
        moving: Vec<RigidBodyHandle>,
        integrator: Integrator,
    }

    impl Rig {
        fn new(gravity: f32, fixed_root: bool, range: [f32; 2]) -> Self {
            let mut world = z_up_world(gravity, IntegrationParameters::default());
            let props = MassProperties::new(Vector::new(0.0, 0.0, 0.25), MASS, INERTIA);
            let dynamic = |z: f32| RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.0, z)).additional_mass_properties(props).can_sleep(false);
            let root = if fixed_root { world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, 1.0))) } else { world.insert_body(dynamic(1.0)) };
            let child = world.insert_body(dynamic(1.5));
            let hinge = RevoluteJointBuilder::new(Vector::Y).local_anchor1(Vector::new(0.0, 0.0, 0.5));
            let key = world.insert_multibody_joint(root, child, hinge).expect("no loop");
            let moving = if fixed_root { vec![child] } else { vec![root, child] };
            for &handle in &moving {
                world.bodies[handle].recompute_mass_properties_from_colliders(&world.colliders);
            }
            let (multibody, _) = world.multibody_joints.get_mut(key).expect("just inserted");
            multibody.forward_kinematics(&world.bodies, true);
            multibody.damping_mut().fill(0.0);
            let ndofs = multibody.ndofs();
            let link_of = |handle| world.multibody_joints.rigid_body_link(handle).expect("in the multibody").id;
            let inertial: Vec<InertialBody> = moving
                .iter()
                .enumerate()
                .map(|(index, &handle)| InertialBody {
                    handle,
                    link_id: link_of(handle),
                    parent: index.checked_sub(1),
                    mass: MASS,
                    local_com: Vector::new(0.0, 0.0, 0.25),
                    principal_inertia: INERTIA,
                    inertia_frame: Rotation::IDENTITY,
                })
                .collect();
            let frames = inertial.iter().map(|body| BodyFrame { link_id: body.link_id, local_com: body.local_com }).collect();
            let limits = vec![LimitSpec { link_id: link_of(child), range, coordinate_rate: 1.0 }];
            let constraints = ConstraintPass::new(Vec::new(), limits, frames, 0.8, ndofs);
            let integrator = Integrator::new(inertial, vec![1.0; ndofs], constraints);
            Self { world, key, moving, integrator }
        }

        fn multibody(&mut self) -> &mut Multibody {
            self.world.multibody_joints.get_mut(self.key).expect("lives as long as the world").0
        }

        fn hinge_dof(&mut self) -> usize {
            let link = self.integrator.inertial().last().expect("a hinged body").link_id;
            self.multibody().link(link).expect("a link").assembly_id()
        }

        fn substep(&mut self) {
            let gravity = self.world.gravity;
            let (multibody, _) = self.world.multibody_joints.get_mut(self.key).expect("lives as long as the world");
            self.integrator.substep(multibody, &mut self.world.bodies, gravity, DT);
        }

        /// Origin and (linear, angular) velocity of each moving body, from the multibody's own
        /// state (rapier's body velocities lag a substep behind).
        fn motions(&mut self) -> Vec<(Vector, Vector, Vector)> {
            let links: Vec<usize> = self.integrator.inertial().iter().map(|body| body.link_id).collect();
            let multibody = self.multibody();
            let velocity: Vec<f32> = multibody.generalized_velocity().iter().copied().collect();
            links
                .iter()
                .map(|&link| {
                    let jacobian = multibody.body_jacobian(link);
                    let twist: [f32; 6] = std::array::from_fn(|row| (0..velocity.len()).map(|c| jacobian[(row, c)] * velocity[c]).sum());
                    let origin = multibody.link(link).expect("a link").local_to_world().translation;
                    (origin, Vector::new(twist[0], twist[1], twist[2]), Vector::new(twist[3], twist[4], twist[5]))
                })
                .collect()
        }

        fn hinge_angle(&mut self) -> f32 {
            let link = self.integrator.inertial().last().expect("a hinged body").link_id;
            self.multibody().link(link).expect("a link").joint().coords()[3]
        }
    }

    #[test]
    fn a_free_body_falls_as_semi_implicit_euler_does() {
        // After n substeps from rest: v = −g·dt·n, and the position moved by −g·dt²·n(n+1)/2
        // (each substep moves with the velocity it just reached), the hinge never turning.
        let mut rig = Rig::new(9.8, false, [-1.0, 1.0]);
        let start = rig.motions();
        let substeps = 40;
        for _ in 0..substeps {
            rig.substep();
        }
        let n = substeps as f32;
        for ((origin, linvel, angvel), (start, _, _)) in rig.motions().into_iter().zip(start) {
            let expected_velocity = -9.8 * DT * n;
            assert!((linvel.z - expected_velocity).abs() < 1e-4, "v {} against {expected_velocity}", linvel.z);
            assert!(linvel.x.abs() < 1e-5 && angvel.length() < 1e-5);
            let fallen = start.z - origin.z;
            let expected = 9.8 * DT * DT * n * (n + 1.0) / 2.0;
            assert!((fallen - expected).abs() < 1e-5, "fell {fallen} against {expected}");
        }
        assert!(rig.hinge_angle().abs() < 1e-6);
    }

    #[test]
    fn drag_slows_a_coasting_body_by_its_factor_in_one_substep() {
        // No gravity, both bodies moving at v along x: one substep under the drag force leaves
        // v·(1 − dt·(k + k|v|)).
        let mut rig = Rig::new(0.0, false, [-1.0, 1.0]);
        let velocity = Vector::new(1.5, 0.0, 0.0);
        let root_dofs = 6;
        let multibody = rig.multibody();
        multibody.generalized_velocity_mut()[0] = velocity.x;
        assert_eq!(multibody.ndofs(), root_dofs + 1);
        for handle in rig.moving.clone() {
            rig.world.bodies[handle].add_force(drag_force(MASS, velocity), false);
        }
        rig.substep();
        let expected = velocity.x * (1.0 - DT * (DRAG + DRAG * velocity.x));
        for (_, linvel, _) in rig.motions() {
            assert!((linvel.x - expected).abs() < 1e-6, "v {} against {expected}", linvel.x);
        }
    }

    #[test]
    fn a_limit_pushes_a_shallow_violation_back_and_only_stops_a_deep_one() {
        // The hinge past its upper bound 0.5 by 0.01, at rest, no gravity: the limit row asks
        // for an inward rate of 0.2·0.01/dt, so the angle loses a fifth of the violation.
        let mut rig = Rig::new(0.0, true, [-0.5, 0.5]);
        let dof = rig.hinge_dof();
        assert_eq!(rig.multibody().ndofs(), 1);
        rig.multibody().apply_displacements(&[0.51]);
        let bodies = &rig.world.bodies;
        let (multibody, _) = rig.world.multibody_joints.get_mut(rig.key).expect("lives");
        multibody.forward_kinematics(bodies, false);
        rig.substep();
        let rate = rig.multibody().generalized_velocity()[dof];
        assert!((rate - (-0.2 * 0.01 / DT)).abs() < 1e-3, "rate {rate}");
        assert!((rig.hinge_angle() - 0.508).abs() < 1e-5, "angle {}", rig.hinge_angle());

        // 0.1 past the bound and turning outward: the outward rate is stopped, nothing more.
        let mut rig = Rig::new(0.0, true, [-0.5, 0.5]);
        rig.multibody().apply_displacements(&[0.6]);
        rig.multibody().generalized_velocity_mut()[dof] = 1.0;
        let bodies = &rig.world.bodies;
        let (multibody, _) = rig.world.multibody_joints.get_mut(rig.key).expect("lives");
        multibody.forward_kinematics(bodies, false);
        rig.substep();
        let rate = rig.multibody().generalized_velocity()[dof];
        assert!(rate.abs() < 1e-4, "rate {rate}");
        assert!((rig.hinge_angle() - 0.6).abs() < 1e-5, "angle {}", rig.hinge_angle());
    }
}
