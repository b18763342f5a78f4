//! What PyBullet's Featherstone multibody does implicitly and rapier does not, rebuilt by hand
//! for every environment: the per-link velocity drag, the way a joint limit corrects a
//! violation (`../shared/ENVS.md` §1, §4), and the Z-up worlds the envs are built in.

use rapier3d::prelude::{IntegrationParameters, PhysicsWorld, Pose, SpringCoefficients, Vector};

/// btMultiBody's default linear and angular damping. Every link feels F = −m·v·(k + k|v|) and
/// τ = −I·ω·(k + k|ω|) [M]: PyBullet's zero-action pendulum swing loses 20% of its energy in
/// 300 steps, as e^(−0.04 t) predicts.
pub(crate) const DRAG: f32 = 0.04;

/// The drag factor at `speed` (|v| or |ω|): the force is −m·v times this, the torque −I·ω times it.
pub(crate) fn drag_factor(speed: f32) -> f32 {
    DRAG + DRAG * speed
}

/// Bullet's joint limit (`btMultiBodyJointLimitConstraint`) acts once a joint is past it: it
/// stops the outward velocity and, while the violation is under the split-impulse threshold
/// 0.04, adds ERP 0.2 of it per (sub)step as an inward velocity. Deeper violations get no
/// correction at all [M] (pushed at full force, PyBullet's swingup cart rests at x = 1.05), so a
/// joint reset outside its range (the Ant's ankles) stays there until driven back.
const LIMIT_ERP: f32 = 0.2;
const LIMIT_SPLIT_DEPTH: f32 = 0.04;
/// Rapier's limit softness with this damping ratio has ERP as set and a negligible CFM.
const LIMIT_DAMPING_RATIO: f32 = 1000.0;

/// The rapier limit softness that behaves as Bullet's limit for a joint `violation` past its
/// range (≤ 0 inside it) over one solver substep of `substep_dt` seconds.
pub(crate) fn limit_softness(violation: f32, substep_dt: f32) -> SpringCoefficients<f32> {
    if violation < LIMIT_SPLIT_DEPTH {
        // erp = dt·ω / (dt·ω + 2ζ), solved for the natural frequency ω / 2π.
        let angular_frequency = 2.0 * LIMIT_DAMPING_RATIO * LIMIT_ERP / ((1.0 - LIMIT_ERP) * substep_dt);
        SpringCoefficients::new(angular_frequency / std::f32::consts::TAU, LIMIT_DAMPING_RATIO)
    } else {
        SpringCoefficients::new(0.0, LIMIT_DAMPING_RATIO)
    }
}

/// How far `q` lies outside `[lo, hi]` (negative inside).
pub(crate) fn limit_violation(q: f32, [lo, hi]: [f32; 2]) -> f32 {
    (q - hi).max(lo - q)
}

/// The world of a cart-pole env: gravity `gravity` along −z and one rapier step of `dt` with a
/// single substep. PyBullet runs 5 PGS iterations; the slider limit is the only constraint, a
/// single row either solver solves exactly. No unbiased stabilization pass, so the limit's
/// position correction stays in the velocity, as in Bullet, instead of being removed at the
/// end of the step.
pub(crate) fn pendulum_world(dt: f32, gravity: f32) -> PhysicsWorld {
    z_up_world(gravity, IntegrationParameters { dt, num_solver_iterations: 1, num_internal_stabilization_iterations: 0, ..IntegrationParameters::default() })
}

/// The cart of both cart-poles (`cart.urdf`'s 0.2 m capsule along x, radius 0.1) at `pose`,
/// drawn by the renderer (their worlds have no colliders to read shapes from).
pub(crate) fn cart_capsule(pose: &Pose) -> crate::Shape {
    const CART_HALF_LENGTH: f32 = 0.1;
    crate::Shape::Capsule {
        a: (pose * Vector::new(-CART_HALF_LENGTH, 0.0, 0.0)).to_array(),
        b: (pose * Vector::new(CART_HALF_LENGTH, 0.0, 0.0)).to_array(),
        radius: 0.1,
    }
}

/// An empty world for the Z-up PyBullet models: gravity `gravity` along −z (rapier's default
/// points along −y) and the given step settings.
pub(crate) fn z_up_world(gravity: f32, integration_parameters: IntegrationParameters) -> PhysicsWorld {
    PhysicsWorld { gravity: Vector::new(0.0, 0.0, -gravity), integration_parameters, ..PhysicsWorld::default() }
}
