"""Generate ``aliengo_z1.urdf``: Aliengo quadruped + Unitree Z1 arm + Unitree gripper.

Every number below is taken from the robot facts (``reference/robot.md``):
§1 Aliengo as shipped in ``pybullet_data`` (joints, inertials, collision primitives),
§3 the current ``unitree_ros`` Z1 (joints, inertials, collision cylinders),
§3.5 EE option 3 (``gripperMover`` = link06 + (0.100, 0, 0)) and §4 the official mount.
Geometry is primitives only (no meshes); visuals reuse the collision primitives.

Run ``python robot_description/generate_urdf.py`` to rewrite the URDF beside this file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

HALF_PI = math.pi / 2
URDF_PATH = Path(__file__).with_name("aliengo_z1.urdf")

Vec3 = tuple[float, float, float]
# Inertia about the CoM in link axes: (ixx, ixy, ixz, iyy, iyz, izz).
Inertia6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class Inertial:
    mass: float
    com: Vec3
    inertia: Inertia6

    def mirrored(self, mx: int, my: int) -> Inertial:
        """Reflect x by ``mx`` and y by ``my`` (±1): flips the CoM and the matching products."""
        (x, y, z), (ixx, ixy, ixz, iyy, iyz, izz) = self.com, self.inertia
        return Inertial(self.mass, (mx * x, my * y, z), (ixx, mx * my * ixy, mx * ixz, iyy, my * iyz, izz))


@dataclass(frozen=True)
class Shape:
    """A primitive: ``box`` (size xyz), ``cylinder`` (radius, length; axis = local z) or ``sphere`` (radius,)."""

    kind: str
    dims: tuple[float, ...]
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # revolute | continuous | fixed
    parent: str
    child: str
    xyz: Vec3
    axis: Vec3 | None = None
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None
    damping: float | None = None
    friction: float | None = None


# --------------------------------------------------------------------------------------------
# §1 Aliengo (pybullet_data aliengo/aliengo.urdf)
# --------------------------------------------------------------------------------------------
TRUNK = Inertial(
    9.041, (0.008465, 0.004045, -0.000763), (0.033260231, -0.000451628, 0.000487603, 0.16117211, 4.8356e-05, 0.17460442)
)
IMU = Inertial(0.001, (0.0, 0.0, 0.0), (0.0001, 0.0, 0.0, 0.000001, 0.0, 0.0001))

# Legs: name -> (front/rear sign sx, right/left sign sy). Right legs use -y, rear legs use -x.
LEGS: dict[str, tuple[int, int]] = {"FR": (1, -1), "FL": (1, 1), "RR": (-1, -1), "RL": (-1, 1)}

# Per-leg link inertials written for FR. The hip mirrors in x (front/rear) and y (right/left),
# the thigh ("upper") only in y, the calf ("lower") and toe not at all (robot.md §1.2).
HIP_FR = Inertial(
    1.993, (-0.022191, -0.015144, -1.5e-05), (0.002903894, 7.185e-05, -1.262e-06, 0.004907517, 1.75e-06, 0.005586944)
)
UPPER_FR = Inertial(
    0.639,
    (-0.005607, 0.003877, -0.048199),
    (0.005666803, -3.597e-06, 0.000491446, 0.005847229, -1.0086e-05, 0.000369811),
)
LOWER = Inertial(
    0.207, (0.002781, 6.3e-05, -0.142518), (0.006341369, -3e-09, -8.7951e-05, 0.006355157, -1.336e-06, 3.9188e-05)
)
TOE = Inertial(0.06, (0.0, 0.0, 0.0), (1.6854e-05, 0.0, 0.0, 1.6854e-05, 0.0, 1.6854e-05))

HIP_X, HIP_Y, THIGH_Y, SEGMENT = 0.2399, 0.051, 0.083, 0.25
LEG_EFFORT, LEG_VELOCITY = 44.4, 40.0
HIP_LIMITS = (-1.2217304764, 1.2217304764)
CALF_LIMITS = (-2.77507351067, -0.645771823238)

TRUNK_SHAPE = Shape("box", (0.647, 0.15, 0.112))
IMU_SHAPE = Shape("box", (0.001, 0.001, 0.001))
UPPER_SHAPE = Shape("box", (0.25, 0.0374, 0.043), (0.0, 0.0, -0.125), (0.0, HALF_PI, 0.0))
LOWER_SHAPE = Shape("box", (0.25, 0.0208, 0.016), (0.0, 0.0, -0.125), (0.0, HALF_PI, 0.0))
TOE_SHAPE = Shape("sphere", (0.0265,))  # collision r 0.0265 (the pybullet_data visual is r 0.0165)


def hip_shape(sy: int) -> Shape:
    """Hip motor cylinder, axis along y, centred on the thigh joint."""
    return Shape("cylinder", (0.046, 0.0418), (0.0, sy * THIGH_Y, 0.0), (HALF_PI, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# §3 Z1 arm (unitree_ros z1_description, current) and §4 mount
# --------------------------------------------------------------------------------------------
ARM_MOUNT: Vec3 = (0.2535, 0.0, 0.056)  # trunk_arm_joint: link00 on the trunk's top face

ARM_INERTIALS: dict[str, Inertial] = {
    "link00": Inertial(
        0.47247481,
        (-0.00334984, -0.00013615, 0.02495843),
        (0.00037937, -3.5e-07, -1.037e-05, 0.00041521, -9.9e-07, 0.00053066),
    ),
    "link01": Inertial(
        0.67332551, (2.47e-06, -0.00025198, 0.02317169), (0.00128328, -6e-08, -4e-07, 0.00071931, 5e-07, 0.00083936)
    ),
    "link02": Inertial(
        1.19132258,
        (-0.11012601, 0.00240029, 0.00158266),
        (0.00102138, 0.00062358, 5.13e-06, 0.02429457, -2.1e-06, 0.02466114),
    ),
    "link03": Inertial(
        0.83940874,
        (0.10609208, -0.00541815, 0.03476383),
        (0.00108061, -8.669e-05, -0.00208102, 0.00954238, -1.332e-05, 0.00886621),
    ),
    "link04": Inertial(
        0.56404563,
        (0.04366681, 0.00364738, -0.00170192),
        (0.00031576, 8.13e-05, 4.091e-05, 0.00092996, -5.96e-06, 0.00097912),
    ),
    "link05": Inertial(
        0.38938492, (0.03121533, 0.0, 0.00646316), (0.00017605, 4e-07, 5.689e-05, 0.00055896, -1.3e-07, 0.0005386)
    ),
    "link06": Inertial(
        0.28875807, (0.0241569, -0.00017355, -0.00143876), (0.00018328, 1.22e-06, 5.4e-07, 0.0001475, 8e-08, 0.0001468)
    ),
    "gripperStator": Inertial(
        0.52603655,
        (0.04764427, -0.00035819, -0.00249162),
        (0.00038683, -3.59e-06, 7.662e-05, 0.00068614, 2.09e-06, 0.00066293),
    ),
    "gripperMover": Inertial(
        0.27621302,
        (0.01320633, 0.00476708, 0.00380534),
        (0.00017716, 1.683e-05, -1.786e-05, 0.00026787, 2.62e-06, 0.00035728),
    ),
}

# name, parent, child, origin xyz, axis, lower, upper, effort, damping (= friction) — robot.md §3.1.
ARM_JOINTS: list[tuple[str, str, str, Vec3, Vec3, float, float, float, float]] = [
    ("joint1", "link00", "link01", (0.0, 0.0, 0.0585), (0, 0, 1), -2.6179938779914944, 2.6179938779914944, 30.0, 1.0),
    ("joint2", "link01", "link02", (0.0, 0.0, 0.045), (0, 1, 0), 0.0, 2.9670597283903604, 60.0, 2.0),
    ("joint3", "link02", "link03", (-0.35, 0.0, 0.0), (0, 1, 0), -2.8797932657906435, 0.0, 30.0, 1.0),
    ("joint4", "link03", "link04", (0.218, 0.0, 0.057), (0, 1, 0), -1.5184364492350666, 1.5184364492350666, 30.0, 1.0),
    ("joint5", "link04", "link05", (0.07, 0.0, 0.0), (0, 0, 1), -1.3439035240356338, 1.3439035240356338, 30.0, 1.0),
    ("joint6", "link05", "link06", (0.0492, 0.0, 0.0), (1, 0, 0), -2.792526803190927, 2.792526803190927, 30.0, 1.0),
]
ARM_VELOCITY = 3.1415

# Z1 collision cylinders (robot.md §3.4): (radius, length), origin xyz, origin rpy.
ARM_SHAPES: dict[str, list[Shape]] = {
    "link00": [Shape("cylinder", (0.0325, 0.051), (0.0, 0.0, 0.0255))],
    "link01": [],
    "link02": [
        Shape("cylinder", (0.0325, 0.102), (0.0, 0.0, 0.0), (HALF_PI, 0.0, 0.0)),
        Shape("cylinder", (0.0225, 0.235), (-0.1625, 0.0, 0.0), (0.0, HALF_PI, 0.0)),
        Shape("cylinder", (0.0325, 0.051), (-0.35, 0.0, 0.0), (HALF_PI, 0.0, 0.0)),
    ],
    "link03": [
        Shape("cylinder", (0.02, 0.116), (0.128, 0.0, 0.055), (0.0, HALF_PI, 0.0)),
        Shape("cylinder", (0.0325, 0.059), (0.2205, 0.0, 0.055), (0.0, HALF_PI, HALF_PI)),
    ],
    "link04": [Shape("cylinder", (0.0325, 0.067), (0.072, 0.0, 0.0))],
    "link05": [],
    "link06": [Shape("cylinder", (0.0325, 0.051), (0.0255, 0.0, 0.0), (0.0, HALF_PI, 0.0))],
    # Upstream the gripper only has STL collision meshes; approximated here (robot.md §3.4 note):
    # stator = one box for the motor housing, from the flange face (x = 0) to x = 0.095, slightly
    # wider than the 0.065 m Z1 motors; mover = one box for both jaws closed (jointGripper = 0),
    # from the gripper motor axis (x = 0) to the fingertip at link06 + 0.186 (= mover + 0.086).
    "gripperStator": [Shape("box", (0.095, 0.07, 0.065), (0.0475, 0.0, 0.0))],
    "gripperMover": [Shape("box", (0.086, 0.04, 0.03), (0.043, 0.0, 0.0))],
}
GRIPPER_JOINTS = [  # the gripper has no DoF in this project: jointGripper is held at 0 (fixed)
    Joint("gripperStator", "fixed", "link06", "gripperStator", (0.051, 0.0, 0.0)),
    Joint("jointGripper", "fixed", "gripperStator", "gripperMover", (0.049, 0.0, 0.0)),
]

COLOURS = {"white": "0.9 0.9 0.9 1", "grey": "0.25 0.25 0.25 1", "black": "0.08 0.08 0.08 1", "red": "0.8 0.0 0.0 1"}


# --------------------------------------------------------------------------------------------
# Emitters
# --------------------------------------------------------------------------------------------
def num(v: float) -> str:
    """Shortest round-trip text for a number ("0", "0.25", "4.8356e-05")."""
    v = float(v) + 0.0  # normalises -0.0
    return str(int(v)) if v.is_integer() and abs(v) < 1e6 else repr(v)


def vec(v: tuple[float, ...]) -> str:
    return " ".join(num(x) for x in v)


def emit_shape(tag: str, s: Shape, material: str | None = None) -> list[str]:
    if s.kind == "box":
        geom = f'<box size="{vec(s.dims)}"/>'
    elif s.kind == "cylinder":
        geom = f'<cylinder radius="{num(s.dims[0])}" length="{num(s.dims[1])}"/>'
    else:
        geom = f'<sphere radius="{num(s.dims[0])}"/>'
    lines = [
        f"    <{tag}>",
        f'      <origin xyz="{vec(s.xyz)}" rpy="{vec(s.rpy)}"/>',
        f"      <geometry>{geom}</geometry>",
    ]
    if material:
        lines.append(f'      <material name="{material}"/>')
    return lines + [f"    </{tag}>"]


def emit_link(name: str, inertial: Inertial, shapes: list[Shape], colour: str) -> list[str]:
    ixx, ixy, ixz, iyy, iyz, izz = (num(x) for x in inertial.inertia)
    lines = [
        f'  <link name="{name}">',
        "    <inertial>",
        f'      <origin xyz="{vec(inertial.com)}" rpy="0 0 0"/>',
        f'      <mass value="{num(inertial.mass)}"/>',
        f'      <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/>',
        "    </inertial>",
    ]
    for s in shapes:
        lines += emit_shape("visual", s, colour)
    for s in shapes:
        lines += emit_shape("collision", s)
    return lines + ["  </link>"]


def emit_joint(j: Joint) -> list[str]:
    lines = [
        f'  <joint name="{j.name}" type="{j.kind}">',
        f'    <origin xyz="{vec(j.xyz)}" rpy="0 0 0"/>',
        f'    <parent link="{j.parent}"/>',
        f'    <child link="{j.child}"/>',
    ]
    if j.kind != "fixed":
        lines.append(f'    <axis xyz="{vec(j.axis)}"/>')
        lines.append(f'    <dynamics damping="{num(j.damping)}" friction="{num(j.friction)}"/>')
        bounds = f'lower="{num(j.lower)}" upper="{num(j.upper)}" ' if j.lower is not None else ""
        lines.append(f'    <limit {bounds}effort="{num(j.effort)}" velocity="{num(j.velocity)}"/>')
    return lines + ["  </joint>"]


def leg_parts(leg: str, sx: int, sy: int) -> list[str]:
    """Joints and links of one leg from the FR tables and the leg's sign pattern."""
    hip, upper, lower, toe = (f"{leg}_{p}" for p in ("hip", "upper", "lower", "toe"))
    mx, my = sx, -sy  # reflections of this leg relative to FR (sx = +1, sy = -1)
    moving = dict(effort=LEG_EFFORT, velocity=LEG_VELOCITY, damping=0.0, friction=0.0)
    out = emit_joint(
        Joint(f"{hip}_joint", "revolute", "trunk", hip, (sx * HIP_X, sy * HIP_Y, 0.0), (1, 0, 0), *HIP_LIMITS, **moving)
    )
    out += emit_link(hip, HIP_FR.mirrored(mx, my), [hip_shape(sy)], "grey")
    out += emit_joint(Joint(f"{upper}_joint", "continuous", hip, upper, (0.0, sy * THIGH_Y, 0.0), (0, 1, 0), **moving))
    out += emit_link(upper, UPPER_FR.mirrored(1, my), [UPPER_SHAPE], "white")
    out += emit_joint(
        Joint(f"{lower}_joint", "revolute", upper, lower, (0.0, 0.0, -SEGMENT), (0, 1, 0), *CALF_LIMITS, **moving)
    )
    out += emit_link(lower, LOWER, [LOWER_SHAPE], "white")
    out += emit_joint(Joint(f"{leg}_toe_fixed", "fixed", lower, toe, (0.0, 0.0, -SEGMENT)))
    return out + emit_link(toe, TOE, [TOE_SHAPE], "grey")


