//! PyBullet's `getEulerFromQuaternion`: roll, pitch and yaw of a rotation with q = Rz·Ry·Rx, the
//! angles every PyBullet env that observes an orientation reads. Bullet computes it in double;
//! the walkers' observations were matched to PyBullet's with the angles in f32 and the Kuka's
//! in f64, so the precision is the caller's choice ([`Precision`]) and the formula is written once.

use std::ops::{Add, Mul, Sub};

use rapier3d::prelude::Rotation;

/// The float type the angles are computed in.
pub(crate) trait Precision: Copy + From<f32> + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    fn atan2(self, other: Self) -> Self;
    fn asin(self) -> Self;
    fn clamp(self, min: Self, max: Self) -> Self;
    /// The nearest f32.
    fn to_f32(self) -> f32;
}

/// Implements [`Precision`] for a float type by its own methods.
macro_rules! precision_of {
    ($float:ty) => {
        impl Precision for $float {
            fn atan2(self, other: Self) -> Self {
                <$float>::atan2(self, other)
            }
            fn asin(self) -> Self {
                <$float>::asin(self)
            }
            fn clamp(self, min: Self, max: Self) -> Self {
                <$float>::clamp(self, min, max)
            }
            fn to_f32(self) -> f32 {
                self as f32
            }
        }
    };
}

precision_of!(f32);
precision_of!(f64);

/// (roll, pitch, yaw) of `rotation`, computed in precision `P`. Past gimbal lock (|pitch| at
/// π/2, where rounding can push the sine beyond 1) the pitch is clamped to ±π/2, as Bullet's is.
pub(crate) fn euler_from_quaternion<P: Precision>(rotation: Rotation) -> (f32, f32, f32) {
    let [x, y, z, w] = [rotation.x, rotation.y, rotation.z, rotation.w].map(P::from);
    let (one, two, minus_one) = (P::from(1.0), P::from(2.0), P::from(-1.0));
    let roll = (two * (w * x + y * z)).atan2(one - two * (x * x + y * y));
    let pitch = (two * (w * y - z * x)).clamp(minus_one, one).asin();
    let yaw = (two * (w * z + x * y)).atan2(one - two * (y * y + z * z));
    (roll.to_f32(), pitch.to_f32(), yaw.to_f32())
}

#[cfg(test)]
mod tests {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, FRAC_PI_6};

    use rapier3d::prelude::Vector;

    use super::*;

    /// Rz(yaw)·Ry(pitch)·Rx(roll).
    fn from_euler(roll: f32, pitch: f32, yaw: f32) -> Rotation {
        Rotation::from_axis_angle(Vector::Z, yaw)
            * Rotation::from_axis_angle(Vector::Y, pitch)
            * Rotation::from_axis_angle(Vector::X, roll)
    }

    fn assert_angles(actual: (f32, f32, f32), expected: (f32, f32, f32), tolerance: f32) {
        let pairs = [(actual.0, expected.0), (actual.1, expected.1), (actual.2, expected.2)];
        assert!(pairs.iter().all(|(a, e)| (a - e).abs() < tolerance), "{actual:?} against {expected:?}");
    }

    #[test]
    fn the_identity_and_single_axis_turns_give_their_angle() {
        assert_eq!(euler_from_quaternion::<f32>(Rotation::IDENTITY), (0.0, 0.0, 0.0));
        assert_eq!(euler_from_quaternion::<f64>(Rotation::IDENTITY), (0.0, 0.0, 0.0));
        let half = |angle: f32| ((0.5 * angle).sin(), (0.5 * angle).cos());
        let (s, c) = half(FRAC_PI_6);
        assert_angles(euler_from_quaternion::<f32>(Rotation::from_xyzw(s, 0.0, 0.0, c)), (FRAC_PI_6, 0.0, 0.0), 1e-6);
        assert_angles(euler_from_quaternion::<f32>(Rotation::from_xyzw(0.0, s, 0.0, c)), (0.0, FRAC_PI_6, 0.0), 1e-6);
        assert_angles(euler_from_quaternion::<f32>(Rotation::from_xyzw(0.0, 0.0, s, c)), (0.0, 0.0, FRAC_PI_6), 1e-6);
        // Half a turn about z: yaw ±π.
        let (_, _, yaw) = euler_from_quaternion::<f64>(Rotation::from_xyzw(0.0, 0.0, 1.0, 0.0));
        assert!((yaw.abs() - std::f32::consts::PI).abs() < 1e-6, "yaw {yaw}");
    }

    #[test]
    fn a_composed_rotation_gives_back_its_angles_in_both_precisions() {
        for (roll, pitch, yaw) in [(0.3, -0.7, 2.0), (-2.5, 1.2, -0.4), (FRAC_PI_4, FRAC_PI_4, FRAC_PI_4)] {
            let rotation = from_euler(roll, pitch, yaw);
            assert_angles(euler_from_quaternion::<f32>(rotation), (roll, pitch, yaw), 2e-5);
            assert_angles(euler_from_quaternion::<f64>(rotation), (roll, pitch, yaw), 2e-5);
        }
    }

    #[test]
    fn near_gimbal_lock_the_angles_come_back_and_at_it_the_pitch_is_a_right_angle() {
        // A hundredth of a radian from a right-angle pitch roll and yaw are still apart.
        for sign in [1.0f32, -1.0] {
            let (roll, pitch, yaw) = (0.2, sign * (FRAC_PI_2 - 0.01), 0.5);
            let rotation = from_euler(roll, pitch, yaw);
            assert_angles(euler_from_quaternion::<f64>(rotation), (roll, pitch, yaw), 1e-3);
            assert_angles(euler_from_quaternion::<f32>(rotation), (roll, pitch, yaw), 1e-3);
        }
        // At the lock itself only the pitch is defined: ±π/2, with finite roll and yaw.
        for sign in [1.0f32, -1.0] {
            let rotation = from_euler(0.2, sign * FRAC_PI_2, 0.5);
            for (roll, pitch, yaw) in [euler_from_quaternion::<f32>(rotation), euler_from_quaternion::<f64>(rotation)] {
                assert!(roll.is_finite() && yaw.is_finite());
                assert!((pitch - sign * FRAC_PI_2).abs() < 1e-3, "pitch {pitch}");
            }
        }
        // A quaternion whose sine term rounds above 1 gives π/2, not NaN: the clamp.
        let over = Rotation::from_xyzw(0.0, std::f32::consts::FRAC_1_SQRT_2 + 1e-7, 0.0, std::f32::consts::FRAC_1_SQRT_2 + 1e-7);
        assert_eq!(euler_from_quaternion::<f32>(over).1, FRAC_PI_2);
        assert_eq!(euler_from_quaternion::<f64>(over).1, FRAC_PI_2);
    }
}
