//! Bullet's multibody constraint pass for a walker on flat ground, in place of rapier's contact
//! and joint-limit solver.
//!
//! PyBullet steps its walkers through `btMultiBodyConstraintSolver`: every substep it collects
//! the contact points of each collision shape with the ground into a persistent manifold, makes
//! one row per joint at or past a limit and, per contact point, one normal row and two friction
//! rows solved together as a cone, then runs projected Gauss-Seidel over the rows on the
//! velocities the unconstrained dynamics left, folding each position error into the velocity.
//! Here [`ConstraintPass::prepare`] takes the contacts and Jacobians at the substep's start and,
//! once the unconstrained velocities are known ([`super::explicit_dynamics`]),
//! [`ConstraintPass::solve`] applies the impulses to the generalized velocities; the coordinates
//! then move with the result, as Bullet's integration after its solve does.
//! The constants are PyBullet 3.2.7's as its envs leave them (`[M]`: read in its source).

use rapier3d::na::DVector;

type Scratch = DVector<f32>;
use rapier3d::prelude::*;

/// Gauss-Seidel sweeps per substep [M: pybullet_envs' scene sets `numSolverIterations=5`].
const ITERATIONS: usize = 5;
/// A sweep whose largest squared velocity change is at most this ends the solve
/// [M: `m_leastSquaresResidualThreshold = 1e-7`].
const RESIDUAL_THRESHOLD: f32 = 1e-7;
/// Share of a contact's penetration removed per substep [M: PyBullet sets `m_erp2 = 0.08`].
const CONTACT_ERP: f32 = 0.08;
/// Share of a joint limit's violation removed per substep while it is shallower than
/// [`LIMIT_SPLIT_DEPTH`]; a deeper one only has its outward velocity stopped (split impulse, which
/// Bullet's multibody rows never apply) [M: `m_erp = 0.2`, threshold −0.04].
const LIMIT_ERP: f32 = 0.2;
const LIMIT_SPLIT_DEPTH: f32 = 0.04;
/// Largest impulse of a joint-limit row [M: `btMultiBodyConstraint::m_maxAppliedImpulse`].
const LIMIT_MAX_IMPULSE: f32 = 100.0;
/// Upper bound of a normal contact impulse [M: 1e10].
const CONTACT_MAX_IMPULSE: f32 = 1e10;
/// Added to every contact distance [M: PyBullet sets `m_linearSlop = 1e-5`].
const LINEAR_SLOP: f32 = 1e-5;
/// A manifold keeps points up to this times the link shape's angular motion disc
/// (`gContactBreakingThreshold` 0.02, relative thresholds on, the dispatcher's default) [M].
const BREAKING_THRESHOLD_FACTOR: f32 = 0.02;
/// Bullet's default convex margin, which a multi-sphere's bounding box grows by twice [M].
const CONVEX_MARGIN: f32 = 0.04;
const MAX_MANIFOLD_POINTS: usize = 4;
/// Below this a row's effective inverse mass counts as zero and the row does nothing.
const SINGULAR_ROW: f32 = f32::EPSILON;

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
struct ManifoldPoint {
    /// On the link, in its body frame.
    local_on_link: Vector,
    /// On the ground (z = 0), world coordinates.
    on_ground: Vector,
    /// Signed distance from the ground, refreshed every substep.
    distance: f32,
}

/// A joint limit the pass enforces.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LimitSpec {
    /// The multibody link of the hinge's child body.
    pub link_id: usize,
    pub range: [f32; 2],
    /// How fast the coordinate moves per unit of its generalized velocity (1 / |axis| for a
    /// Bullet hinge on an unnormalized axis): the row's Jacobian entry.
    pub coordinate_rate: f32,
}

/// A body of the multibody as the pass reads it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BodyFrame {
    pub link_id: usize,
    /// Centre of mass in the body frame.
    pub local_com: Vector,
}

