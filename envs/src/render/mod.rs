//! Pictures of an env: its capsules, balls and boxes (`shapes`, read through
//! [`crate::Env::shapes`]) ray-cast through an orthographic camera (`camera`) against a
//! checkered floor or backdrop and shaded (`shading`) into indices of one fixed [`palette`].
//! [`EpisodeFrames`] draws a whole recorded episode through one camera (the GIF of
//! `deploy/env.sh render`, which the actors' env tools encode); [`RgbFrames`] draws one frame at
//! a time as RGB pixels (the Python package's `render_mode="rgb_array"`). Nothing here steps an
//! env or feeds back into one.

mod camera;
mod geometry;
mod rgb_frames;
mod shading;
mod shapes;

use self::camera::{Camera, Staging};
use self::geometry::Solid;
use self::shading::Scene;

pub use self::rgb_frames::{FrameSizeError, MAX_FRAME_SIDE, RgbFrames};
pub use self::shading::palette;
pub use self::shapes::{Shape, shapes_of};

/// The frames of one episode, each the env's shapes at one moment, framed together by one
/// camera so that the whole episode stays in the picture.
pub struct EpisodeFrames {
    frames: Vec<Vec<Solid>>,
    staging: Staging,
    camera: Camera,
    width: usize,
    height: usize,
}

impl EpisodeFrames {
    /// `frames` of env `env_name` (its registry name chooses the view), to be drawn as
    /// `width` × `height` pixels.
    pub fn new(env_name: &str, frames: Vec<Vec<Shape>>, width: usize, height: usize) -> Self {
        let frames: Vec<Vec<Solid>> =
            frames.into_iter().map(|shapes| shapes.into_iter().map(Solid::new).collect()).collect();
        let staging = Staging::for_env(env_name, &frames);
        let camera = Camera::framing(&staging, &frames, width as f32 / height as f32);
        Self { frames, staging, camera, width, height }
    }

    /// How many frames there are.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frame `index` drawn into `pixels`: `height` rows of `width` [`palette`] indices, row 0 at
    /// the top.
    pub fn draw(&self, index: usize, pixels: &mut [u8]) {
        assert_eq!(pixels.len(), self.width * self.height, "a frame of {} x {} pixels", self.width, self.height);
        draw_palette_indices(&self.camera, &self.staging, &self.frames[index], self.width, pixels);
    }
}

/// Draws `solids` through `camera` into `pixels`, rows of `width` palette indices (row 0 at the
/// top), the camera panned to this frame.
fn draw_palette_indices(camera: &Camera, staging: &Staging, solids: &[Solid], width: usize, pixels: &mut [u8]) {
    let height = pixels.len() / width;
    let pan = Camera::pan_offset(staging, solids);
    let scene = Scene::new(solids, staging, pan);
    for (row, line) in pixels.chunks_exact_mut(width).enumerate() {
        for (column, pixel) in line.iter_mut().enumerate() {
            *pixel = scene.trace(&camera.ray(pan, column, row, width, height));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ball(x: f32) -> Shape {
        Shape::Ball { center: [x, 0.0, 0.5], radius: 0.2 }
    }

    #[test]
    fn an_episode_is_framed_once_and_its_frames_are_the_rgb_frames_of_a_whole_episode() {
        // RgbFrames' last frame, drawn after the whole episode, sees the same window as the
        // episode's framing: its colours are the palette's at the episode frame's indices.
        let episode = vec![vec![ball(0.0)], vec![ball(2.0)]];
        let frames = EpisodeFrames::new("hopper", episode.clone(), 40, 30);
        assert_eq!(frames.len(), 2);
        let mut indices = vec![0u8; 40 * 30];
        frames.draw(1, &mut indices);
        let mut rgb = RgbFrames::new("hopper", 40, 30).expect("a size");
        rgb.draw(episode[0].clone());
        let last = rgb.draw(episode[1].clone());
        let palette = palette();
        let expected: Vec<u8> = indices.iter().flat_map(|&i| palette[3 * usize::from(i)..3 * usize::from(i) + 3].to_vec()).collect();
        assert_eq!(last, expected);
        assert!(indices.iter().collect::<std::collections::BTreeSet<_>>().len() > 3, "ball, floor and sky");
    }
}