def arm_parts() -> list[str]:
    """The Z1 chain link00..link06 plus the two fixed gripper bodies, mounted on the trunk."""
    out = emit_joint(Joint("trunk_arm_joint", "fixed", "trunk", "link00", ARM_MOUNT))
    out += emit_link("link00", ARM_INERTIALS["link00"], ARM_SHAPES["link00"], "black")
    for name, parent, child, xyz, axis, lo, hi, effort, damping in ARM_JOINTS:
        out += emit_joint(
            Joint(name, "revolute", parent, child, xyz, axis, lo, hi, effort, ARM_VELOCITY, damping, damping)
        )
        out += emit_link(child, ARM_INERTIALS[child], ARM_SHAPES[child], "black")
    for j in GRIPPER_JOINTS:
        out += emit_joint(j)
        out += emit_link(j.child, ARM_INERTIALS[j.child], ARM_SHAPES[j.child], "grey")
    return out


def emit_urdf() -> str:
    """The complete URDF text (deterministic: the test compares it with the committed file)."""
    lines = [
        '<?xml version="1.0"?>',
        "<!-- GENERATED by robot_description/generate_urdf.py from the robot facts (robot.md).",
        "     Do not edit by hand: edit the tables in generate_urdf.py and re-run it.",
        "     Primitive geometry only; the gripper boxes approximate Unitree's STL meshes. -->",
        '<robot name="aliengo_z1">',
    ]
    lines += [f'  <material name="{n}"><color rgba="{c}"/></material>' for n, c in COLOURS.items()]
    lines += emit_link("trunk", TRUNK, [TRUNK_SHAPE], "white")
    lines += emit_joint(Joint("imu_joint", "fixed", "trunk", "imu_link", (0.0, 0.0, 0.0)))
    lines += emit_link("imu_link", IMU, [IMU_SHAPE], "red")
    for leg, (sx, sy) in LEGS.items():
        lines += leg_parts(leg, sx, sy)
    lines += arm_parts()
    return "\n".join(lines + ["</robot>", ""])


def main() -> None:
    URDF_PATH.write_text(emit_urdf())
    print(f"wrote {URDF_PATH}")


if __name__ == "__main__":
    main()
