//! Bullet's joint limit (`btMultiBodyJointLimitConstraint`), in the two forms the envs use: a
//! row of the walkers' [`super::constraint_pass`], and the softness of a rapier limit for the
//! pendulums' sliders, which rapier's own solver enforces.
//!
//! The limit acts once a joint is past it: it stops the outward velocity and, while the
//! violation is under the split-impulse threshold 0.04, adds ERP 0.2 of it per (sub)step as an
//! inward velocity. Deeper violations get no correction at all [M] (pushed at full force,
//! PyBullet's swingup cart rests at x = 1.05), so a joint reset outside its range (the Ant's
//! ankles) stays there until driven back.

use rapier3d::prelude::SpringCoefficients;

/// Share of a shallow violation removed per (sub)step [M: `m_erp = 0.2`].
const LIMIT_ERP: f32 = 0.2;
/// Violations at least this deep get no position correction [M: threshold −0.04].
const LIMIT_SPLIT_DEPTH: f32 = 0.04;
/// Largest impulse of a joint-limit row [M: `btMultiBodyConstraint::m_maxAppliedImpulse`].
pub(crate) const LIMIT_MAX_IMPULSE: f32 = 100.0;
/// Rapier's limit softness with this damping ratio has ERP as set and a negligible CFM.
const LIMIT_DAMPING_RATIO: f32 = 1000.0;

/// A hinge limit of the constraint pass.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LimitSpec {
    /// The multibody link of the hinge's child body.
    pub link_id: usize,
    pub range: [f32; 2],
    /// How fast the coordinate moves per unit of its generalized velocity (1 / |axis| for a
    /// Bullet hinge on an unnormalized axis): the row's Jacobian entry.
    pub coordinate_rate: f32,
}

impl LimitSpec {
    /// The limit's two sides at coordinate `q`: (penetration, direction) of the row pushing q up
    /// from the lower bound (+1) and of the one pushing it down from the upper bound (−1). A
    /// side acts while its penetration is ≤ 0.
    pub fn sides(&self, q: f32) -> [(f32, f32); 2] {
        [(q - self.range[0], 1.0), (self.range[1] - q, -1.0)]
    }
}

/// The velocity along a limit row that its position error asks for, at `penetration` (≤ 0)
/// over a substep of `dt` seconds: ERP of the violation per substep, none past the threshold.
pub(crate) fn limit_target_velocity(penetration: f32, dt: f32) -> f32 {
    if penetration > -LIMIT_SPLIT_DEPTH { -penetration * LIMIT_ERP / dt } else { 0.0 }
}

/// How far `q` lies outside `[lo, hi]` (negative inside).
pub(crate) fn limit_violation(q: f32, [lo, hi]: [f32; 2]) -> f32 {
    (q - hi).max(lo - q)
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn violations_are_measured_outward_from_either_bound() {
        assert_eq!(limit_violation(1.25, [-1.0, 1.0]), 0.25);
        assert_eq!(limit_violation(-1.5, [-1.0, 1.0]), 0.5);
        assert_eq!(limit_violation(0.5, [-1.0, 1.0]), -0.5);
        let limit = LimitSpec { link_id: 0, range: [-0.5, 0.75], coordinate_rate: 1.0 };
        let [(lower, up), (upper, down)] = limit.sides(0.8);
        assert!((lower - 1.3).abs() < 1e-6 && up == 1.0, "{lower}");
        assert!((upper + 0.05).abs() < 1e-6 && down == -1.0, "{upper}");
    }

    #[test]
    fn a_shallow_violation_loses_a_fifth_per_substep_and_a_deep_one_nothing() {
        let dt = 0.004125;
        assert!((limit_target_velocity(-0.01, dt) - 0.2 * 0.01 / dt).abs() < 1e-4);
        assert_eq!(limit_target_velocity(-0.05, dt), 0.0);
        assert_eq!(limit_target_velocity(0.0, dt), 0.0);
        // The rapier form: ERP 0.2 with a negligible CFM below the threshold, none beyond it.
        let shallow = limit_softness(0.01, dt);
        assert!((shallow.erp(dt) - 0.2).abs() < 1e-5, "erp {}", shallow.erp(dt));
        assert!(shallow.cfm_coeff(dt) < 1e-5, "cfm {}", shallow.cfm_coeff(dt));
        assert_eq!(limit_softness(0.05, dt).erp(dt), 0.0);
    }
}
