"""Generate ``aliengo_z1.urdf``: Aliengo quadruped + Unitree Z1 arm + Unitree gripper.

Every number below is taken from Unitree's own description files (unitree_ros, BSD-3), named
beside each table: ``aliengo_description`` (current release: trunk, legs, rotors, ratings),
``z1_description`` (arm joints, inertials, collision cylinders) and ``aliengoZ1_description``
(the mount and the gripper). The EE is ``gripperMover`` = link06 + (0.100, 0, 0), the gripper
motor axis. Geometry is primitives only (no meshes); visuals reuse the collision primitives.
docs/robot.md lists every quantity with its source and what PyBullet does with it.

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
# Aliengo: Unitree's current description (unitree_ros ``aliengo_description``: ``const.xacro``,
# ``leg.xacro``, ``robot.xacro``; BSD-3). The tables are written for the front-left leg, as
# Unitree's are; ``leg_parts`` mirrors them per leg exactly as ``leg.xacro`` does.
# --------------------------------------------------------------------------------------------
TRUNK = Inertial(  # const.xacro trunk_*
    11.644,
    (0.008811, 0.003839, 0.000273),
    (0.051944892, 0.001703617, 0.000235941, 0.24693924, 0.000119783, 0.270948307),
)
IMU = Inertial(0.001, (0.0, 0.0, 0.0), (0.0001, 0.0, 0.0, 0.000001, 0.0, 0.0001))  # aliengoZ1 robot.xacro imu_link

# Legs: name -> (front_hind, mirror) as robot.xacro instantiates leg.xacro (+x front, +y left).
LEGS: dict[str, tuple[int, int]] = {"FR": (1, -1), "FL": (1, 1), "RR": (-1, -1), "RL": (-1, 1)}

HIP_FL = Inertial(  # const.xacro hip_*
    1.993,
    (-0.022191, 0.015144, -0.000015),
    (0.002446735, -0.00059805, 0.000001945, 0.003925876, 0.000001284, 0.004148145),
)
THIGH_FL = Inertial(  # const.xacro thigh_*
    0.639,
    (-0.005607, -0.003877, -0.048199),
    (0.004173855, 0.000010284, -0.000318874, 0.004343802, 0.000109233, 0.000340136),
)
CALF = Inertial(  # const.xacro calf_* (the 2020 release's Ixx 0.00634 was corrected to 0.00213)
    0.207,
    (0.002781, 0.000063, -0.142518),
    (0.002129279, 0.000000039, 0.000005757, 0.002141463, -0.000000516, 0.000037583),
)
FOOT_RADIUS, FOOT_MASS = 0.0265, 0.06  # const.xacro foot_radius, foot_mass
_FOOT_I = 2.0 * FOOT_MASS / 5.0 * FOOT_RADIUS**2  # leg.xacro: a solid sphere
FOOT = Inertial(FOOT_MASS, (0.0, 0.0, 0.0), (_FOOT_I, 0.0, 0.0, _FOOT_I, 0.0, _FOOT_I))

# Rotors: fixed bodies at the motor locations (leg.xacro ``*_rotor``; no collision upstream either).
HIP_ROTOR = Inertial(0.146, (0.0, 0.0, 0.0), (0.000138702, 0.0, 0.0, 0.000083352, 0.0, 0.000083352))
THIGH_ROTOR = Inertial(0.146, (0.0, 0.0, 0.0), (0.000083352, 0.0, 0.0, 0.000138702, 0.0, 0.000083352))
CALF_ROTOR = Inertial(0.132, (0.0, 0.0, 0.0), (0.000145463, 0.0, 0.0, 0.000133031, 0.0, 0.000145463))
HIP_ROTOR_XY: tuple[float, float] = (0.139985, 0.051)  # on the trunk, front-left
THIGH_ROTOR_Y, CALF_ROTOR_Y = 0.0298, -0.0997  # on the hip / on the thigh, left legs

HIP_X, HIP_Y, THIGH_Y, HIP_SHAPE_Y, SEGMENT = (
    0.2407,
    0.051,
    0.0868,
    0.083,
    0.25,
)  # leg_offset_*, thigh_offset, hip_offset
DEG = math.pi / 180.0
# const.xacro ratings per joint: (lower, upper) [rad], effort [N·m], velocity [rad/s]. The thigh
# is ``continuous`` in leg.xacro; its range from const.xacro is applied here (-120°…240°).
HIP_RATING = ((-70 * DEG, 70 * DEG), 35.278, 20.0)
THIGH_RATING = ((-120 * DEG, 240 * DEG), 35.278, 20.0)
CALF_RATING = ((-159 * DEG, -37 * DEG), 44.4, 15.89)

TRUNK_SHAPE = Shape("box", (0.647, 0.15, 0.112))  # trunk_length, trunk_width, trunk_height
IMU_SHAPE = Shape("box", (0.001, 0.001, 0.001))
THIGH_SHAPE = Shape("box", (SEGMENT, 0.0374, 0.043), (0.0, 0.0, -SEGMENT / 2), (0.0, HALF_PI, 0.0))
CALF_SHAPE = Shape("box", (SEGMENT, 0.0208, 0.016), (0.0, 0.0, -SEGMENT / 2), (0.0, HALF_PI, 0.0))
FOOT_SHAPE = Shape("sphere", (FOOT_RADIUS,))
ROTOR_SHAPE = (0.035, 0.02)  # visual only: radius, length


def hip_shape(mirror: int) -> Shape:
    """Hip motor cylinder, axis along y, at ``hip_offset`` from the hip joint (leg.xacro)."""
    return Shape("cylinder", (0.046, 0.0418), (0.0, mirror * HIP_SHAPE_Y, 0.0), (HALF_PI, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# Z1 arm (z1_description ``const.xacro`` / ``z1.urdf``) and the mount (aliengoZ1 ``const.xacro``)
# --------------------------------------------------------------------------------------------
ARM_MOUNT: Vec3 = (0.2535, 0.0, 0.056)  # trunk_length / 2 - 0.07, 0, trunk_height / 2: link00 on the trunk's top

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

# name, parent, child, origin xyz, axis, lower, upper, effort, damping (= friction) — z1.urdf.
ARM_JOINTS: list[tuple[str, str, str, Vec3, Vec3, float, float, float, float]] = [
    ("joint1", "link00", "link01", (0.0, 0.0, 0.0585), (0, 0, 1), -2.6179938779914944, 2.6179938779914944, 30.0, 1.0),
    ("joint2", "link01", "link02", (0.0, 0.0, 0.045), (0, 1, 0), 0.0, 2.9670597283903604, 60.0, 2.0),
    ("joint3", "link02", "link03", (-0.35, 0.0, 0.0), (0, 1, 0), -2.8797932657906435, 0.0, 30.0, 1.0),
    ("joint4", "link03", "link04", (0.218, 0.0, 0.057), (0, 1, 0), -1.5184364492350666, 1.5184364492350666, 30.0, 1.0),
    ("joint5", "link04", "link05", (0.07, 0.0, 0.0), (0, 0, 1), -1.3439035240356338, 1.3439035240356338, 30.0, 1.0),
    ("joint6", "link05", "link06", (0.0492, 0.0, 0.0), (1, 0, 0), -2.792526803190927, 2.792526803190927, 30.0, 1.0),
]
ARM_VELOCITY = 3.1415

# Z1 collision cylinders (z1.urdf): (radius, length), origin xyz, origin rpy.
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
    # Upstream the gripper has STL collision meshes only; each is covered here by its bounding
    # box: the stator from the flange face (x = 0) to x = 0.095, the mover (both jaws closed,
    # jointGripper = 0) from the gripper motor axis to the fingertips at link06 + 0.200
    # (= mover + 0.100); both ±0.041 m wide (y), as the meshes, and 0.065 m high (z), the
    # height of the Z1 motor housings.
    "gripperStator": [Shape("box", (0.095, 0.082, 0.065), (0.0475, 0.0, 0.0))],
    "gripperMover": [Shape("box", (0.100, 0.082, 0.065), (0.050, 0.0, 0.0))],
}
GRIPPER_JOINTS = [  # the gripper has no DoF in this project: jointGripper is held at 0 (fixed)
    Joint("gripperStator", "fixed", "link06", "gripperStator", (0.051, 0.0, 0.0)),
    Joint("jointGripper", "fixed", "gripperStator", "gripperMover", (0.049, 0.0, 0.0)),
]

COLOURS = {
    "white": "0.9 0.9 0.9 1",
    "grey": "0.25 0.25 0.25 1",
    "black": "0.08 0.08 0.08 1",
    "red": "0.8 0.0 0.0 1",
    "green": "0.1 0.5 0.2 1",
}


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


def emit_link(
    name: str, inertial: Inertial, shapes: list[Shape], colour: str, visuals: list[str] | None = None
) -> list[str]:
    """A link whose visuals are its collision primitives, or ``visuals`` (already emitted)."""
    ixx, ixy, ixz, iyy, iyz, izz = (num(x) for x in inertial.inertia)
    lines = [
        f'  <link name="{name}">',
        "    <inertial>",
        f'      <origin xyz="{vec(inertial.com)}" rpy="0 0 0"/>',
        f'      <mass value="{num(inertial.mass)}"/>',
        f'      <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/>',
        "    </inertial>",
    ]
    if visuals is not None:
        lines += visuals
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


def rotor(name: str, parent: str, xyz: Vec3, inertial: Inertial, rpy: Vec3) -> list[str]:
    """A rotor as a fixed body (visual cylinder, no collision, as upstream)."""
    visual = emit_shape("visual", Shape("cylinder", ROTOR_SHAPE, rpy=rpy), "green")
    return emit_joint(Joint(f"{name}_joint", "fixed", parent, name, xyz)) + emit_link(
        name, inertial, [], "green", visual
    )


def leg_parts(leg: str, fh: int, mirror: int) -> list[str]:
    """Joints and links of one leg from the front-left tables, mirrored as leg.xacro does:
    hip CoM x·fh, y·m, products xy·m·fh, xz·fh, yz·m; thigh CoM y·m, products xy·m, yz·m."""
    hip, thigh, calf, foot = (f"{leg}_{p}" for p in ("hip", "thigh", "calf", "foot"))
    h, t = HIP_FL, THIGH_FL
    (ixx, ixy, ixz, iyy, iyz, izz), (x, y, z) = h.inertia, h.com
    hip_i = Inertial(h.mass, (x * fh, y * mirror, z), (ixx, ixy * mirror * fh, ixz * fh, iyy, iyz * mirror, izz))
    (ixx, ixy, ixz, iyy, iyz, izz), (x, y, z) = t.inertia, t.com
    thigh_i = Inertial(t.mass, (x, y * mirror, z), (ixx, ixy * mirror, ixz, iyy, iyz * mirror, izz))

    def moving(rating) -> dict:
        (lo, hi), effort, velocity = rating
        return dict(lower=lo, upper=hi, effort=effort, velocity=velocity, damping=0.0, friction=0.0)

    out = emit_joint(
        Joint(
            f"{hip}_joint", "revolute", "trunk", hip, (fh * HIP_X, mirror * HIP_Y, 0.0), (1, 0, 0), **moving(HIP_RATING)
        )
    )
    out += emit_link(hip, hip_i, [hip_shape(mirror)], "grey")
    rx, ry = HIP_ROTOR_XY
    out += rotor(f"{leg}_hip_rotor", "trunk", (fh * rx, mirror * ry, 0.0), HIP_ROTOR, (0.0, HALF_PI, 0.0))
    out += emit_joint(
        Joint(f"{thigh}_joint", "revolute", hip, thigh, (0.0, mirror * THIGH_Y, 0.0), (0, 1, 0), **moving(THIGH_RATING))
    )
    out += emit_link(thigh, thigh_i, [THIGH_SHAPE], "white")
    out += rotor(f"{leg}_thigh_rotor", hip, (0.0, mirror * THIGH_ROTOR_Y, 0.0), THIGH_ROTOR, (HALF_PI, 0.0, 0.0))
    out += emit_joint(
        Joint(f"{calf}_joint", "revolute", thigh, calf, (0.0, 0.0, -SEGMENT), (0, 1, 0), **moving(CALF_RATING))
    )
    out += emit_link(calf, CALF, [CALF_SHAPE], "white")
    out += rotor(f"{leg}_calf_rotor", thigh, (0.0, mirror * CALF_ROTOR_Y, 0.0), CALF_ROTOR, (HALF_PI, 0.0, 0.0))
    out += emit_joint(Joint(f"{foot}_fixed", "fixed", calf, foot, (0.0, 0.0, -SEGMENT)))
    return out + emit_link(foot, FOOT, [FOOT_SHAPE], "grey")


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
        "<!-- GENERATED by robot_description/generate_urdf.py from Unitree's description files.",
        "     Do not edit by hand: edit the tables in generate_urdf.py and re-run it.",
        "     Primitive geometry only; the gripper boxes approximate Unitree's STL meshes. -->",
        '<robot name="aliengo_z1">',
    ]
    lines += [f'  <material name="{n}"><color rgba="{c}"/></material>' for n, c in COLOURS.items()]
    lines += emit_link("trunk", TRUNK, [TRUNK_SHAPE], "white")
    lines += emit_joint(Joint("imu_joint", "fixed", "trunk", "imu_link", (0.0, 0.0, 0.0)))
    lines += emit_link("imu_link", IMU, [IMU_SHAPE], "red")
    for leg, (fh, mirror) in LEGS.items():
        lines += leg_parts(leg, fh, mirror)
    lines += arm_parts()
    return "\n".join(lines + ["</robot>", ""])


def main() -> None:
    URDF_PATH.write_text(emit_urdf())
    print(f"wrote {URDF_PATH}")


if __name__ == "__main__":
    main()
