//! Bullet's multibody constraint pass for a walker on flat ground, in place of rapier's contact
//! and joint-limit solver.
//!
//! PyBullet steps its walkers through `btMultiBodyConstraintSolver`: every substep it collects
//! the contact points of each collision shape with the ground into a persistent manifold
//! ([`super::ground_contact`]), makes one row per joint at or past a limit ([`super::limits`])
//! and, per contact point, one normal row and two friction rows solved together as a cone, then
//! runs projected Gauss-Seidel over the rows on the velocities the unconstrained dynamics left,
//! folding each position error into the velocity.
//! Here [`ConstraintPass::prepare`] takes the contacts and Jacobians at the substep's start and,
//! once the unconstrained velocities are known ([`super::explicit_dynamics`]),
//! [`ConstraintPass::solve`] applies the impulses to the generalized velocities; the coordinates
//! then move with the result, as Bullet's integration after its solve does ([`super::integrator`]).
//! The constants are PyBullet 3.2.7's as its envs leave them (`[M]`: read in its source).

use rapier3d::na::DVector;

use rapier3d::prelude::*;

use super::ground_contact::{BodyFrame, ContactShape, GroundContacts};
use super::limits::{LIMIT_MAX_IMPULSE, LimitSpec, limit_target_velocity};

type Scratch = DVector<f32>;

/// Gauss-Seidel sweeps per substep [M: pybullet_envs' scene sets `numSolverIterations=5`].
const ITERATIONS: usize = 5;
/// A sweep whose largest squared velocity change is at most this ends the solve
/// [M: `m_leastSquaresResidualThreshold = 1e-7`].
const RESIDUAL_THRESHOLD: f32 = 1e-7;
/// Share of a contact's penetration removed per substep [M: PyBullet sets `m_erp2 = 0.08`].
const CONTACT_ERP: f32 = 0.08;
/// Upper bound of a normal contact impulse [M: 1e10].
const CONTACT_MAX_IMPULSE: f32 = 1e10;
/// Added to every contact distance [M: PyBullet sets `m_linearSlop = 1e-5`].
const LINEAR_SLOP: f32 = 1e-5;
/// Below this a row's effective inverse mass counts as zero and the row does nothing.
const SINGULAR_ROW: f32 = f32::EPSILON;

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
    contacts: GroundContacts,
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
        Self {
            contacts: GroundContacts::new(shapes),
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
        self.contacts.clear();
    }

    /// Whether any shape of robot link `link` has a contact point, as PyBullet's
    /// `getContactPoints` lists its manifolds.
    pub fn touches_ground(&self, link: usize) -> bool {
        self.contacts.touches_ground(link)
    }

    /// At the start of a substep (coordinates and link poses current): updates the manifolds
    /// and builds every row's Jacobian.
    pub fn prepare(&mut self, multibody: &Multibody) {
        self.contacts.collide(multibody, &self.bodies);
        self.limit_rows.clear();
        self.normal_rows.clear();
        self.friction_rows.clear();
        self.jacobians.clear();
        let n = self.ndofs;

        for limit in &self.limits {
            let link = multibody.link(limit.link_id).expect("a limit's link belongs to the multibody");
            let q = link.joint().coords()[3];
            let dof = link.assembly_id();
            for (penetration, direction) in limit.sides(q) {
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
        for (shape, points) in self.contacts.manifolds() {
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
            let position_error = limit_target_velocity(row.depth, dt);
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
