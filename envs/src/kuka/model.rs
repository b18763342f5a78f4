//! The Kuka scene as data, and the rapier world built from it: the iiwa arm with its WSG50-like
//! gripper (`kuka_iiwa/kuka_with_gripper2.sdf`), the table, the tray and the block, with the
//! numbers PyBullet 3.2.7 reports for them (`getJointInfo`, `getDynamicsInfo`) and simple shapes
//! in place of the meshes. It builds and describes; it does not step or control.

use rapier3d::prelude::*;

/// PyBullet's link index of the end effector the IK drives (`lbr_iiwa_link_7`) and of the
/// gripper whose pose the observation reports (the gripper's `base_link`).
pub(super) const END_EFFECTOR_LINK: usize = 6;
pub(super) const GRIPPER_LINK: usize = 7;
/// Number of PyBullet links (joints) of the arm-with-gripper, fixed joints included.
pub(super) const LINK_COUNT: usize = 14;

/// How a link hangs from its parent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum JointKind {
    /// A hinge about `axis` (in the child link's frame), limited to `limits` if any.
    Revolute {
        axis: [f32; 3],
        limits: Option<[f32; 2]>,
    },
    Fixed,
}

/// A collision shape in its link's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum ShapeSpec {
    Cuboid {
        center: [f32; 3],
        half: [f32; 3],
    },
    Capsule {
        a: [f32; 3],
        b: [f32; 3],
        radius: f32,
    },
    /// A cylinder along the link's z axis.
    CylinderZ {
        center: [f32; 3],
        half_height: f32,
        radius: f32,
    },
    /// A prism: the convex outline in the link's x–z plane, extruded over `y`; `mirror` flips x
    /// (the right finger's parts are the left's mirror images [M], as near as the meshes go).
    Prism {
        outline: &'static [[f32; 2]],
        y: [f32; 2],
        mirror: bool,
    },
}

/// One PyBullet link: its joint to the parent, mass properties (COM frame axis-aligned with the
/// link frame, as every inertial frame of this model is), friction and shapes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LinkSpec {
    /// PyBullet link index of the parent, `None` for the fixed base (`lbr_iiwa_link_0`).
    pub parent: Option<usize>,
    pub joint: JointKind,
    /// Joint frame in the parent's link frame at q = 0: PyBullet's parent-COM-frame joint
    /// position plus the parent's COM offset, and `getJointInfo`'s `parentFrameOrn` (x, y, z, w),
    /// which is the inverse of the parent-to-child turn [M] (see [`joint_rotation`]).
    pub origin: [f32; 3],
    pub rotation: [f32; 4],
    pub com: [f32; 3],
    pub mass: f32,
    /// Principal moments about the COM [M]: PyBullet ignores the SDF's inertia tensors and uses
    /// the box inertia of each collision shape's bounding box, which `getDynamicsInfo` reports.
    pub inertia: [f32; 3],
    pub friction: f32,
    pub shapes: &'static [ShapeSpec],
}

// The SDF's poses carry roll 1.5708 and yaw −3.14159, so PyBullet's joint frames are a hair off
// the exact right angles; these are its quaternions.
const RX_HALF_PI: [f32; 4] = [-0.707_108_1, 0.0, 0.0, 0.707_105_5];
const QUARTER_TURN_A: [f32; 4] = [-9.381_874e-7, 0.707_108_1, 0.707_105_5, 9.381_839e-7];
const QUARTER_TURN_B: [f32; 4] = [-9.381_874e-7, 0.707_108_1, 0.707_105_5, -9.381_839e-7];
const QUARTER_TURN_C: [f32; 4] = [9.381_874e-7, 0.707_108_1, 0.707_105_5, 9.381_839e-7];
const IDENTITY: [f32; 4] = [0.0, 0.0, 0.0, 1.0];

