//! The Kuka's controllers, as PyBullet runs them: `calculateInverseKinematics` for the end
//! effector, and `setJointMotorControl2(POSITION_CONTROL)` mapped onto rapier's joint motors.
//! Pure computation on a multibody; it sets no state besides the motors it is asked to set.

use rapier3d::prelude::*;

/// PyBullet's IK (`PhysicsServerCommandProcessor`, `IKTrajectoryHelper`, BussIK's
/// `CalcDeltaThetasDLS2`) as `kuka.py` calls it (`useNullSpace = 21` selects the branch with a
/// target orientation and joint damping but no null space): from the current joint angles,
/// up to 20 damped-least-squares steps dθ = (JᵀJ + diag(jd))⁻¹ Jᵀ [Δx; Δθ] with jd = 1e-5, each
/// scaled down to change no joint by more than 45°, until the position error is under 1e-4.
/// Checked against `calculateInverseKinematics` in Python: the same angles within 5e-4 rad on
/// reachable and unreachable targets.
// [M] Rapier's `Multibody::inverse_kinematics` is the same damped least squares but without the
// 45° step cap, with its Jacobian at the link's COM while the error is at its origin, and
// stopping on the angular error too; it also costs a generic multibody forward pass per
// iteration. So the iteration runs here on the arm's own chain of joint frames, in f64 like
// Bullet; a test pins it to the multibody's link poses.
const IK_MAX_ITERATIONS: usize = 20;
const IK_RESIDUAL: f64 = 1e-4;
const IK_JOINT_DAMPING: f64 = 1e-5;
const IK_MAX_STEP: f64 = std::f64::consts::FRAC_PI_4;
/// Arm joints J0–J6: the DoFs that move the end effector.
pub(super) const ARM_DOFS: usize = 7;

type Vec3 = [f64; 3];
/// A quaternion (x, y, z, w).
type Quat = [f64; 4];

/// The arm from its fixed base to the end effector: each joint's frame in its parent's link
/// frame at q = 0; every arm hinge turns about its child frame's z.
pub(super) struct ArmChain {
    frames: [(Vec3, Quat); ARM_DOFS],
}

impl ArmChain {
    pub(super) fn new(frames: [(Vector, Rotation); ARM_DOFS]) -> Self {
        Self {
            frames: frames.map(|(origin, rotation)| {
                (
                    [origin.x, origin.y, origin.z].map(f64::from),
                    [rotation.x, rotation.y, rotation.z, rotation.w].map(f64::from),
                )
            }),
        }
    }

    /// The end effector's frame at angles `q`, and the Jacobian columns of its origin's
    /// velocity and its angular velocity, per joint.
    pub(super) fn forward(&self, q: &[f64; ARM_DOFS]) -> (Vec3, Quat, [[f64; 6]; ARM_DOFS]) {
        let mut position = [0.0; 3];
        let mut orientation = [0.0, 0.0, 0.0, 1.0];
        let mut axes = [[0.0; 3]; ARM_DOFS];
        let mut anchors = [[0.0; 3]; ARM_DOFS];
        for (i, ((origin, turn), &angle)) in self.frames.iter().zip(q).enumerate() {
            position = add(position, rotate(orientation, *origin));
            orientation = mul(orientation, *turn);
            let (sin, cos) = (0.5 * angle).sin_cos();
            orientation = mul(orientation, [0.0, 0.0, sin, cos]);
            anchors[i] = position;
            axes[i] = rotate(orientation, [0.0, 0.0, 1.0]);
        }
        let columns = std::array::from_fn(|i| {
            let linear = cross(axes[i], sub(position, anchors[i]));
            [linear[0], linear[1], linear[2], axes[i][0], axes[i][1], axes[i][2]]
        });
        (position, orientation, columns)
    }

    /// Joint angles for J0–J6 that put the end effector's frame at `target` with orientation
    /// `orientation`, starting from the current angles `q`.
    pub(super) fn solve(
        &self,
        q: &[f32; ARM_DOFS],
        target: [f64; 3],
        orientation: Rotation,
    ) -> [f32; ARM_DOFS] {
        let goal = [orientation.x, orientation.y, orientation.z, orientation.w].map(f64::from);
        let mut angles = q.map(f64::from);
        for iteration in 0..IK_MAX_ITERATIONS {
            let (position, current, columns) = self.forward(&angles);
            let error = sub(target, position);
            if iteration > 0 && dot(error, error).sqrt() < IK_RESIDUAL {
                break;
            }
            let angular = rotation_error(goal, current);
            let delta = [error[0], error[1], error[2], angular[0], angular[1], angular[2]];
            let mut normal = [[0.0f64; ARM_DOFS]; ARM_DOFS];
            let mut rhs = [0.0f64; ARM_DOFS];
            for i in 0..ARM_DOFS {
                for j in 0..ARM_DOFS {
                    normal[i][j] = dot6(&columns[i], &columns[j]);
                }
                normal[i][i] += IK_JOINT_DAMPING;
                rhs[i] = dot6(&columns[i], &delta);
            }
            let mut step = cholesky_solve(normal, rhs);
            let largest = step.iter().fold(0.0f64, |m, s| m.max(s.abs()));
            if largest > IK_MAX_STEP {
                step.iter_mut().for_each(|s| *s *= IK_MAX_STEP / largest);
            }
            for (angle, s) in angles.iter_mut().zip(step) {
                *angle += s;
            }
        }
        angles.map(|angle| angle as f32)
    }
}

fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn mul(a: Quat, b: Quat) -> Quat {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

fn rotate(q: Quat, v: Vec3) -> Vec3 {
    // v + 2w (u × v) + 2 u × (u × v), u the vector part.
    let u = [q[0], q[1], q[2]];
    let t = cross(u, v).map(|c| 2.0 * c);
    add(add(v, t.map(|c| q[3] * c)), cross(u, t))
}

fn conjugate(q: Quat) -> Quat {
    [-q[0], -q[1], -q[2], q[3]]
}

fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Bullet's orientation error: the rotation `target · current⁻¹` as angle × axis, the angle
/// taken into (−π, π].
fn rotation_error(target: Quat, current: Quat) -> [f64; 3] {
    let [x, y, z, w] = mul(target, conjugate(current));
    let mut angle = 2.0 * w.clamp(-1.0, 1.0).acos();
    if angle > std::f64::consts::PI {
        angle -= std::f64::consts::TAU;
    }
    let s = (1.0 - w * w).max(0.0).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    [angle * x / s, angle * y / s, angle * z / s]
}

/// Solves the symmetric positive definite system `a · x = b`.
fn cholesky_solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> [f64; N] {
    for j in 0..N {
        let row_j = a[j];
        let d = (row_j[j] - row_j[..j].iter().map(|l| l * l).sum::<f64>()).max(f64::MIN_POSITIVE).sqrt();
        a[j][j] = d;
        for row_i in a.iter_mut().skip(j + 1) {
            let s = row_i[j] - row_i[..j].iter().zip(&row_j[..j]).map(|(x, y)| x * y).sum::<f64>();
            row_i[j] = s / d;
        }
    }
    for i in 0..N {
        for k in 0..i {
            b[i] -= a[i][k] * b[k];
        }
        b[i] /= a[i][i];
    }
    for i in (0..N).rev() {
        for k in i + 1..N {
            b[i] -= a[k][i] * b[k];
        }
        b[i] /= a[i][i];
    }
    b
}

/// One joint's `setJointMotorControl2(POSITION_CONTROL, …)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PositionControl {
    pub target: f32,
    /// `positionGain` (PyBullet's default 0.1).
    pub kp: f32,
    /// `force`: the most torque the motor applies.
    pub max_force: f32,
    /// `maxVelocity`; PyBullet's default leaves the velocity unclamped.
    pub max_velocity: Option<f32>,
}

/// `velocityGain` everywhere in `kuka.py` (PyBullet's default 1).
const KD: f32 = 1.0;
/// Rapier's motor damping for a rigid velocity constraint (its softness 1/(dt·damping) is then
/// negligible).
const RIGID_MOTOR_DAMPING: f32 = 1.0e7;

impl PositionControl {
    /// Bullet's `btMultiBodyJointMotor` is a velocity constraint with right-hand side
    /// kp·(target − q)/dt + q̇ + kd·(0 − q̇) (clamped to ±maxVelocity, computed once per step from
    /// the state at its start) and impulse bounded by force·dt. With kd = 1 the q̇ terms cancel.
    pub(super) fn velocity(&self, q: f32, q_dot: f32, dt: f32) -> f32 {
        let velocity = self.kp * (self.target - q) / dt + q_dot + KD * (0.0 - q_dot);
        match self.max_velocity {
            Some(max) => velocity.clamp(-max, max),
            None => velocity,
        }
    }

    /// Sets the equivalent rapier motor on the revolute joint of `link`: a rigid velocity motor
    /// (stiffness 0) toward [`Self::velocity`], with Bullet's force bound.
    // [M] Rapier solves the motor rows with its other constraints in a few PGS iterations per
    // substep where Bullet runs 150; the arm's velocities reach their targets to within a few
    // per cent (see the tracking test).
    pub(super) fn apply(&self, link: &mut MultibodyLink, q: f32, q_dot: f32, dt: f32) {
        link.joint
            .data
            .set_motor_velocity(JointAxis::AngX, self.velocity(q, q_dot, dt), RIGID_MOTOR_DAMPING)
            .set_motor_max_force(JointAxis::AngX, self.max_force);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_system() {
        let a = [[4.0, 2.0, 0.6], [2.0, 5.0, 1.0], [0.6, 1.0, 3.0]];
        let b = [1.0, 2.0, 3.0];
        let x = cholesky_solve(a, b);
        for i in 0..3 {
            let row: f64 = (0..3).map(|j| a[i][j] * x[j]).sum();
            assert!((row - b[i]).abs() < 1e-12, "row {i}: {row} vs {}", b[i]);
        }
    }

    #[test]
    fn bullet_motor_velocity_is_a_clamped_position_error_rate() {
        let arm = PositionControl { target: 0.01, kp: 0.3, max_force: 200.0, max_velocity: Some(0.35) };
        let dt = 1.0 / 240.0;
        assert!((arm.velocity(0.0, 5.0, dt) - 0.35).abs() < 1e-6);
        assert!((arm.velocity(0.009, -1.0, dt) - 0.3 * 0.001 * 240.0).abs() < 1e-4);
        let finger = PositionControl { target: -0.3, kp: 0.1, max_force: 2.0, max_velocity: None };
        assert!((finger.velocity(0.0, 0.0, dt) + 7.2).abs() < 1e-4);
    }
}
