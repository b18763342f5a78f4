//! The little 3-D math the renderer needs: vectors, rays, and where a ray first hits a capsule,
//! ball, box or plane, with the surface normal there.

use crate::Shape;

/// A point or direction, x y z (z up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V3(pub f32, pub f32, pub f32);

impl V3 {
    pub fn from_array([x, y, z]: [f32; 3]) -> Self {
        Self(x, y, z)
    }
    pub fn dot(self, other: Self) -> f32 {
        self.0 * other.0 + self.1 * other.1 + self.2 * other.2
    }
    pub fn cross(self, o: Self) -> Self {
        Self(self.1 * o.2 - self.2 * o.1, self.2 * o.0 - self.0 * o.2, self.0 * o.1 - self.1 * o.0)
    }
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
    pub fn normalized(self) -> Self {
        self * (1.0 / self.length())
    }
    pub fn min(self, o: Self) -> Self {
        Self(self.0.min(o.0), self.1.min(o.1), self.2.min(o.2))
    }
    pub fn max(self, o: Self) -> Self {
        Self(self.0.max(o.0), self.1.max(o.1), self.2.max(o.2))
    }
}

impl std::ops::Add for V3 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self(self.0 + o.0, self.1 + o.1, self.2 + o.2)
    }
}

impl std::ops::Sub for V3 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self(self.0 - o.0, self.1 - o.1, self.2 - o.2)
    }
}

impl std::ops::Mul<f32> for V3 {
    type Output = Self;
    fn mul(self, k: f32) -> Self {
        Self(self.0 * k, self.1 * k, self.2 * k)
    }
}

/// A unit quaternion (x, y, z, w) rotating `v`; `inverse` rotates the other way.
fn rotate([x, y, z, w]: [f32; 4], v: V3, inverse: bool) -> V3 {
    let axis = if inverse { V3(-x, -y, -z) } else { V3(x, y, z) };
    let t = axis.cross(v) * 2.0;
    v + t * w + axis.cross(t)
}

/// A half-line from `origin` along the unit vector `direction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: V3,
    pub direction: V3,
}

impl Ray {
    pub fn at(&self, t: f32) -> V3 {
        self.origin + self.direction * t
    }
}

/// Where a ray meets a surface: distance along the ray and the outward unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub normal: V3,
}

/// A shape with its bounding sphere, which rejects most rays cheaply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solid {
    pub shape: Shape,
    center: V3,
    radius: f32,
}

impl Solid {
    pub fn new(shape: Shape) -> Self {
        let (center, radius) = match shape {
            Shape::Capsule { a, b, radius } => {
                let (a, b) = (V3::from_array(a), V3::from_array(b));
                ((a + b) * 0.5, (b - a).length() * 0.5 + radius)
            }
            Shape::Ball { center, radius } => (V3::from_array(center), radius),
            Shape::Cuboid { center, half_extents, .. } => (V3::from_array(center), V3::from_array(half_extents).length()),
        };
        Self { shape, center, radius }
    }

    /// The corners of an axis-aligned box around the shape.
    pub fn bounds(&self) -> (V3, V3) {
        match self.shape {
            Shape::Capsule { a, b, radius } => {
                let (a, b, r) = (V3::from_array(a), V3::from_array(b), V3(radius, radius, radius));
                (a.min(b) - r, a.max(b) + r)
            }
            Shape::Ball { .. } | Shape::Cuboid { .. } => {
                let r = V3(self.radius, self.radius, self.radius);
                (self.center - r, self.center + r)
            }
        }
    }

    /// The first hit of `ray` in front of its origin, if any.
    pub fn hit(&self, ray: &Ray) -> Option<Hit> {
        let to_center = self.center - ray.origin;
        let along = to_center.dot(ray.direction);
        if to_center.dot(to_center) - along * along > self.radius * self.radius {
            return None;
        }
        // Start the ray at the bounding sphere: the quadratics lose their f32 precision when the
        // origin is far away compared with the shape.
        let skipped = (along - 2.0 * self.radius).max(0.0);
        let near = Ray { origin: ray.at(skipped), direction: ray.direction };
        let hit = match self.shape {
            Shape::Capsule { a, b, radius } => hit_capsule(&near, V3::from_array(a), V3::from_array(b), radius),
            Shape::Ball { center, radius } => hit_ball(&near, V3::from_array(center), radius),
            Shape::Cuboid { center, half_extents, rotation } => {
                hit_cuboid(&near, V3::from_array(center), V3::from_array(half_extents), rotation)
            }
        };
        hit.map(|hit| Hit { t: hit.t + skipped, ..hit })
    }
}

fn hit_ball(ray: &Ray, center: V3, radius: f32) -> Option<Hit> {
    let offset = ray.origin - center;
    let b = offset.dot(ray.direction);
    let discriminant = b * b - (offset.dot(offset) - radius * radius);
    if discriminant < 0.0 {
        return None;
    }
    let t = -b - discriminant.sqrt();
    (t > 0.0).then(|| Hit { t, normal: (ray.at(t) - center) * (1.0 / radius) })
}

