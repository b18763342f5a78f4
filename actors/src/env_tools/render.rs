//! `deploy/env.sh render`: one episode under a policy drawn to an animated GIF. The pictures
//! are the envs' own ([`cocrit_envs::render`]: the env's shapes ray-cast and shaded into one
//! fixed palette); here the episode is run and its frames written with the `gif` crate.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, bail};
use cocrit_envs::Shape;
use cocrit_envs::render::{EpisodeFrames, palette};

use super::rollout::{EnvInstance, EpisodeRecord, EpisodeStart, run_episode};
use super::{ActionSource, PolicyChoice};

/// Image size and how many env steps each frame stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderSettings {
    pub width: u16,
    pub height: u16,
    pub steps_per_frame: usize,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self { width: 400, height: 300, steps_per_frame: 2 }
    }
}

/// The env step of every env here, seconds: frames play at the episode's own speed.
const ENV_STEP_SECONDS: f32 = 0.0165;

/// What [`render_episode`] drew.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedEpisode {
    pub frames: usize,
    pub record: EpisodeRecord,
}

/// Runs one episode of `env_name` from `seed` under `policy` for at most `step_limit` steps
/// (default: the env's time limit) and writes it to the GIF `out`.
pub fn render_episode(
    env_name: &str,
    policy: &PolicyChoice,
    seed: u64,
    step_limit: Option<usize>,
    out: &Path,
    settings: RenderSettings,
) -> anyhow::Result<RenderedEpisode> {
    let mut instance = EnvInstance::make(env_name)?;
    let spec = instance.env().spec();
    let mut source = ActionSource::new(policy, &spec)?;
    let mut poses: Vec<Vec<Shape>> = Vec::new();
    let record = run_episode(
        &mut instance,
        &mut source,
        &EpisodeStart::seeded(seed),
        step_limit.unwrap_or(spec.max_episode_steps),
        |env| poses.push(env.shapes()),
    )?;
    if poses[0].is_empty() {
        bail!("{env_name} has no shapes to draw (its Env::shapes is the default)");
    }
    let last = poses.len() - 1;
    let frames: Vec<Vec<Shape>> = poses
        .into_iter()
        .enumerate()
        .filter(|(step, _)| step % settings.steps_per_frame.max(1) == 0 || *step == last)
        .map(|(_, solids)| solids)
        .collect();
    let frame_count = frames.len();
    write_gif(env_name, frames, out, settings)?;
    Ok(RenderedEpisode { frames: frame_count, record })
}

fn write_gif(env_name: &str, frames: Vec<Vec<Shape>>, out: &Path, settings: RenderSettings) -> anyhow::Result<()> {
    let (width, height) = (usize::from(settings.width), usize::from(settings.height));
    let frames = EpisodeFrames::new(env_name, frames, width, height);
    let file = File::create(out).with_context(|| format!("creating {}", out.display()))?;
    let mut encoder = gif::Encoder::new(BufWriter::new(file), settings.width, settings.height, &palette())
        .with_context(|| format!("writing {}", out.display()))?;
    encoder.set_repeat(gif::Repeat::Infinite)?;
    let delay = (settings.steps_per_frame as f32 * ENV_STEP_SECONDS * 100.0).round().max(2.0) as u16;
    let mut pixels = vec![0u8; width * height];
    for index in 0..frames.len() {
        frames.draw(index, &mut pixels);
        let frame = gif::Frame { width: settings.width, height: settings.height, delay, buffer: (&pixels).into(), ..Default::default() };
        encoder.write_frame(&frame).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_decodable_animated_gif_of_a_short_episode() {
        let out = std::env::temp_dir().join(format!("cocrit-render-{}.gif", std::process::id()));
        let settings = RenderSettings { width: 80, height: 60, steps_per_frame: 2 };
        let rendered = render_episode("hopper", &PolicyChoice::Random, 1, Some(6), &out, settings).expect("renders");
        assert_eq!(rendered.frames, 4, "steps 0, 2, 4, 6");
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::Indexed);
        let mut decoder = options.read_info(File::open(&out).expect("gif")).expect("a GIF header");
        assert_eq!((decoder.width(), decoder.height()), (80, 60));
        let mut frames = Vec::new();
        while let Some(frame) = decoder.read_next_frame().expect("a frame") {
            frames.push(frame.buffer.to_vec());
        }
        assert_eq!(frames.len(), 4);
        let distinct_colours = frames[0].iter().collect::<std::collections::BTreeSet<_>>().len();
        assert!(distinct_colours > 3, "robot, floor and sky: {distinct_colours} colours");
        std::fs::remove_file(out).expect("clean up");
    }

    #[test]
    fn every_registered_env_has_shapes_to_draw() {
        for &name in cocrit_envs::names() {
            let env = cocrit_envs::make(name).expect("registered");
            let mut instance = EnvInstance::make(name).expect("registered");
            let mut source = ActionSource::new(&PolicyChoice::Zero, &env.spec()).expect("zero");
            let mut counts = Vec::new();
            run_episode(&mut instance, &mut source, &EpisodeStart::seeded(0), 1, |env| counts.push(env.shapes().len())).expect("steps");
            assert!(counts.iter().all(|&count| count > 0), "{name} draws nothing");
        }
    }
}