/// Arm link limits (rad), as `kuka_iiwa/model.urdf` and the SDF give them.
const LIMIT_A: [f32; 2] = [-2.96706, 2.96706];
const LIMIT_B: [f32; 2] = [-2.0944, 2.0944];
const LIMIT_WRIST: [f32; 2] = [-3.05433, 3.05433];
const ARM_FRICTION: f32 = 0.5;
/// The finger bases, tips and the right finger carry `<lateral_friction>0.8` in the SDF.
const FINGER_FRICTION: f32 = 0.8;
const Z_AXIS: [f32; 3] = [0.0, 0.0, 1.0];
const Y_AXIS: [f32; 3] = [0.0, 1.0, 0.0];

const fn arm(axis_limits: [f32; 2]) -> JointKind {
    JointKind::Revolute { axis: Z_AXIS, limits: Some(axis_limits) }
}

// [M] The arm meshes (`link_{1..7}.stl`, convex hulls in Bullet) become capsules and a cylinder
// fitted to their bounding boxes in the link frame. Only the gripper ever comes near the block or
// the tray, so their exact form does not show in the env's numbers.
const LINK1_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, 0.0, 0.0755], b: [0.0, 0.0, 0.2025], radius: 0.0855 }];
const LINK2_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, 0.0, 0.03], b: [0.0, 0.12, 0.03], radius: 0.085 }];
const LINK3_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, 0.0, 0.058], b: [0.0, 0.0, 0.215], radius: 0.068 }];
const LINK4_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, 0.0, 0.023], b: [0.0, 0.1165, 0.023], radius: 0.068 }];
const LINK5_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, 0.0, 0.058], b: [0.0, 0.0, 0.199], radius: 0.068 }];
const LINK6_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Capsule { a: [0.0, -0.016, 0.0], b: [0.0, 0.011, 0.0], radius: 0.07 }];
/// The flange `link_7.stl`: a disc of radius 0.052 from z = −0.01 to 0.045 in its frame.
const FLANGE_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::CylinderZ { center: [0.0, 0.0, 0.0175], half_height: 0.0275, radius: 0.052 }];
/// The SDF's own boxes.
const GRIPPER_BASE_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Cuboid { center: [0.0; 3], half: [0.025, 0.025, 0.05] }];
const FINGER_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Cuboid { center: [0.0, 0.0, 0.04], half: [0.005, 0.005, 0.04] }];
/// [M] `finger_base_left.stl` and `finger_tip_left.stl` as prisms over their x–z outlines
/// (the convex hulls of the mesh vertices, thinned to a few corners).
const FINGER_BASE_OUTLINE: &[[f32; 2]] = &[
    [-0.0264, 0.0213],
    [-0.0257, 0.0179],
    [-0.0014, -0.0042],
    [0.0017, -0.0054],
    [0.0074, -0.003],
    [0.0087, 0.0008],
    [0.0111, 0.0317],
    [0.0117, 0.0487],
    [0.0106, 0.0617],
    [0.0084, 0.0682],
    [-0.0082, 0.0708],
    [-0.0117, 0.0704],
    [-0.019, 0.0511],
    [-0.0224, 0.0402],
];
const FINGER_BASE_Y: [f32; 2] = [-0.0127, 0.009];
const FINGER_TIP_OUTLINE: &[[f32; 2]] = &[
    [-0.0168, 0.0002],
    [0.006, 0.0009],
    [0.0067, 0.0083],
    [0.0055, 0.0509],
    [0.0038, 0.0514],
    [-0.0026, 0.0485],
    [-0.0091, 0.0311],
    [-0.0145, 0.0144],
];
const FINGER_TIP_Y: [f32; 2] = [-0.0117, 0.0072];
const LEFT_FINGER_BASE_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Prism { outline: FINGER_BASE_OUTLINE, y: FINGER_BASE_Y, mirror: false }];
const RIGHT_FINGER_BASE_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Prism { outline: FINGER_BASE_OUTLINE, y: FINGER_BASE_Y, mirror: true }];
const LEFT_TIP_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Prism { outline: FINGER_TIP_OUTLINE, y: FINGER_TIP_Y, mirror: false }];
const RIGHT_TIP_SHAPES: &[ShapeSpec] =
    &[ShapeSpec::Prism { outline: FINGER_TIP_OUTLINE, y: FINGER_TIP_Y, mirror: true }];

