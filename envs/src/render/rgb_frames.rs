//! Single frames as RGB pixels, for callers that want a picture of the env as it is now rather
//! than a GIF of a whole episode (the Python package's `render_mode="rgb_array"`). A frame is
//! drawn as the GIF's are; since the episode is not known in advance, the window is fitted to
//! every frame drawn since the episode started, so within an episode it only grows and the
//! picture never cuts off a solid it showed before.

use super::Shape;
use super::camera::{Camera, Staging};
use super::draw_palette_indices;
use super::geometry::Solid;
use super::shading::palette;

/// The largest frame side, pixels: far beyond any screen, and a bound on what a frame allocates.
pub const MAX_FRAME_SIDE: usize = 8192;

/// A frame size [`RgbFrames`] refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a frame has 1 to {MAX_FRAME_SIDE} pixels a side, got {width} x {height}")]
pub struct FrameSizeError {
    pub width: usize,
    pub height: usize,
}

/// Draws the frames of one env's episodes, one at a time, as RGB images.
pub struct RgbFrames {
    env_name: String,
    width: usize,
    height: usize,
    /// The solids of every frame drawn since the episode started: the window holds them all.
    episode: Vec<Vec<Solid>>,
    /// The GIF's palette, RGB triples by index.
    palette: Vec<u8>,
}

impl RgbFrames {
    /// Frames of `width` × `height` pixels of env `env_name` (its registry name chooses the view),
    /// each side 1 to [`MAX_FRAME_SIDE`] pixels.
    pub fn new(env_name: &str, width: usize, height: usize) -> Result<Self, FrameSizeError> {
        if !(1..=MAX_FRAME_SIDE).contains(&width) || !(1..=MAX_FRAME_SIDE).contains(&height) {
            return Err(FrameSizeError { width, height });
        }
        Ok(Self { env_name: env_name.to_string(), width, height, episode: Vec::new(), palette: palette() })
    }

    /// (width, height) in pixels.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Forgets the frames drawn so far: the next one starts a new episode's window.
    pub fn start_episode(&mut self) {
        self.episode.clear();
    }

    /// `shapes` (the env's [`crate::Env::shapes`] now) drawn as `height` rows of `width`
    /// pixels, three bytes (red, green, blue) each, row 0 at the top.
    pub fn draw(&mut self, shapes: Vec<Shape>) -> Vec<u8> {
        self.episode.push(shapes.into_iter().map(Solid::new).collect());
        let staging = Staging::for_env(&self.env_name, &self.episode);
        let camera = Camera::framing(&staging, &self.episode, self.width as f32 / self.height as f32);
        let mut indices = vec![0u8; self.width * self.height];
        let now = &self.episode[self.episode.len() - 1];
        draw_palette_indices(&camera, &staging, now, self.width, &mut indices);
        indices
            .iter()
            .flat_map(|&index| {
                let at = usize::from(index) * 3;
                [self.palette[at], self.palette[at + 1], self.palette[at + 2]]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ball(x: f32) -> Shape {
        Shape::Ball { center: [x, 0.0, 0.5], radius: 0.2 }
    }

    #[test]
    fn frames_are_rgb_and_the_window_only_grows_within_an_episode() {
        let mut frames = RgbFrames::new("hopper", 40, 30).expect("a size");
        let first = frames.draw(vec![ball(0.0)]);
        assert_eq!(first.len(), 40 * 30 * 3);
        let colours = first.chunks_exact(3).collect::<std::collections::BTreeSet<_>>().len();
        assert!(colours > 3, "ball, floor and sky: {colours} colours");
        // A frame far away widens the window, for the rest of the episode only.
        frames.draw(vec![ball(0.0), ball(3.0)]);
        assert_ne!(frames.draw(vec![ball(0.0)]), first);
        frames.start_episode();
        assert_eq!(frames.draw(vec![ball(0.0)]), first);
    }

    #[test]
    fn empty_and_huge_frames_are_refused() {
        let error = RgbFrames::new("hopper", 0, 30).err().expect("no pixels");
        assert!(error.to_string().contains("1 to 8192 pixels a side, got 0 x 30"), "{error}");
        assert!(RgbFrames::new("hopper", 30, MAX_FRAME_SIDE + 1).is_err());
    }
}