/// One constraint row, Bullet's `btMultiBodySolverConstraint` reduced to what these rows use.
#[derive(Debug, Clone, Copy, Default)]
struct Row {
    /// Where the row's Jacobian and M⁻¹Jᵀ start in the flat buffers.
    offset: usize,
    /// Set after the substep: 1 / (J M⁻¹ Jᵀ), or 0 for a row that cannot act.
    inv_effective_mass: f32,
    rhs: f32,
    lower: f32,
    upper: f32,
    applied: f32,
    /// A normal row's distance (with slop), a limit row's penetration (≤ 0).
    depth: f32,
}

/// Bullet's `btMax`: a NaN on either side decides as its `a > b ? a : b` does.
fn bt_max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The manifolds, rows and scratch of the pass for one walker.
pub(crate) struct ConstraintPass {
    shapes: Vec<ContactShape>,
    /// One manifold per shape, in shape order.
    manifolds: Vec<Vec<ManifoldPoint>>,
    limits: Vec<LimitSpec>,
    bodies: Vec<BodyFrame>,
    /// Combined friction of a link with the ground.
    friction: f32,
    ndofs: usize,
    limit_rows: Vec<Row>,
    normal_rows: Vec<Row>,
    /// Two per normal row: its first and second friction directions.
    friction_rows: Vec<Row>,
    /// Jacobians of all rows, `ndofs` each, then M⁻¹Jᵀ in the same layout.
    jacobians: Vec<f32>,
    responses: Vec<f32>,
    delta_velocity: Vec<f32>,
    /// The generalized velocities the rows are solved on.
    velocity: Vec<f32>,
    scratch: Scratch,
}