/// The fixed base `lbr_iiwa_link_0`: its frame is the world frame (PyBullet puts its COM, 0.1 m
/// behind and 0.07 m above the frame, at (−0.1, 0, 0.07)); `link_0.stl` as a cylinder.
pub(super) const BASE_SHAPE: ShapeSpec =
    ShapeSpec::CylinderZ { center: [0.0, 0.0, 0.07875], half_height: 0.07875, radius: 0.122 };

/// PyBullet's links 0–13 of `kuka_with_gripper2.sdf`, in its order.
pub(super) const LINKS: [LinkSpec; LINK_COUNT] = [
    // 0: J0 → lbr_iiwa_link_1
    LinkSpec {
        parent: None,
        joint: arm(LIMIT_A),
        origin: [0.0, 0.0, 0.1575],
        rotation: IDENTITY,
        com: [0.0, -0.03, 0.12],
        mass: 4.0,
        inertia: [0.045_087_22, 0.041_244_89, 0.024_743_53],
        friction: ARM_FRICTION,
        shapes: LINK1_SHAPES,
    },
    // 1: J1 → lbr_iiwa_link_2
    LinkSpec {
        parent: Some(0),
        joint: arm(LIMIT_B),
        origin: [0.0, 0.0, 0.2025],
        rotation: QUARTER_TURN_A,
        com: [0.0003, 0.059, 0.042],
        mass: 4.0,
        inertia: [0.043_426_2, 0.024_604_54, 0.039_651_99],
        friction: ARM_FRICTION,
        shapes: LINK2_SHAPES,
    },
    // 2: J2 → lbr_iiwa_link_3
    LinkSpec {
        parent: Some(1),
        joint: arm(LIMIT_A),
        origin: [0.0, 0.2045, -7.511_704e-7],
        rotation: QUARTER_TURN_B,
        com: [0.0, 0.03, 0.13],
        mass: 3.0,
        inertia: [0.031_295_26, 0.027_442_12, 0.013_940_92],
        friction: ARM_FRICTION,
        shapes: LINK3_SHAPES,
    },
    // 3: J3 → lbr_iiwa_link_4
    LinkSpec {
        parent: Some(2),
        joint: arm(LIMIT_B),
        origin: [0.0, 0.0, 0.2155],
        rotation: RX_HALF_PI,
        com: [0.0, 0.067, 0.034],
        mass: 2.7,
        inertia: [0.023_023_96, 0.012_545_83, 0.019_568_59],
        friction: ARM_FRICTION,
        shapes: LINK4_SHAPES,
    },
    // 4: J4 → lbr_iiwa_link_5
    LinkSpec {
        parent: Some(3),
        joint: arm(LIMIT_A),
        origin: [0.0, 0.1845, -6.777_063e-7],
        rotation: QUARTER_TURN_C,
        com: [0.0001, 0.021, 0.076],
        mass: 1.7,
        inertia: [0.015_586_36, 0.014_214_06, 0.007_102_845],
        friction: ARM_FRICTION,
        shapes: LINK5_SHAPES,
    },
    // 5: J5 → lbr_iiwa_link_6
    LinkSpec {
        parent: Some(4),
        joint: arm(LIMIT_B),
        origin: [0.0, 0.0, 0.2155],
        rotation: RX_HALF_PI,
        com: [0.0, 0.0006, 0.0004],
        mass: 1.8,
        inertia: [0.007_605_495, 0.005_966_667, 0.007_378_634],
        friction: ARM_FRICTION,
        shapes: LINK6_SHAPES,
    },
    // 6: J6 → lbr_iiwa_link_7 (the IK's end effector)
    LinkSpec {
        parent: Some(5),
        joint: arm(LIMIT_WRIST),
        origin: [0.0, 0.081, -2.975_296e-7],
        rotation: QUARTER_TURN_B,
        com: [0.0, 0.0, 0.02],
        mass: 1.3,
        inertia: [0.001_704_108, 0.001_714_292, 0.002_614_398],
        friction: ARM_FRICTION,
        shapes: FLANGE_SHAPES,
    },
    // 7: gripper_to_arm → base_link (continuous: no limit)
    LinkSpec {
        parent: Some(6),
        joint: JointKind::Revolute { axis: Z_AXIS, limits: None },
        origin: [0.0, 0.0, 0.044],
        rotation: IDENTITY,
        com: [0.0, 0.0, 0.0],
        mass: 0.2,
        inertia: [0.000_208_333_3, 0.000_208_333_3, 8.333_333e-5],
        friction: ARM_FRICTION,
        shapes: GRIPPER_BASE_SHAPES,
    },
    // 8: base_left_finger_joint → left_finger ([−10.4, 10.01]: never reached, left out)
    LinkSpec {
        parent: Some(7),
        joint: JointKind::Revolute { axis: Y_AXIS, limits: None },
        origin: [0.0, 0.024, 0.045],
        rotation: [0.0, 0.024_997_4, 0.0, 0.999_687_5],
        com: [0.0, 0.0, 0.04],
        mass: 0.2,
        inertia: [0.000_108_333_3, 0.000_108_333_3, 3.333_333e-6],
        friction: ARM_FRICTION,
        shapes: FINGER_SHAPES,
    },
    // 9: left_finger_base_joint (fixed) → left_finger_base
    LinkSpec {
        parent: Some(8),
        joint: JointKind::Fixed,
        origin: [-0.000_995_417_8, 0.0, 0.080_149_92],
        rotation: [0.0, 0.124_674_7, 0.0, 0.992_197_7],
        com: [-0.003, 0.0, 0.04],
        mass: 0.2,
        inertia: [0.000_125_324_4, 0.000_144_963_9, 4.522_414e-5],
        friction: FINGER_FRICTION,
        shapes: LEFT_FINGER_BASE_SHAPES,
    },
    // 10: left_base_tip_joint → left_finger_tip
    LinkSpec {
        parent: Some(9),
        joint: JointKind::Revolute { axis: Y_AXIS, limits: None },
        origin: [0.003_401_165, 0.0, 0.061_752_99],
        rotation: [0.0, -0.247_404, 0.0, 0.968_912_4],
        com: [-0.005, 0.0, 0.026],
        mass: 0.2,
        inertia: [6.514_748e-5, 6.937_578e-5, 2.491_199e-5],
        friction: FINGER_FRICTION,
        shapes: LEFT_TIP_SHAPES,
    },
    // 11: base_right_finger_joint → right_finger
    LinkSpec {
        parent: Some(7),
        joint: JointKind::Revolute { axis: Y_AXIS, limits: None },
        origin: [0.0, 0.024, 0.045],
        rotation: [0.0, -0.024_997_4, 0.0, 0.999_687_5],
        com: [0.0, 0.0, 0.04],
        mass: 0.2,
        inertia: [0.000_108_333_3, 0.000_108_333_3, 3.333_333e-6],
        friction: FINGER_FRICTION,
        shapes: FINGER_SHAPES,
    },
    // 12: right_finger_base_joint (fixed) → right_finger_base
    LinkSpec {
        parent: Some(11),
        joint: JointKind::Fixed,
        origin: [0.000_995_417_8, 0.0, 0.080_149_92],
        rotation: [0.0, -0.124_674_7, 0.0, 0.992_197_7],
        com: [0.003, 0.0, 0.04],
        mass: 0.2,
        inertia: [0.000_125_324_4, 0.000_144_963_9, 4.522_414e-5],
        friction: FINGER_FRICTION,
        shapes: RIGHT_FINGER_BASE_SHAPES,
    },
    // 13: right_base_tip_joint → right_finger_tip
    LinkSpec {
        parent: Some(12),
        joint: JointKind::Revolute { axis: Y_AXIS, limits: None },
        origin: [-0.003_401_165, 0.0, 0.061_752_99],
        rotation: [0.0, 0.247_404, 0.0, 0.968_912_4],
        com: [0.005, 0.0, 0.026],
        mass: 0.2,
        inertia: [6.514_748e-5, 6.937_578e-5, 2.491_199e-5],
        friction: FINGER_FRICTION,
        shapes: RIGHT_TIP_SHAPES,
    },
];

