//! The data that describes one walking robot: its bodies, hinges, feet and alive rule, in the
//! world frame of its reset pose (all hinges at q = 0). The shared core builds and runs any of
//! them; `robots.rs` holds the four of PyBullet's locomotion suite.

use crate::EnvSpec;

/// How the torso is attached to the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Root {
    /// Slides along x and z and pitches about y (MJCF `ignorex`/`ignorez`/`ignorey`), about the
    /// root-joint origin `origin`, which moves with the torso.
    Planar { origin: [f32; 3] },
    /// Six free DoFs; the torso's body frame starts at `origin`.
    Free { origin: [f32; 3] },
}

impl Root {
    /// The root-joint origin at reset: the torso's body frame.
    pub fn origin(&self) -> [f32; 3] {
        match *self {
            Root::Planar { origin } | Root::Free { origin } => origin,
        }
    }
}

/// A collision shape, in world coordinates at the reset pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Capsule { from: [f32; 3], to: [f32; 3], radius: f32 },
    Sphere { center: [f32; 3], radius: f32 },
}

/// A torque-controlled hinge between a link and its parent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hinge {
    /// PyBullet's joint name.
    pub name: &'static str,
    /// World position at the reset pose.
    pub anchor: [f32; 3],
    /// World direction at the reset pose; q turns about its unit vector. Its length matters as
    /// it does in Bullet: a torque accelerates q 1/|axis|² times as much (the Ant's ankles).
    pub axis: [f32; 3],
    /// Joint range [lo, hi] in radians.
    pub range: [f32; 2],
    /// Torque = robot power · this · clip(a, −1, 1).
    pub power_coef: f32,
}

/// One rigid part of the robot. PyBullet's mass properties, not rapier's from the shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    pub name: &'static str,
    /// Index of the parent link in [`Robot::links`]; unused for the torso (index 0).
    pub parent: usize,
    /// None: welded to the parent (the Ant's hip stubs), or the torso.
    pub hinge: Option<Hinge>,
    pub shapes: Vec<Shape>,
    pub mass: f32,
    /// Centre of mass, world coordinates at the reset pose.
    pub com: [f32; 3],
    /// Principal moments about the COM, along the world axes at the reset pose.
    pub inertia: [f32; 3],
}

/// When the robot counts as alive (+1, else −1): all of these hold.
#[derive(Debug, Clone, PartialEq)]
pub struct AliveRule {
    /// The torso COM is above this height.
    pub min_z: f32,
    /// |pitch| is below this.
    pub max_abs_pitch: f32,
    /// None of these entries of [`Robot::feet`] touches the ground (HalfCheetah's shins and thighs).
    pub forbidden_contacts: Vec<usize>,
}

/// A walking robot of PyBullet's locomotion suite.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub spec: EnvSpec,
    pub root: Root,
    /// The torso first; every hinged link in action order after its parent.
    pub links: Vec<Link>,
    /// PyBullet's `power`: scales every hinge's `power_coef`.
    pub power: f32,
    /// Links whose ground contact the observation reports, in its order.
    pub feet: Vec<usize>,
    /// Friction of the robot's shapes (multiplied by the ground's 0.8).
    pub friction: f32,
    pub alive: AliveRule,
    /// Whether alive < 0 ends the episode (HalfCheetah: never).
    pub terminates: bool,
}

impl Robot {
    /// The hinges in action order.
    pub fn hinges(&self) -> impl Iterator<Item = &Hinge> {
        self.links.iter().filter_map(|link| link.hinge.as_ref())
    }

    /// The observation length PyBullet's `calc_state` gives this robot.
    pub fn obs_dim(&self) -> usize {
        8 + 2 * self.hinges().count() + self.feet.len()
    }

    /// PyBullet's `parts` count: every link COM, every hinge anchor (a zero-mass dummy link),
    /// the three planar-root dummies, and the floor [M].
    pub fn parts_count(&self) -> usize {
        let root_dummies = match self.root {
            Root::Planar { .. } => 3,
            Root::Free { .. } => 0,
        };
        self.links.len() + self.hinges().count() + root_dummies + 1
    }
}