impl ConstraintPass {
    pub fn new(
        shapes: Vec<ContactShape>,
        limits: Vec<LimitSpec>,
        bodies: Vec<BodyFrame>,
        friction: f32,
        ndofs: usize,
    ) -> Self {
        let manifolds = vec![Vec::with_capacity(MAX_MANIFOLD_POINTS); shapes.len()];
        Self {
            shapes,
            manifolds,
            limits,
            bodies,
            friction,
            ndofs,
            limit_rows: Vec::new(),
            normal_rows: Vec::new(),
            friction_rows: Vec::new(),
            jacobians: Vec::new(),
            responses: Vec::new(),
            delta_velocity: vec![0.0; ndofs],
            velocity: Vec::with_capacity(ndofs),
            scratch: Scratch::zeros(ndofs),
        }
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

    /// At the start of a substep (coordinates and link poses current): updates the manifolds
    /// and builds every row's Jacobian.
    pub fn prepare(&mut self, multibody: &Multibody) {
        self.collide(multibody);
        self.limit_rows.clear();
        self.normal_rows.clear();
        self.friction_rows.clear();
        self.jacobians.clear();
        let n = self.ndofs;

        for limit in &self.limits {
            let link = multibody.link(limit.link_id).expect("a limit's link belongs to the multibody");
            let q = link.joint().coords()[3];
            let dof = link.assembly_id();
            // Row 0 pushes q up from the lower bound, row 1 down from the upper one.
            for (penetration, direction) in [(q - limit.range[0], 1.0), (limit.range[1] - q, -1.0)] {
                if penetration > 0.0 {
                    continue;
                }
                let offset = self.jacobians.len();
                self.jacobians.resize(offset + n, 0.0);
                self.jacobians[offset + dof] = direction * limit.coordinate_rate;
                self.limit_rows.push(Row { offset, depth: penetration, lower: 0.0, upper: LIMIT_MAX_IMPULSE, ..Row::default() });
            }
        }

        // The ground's normal on it is +z; btPlaneSpace1(+z) gives the friction directions.
        let directions = [Vector::Z, Vector::new(0.0, -1.0, 0.0), Vector::X];
        for (shape, points) in self.shapes.iter().zip(&self.manifolds) {
            let frame = self.bodies[shape.body];
            let link = multibody.link(frame.link_id).expect("a body's link belongs to the multibody");
            let pose = *link.local_to_world();
            let com = pose * frame.local_com;
            let jacobian = multibody.body_jacobian(frame.link_id);
            for point in points {
                let lever = pose * point.local_on_link - com;
                for (k, direction) in directions.iter().enumerate() {
                    let torque_axis = lever.cross(*direction);
                    let wrench = [direction.x, direction.y, direction.z, torque_axis.x, torque_axis.y, torque_axis.z];
                    let offset = self.jacobians.len();
                    self.jacobians.extend((0..n).map(|column| (0..6).map(|row| jacobian[(row, column)] * wrench[row]).sum::<f32>()));
                    let row = Row { offset, depth: point.distance + LINEAR_SLOP, ..Row::default() };
                    if k == 0 {
                        self.normal_rows.push(Row { lower: 0.0, upper: CONTACT_MAX_IMPULSE, ..row });
                    } else {
                        self.friction_rows.push(row);
                    }
                }
            }
        }
    }

    /// Refreshes the manifolds at the current link poses and adds each shape's deepest point,
    /// as `btConvexPlaneCollisionAlgorithm` and `btPersistentManifold` do for a non-polyhedral
    /// shape: one new point a substep, merged with the cached point nearest on the link (within
    /// the threshold), and points dropped once they rise above the threshold or slide that far.
    fn collide(&mut self, multibody: &Multibody) {
        for (shape, points) in self.shapes.iter().zip(&mut self.manifolds) {
            let frame = self.bodies[shape.body];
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

    /// After the unconstrained velocity update of a substep of `dt` seconds (the mass matrix
    /// factored at the substep's start): solves the rows on the velocities it left and adds the
    /// change to the generalized velocities. The caller then integrates the coordinates.
    pub fn solve(&mut self, multibody: &mut Multibody, dt: f32) {
        if self.limit_rows.is_empty() && self.normal_rows.is_empty() {
            return;
        }
        let n = self.ndofs;
        self.responses.clear();
        self.responses.resize(self.jacobians.len(), 0.0);
        for offset in (0..self.jacobians.len()).step_by(n) {
            self.scratch.as_mut_slice().copy_from_slice(&self.jacobians[offset..offset + n]);
            multibody.inv_augmented_mass().solve_mut(&mut self.scratch);
            self.responses[offset..offset + n].copy_from_slice(self.scratch.as_slice());
        }
        self.velocity.clear();
        self.velocity.extend(multibody.generalized_velocity().iter());
        let (jacobians, responses, velocity) = (&self.jacobians, &self.responses, &self.velocity);
        let setup = |row: &mut Row| {
            let jacobian = &jacobians[row.offset..row.offset + n];
            let effective_inverse_mass = dot(jacobian, &responses[row.offset..row.offset + n]);
            row.inv_effective_mass = if effective_inverse_mass > SINGULAR_ROW { 1.0 / effective_inverse_mass } else { 0.0 };
            dot(jacobian, velocity)
        };
        for row in &mut self.limit_rows {
            let relative_velocity = setup(row);
            let position_error = if row.depth > -LIMIT_SPLIT_DEPTH { -row.depth * LIMIT_ERP / dt } else { 0.0 };
            row.rhs = (position_error - relative_velocity) * row.inv_effective_mass;
        }
        for row in &mut self.normal_rows {
            let relative_velocity = setup(row);
            // A point still apart may close its gap this substep, no more (a speculative row).
            let target = if row.depth > 0.0 { -row.depth / dt } else { -row.depth * CONTACT_ERP / dt };
            row.rhs = (target - relative_velocity) * row.inv_effective_mass;
        }
        for row in &mut self.friction_rows {
            let relative_velocity = setup(row);
            row.rhs = -relative_velocity * row.inv_effective_mass;
        }

        self.delta_velocity.fill(0.0);
        for iteration in 0..ITERATIONS {
            let mut residual: f32 = 0.0;
            let count = self.limit_rows.len();
            for j in 0..count {
                let index = if iteration & 1 == 1 { j } else { count - 1 - j };
                let change = resolve(&mut self.limit_rows[index], jacobians, responses, n, &mut self.delta_velocity);
                residual = bt_max(residual, change * change);
            }
            for row in &mut self.normal_rows {
                let change = resolve(row, jacobians, responses, n, &mut self.delta_velocity);
                residual = bt_max(residual, change * change);
            }
            for (normal, pair) in self.normal_rows.iter().zip(self.friction_rows.chunks_exact_mut(2)) {
                let bound = self.friction * normal.applied;
                for row in pair.iter_mut() {
                    row.lower = -bound;
                    row.upper = bound;
                }
                let [first, second] = pair else { unreachable!("chunks of two") };
                let change = resolve_cone(first, second, jacobians, responses, n, &mut self.delta_velocity);
                residual = bt_max(residual, change * change);
            }
            if residual <= RESIDUAL_THRESHOLD {
                break;
            }
        }

        let mut velocity_out = multibody.generalized_velocity_mut();
        for (v, dv) in velocity_out.iter_mut().zip(&self.delta_velocity) {
            *v += dv;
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

/// One Gauss-Seidel step on `row` (Bullet's `resolveSingleConstraintRowGeneric`); returns the
/// velocity change along the row (NaN for a row that cannot act, as Bullet's division gives).
fn resolve(row: &mut Row, jacobians: &[f32], responses: &[f32], n: usize, delta_velocity: &mut [f32]) -> f32 {
    let span = row.offset..row.offset + n;
    let mut delta = row.rhs - dot(&jacobians[span.clone()], delta_velocity) * row.inv_effective_mass;
    let sum = row.applied + delta;
    if sum < row.lower {
        delta = row.lower - row.applied;
        row.applied = row.lower;
    } else if sum > row.upper {
        delta = row.upper - row.applied;
        row.applied = row.upper;
    } else {
        row.applied = sum;
    }
    for (dv, response) in delta_velocity.iter_mut().zip(&responses[span]) {
        *dv += response * delta;
    }
    delta / row.inv_effective_mass
}

/// One step on a contact's two friction rows together, their impulse projected radially onto
/// the circle of radius μN (Bullet's `resolveConeFrictionConstraintRows`).
fn resolve_cone(first: &mut Row, second: &mut Row, jacobians: &[f32], responses: &[f32], n: usize, delta_velocity: &mut [f32]) -> f32 {
    let unclipped = |row: &Row| row.rhs - dot(&jacobians[row.offset..row.offset + n], delta_velocity) * row.inv_effective_mass;
    let mut delta_second = unclipped(second);
    let sum_second = second.applied + delta_second;
    let mut delta_first = unclipped(first);
    let sum_first = first.applied + delta_first;
    if sum_first * sum_first + sum_second * sum_second >= first.lower * second.lower {
        let angle = sum_first.atan2(sum_second);
        let bound_first = (first.lower * angle.sin()).abs();
        let bound_second = (second.lower * angle.cos()).abs();
        for (row, sum, delta, bound) in
            [(&mut *first, sum_first, &mut delta_first, bound_first), (&mut *second, sum_second, &mut delta_second, bound_second)]
        {
            if sum < -bound {
                *delta = -bound - row.applied;
                row.applied = -bound;
            } else if sum > bound {
                *delta = bound - row.applied;
                row.applied = bound;
            } else {
                row.applied = sum;
            }
        }
    } else {
        first.applied = sum_first;
        second.applied = sum_second;
    }
    for (row, delta) in [(&*first, delta_first), (&*second, delta_second)] {
        for (dv, response) in delta_velocity.iter_mut().zip(&responses[row.offset..row.offset + n]) {
            *dv += response * delta;
        }
    }
    delta_first / first.inv_effective_mass + delta_second / second.inv_effective_mass
}
