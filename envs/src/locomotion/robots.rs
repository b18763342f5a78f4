//! PyBullet 3.2.7's four walkers as data (`../shared/ENVS.md` §1 "Per robot", from
//! `robot_locomotors.py` and `pybullet_data/mjcf/*.xml`). Masses and inertias are PyBullet's
//! [M] (mass 1000·volume, box inertia of the margin-grown AABB), not the MJCF's.

use super::robot::{AliveRule, Hinge, Link, Robot, Root, Shape};
use crate::EnvSpec;

const MAX_EPISODE_STEPS: usize = 1000;
/// PyBullet's default `power_coef` for every joint not overridden.
const DEFAULT_POWER_COEF: f32 = 100.0;
/// The ground's friction is 0.8; MJCF geoms default to 0.8 as well (Ant: 1.5).
const DEFAULT_FRICTION: f32 = 0.8;
const Y_DOWN: [f32; 3] = [0.0, -1.0, 0.0];
const Y_UP: [f32; 3] = [0.0, 1.0, 0.0];

/// The robot registered as `name`, if it is one of the four.
pub fn by_name(name: &str) -> Option<Robot> {
    [hopper, walker2d, half_cheetah, ant]
        .into_iter()
        .map(|build| build())
        .find(|robot| robot.spec.name == name)
}

fn spec(name: &'static str, obs_dim: usize, act_dim: usize) -> EnvSpec {
    EnvSpec { name, obs_dim, act_dim, max_episode_steps: MAX_EPISODE_STEPS }
}

fn capsule(from: [f32; 3], to: [f32; 3], radius: f32) -> Shape {
    Shape::Capsule { from, to, radius }
}

fn hinge(name: &'static str, anchor: [f32; 3], axis: [f32; 3], range: [f32; 2], power_coef: f32) -> Hinge {
    Hinge { name, anchor, axis, range, power_coef }
}

/// The Hopper's and Walker2D's torso: a vertical capsule, its COM 1.25 m up; the root joint is
/// at the world origin (hopper.xml uses global coordinates).
fn planar_walker_torso() -> Link {
    Link {
        name: "torso",
        parent: 0,
        hinge: None,
        shapes: vec![capsule([0.0, 0.0, 1.45], [0.0, 0.0, 1.05], 0.05)],
        mass: 3.6652,
        com: [0.0, 0.0, 1.25],
        inertia: [0.11264, 0.11264, 0.01979],
    }
}

/// The foot of a Hopper-style leg: its capsule, mass, inertia and power coefficient.
struct Foot {
    from_x: f32,
    to_x: f32,
    mass: f32,
    inertia: [f32; 3],
    power_coef: f32,
}

/// Thigh, leg and foot of a Hopper-style leg hanging from the torso (link 0); `suffix` names
/// the Walker2D's left leg. The parents are the links right before, starting at `first`.
fn planar_leg(first: usize, suffix: &'static [&'static str; 6], foot: Foot) -> [Link; 3] {
    let [thigh, thigh_joint, leg, leg_joint, foot_name, foot_joint] = *suffix;
    let knee_range = [-150f32.to_radians(), 0.0];
    [
        Link {
            name: thigh,
            parent: 0,
            hinge: Some(hinge(thigh_joint, [0.0, 0.0, 1.05], Y_DOWN, knee_range, DEFAULT_POWER_COEF)),
            shapes: vec![capsule([0.0, 0.0, 1.05], [0.0, 0.0, 0.6], 0.05)],
            mass: 4.0579,
            com: [0.0, 0.0, 0.825],
            inertia: [0.14517, 0.14517, 0.02191],
        },
        Link {
            name: leg,
            parent: first,
            hinge: Some(hinge(leg_joint, [0.0, 0.0, 0.6], Y_DOWN, knee_range, DEFAULT_POWER_COEF)),
            shapes: vec![capsule([0.0, 0.0, 0.6], [0.0, 0.0, 0.1], 0.04)],
            mass: 2.7814,
            com: [0.0, 0.0, 0.35],
            inertia: [0.1069, 0.1069, 0.01187],
        },
        Link {
            name: foot_name,
            parent: first + 1,
            hinge: Some(hinge(
                foot_joint,
                [0.0, 0.0, 0.1],
                Y_DOWN,
                [-45f32.to_radians(), 45f32.to_radians()],
                foot.power_coef,
            )),
            shapes: vec![capsule([foot.from_x, 0.0, 0.1], [foot.to_x, 0.0, 0.1], 0.06)],
            mass: foot.mass,
            com: [0.5 * (foot.from_x + foot.to_x), 0.0, 0.1],
            inertia: foot.inertia,
        },
    ]
}

