//! Bullet's contacts of a walker with flat ground, as its constraint pass sees them: each
//! collision shape of a link (a `btMultiSphereShape`) keeps a persistent manifold of up to four
//! points with the plane z = 0, refreshed every substep as `btConvexPlaneCollisionAlgorithm` and
//! `btPersistentManifold` do for a non-polyhedral shape. The rows built on these points are
//! [`super::constraint_pass`]'s. The constants are PyBullet 3.2.7's (`[M]`: read in its source).

use rapier3d::prelude::*;

/// A manifold keeps points up to this times the link shape's angular motion disc
/// (`gContactBreakingThreshold` 0.02, relative thresholds on, the dispatcher's default) [M].
const BREAKING_THRESHOLD_FACTOR: f32 = 0.02;
/// Bullet's default convex margin, which a multi-sphere's bounding box grows by twice [M].
const CONVEX_MARGIN: f32 = 0.04;
pub(crate) const MAX_MANIFOLD_POINTS: usize = 4;

/// One collision shape of a link: a capsule (two spheres at `from` and `to`) or a sphere
/// (`from == to`), as PyBullet's MJCF importer builds it (a `btMultiSphereShape`), in the frame
/// of the rapier body that carries the link.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ContactShape {
    /// Index of the robot link it belongs to.
    pub link: usize,
    /// Index of the articulation body that carries it.
    pub body: usize,
    pub from: Vector,
    pub to: Vector,
    pub radius: f32,
    /// Contact breaking threshold of its manifold (see [`breaking_threshold`]).
    pub threshold: f32,
}

/// A body of the multibody as the contacts and rows read it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BodyFrame {
    pub link_id: usize,
    /// Centre of mass in the body frame.
    pub local_com: Vector,
}

/// The contact breaking threshold of a link's manifolds: 0.02 times the angular motion disc of
/// its compound shape, the half diagonal of the compound's bounding box in the link's inertial
/// frame plus the box centre's distance from the centre of mass. Each multi-sphere child's box
/// is its spheres' box grown by the convex margin (added when the child is placed).
/// `spheres` are (centre, radius) in any frame, `com` the link's centre of mass in it.
// [M] the inertial frame's rotation is taken as the world's at the reset pose.
pub(crate) fn breaking_threshold(spheres: &[(Vector, f32)], com: Vector) -> f32 {
    let mut min = Vector::splat(f32::INFINITY);
    let mut max = Vector::splat(f32::NEG_INFINITY);
    for &(centre, radius) in spheres {
        let grow = Vector::splat(radius + CONVEX_MARGIN);
        min = min.min(centre - com - grow);
        max = max.max(centre - com + grow);
    }
    let disc = 0.5 * (max - min).length() + (0.5 * (max + min)).length();
    BREAKING_THRESHOLD_FACTOR * disc
}

/// A persistent contact point: a point fixed on the link and its projection on the ground when
/// it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ManifoldPoint {
    /// On the link, in its body frame.
    pub local_on_link: Vector,
    /// On the ground (z = 0), world coordinates.
    pub on_ground: Vector,
    /// Signed distance from the ground, refreshed every substep.
    pub distance: f32,
}

/// Every shape's manifold with the ground.
pub(crate) struct GroundContacts {
    shapes: Vec<ContactShape>,
    /// One manifold per shape, in shape order.
    manifolds: Vec<Vec<ManifoldPoint>>,
}

impl GroundContacts {
    pub fn new(shapes: Vec<ContactShape>) -> Self {
        let manifolds = vec![Vec::with_capacity(MAX_MANIFOLD_POINTS); shapes.len()];
        Self { shapes, manifolds }
    }

    /// Forgets every contact (a reset).
    pub fn clear(&mut self) {
        self.manifolds.iter_mut().for_each(Vec::clear);
    }

    /// Whether any shape of robot link `link` has a contact point, as PyBullet's
    /// `getContactPoints` lists its manifolds.
    pub fn touches_ground(&self, link: usize) -> bool {
        self.shapes.iter().zip(&self.manifolds).any(|(shape, points)| shape.link == link && !points.is_empty())
    }

    /// Each shape with its manifold's points, in shape order.
    pub fn manifolds(&self) -> impl Iterator<Item = (&ContactShape, &[ManifoldPoint])> {
        self.shapes.iter().zip(self.manifolds.iter().map(Vec::as_slice))
    }