/// The tray (`tray/tray.urdf`: `tray_textured4.obj` at scale 0.5, friction 0.5) at
/// (0.64, 0.075, −0.19), turned 180° about z. The mesh is six boxes, which Bullet hulls one by
/// one: a floor, four walls sloping outwards at 57° from the horizontal and a fifth, parallel to
/// the far wall, 0.125 m inside it. Here each is a box fitted to its 8 vertices [M] (the walls
/// are trapezoids, the boxes as long as their top edges).
pub(super) const TRAY_POSITION: [f32; 3] = [0.64, 0.075, -0.19];
/// Bullet's hulls carry the URDF importer's 1 mm collision margin, which the boxes add to their
/// half extents: the block then rests 1 mm higher, at z = −0.175 as in PyBullet [M].
const TRAY_MARGIN: f32 = 0.001;
pub(super) const TRAY_FRICTION: f32 = 0.5;
/// A tray piece in the tray's frame: centre, half extents along (slope, length, thickness) and
/// which way it slopes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TrayPiece {
    pub center: [f32; 3],
    pub half: [f32; 3],
    pub slope: TraySlope,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum TraySlope {
    /// The floor: half extents along x, y, z.
    Flat,
    /// A wall along y, rising at `degrees` from +x towards +z in the x–z plane.
    AlongY { degrees: f32 },
    /// A wall along x, rising at `degrees` from +y towards +z in the y–z plane.
    AlongX { degrees: f32 },
}