const RIGHT_LEG: [&str; 6] = ["thigh", "thigh_joint", "leg", "leg_joint", "foot", "foot_joint"];
const LEFT_LEG: [&str; 6] =
    ["thigh_left", "thigh_left_joint", "leg_left", "leg_left_joint", "foot_left", "foot_left_joint"];

/// The Hopper and Walker2D stay alive above 0.8 m with |pitch| < 1.
fn planar_walker_alive() -> AliveRule {
    AliveRule { min_z: 0.8, max_abs_pitch: 1.0, forbidden_contacts: vec![] }
}

/// `HopperBulletEnv-v0`: one leg, 3 actions, power 0.75 (75 N·m).
pub fn hopper() -> Robot {
    let foot = Foot {
        from_x: -0.13,
        to_x: 0.26,
        mass: 5.3156,
        inertia: [0.03544, 0.17191, 0.17191],
        power_coef: 100.0,
    };
    let mut links = vec![planar_walker_torso()];
    links.extend(planar_leg(1, &RIGHT_LEG, foot));
    Robot {
        spec: spec("hopper", 15, 3),
        root: Root::Planar { origin: [0.0; 3] },
        links,
        power: 0.75,
        feet: vec![3],
        friction: DEFAULT_FRICTION,
        alive: planar_walker_alive(),
        terminates: true,
    }
}

/// `Walker2DBulletEnv-v0`: two Hopper legs with shorter feet, 6 actions, power 0.40; the feet
/// have power_coef 30 (40/40/12 N·m).
pub fn walker2d() -> Robot {
    let foot = || Foot {
        from_x: 0.0,
        to_x: 0.2,
        mass: 3.1667,
        inertia: [0.02111, 0.05278, 0.05278],
        power_coef: 30.0,
    };
    let mut links = vec![planar_walker_torso()];
    links.extend(planar_leg(1, &RIGHT_LEG, foot()));
    links.extend(planar_leg(4, &LEFT_LEG, foot()));
    Robot {
        spec: spec("walker2d", 22, 6),
        root: Root::Planar { origin: [0.0; 3] },
        links,
        power: 0.40,
        feet: vec![3, 6],
        friction: DEFAULT_FRICTION,
        alive: planar_walker_alive(),
        terminates: true,
    }
}

/// `HalfCheetahBulletEnv-v0`: a planar torso with two three-link legs, 6 actions, power 0.9.
/// Every leg link's COM is at its hinge (PyBullet puts it at the body origin for geoms placed
/// by `pos`/`axisangle`); endpoints are PyBullet's AABB-checked ones.
pub fn half_cheetah() -> Robot {
    let r = 0.046;
    let leg = |name, parent, anchor: [f32; 3], range, power_coef, from, to, mass, inertia| Link {
        name,
        parent,
        hinge: Some(hinge(name, anchor, Y_UP, range, power_coef)),
        shapes: vec![capsule(from, to, r)],
        mass,
        com: anchor,
        inertia,
    };
    let links = vec![
        Link {
            name: "torso",
            parent: 0,
            hinge: None,
            shapes: vec![
                capsule([-0.5, 0.0, 0.7], [0.5, 0.0, 0.7], r),
                capsule([0.4854, 0.0, 0.7033], [0.7146, 0.0, 0.8967], r),
            ],
            mass: 9.4573,
            com: [0.0, 0.0, 0.7],
            inertia: [0.11851, 1.56463, 1.49276],
        },
        leg(
            "bthigh",
            0,
            [-0.5, 0.0, 0.7],
            [-0.52, 1.05],
            120.0,
            [-0.4887, 0.0, 0.6847],
            [-0.3113, 0.0, 0.4553],
            2.3355,
            [0.02665, 0.04329, 0.01993],
        ),
        leg(
            "bshin",
            1,
            [-0.34, 0.0, 0.45],
            [-0.785, 0.785],
            90.0,
            [-0.3455, 0.0, 0.4465],
            [-0.6145, 0.0, 0.3135],
            2.4020,
            [0.01483, 0.04393, 0.03248],
        ),
        leg(
            "bfoot",
            2,
            [-0.62, 0.0, 0.31],
            [-0.4, 0.785],
            60.0,
            [-0.5649, 0.0, 0.1224],
            [-0.6151, 0.0, 0.3036],
            10.0,
            [0.07928, 0.09446, 0.02929],
        ),
        leg(
            "fthigh",
            0,
            [0.5, 0.0, 0.7],
            [-1.5, 0.8],
            140.0,
            [0.3639, 0.0, 0.4646],
            [0.4961, 0.0, 0.6954],
            2.1760,
            [0.02457, 0.03508, 0.01358],
        ),
        leg(
            "fshin",
            4,
            [0.36, 0.0, 0.46],
            [-1.2, 1.1],
            60.0,
            [0.4849, 0.0, 0.2825],
            [0.3651, 0.0, 0.4575],
            1.8170,
            [0.01517, 0.02317, 0.01056],
        ),
        leg(
            "ffoot",
            5,
            [0.49, 0.0, 0.28],
            [-3.1, -0.3],
            30.0,
            [0.5745, 0.0, 0.1522],
            [0.4955, 0.0, 0.2678],
            10.0,
            [0.05643, 0.08506, 0.04274],
        ),
    ];
    Robot {
        spec: spec("half_cheetah", 26, 6),
        root: Root::Planar { origin: [0.0, 0.0, 0.7] },
        links,
        power: 0.9,
        // Observation order: ffoot, fshin, fthigh, bfoot, bshin, bthigh.
        feet: vec![6, 5, 4, 3, 2, 1],
        friction: DEFAULT_FRICTION,
        // Alive while |pitch| < 1 and neither shin nor thigh touches the ground.
        alive: AliveRule {
            min_z: f32::NEG_INFINITY,
            max_abs_pitch: 1.0,
            forbidden_contacts: vec![1, 2, 4, 5],
        },
        terminates: false,
    }
}

