//! The worlds the PyBullet models are built in: Z up, as their URDF and MJCF files are, where
//! rapier's default gravity points along −y.

use rapier3d::prelude::{IntegrationParameters, PhysicsWorld, Vector};

/// An empty world for the Z-up PyBullet models: gravity `gravity` along −z and the given step
/// settings.
pub(crate) fn z_up_world(gravity: f32, integration_parameters: IntegrationParameters) -> PhysicsWorld {
    PhysicsWorld { gravity: Vector::new(0.0, 0.0, -gravity), integration_parameters, ..PhysicsWorld::default() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_points_down_the_z_axis_and_the_step_is_kept() {
        let parameters = IntegrationParameters { dt: 0.01, num_solver_iterations: 3, ..IntegrationParameters::default() };
        let world = z_up_world(9.8, parameters);
        assert_eq!(world.gravity, Vector::new(0.0, 0.0, -9.8));
        assert_eq!((world.integration_parameters.dt, world.integration_parameters.num_solver_iterations), (0.01, 3));
    }
}