    /// Refreshes the manifolds at the current link poses and adds each shape's deepest point:
    /// one new point a substep, merged with the cached point nearest on the link (within the
    /// threshold), and points dropped once they rise above the threshold or slide that far.
    pub fn collide(&mut self, multibody: &Multibody, bodies: &[BodyFrame]) {
        for (shape, points) in self.shapes.iter().zip(&mut self.manifolds) {
            let frame = bodies[shape.body];
            let pose = *multibody.link(frame.link_id).expect("a body's link belongs to the multibody").local_to_world();
            let (from, to) = (pose * shape.from, pose * shape.to);
            // The multi-sphere's support point along −z: its lowest sphere (the first on a tie).
            let centre = if to.z < from.z { to } else { from };
            let deepest = centre - Vector::Z * shape.radius;
            let threshold = shape.threshold;
            if deepest.z < threshold {
                let new_point = ManifoldPoint {
                    local_on_link: pose.inverse() * deepest,
                    on_ground: Vector::new(deepest.x, deepest.y, 0.0),
                    distance: deepest.z,
                };
                let nearest = points
                    .iter()
                    .enumerate()
                    .map(|(index, point)| (index, (point.local_on_link - new_point.local_on_link).length_squared()))
                    .filter(|&(_, distance_squared)| distance_squared < threshold * threshold)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                match nearest {
                    Some((index, _)) => points[index] = new_point,
                    None if points.len() < MAX_MANIFOLD_POINTS => points.push(new_point),
                    None => {
                        let index = replaced_point(points, &new_point);
                        points[index] = new_point;
                    }
                }
            }
            for point in points.iter_mut() {
                point.distance = (pose * point.local_on_link).z - point.on_ground.z;
            }
            // Bullet removes from the back, moving the last point into the gap.
            for index in (0..points.len()).rev() {
                let on_link = pose * points[index].local_on_link;
                let projected = on_link - Vector::Z * points[index].distance;
                let slide = (points[index].on_ground - projected).length_squared();
                if points[index].distance > threshold || slide > threshold * threshold {
                    points.swap_remove(index);
                }
            }
        }
    }
}

/// Which cached point a new one replaces in a full manifold: Bullet keeps the deepest point and
/// drops the one whose replacement leaves the largest area (`sortCachedPoints`).
fn replaced_point(points: &[ManifoldPoint], new_point: &ManifoldPoint) -> usize {
    let deepest = points
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.distance.total_cmp(&b.1.distance))
        .map(|(index, _)| index)
        .expect("a full manifold has points");
    let p = |index: usize| points[index].local_on_link;
    let new = new_point.local_on_link;
    let area = |a: Vector, b: Vector, c: Vector, d: Vector| {
        let pairs = [(a - b, c - d), (a - c, b - d), (a - d, b - c)];
        pairs.iter().map(|(u, v)| u.cross(*v).length_squared()).fold(0.0, f32::max)
    };
    let candidates = [
        area(new, p(1), p(2), p(3)),
        area(new, p(0), p(2), p(3)),
        area(new, p(0), p(1), p(3)),
        area(new, p(0), p(1), p(2)),
    ];
    (0..MAX_MANIFOLD_POINTS)
        .filter(|&index| index != deepest)
        .max_by(|&a, &b| candidates[a].total_cmp(&candidates[b]))
        .expect("three candidates remain")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spheres_breaking_threshold_is_a_fiftieth_of_its_margined_box_half_diagonal() {
        // One sphere at its own centre of mass: a cube of side 2(r + margin), half diagonal
        // √3·(r + margin), centred on the COM.
        let threshold = breaking_threshold(&[(Vector::new(1.0, 2.0, 3.0), 0.1)], Vector::new(1.0, 2.0, 3.0));
        assert!((threshold - 0.02 * 3f32.sqrt() * 0.14).abs() < 1e-7, "{threshold}");
        // A capsule along x of half length 0.5 with its COM 0.25 off its middle along x.
        let capsule = [(Vector::new(-0.5, 0.0, 0.0), 0.1), (Vector::new(0.5, 0.0, 0.0), 0.1)];
        let threshold = breaking_threshold(&capsule, Vector::new(0.25, 0.0, 0.0));
        let half_diagonal = (0.64f32 * 0.64 + 2.0 * 0.14 * 0.14).sqrt();
        assert!((threshold - 0.02 * (half_diagonal + 0.25)).abs() < 1e-6, "{threshold}");
    }

    fn point(x: f32, y: f32, distance: f32) -> ManifoldPoint {
        ManifoldPoint { local_on_link: Vector::new(x, y, 0.0), on_ground: Vector::new(x, y, 0.0), distance }
    }

    #[test]
    fn a_full_manifold_keeps_its_deepest_point_and_the_widest_area() {
        // A unit square of points, the deepest at (0, 0); a new point near (1, 1) replaces
        // (1, 1), the one whose loss keeps the largest area, and never the deepest.
        let points = [point(0.0, 0.0, -0.02), point(1.0, 0.0, -0.01), point(0.0, 1.0, -0.01), point(1.0, 1.0, -0.01)];
        assert_eq!(replaced_point(&points, &point(0.9, 0.9, -0.01)), 3);
        // A new point at the deepest one's corner replaces a neighbour, not the deepest.
        assert!(matches!(replaced_point(&points, &point(0.05, 0.05, -0.01)), 1 | 2));
    }
}
