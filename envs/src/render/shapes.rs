//! What a renderer needs of an environment: its solid shapes in world coordinates, read off the
//! rapier world (or, for the pendulums, which have no colliders, off their body poses). Only for
//! drawing: nothing here feeds back into the simulation.

use rapier3d::prelude::PhysicsWorld;

/// One solid of the scene, in world coordinates (z up, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The points within `radius` of the segment `a`–`b`.
    Capsule { a: [f32; 3], b: [f32; 3], radius: f32 },
    Ball { center: [f32; 3], radius: f32 },
    /// A box rotated by the unit quaternion `rotation` (x, y, z, w) about its centre.
    Cuboid { center: [f32; 3], half_extents: [f32; 3], rotation: [f32; 4] },
}

/// The capsules, balls and cuboids among `world`'s colliders, at their bodies' current poses.
/// Other shapes (the ground half-space, meshes) are left out: a renderer draws its own ground.
/// A collider's pose is taken from its body, not from the collider set: the Bullet layer moves
/// the bodies without rapier's pipeline, which alone would move their colliders.
pub fn shapes_of(world: &PhysicsWorld) -> Vec<Shape> {
    world
        .colliders
        .iter()
        .filter_map(|(_, collider)| {
            let on_body = collider.parent().and_then(|body| Some(world.bodies.get(body)?.position() * collider.position_wrt_parent()?));
            let pose = &on_body.unwrap_or(*collider.position());
            let shape = collider.shape();
            if let Some(capsule) = shape.as_capsule() {
                Some(Shape::Capsule {
                    a: (pose * capsule.segment.a).to_array(),
                    b: (pose * capsule.segment.b).to_array(),
                    radius: capsule.radius,
                })
            } else if let Some(ball) = shape.as_ball() {
                Some(Shape::Ball { center: pose.translation.to_array(), radius: ball.radius })
            } else {
                shape.as_cuboid().map(|cuboid| Shape::Cuboid {
                    center: pose.translation.to_array(),
                    half_extents: cuboid.half_extents.to_array(),
                    rotation: pose.rotation.to_array(),
                })
            }
        })
        .collect()
}
