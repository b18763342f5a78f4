//! btMultiBody's velocity drag: Bullet damps every link of a multibody by its default linear and
//! angular damping before each step, which rapier does not; the envs apply it as a force and a
//! torque from the velocities at the step's start, explicit as in Bullet.

use rapier3d::prelude::Vector;

/// btMultiBody's default linear and angular damping. Every link feels F = −m·v·(k + k|v|) and
/// τ = −I·ω·(k + k|ω|) [M]: PyBullet's zero-action pendulum swing loses 20% of its energy in
/// 300 steps, as e^(−0.04 t) predicts.
pub(crate) const DRAG: f32 = 0.04;

/// The drag factor at `speed` (|v| or |ω|): the force is −m·v times this, the torque −I·ω times it.
pub(crate) fn drag_factor(speed: f32) -> f32 {
    DRAG + DRAG * speed
}

/// The drag force on a link of mass `mass` whose centre of mass moves at `velocity`.
pub(crate) fn drag_force(mass: f32, velocity: Vector) -> Vector {
    -mass * velocity * drag_factor(velocity.length())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drag_is_linear_plus_quadratic_in_the_speed() {
        assert_eq!(drag_factor(0.0), DRAG);
        assert!((drag_factor(2.5) - 0.04 * 3.5).abs() < 1e-7);
        // 3-4-5: |v| = 5, so F = −m·v·0.04·6.
        let force = drag_force(2.0, Vector::new(3.0, 0.0, 4.0));
        let expected = Vector::new(3.0, 0.0, 4.0) * (-2.0 * 0.04 * 6.0);
        assert!((force - expected).length() < 1e-5, "{force:?}");
    }

    #[test]
    fn drag_alone_decays_a_slow_velocity_by_e_to_the_minus_drag_t() {
        // Explicit steps of a free body: v ← v + dt·F/m. At |v| ≪ 1 the quadratic term is
        // negligible and one second of small steps leaves e^(−0.04) of the velocity.
        let (mass, dt) = (3.0, 1e-3);
        let mut velocity = Vector::new(1e-4, 0.0, 0.0);
        for _ in 0..1000 {
            velocity += dt * drag_force(mass, velocity) / mass;
        }
        let ratio = velocity.x / 1e-4;
        assert!((ratio - (-DRAG).exp()).abs() < 1e-4, "ratio {ratio}");
    }
}
