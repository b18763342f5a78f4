//! What colour a camera ray sees: the nearest solid lit from above the camera, the checkered
//! ground (with the robot's shadow straight below it) or backdrop, or the sky. Colours are
//! indices into one fixed palette of a few materials in 32 shades each, so the GIF needs no
//! per-frame quantization.

use super::camera::Staging;
use super::geometry::{Ray, Solid, V3, hit_plane};

/// Shades per material.
const SHADES: usize = 32;
/// Base colours: sky, the two checker squares, then the robot's hues by shape index (the first
/// shape, the torso or cart, has its own).
const SKY: usize = 0;
const CHECKER_LIGHT: usize = 1;
const CHECKER_DARK: usize = 2;
const FIRST_BODY: usize = 3;
const MATERIALS: [[u8; 3]; 8] = [
    [205, 222, 245],
    [238, 238, 232],
    [196, 198, 192],
    [235, 130, 45],
    [60, 120, 200],
    [40, 165, 150],
    [150, 90, 190],
    [200, 170, 50],
];
/// Side of a checker square, metres.
const CHECKER: f32 = 0.5;
/// The backdrop stands this far behind the origin, seen from the camera.
const BACKDROP_DISTANCE: f32 = 1.5;
/// The floor ends this far behind the camera's pan point, where the sky begins: parallel rays
/// that look down would otherwise all end on the floor.
const FLOOR_DEPTH: f32 = 4.0;
/// Light left on a face turned away from the light, and under the shadow.
const AMBIENT: f32 = 0.35;
const SHADOW: f32 = 0.7;
const SKY_LIGHT: f32 = 0.95;

/// The global palette: every material in every shade, RGB.
pub fn palette() -> Vec<u8> {
    MATERIALS
        .iter()
        .flat_map(|base| {
            (0..SHADES).flat_map(move |shade| {
                let light = 0.25 + 0.75 * shade as f32 / (SHADES - 1) as f32;
                base.map(|channel| (f32::from(channel) * light).round() as u8)
            })
        })
        .collect()
}

fn colour(material: usize, light: f32) -> u8 {
    let shade = (light.clamp(0.0, 1.0) * (SHADES - 1) as f32).round() as usize;
    (material * SHADES + shade) as u8
}

/// One frame's solids and surroundings.
pub struct Scene<'a> {
    pub solids: &'a [Solid],
    pub staging: &'a Staging,
    /// Where the camera has panned to this frame.
    pub pan: V3,
    /// Unit vector towards the light, above and to the left of the camera.
    pub light: V3,
}

impl<'a> Scene<'a> {
    pub fn new(solids: &'a [Solid], staging: &'a Staging, pan: V3) -> Self {
        let light = (staging.toward_camera + V3(-0.3, 0.0, 1.2)).normalized();
        Self { solids, staging, pan, light }
    }

    /// The palette index `ray` sees.
    pub fn trace(&self, ray: &Ray) -> u8 {
        let nearest_solid = self
            .solids
            .iter()
            .enumerate()
            .filter_map(|(index, solid)| solid.hit(ray).map(|hit| (index, hit)))
            .min_by(|(_, a), (_, b)| a.t.total_cmp(&b.t));
        let backdrop_normal = V3(self.staging.toward_camera.0, self.staging.toward_camera.1, 0.0).normalized();
        let ground = self
            .staging
            .ground
            .and_then(|height| hit_plane(ray, V3(0.0, 0.0, height), V3(0.0, 0.0, 1.0)))
            .filter(|hit| (self.pan - ray.at(hit.t)).dot(backdrop_normal) < FLOOR_DEPTH);
        let backdrop = self
            .staging
            .backdrop
            .then(|| hit_plane(ray, backdrop_normal * -BACKDROP_DISTANCE, backdrop_normal))
            .flatten();
        let plane = [ground, backdrop].into_iter().flatten().min_by(|a, b| a.t.total_cmp(&b.t));
        match (nearest_solid, plane) {
            (Some((index, hit)), plane) if plane.is_none_or(|plane| hit.t < plane.t) => {
                let material = if index == 0 { FIRST_BODY } else { FIRST_BODY + 1 + (index - 1) % 4 };
                colour(material, AMBIENT + (1.0 - AMBIENT) * hit.normal.dot(self.light).max(0.0))
            }
            (_, Some(plane)) => self.checker(ray.at(plane.t), plane.normal),
            _ => colour(SKY, SKY_LIGHT),
        }
    }

    /// The checker square at `point` of a plane with `normal`, darker under a solid.
    fn checker(&self, point: V3, normal: V3) -> u8 {
        let on_floor = normal.2 > 0.5;
        let (u, v) = if on_floor { (point.0, point.1) } else { (point.0 + point.1, point.2) };
        let light_square = ((u / CHECKER).floor() + (v / CHECKER).floor()).rem_euclid(2.0) == 0.0;
        let material = if light_square { CHECKER_LIGHT } else { CHECKER_DARK };
        let upward = Ray { origin: point, direction: V3(0.0, 0.0, 1.0) };
        let shadowed = on_floor && self.solids.iter().any(|solid| solid.hit(&upward).is_some());
        colour(material, if shadowed { SHADOW } else { 0.95 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Shape;

    #[test]
    fn palette_fits_a_gif_and_rays_see_solid_floor_and_sky() {
        assert_eq!(palette().len(), 256 * 3);
        let solids = [Solid::new(Shape::Ball { center: [0.0, 0.0, 1.0], radius: 0.2 })];
        let staging = Staging::for_env("hopper", &[solids.to_vec()]);
        let scene = Scene::new(&solids, &staging, V3::default());
        let down = |x: f32| Ray { origin: V3(x, 0.0, 5.0), direction: V3(0.0, 0.0, -1.0) };
        let ball = scene.trace(&down(0.0)) as usize;
        assert_eq!(ball / SHADES, FIRST_BODY);
        let floor_in_shadow = scene.checker(V3(0.1, 0.1, 0.0), V3(0.0, 0.0, 1.0)) as usize;
        let floor_in_light = scene.trace(&down(0.3)) as usize;
        assert_eq!(floor_in_light / SHADES, CHECKER_LIGHT);
        assert!(floor_in_shadow % SHADES < floor_in_light % SHADES);
        let sky = scene.trace(&Ray { origin: V3(0.0, -5.0, 3.0), direction: V3(0.0, 1.0, 0.0) }) as usize;
        assert_eq!(sky / SHADES, SKY);
    }
}
