//! Where the renderer looks from: a fixed orthographic view direction per env (from the side
//! for the planar robots and the pendulums, oblique for the Ant and anything else), framed so
//! that the whole episode stays in the picture, and panning along with the walkers.

use super::geometry::{Ray, Solid, V3};

/// How an env is viewed and what surrounds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staging {
    /// Unit vector from the scene towards the camera.
    pub toward_camera: V3,
    /// The camera pans with the robot's mean x and y (the walkers travel, the pendulums do not).
    pub follows: bool,
    /// Height of a checkered ground plane: the walkers' floor at z = 0, or for envs not known
    /// here the lowest point of the episode (their own floor is a half-space, not drawn).
    pub ground: Option<f32>,
    /// A checkered wall behind the scene, for the envs without a floor to show motion against.
    pub backdrop: bool,
}

impl Staging {
    /// The staging of env `env_name`, whose episode went through `frames`.
    pub fn for_env(env_name: &str, frames: &[Vec<Solid>]) -> Self {
        let side = V3(0.0, -1.0, 0.2).normalized();
        let oblique = V3(0.55, -1.0, 0.75).normalized();
        match env_name {
            "inverted_pendulum_swingup" | "inverted_double_pendulum" => {
                Self { toward_camera: side, follows: false, ground: None, backdrop: true }
            }
            "hopper" | "walker2d" | "half_cheetah" => {
                Self { toward_camera: side, follows: true, ground: Some(0.0), backdrop: false }
            }
            "ant" => Self { toward_camera: oblique, follows: true, ground: Some(0.0), backdrop: false },
            _ => {
                let lowest = frames.iter().flatten().map(|solid| solid.bounds().0.2).fold(f32::INFINITY, f32::min);
                Self { toward_camera: oblique, follows: false, ground: Some(lowest.min(0.0)), backdrop: false }
            }
        }
    }
}

/// An orthographic camera: parallel rays through a `half_width` × `half_height` window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    forward: V3,
    right: V3,
    up: V3,
    /// Window centre of the first frame, and the size of the window in metres.
    center: V3,
    half_width: f32,
    half_height: f32,
}

/// How far behind the window centre rays start: beyond anything in the scene.
const RAY_START: f32 = 100.0;
/// Room left around the scene, as a fraction of its size plus metres.
const MARGIN_FRACTION: f32 = 0.12;
const MARGIN_METRES: f32 = 0.15;

impl Camera {
    /// A camera of `staging` whose window of aspect `width / height` holds every frame of
    /// `frames`, each relative to its pan offset (see [`Camera::pan_offset`]).
    pub fn framing(staging: &Staging, frames: &[Vec<Solid>], aspect: f32) -> Self {
        let forward = staging.toward_camera * -1.0;
        let right = forward.cross(V3(0.0, 0.0, 1.0)).normalized();
        let up = right.cross(forward);
        let (mut lo, mut hi) = (V3(f32::MAX, f32::MAX, f32::MAX), V3(f32::MIN, f32::MIN, f32::MIN));
        for frame in frames {
            let pan = Self::pan_offset(staging, frame);
            for solid in frame {
                let (min, max) = solid.bounds();
                for corner in box_corners(min - pan, max - pan) {
                    let in_view = V3(corner.dot(right), corner.dot(up), corner.dot(forward));
                    (lo, hi) = (lo.min(in_view), hi.max(in_view));
                }
            }
        }
        if lo.0 > hi.0 {
            // Nothing to draw: look at the origin.
            (lo, hi) = (V3(-1.0, -1.0, 0.0), V3(1.0, 1.0, 0.0));
        }
        let middle = (lo + hi) * 0.5;
        let grow = |extent: f32| extent * (1.0 + MARGIN_FRACTION) * 0.5 + MARGIN_METRES;
        let (half_width, half_height) = (grow(hi.0 - lo.0), grow(hi.1 - lo.1));
        let (half_width, half_height) = (half_width.max(half_height * aspect), half_height.max(half_width / aspect));
        let center = right * middle.0 + up * middle.1 + forward * middle.2;
        Self { forward, right, up, center, half_width, half_height }
    }

    /// The camera's shift for `frame`: its mean x and y when it follows the robot, else none.
    pub fn pan_offset(staging: &Staging, frame: &[Solid]) -> V3 {
        if !staging.follows || frame.is_empty() {
            return V3::default();
        }
        let sum = frame.iter().fold(V3::default(), |sum, solid| {
            let (min, max) = solid.bounds();
            sum + (min + max) * 0.5
        });
        let mean = sum * (1.0 / frame.len() as f32);
        V3(mean.0, mean.1, 0.0)
    }

    /// The ray through pixel (`column`, `row`) of a `width` × `height` image (row 0 at the top),
    /// with the window moved by `pan`.
    pub fn ray(&self, pan: V3, column: usize, row: usize, width: usize, height: usize) -> Ray {
        let u = ((column as f32 + 0.5) / width as f32 * 2.0 - 1.0) * self.half_width;
        let v = (1.0 - (row as f32 + 0.5) / height as f32 * 2.0) * self.half_height;
        let window_point = self.center + pan + self.right * u + self.up * v;
        Ray { origin: window_point - self.forward * RAY_START, direction: self.forward }
    }
}

fn box_corners(min: V3, max: V3) -> [V3; 8] {
    std::array::from_fn(|i| {
        V3(
            if i & 1 == 0 { min.0 } else { max.0 },
            if i & 2 == 0 { min.1 } else { max.1 },
            if i & 4 == 0 { min.2 } else { max.2 },
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Shape;

    #[test]
    fn the_window_holds_every_frame_and_the_middle_ray_hits_the_scene() {
        let frames = vec![
            vec![Solid::new(Shape::Ball { center: [-1.0, 0.0, 0.0], radius: 0.1 })],
            vec![Solid::new(Shape::Ball { center: [1.0, 0.0, 0.6], radius: 0.1 })],
        ];
        let staging = Staging::for_env("inverted_pendulum_swingup", &frames);
        let camera = Camera::framing(&staging, &frames, 4.0 / 3.0);
        assert!(camera.half_width >= 1.1 && (camera.half_width / camera.half_height - 4.0 / 3.0).abs() < 1e-4);
        let pan = Camera::pan_offset(&staging, &frames[0]);
        assert_eq!(pan, V3::default());
        let unknown_env = Staging::for_env("kuka", &frames);
        assert_eq!(unknown_env.ground, Some(-0.1));
        let middle = camera.ray(pan, 50, 50, 100, 100);
        let ball = Solid::new(Shape::Ball { center: [0.0, 0.0, 0.3], radius: 0.1 });
        assert!(ball.hit(&middle).is_some());
        let corner = camera.ray(pan, 0, 0, 100, 100);
        assert!(frames.iter().flatten().all(|solid| solid.hit(&corner).is_none()));
    }
}