pub(super) const TRAY_PIECES: [TrayPiece; 6] = [
    TrayPiece { center: [0.0, 0.012_81, 0.0], half: [0.208_78, 0.2205, 0.004_97], slope: TraySlope::Flat },
    TrayPiece {
        center: [0.249_94, 0.011_27, 0.064_84],
        half: [0.078_18, 0.301_59, 0.005_28],
        slope: TraySlope::AlongY { degrees: 57.08 },
    },
    TrayPiece {
        center: [-0.249_94, 0.013_59, 0.064_79],
        half: [0.078_38, 0.302_22, 0.005_28],
        slope: TraySlope::AlongY { degrees: 122.9 },
    },
    TrayPiece {
        center: [-0.1249, 0.011_18, 0.064_83],
        half: [0.077_97, 0.300_64, 0.005_33],
        slope: TraySlope::AlongY { degrees: 122.9 },
    },
    TrayPiece {
        center: [0.0, 0.2753, 0.0649],
        half: [0.075_13, 0.29, 0.005_11],
        slope: TraySlope::AlongX { degrees: 57.06 },
    },
    TrayPiece {
        center: [0.0, -0.249_95, 0.064_79],
        half: [0.075_21, 0.29, 0.005_07],
        slope: TraySlope::AlongX { degrees: 122.9 },
    },
];

/// `table/table.urdf` at (0.5, 0, −0.82): its one collision box, 1.5 × 1 × 0.05 at z + 0.6.
pub(super) const TABLE_CENTER: [f32; 3] = [0.5, 0.0, -0.22];
pub(super) const TABLE_HALF: [f32; 3] = [0.75, 0.5, 0.025];
pub(super) const TABLE_FRICTION: f32 = 1.0;
/// `plane.urdf` at z = −1: a 200 × 200 × 10 box under it.
pub(super) const PLANE_Z: f32 = -1.0;
pub(super) const PLANE_FRICTION: f32 = 1.0;
/// `block.urdf`: a 0.10 × 0.018 × 0.018 box of 0.02 kg, friction 1 (its spinning friction 0.001
/// has no rapier counterpart [M]), box inertia (PyBullet ignores the URDF's 1, 1, 1).
pub(super) const BLOCK_HALF: [f32; 3] = [0.05, 0.009, 0.009];
pub(super) const BLOCK_MASS: f32 = 0.02;
pub(super) const BLOCK_INERTIA: [f32; 3] = [1.08e-6, 1.720_667e-5, 1.720_667e-5];
pub(super) const BLOCK_FRICTION: f32 = 1.0;