/// `AntBulletEnv-v0`: a free sphere torso with four two-hinge legs, 8 actions, power 2.5
/// (250 N·m), alive above 0.26 m. Legs 1–4 point along (1,1), (−1,1), (−1,−1), (1,−1).
pub fn ant() -> Robot {
    const Z: f32 = 0.75;
    const R: f32 = 0.08;
    const STUB_MASS: f32 = 7.8316;
    const STUB_INERTIA: [f32; 3] = [0.16394, 0.16394, 0.2527];
    let (ankle_lo, ankle_hi) = (30f32.to_radians(), 100f32.to_radians());
    let legs: [(f32, f32, [f32; 3], [f32; 2]); 4] = [
        (1.0, 1.0, [-1.0, 1.0, 0.0], [ankle_lo, ankle_hi]),
        (-1.0, 1.0, [1.0, 1.0, 0.0], [-ankle_hi, -ankle_lo]),
        (-1.0, -1.0, [-1.0, 1.0, 0.0], [-ankle_hi, -ankle_lo]),
        (1.0, -1.0, [1.0, 1.0, 0.0], [ankle_lo, ankle_hi]),
    ];
    const NAMES: [[&str; 5]; 4] = [
        ["front_left_leg", "aux_1", "hip_1", "front_left_foot", "ankle_1"],
        ["front_right_leg", "aux_2", "hip_2", "front_right_foot", "ankle_2"],
        ["left_back_leg", "aux_3", "hip_3", "left_back_foot", "ankle_3"],
        ["right_back_leg", "aux_4", "hip_4", "right_back_foot", "ankle_4"],
    ];
    let mut links = vec![Link {
        name: "torso",
        parent: 0,
        hinge: None,
        shapes: vec![Shape::Sphere { center: [0.0, 0.0, Z], radius: 0.25 }],
        mass: 65.4498,
        com: [0.0, 0.0, Z],
        inertia: [1.63625; 3],
    }];
    let mut feet = Vec::new();
    for ((dx, dy, ankle_axis, ankle_range), [stub, aux, hip, foot, ankle]) in legs.into_iter().zip(NAMES) {
        let at = |s: f32| [s * dx, s * dy, Z];
        let stub_index = links.len();
        links.push(Link {
            name: stub,
            parent: 0,
            hinge: None,
            shapes: vec![capsule(at(0.0), at(0.2), R)],
            mass: STUB_MASS,
            com: at(0.1),
            inertia: STUB_INERTIA,
        });
        links.push(Link {
            name: aux,
            parent: stub_index,
            hinge: Some(hinge(
                hip,
                at(0.2),
                [0.0, 0.0, 1.0],
                [-40f32.to_radians(), 40f32.to_radians()],
                DEFAULT_POWER_COEF,
            )),
            shapes: vec![capsule(at(0.2), at(0.4), R)],
            mass: STUB_MASS,
            com: at(0.3),
            inertia: STUB_INERTIA,
        });
        feet.push(links.len());
        links.push(Link {
            name: foot,
            parent: stub_index + 1,
            hinge: Some(hinge(ankle, at(0.4), ankle_axis, ankle_range, DEFAULT_POWER_COEF)),
            shapes: vec![capsule(at(0.4), at(0.8), R)],
            mass: 13.5184,
            com: at(0.6),
            inertia: [0.52632, 0.52632, 0.92286],
        });
    }
    Robot {
        spec: spec("ant", 28, 8),
        root: Root::Free { origin: [0.0, 0.0, Z] },
        links,
        power: 2.5,
        feet,
        friction: 1.5,
        alive: AliveRule { min_z: 0.26, max_abs_pitch: f32::INFINITY, forbidden_contacts: vec![] },
        terminates: true,
    }
}