/// The side of the cylinder between `a` and `b`, else the nearer end ball (Quilez's method).
fn hit_capsule(ray: &Ray, a: V3, b: V3, radius: f32) -> Option<Hit> {
    let axis = b - a;
    let from_a = ray.origin - a;
    let axis_sq = axis.dot(axis);
    let axis_dir = axis.dot(ray.direction);
    let axis_from_a = axis.dot(from_a);
    let quad_a = axis_sq - axis_dir * axis_dir;
    if quad_a > 1e-9 * axis_sq {
        let quad_b = axis_sq * ray.direction.dot(from_a) - axis_from_a * axis_dir;
        let quad_c = axis_sq * from_a.dot(from_a) - axis_from_a * axis_from_a - radius * radius * axis_sq;
        let discriminant = quad_b * quad_b - quad_a * quad_c;
        if discriminant < 0.0 {
            return None;
        }
        let t = (-quad_b - discriminant.sqrt()) / quad_a;
        let along = axis_from_a + t * axis_dir;
        if along > 0.0 && along < axis_sq && t > 0.0 {
            let point = ray.at(t);
            let foot = a + axis * (along / axis_sq);
            return Some(Hit { t, normal: (point - foot) * (1.0 / radius) });
        }
    }
    [hit_ball(ray, a, radius), hit_ball(ray, b, radius)]
        .into_iter()
        .flatten()
        .min_by(|x, y| x.t.total_cmp(&y.t))
}

/// Slab test in the box's own frame.
fn hit_cuboid(ray: &Ray, center: V3, half: V3, rotation: [f32; 4]) -> Option<Hit> {
    let origin = rotate(rotation, ray.origin - center, true);
    let direction = rotate(rotation, ray.direction, true);
    let (o, d, h) = ([origin.0, origin.1, origin.2], [direction.0, direction.1, direction.2], [half.0, half.1, half.2]);
    let (mut t_near, mut t_far, mut near_axis) = (f32::NEG_INFINITY, f32::INFINITY, 0);
    for axis in 0..3 {
        if d[axis].abs() < 1e-12 {
            if o[axis].abs() > h[axis] {
                return None;
            }
            continue;
        }
        let (t1, t2) = ((-h[axis] - o[axis]) / d[axis], (h[axis] - o[axis]) / d[axis]);
        let (lo, hi) = (t1.min(t2), t1.max(t2));
        if lo > t_near {
            (t_near, near_axis) = (lo, axis);
        }
        t_far = t_far.min(hi);
    }
    if t_near > t_far || t_near <= 0.0 {
        return None;
    }
    let mut normal = [0.0; 3];
    normal[near_axis] = -d[near_axis].signum();
    Some(Hit { t: t_near, normal: rotate(rotation, V3::from_array(normal), false) })
}

/// Where `ray` meets the plane through `point` with unit `normal`, from its front side.
pub fn hit_plane(ray: &Ray, point: V3, normal: V3) -> Option<Hit> {
    let facing = ray.direction.dot(normal);
    if facing >= 0.0 {
        return None;
    }
    let t = (point - ray.origin).dot(normal) / facing;
    (t > 0.0).then_some(Hit { t, normal })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From as far as the renderer's rays start, where f32 quadratics would lose the shapes.
    fn ray_down_from(x: f32, y: f32) -> Ray {
        Ray { origin: V3(x, y, 100.0), direction: V3(0.0, 0.0, -1.0) }
    }

    #[test]
    fn rays_hit_the_top_of_each_shape() {
        let capsule = Solid::new(Shape::Capsule { a: [0.0, 0.0, 1.0], b: [1.0, 0.0, 1.0], radius: 0.1 });
        let side = capsule.hit(&ray_down_from(0.5, 0.0)).expect("side");
        assert!((side.t - 98.9).abs() < 1e-4 && (side.normal - V3(0.0, 0.0, 1.0)).length() < 1e-4);
        let cap = capsule.hit(&ray_down_from(1.05, 0.0)).expect("end ball");
        assert!((cap.t - (99.0 - (0.01f32 - 0.0025).sqrt())).abs() < 1e-4);
        assert!(capsule.hit(&ray_down_from(0.5, 0.2)).is_none());

        let ball = Solid::new(Shape::Ball { center: [0.0, 0.0, 0.0], radius: 0.5 });
        assert!((ball.hit(&ray_down_from(0.0, 0.0)).expect("ball").t - 99.5).abs() < 1e-5);

        // A unit cube turned 45° about z: its corner reaches x = √2/2.
        let (s, c) = (std::f32::consts::FRAC_PI_8.sin(), std::f32::consts::FRAC_PI_8.cos());
        let cube = Solid::new(Shape::Cuboid { center: [0.0; 3], half_extents: [0.5; 3], rotation: [0.0, 0.0, s, c] });
        assert!((cube.hit(&ray_down_from(0.65, 0.0)).expect("cube").t - 99.5).abs() < 1e-4);
        assert!(cube.hit(&ray_down_from(0.72, 0.0)).is_none());

        let ground = hit_plane(&ray_down_from(3.0, 4.0), V3(0.0, 0.0, 0.0), V3(0.0, 0.0, 1.0)).expect("ground");
        assert_eq!(ground.t, 100.0);
    }
}