/// Collision groups: the robot touches the block and the tray (never itself: PyBullet's
/// `loadSDF` leaves self-collision off); the block touches everything.
pub(super) const ROBOT_GROUP: Group = Group::GROUP_1;
pub(super) const BLOCK_GROUP: Group = Group::GROUP_2;
pub(super) const STATIC_GROUP: Group = Group::GROUP_3;

pub(super) fn vector(v: [f32; 3]) -> Vector {
    Vector::from_array(v)
}

pub(super) fn rotation(q: [f32; 4]) -> Rotation {
    Rotation::from_xyzw(q[0], q[1], q[2], q[3]).normalize()
}

/// The turn from the parent's link frame to the child's at q = 0. `getJointInfo` reports it
/// inverted: PyBullet's own link poses at q = 0 (`getLinkState`) compose the inverses, e.g. the
/// left finger's SDF pitch −0.05 shows as +0.025 in the quaternion's y [M].
pub(super) fn joint_rotation(link: &LinkSpec) -> Rotation {
    rotation(link.rotation).inverse()
}

/// The rapier shape of `spec` and its pose in the link frame.
pub(super) fn shape(spec: &ShapeSpec) -> (SharedShape, Pose) {
    match *spec {
        ShapeSpec::Cuboid { center, half } => {
            (SharedShape::cuboid(half[0], half[1], half[2]), Pose::from_translation(vector(center)))
        }
        ShapeSpec::Capsule { a, b, radius } => {
            (SharedShape::capsule(vector(a), vector(b), radius), Pose::IDENTITY)
        }
        ShapeSpec::CylinderZ { center, half_height, radius } => (
            SharedShape::cylinder(half_height, radius),
            // Parry's cylinders stand along y.
            Pose::from_parts(vector(center), Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)),
        ),
        ShapeSpec::Prism { outline, y, mirror } => {
            let sign = if mirror { -1.0 } else { 1.0 };
            let points: Vec<Vector> =
                outline.iter().flat_map(|&[x, z]| y.map(|y| Vector::new(sign * x, y, z))).collect();
            (SharedShape::convex_hull(&points).expect("a prism outline spans a solid"), Pose::IDENTITY)
        }
    }
}

/// The tray piece's box and pose in the world.
pub(super) fn tray_piece(piece: &TrayPiece) -> (SharedShape, Pose) {
    let [hx, hy, hz] = piece.half.map(|half| half + TRAY_MARGIN);
    let (shape, local_rotation) = match piece.slope {
        TraySlope::Flat => (SharedShape::cuboid(hx, hy, hz), Rotation::IDENTITY),
        // Box x runs up the slope: a turn about −y by the slope angle tilts +x towards +z.
        TraySlope::AlongY { degrees } => {
            (SharedShape::cuboid(hx, hy, hz), Rotation::from_rotation_y(-degrees.to_radians()))
        }
        // Box y runs up the slope (box x along the wall): a turn about +x tilts +y towards +z.
        TraySlope::AlongX { degrees } => {
            (SharedShape::cuboid(hy, hx, hz), Rotation::from_rotation_x(degrees.to_radians()))
        }
    };
    let tray = Pose::from_parts(vector(TRAY_POSITION), Rotation::from_rotation_z(std::f32::consts::PI));
    (shape, tray * Pose::from_parts(vector(piece.center), local_rotation))
}
