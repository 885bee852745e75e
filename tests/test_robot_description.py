"""The generated Aliengo + Z1 URDF: mass, joints, kinematics, and PD behaviour in PyBullet.

The expected values are written here, from Unitree's current description files (unitree_ros
``aliengo_description`` const.xacro / leg.xacro, ``z1_description`` z1.urdf, ``aliengoZ1_description``
mount), so a change of the generator's tables is caught; docs/robot.md lists them.
"""

from __future__ import annotations

import math
import runpy
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from pake.robot import load_spec
from pake.sim.bullet_robot import BulletRobot, load_robot, pd_torque

DESC = Path(__file__).resolve().parents[1] / "robot_description"
URDF = DESC / "aliengo_z1.urdf"
SPEC = tomllib.loads((DESC / "aliengo_z1.toml").read_text())
LEGS, ARM = SPEC["joints"]["legs"], SPEC["joints"]["arm"]
Q_LEGS, Q_ARM = np.array(SPEC["nominal"]["legs"]), np.array(SPEC["nominal"]["arm"])
PD = SPEC["pd"]
LOADED = load_spec()
LEGS_EFFORT, ARM_EFFORT = LOADED.legs_effort, LOADED.arm_effort
TOTAL_MASS = 30.158  # Aliengo 24.937 (trunk 11.644 + imu 0.001 + 4 × 3.323) + arm 4.4187 + gripper 0.80225
DT = 1.0 / 500.0

EXPECTED_MOVABLE = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")] + [
    f"joint{i}" for i in range(1, 7)
]
DEG = math.pi / 180
# Unitree aliengo_description const.xacro, per joint kind: (lower, upper) rad, effort N·m, velocity rad/s.
LEG_RATINGS = {
    "hip": ((-70 * DEG, 70 * DEG), 35.278, 20.0),
    "thigh": ((-120 * DEG, 240 * DEG), 35.278, 20.0),
    "calf": ((-159 * DEG, -37 * DEG), 44.4, 15.89),
}
# Front-left leg (Unitree's reference leg): link -> (mass, CoM, (ixx, ixy, ixz, iyy, iyz, izz)).
FL_INERTIALS = {
    "trunk": (11.644, (0.008811, 0.003839, 0.000273), (0.051944892, 0.001703617, 0.000235941, 0.24693924, 0.000119783, 0.270948307)),
    "FL_hip": (1.993, (-0.022191, 0.015144, -0.000015), (0.002446735, -0.00059805, 0.000001945, 0.003925876, 0.000001284, 0.004148145)),
    "FL_thigh": (0.639, (-0.005607, -0.003877, -0.048199), (0.004173855, 0.000010284, -0.000318874, 0.004343802, 0.000109233, 0.000340136)),
    "FL_calf": (0.207, (0.002781, 0.000063, -0.142518), (0.002129279, 0.000000039, 0.000005757, 0.002141463, -0.000000516, 0.000037583)),
    "FL_hip_rotor": (0.146, (0, 0, 0), (0.000138702, 0, 0, 0.000083352, 0, 0.000083352)),
    "FL_thigh_rotor": (0.146, (0, 0, 0), (0.000083352, 0, 0, 0.000138702, 0, 0.000083352)),
    "FL_calf_rotor": (0.132, (0, 0, 0), (0.000145463, 0, 0, 0.000133031, 0, 0.000145463)),
    "FL_foot": (0.06, (0, 0, 0), (1.6854e-05, 0, 0, 1.6854e-05, 0, 1.6854e-05)),
}  # fmt: skip
# Joint origins of the front-left leg and its rotors (leg_offset_x/y, thigh_offset, rotor offsets).
FL_ORIGINS = {
    "FL_hip_joint": (0.2407, 0.051, 0.0),
    "FL_thigh_joint": (0.0, 0.0868, 0.0),
    "FL_calf_joint": (0.0, 0.0, -0.25),
    "FL_foot_fixed": (0.0, 0.0, -0.25),
    "FL_hip_rotor_joint": (0.139985, 0.051, 0.0),
    "FL_thigh_rotor_joint": (0.0, 0.0298, 0.0),
    "FL_calf_rotor_joint": (0.0, -0.0997, 0.0),
}
# frame origins at q = 0 in the trunk frame (arm mounted at (0.2535, 0, 0.056)).
FRAMES_AT_ZERO = {
    "link00": (0.2535, 0.0, 0.056),
    "link01": (0.2535, 0.0, 0.1145),
    "link02": (0.2535, 0.0, 0.1595),
    "link03": (-0.0965, 0.0, 0.1595),
    "link04": (0.1215, 0.0, 0.2165),
    "link05": (0.1915, 0.0, 0.2165),
    "link06": (0.2407, 0.0, 0.2165),
    "gripperStator": (0.2917, 0.0, 0.2165),
    "gripperMover": (0.3407, 0.0, 0.2165),
}


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def set_joints(robot: BulletRobot, names: list[str], values: np.ndarray) -> None:
    for name, v in zip(names, values):
        p.resetJointState(robot.body_id, robot.joints[name], float(v), 0.0, physicsClientId=robot.client_id)


def robot_upper(robot: BulletRobot, joint: str) -> float:
    return p.getJointInfo(robot.body_id, robot.joints[joint], physicsClientId=robot.client_id)[9]


def pd_step(robot: BulletRobot, q_legs: np.ndarray, q_arm: np.ndarray) -> None:
    """One physics step of the explicit PD (legs) + PD with gravity feed-forward (arm)."""
    q, qd = robot.joint_states(LEGS)
    robot.apply_torques(LEGS, pd_torque(q, qd, q_legs, PD["legs_kp"], PD["legs_kd"], LEGS_EFFORT))
    q, qd = robot.joint_states(ARM)
    tau_g = robot.gravity_torques(ARM)
    robot.apply_torques(ARM, pd_torque(q, qd, q_arm, PD["arm_kp"], PD["arm_kd"], ARM_EFFORT, tau_g))
    p.stepSimulation(physicsClientId=robot.client_id)


# ---------------------------------------------------------------------------------------------
# Description
# ---------------------------------------------------------------------------------------------
def test_generated_urdf_is_up_to_date():
    gen = runpy.run_path(str(DESC / "generate_urdf.py"), run_name="generate_urdf")
    assert gen["emit_urdf"]() == URDF.read_text(), "re-run robot_description/generate_urdf.py"


def test_urdf_mass_sum():
    masses = [float(m.get("value")) for m in ET.parse(URDF).getroot().iter("mass")]
    assert sum(masses) == pytest.approx(TOTAL_MASS, abs=0.01)


def test_pybullet_total_mass(client):
    robot = load_robot(client, URDF, (0, 0, 0.5), (0, 0, 0, 1), fixed_base=False)
    total = sum(p.getDynamicsInfo(robot.body_id, i, physicsClientId=client)[0] for i in robot.links.values())
    assert total == pytest.approx(TOTAL_MASS, abs=0.01)


def test_movable_joints_in_actuator_order(client):
    robot = load_robot(client, URDF, (0, 0, 0.5), (0, 0, 0, 1))
    assert robot.movable == EXPECTED_MOVABLE
    assert LEGS + ARM == EXPECTED_MOVABLE
    assert robot.link_index("trunk") == -1 and robot.link_index("gripperMover") == robot.joints["jointGripper"]


def test_load_robot_zeroes_joint_damping(client):
    """The URDF's Z1 damping (1.0, joint2 2.0) is gone: an unpowered joint coasts in zero gravity.

    (``getJointInfo`` keeps echoing the URDF value; only the motion tells.)
    """
    p.setTimeStep(DT, physicsClientId=client)
    robot = load_robot(client, URDF, (0, 0, 1), (0, 0, 0, 1), fixed_base=True)
    for joint in ("joint1", "joint6", "FR_hip_joint"):
        p.resetJointState(robot.body_id, robot.joints[joint], 0.0, 1.0, physicsClientId=client)
        for _ in range(100):
            p.stepSimulation(physicsClientId=client)
        assert robot.joint_states([joint])[1][0] == pytest.approx(1.0, abs=0.01), joint


def test_aliengo_part_matches_unitree_current_description():
    """Masses, inertias, joint origins, ranges and ratings of the legs are Unitree's current ones,
    mirrored per leg as leg.xacro does (hip CoM x by front/hind and y by side; thigh CoM y)."""
    root = ET.parse(URDF).getroot()

    def inertial(link: str) -> tuple[float, tuple, tuple]:
        el = root.find(f"link[@name='{link}']/inertial")
        com = tuple(float(v) for v in el.find("origin").get("xyz").split())
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        return float(el.find("mass").get("value")), com, tuple(float(el.find("inertia").get(k)) for k in keys)

    for link, (mass, com, inertia) in FL_INERTIALS.items():
        got = inertial(link)
        assert got[0] == mass and got[1] == pytest.approx(com) and got[2] == pytest.approx(inertia), link
    # The right-rear leg mirrors both ways: hip CoM (+x, −y), products xy·(+1), xz·(−1), yz·(−1).
    m, (x, y, z), (ixx, ixy, ixz, iyy, iyz, izz) = FL_INERTIALS["FL_hip"]
    assert inertial("RR_hip") == (m, pytest.approx((-x, -y, z)), pytest.approx((ixx, ixy, -ixz, iyy, -iyz, izz)))
    for joint, xyz in FL_ORIGINS.items():
        for leg, (sx, sy) in {"FL": (1, 1), "FR": (1, -1), "RL": (-1, 1), "RR": (-1, -1)}.items():
            el = root.find(f"joint[@name='{joint.replace('FL', leg)}']/origin")
            fx = sx if joint.endswith(("hip_joint", "hip_rotor_joint")) else 1  # only the hips move front/rear
            want = (fx * xyz[0], sy * xyz[1], xyz[2])
            assert tuple(float(v) for v in el.get("xyz").split()) == pytest.approx(want), joint.replace("FL", leg)
    for leg in ("FR", "FL", "RR", "RL"):
        for part, ((lo, hi), effort, velocity) in LEG_RATINGS.items():
            j = LOADED.urdf.joints[f"{leg}_{part}_joint"]
            assert j.type == "revolute" and (j.lower, j.upper) == pytest.approx((lo, hi)), j.name
            assert (j.effort, j.velocity) == (effort, velocity), j.name
    assert list(LOADED.arm_effort) == [30.0, 60.0, 30.0, 30.0, 30.0, 30.0]  # z1.urdf
    assert list(LOADED.arm_velocity) == [3.1415] * 6


def test_gripper_collision_covers_unitree_gripper():
    """The gripper's collision boxes reach link06 + 0.200 m and are ±0.041 m wide (Unitree's meshes)."""
    root = ET.parse(URDF).getroot()
    reach = {"gripperStator": 0.051, "gripperMover": 0.051 + 0.049}  # the links' offsets from link06
    far = []
    for link, offset in reach.items():
        box = root.find(f"link[@name='{link}']/collision")
        size = [float(v) for v in box.find("geometry/box").get("size").split()]
        x = float(box.find("origin").get("xyz").split()[0])
        far.append(offset + x + size[0] / 2)
        assert size[1] / 2 == pytest.approx(0.041), link
    assert max(far) == pytest.approx(0.200)


def test_pytorch_kinematics_chains():
    pk = pytest.importorskip("pytorch_kinematics")
    data = URDF.read_bytes()
    chain = pk.build_chain_from_urdf(data)
    assert chain.get_joint_parameter_names() == EXPECTED_MOVABLE
    arm = pk.build_serial_chain_from_urdf(data, "gripperMover", "trunk")
    assert arm.n_joints == 6 and arm.get_joint_parameter_names() == ARM
    torch = pytest.importorskip("torch")
    arm = arm.to(dtype=torch.float64)
    ee = arm.forward_kinematics(torch.zeros(6, dtype=torch.float64)).get_matrix()[0, :3, 3].numpy()
    np.testing.assert_allclose(ee, FRAMES_AT_ZERO["gripperMover"], atol=1e-6)


def test_arm_frames_at_zero(client):
    """PyBullet FK, fixed base at identity, q = 0: every arm frame (z1.urdf on the mount), EE included."""
    robot = load_robot(client, URDF, (0, 0, 0), (0, 0, 0, 1), fixed_base=True)
    for link, expected in FRAMES_AT_ZERO.items():
        state = p.getLinkState(
            robot.body_id, robot.link_index(link), computeForwardKinematics=True, physicsClientId=client
        )
        np.testing.assert_allclose(state[4], expected, atol=1e-6, err_msg=link)
        np.testing.assert_allclose(state[5], (0, 0, 0, 1), atol=1e-9, err_msg=link)


def test_centres_of_mass(client):
    """Arm CoM (folded, with gripper) in link00 (z1_description) and the whole-body CoM in the
    trunk frame at the stance (0, 0.8, -1.5) with the arm folded (q = 0)."""
    robot = load_robot(client, URDF, (0, 0, 0), (0, 0, 0, 1))  # floating: a fixed base reports mass 0
    set_joints(robot, LEGS, Q_LEGS)

    def com(links: list[str]) -> np.ndarray:
        masses, points = [], []
        for link in links:
            i = robot.link_index(link)
            masses.append(p.getDynamicsInfo(robot.body_id, i, physicsClientId=client)[0])
            points.append(
                p.getBasePositionAndOrientation(robot.body_id, physicsClientId=client)[0]
                if i < 0
                else p.getLinkState(robot.body_id, i, computeForwardKinematics=True, physicsClientId=client)[0]
            )
        return np.average(np.array(points), axis=0, weights=masses)

    arm_links = [f"link0{i}" for i in range(7)] + ["gripperStator", "gripperMover"]
    np.testing.assert_allclose(com(arm_links) - FRAMES_AT_ZERO["link00"], (-0.0619, 0, 0.1220), atol=3e-4)
    np.testing.assert_allclose(com(list(robot.links)), (0.0308, 0.0015, 0.0178), atol=1e-3)


# ---------------------------------------------------------------------------------------------
# Dynamics under explicit PD at 500 Hz
# ---------------------------------------------------------------------------------------------
def test_standing_at_nominal_pose(client):
    """Nominal stance on flat ground, explicit PD for 2 s: the base settles and stays upright.

    Measured (legs kp 100 / kd 1, the 30.16 kg robot): the trunk drops 3.3 cm at t ≈ 0.14 s while
    the PD picks up the load from zero torque, then settles at ≈ 2.5 cm (mean over the last
    0.5 s): the static sag kp = 100 gives under the front calves' load. So 3 cm bounds the settled
    sink and 4 cm the transient peak.
    """
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setTimeStep(DT, physicsClientId=client)
    p.loadURDF("plane.urdf", physicsClientId=client)
    height = SPEC["nominal"]["base_height"]
    robot = load_robot(client, URDF, (0, 0, height), (0, 0, 0, 1))
    set_joints(robot, LEGS + ARM, np.r_[Q_LEGS, Q_ARM])
    feet_z = [
        p.getLinkState(robot.body_id, robot.link_index(f), computeForwardKinematics=True, physicsClientId=client)[4][2]
        for f in SPEC["joints"]["feet"]
    ]
    np.testing.assert_allclose(feet_z, 0.0265, atol=1e-3)  # feet touch the ground (foot r 0.0265)

    sinks, tilts = [], []
    for _ in range(int(2.0 / DT)):
        pd_step(robot, Q_LEGS, Q_ARM)
        pos, orn = robot.base_link_pose()
        up = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        sinks.append(height - pos[2])
        tilts.append(math.acos(min(1.0, up[2])))
    settled = float(np.mean(sinks[-int(0.5 / DT) :]))
    assert settled < 0.03, f"settled sink {settled:.4f} m"
    assert max(sinks) < 0.04, f"peak sink {max(sinks):.4f} m"
    assert max(tilts) < 0.1, f"tilt {max(tilts):.3f} rad"


@pytest.mark.parametrize("joint", ARM)
def test_arm_step_response(client, joint):
    """Fixed base: a 0.3 rad step on one arm joint from home settles within 0.03 rad by 0.2 s."""
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setTimeStep(DT, physicsClientId=client)
    robot = load_robot(client, URDF, (0, 0, 1.0), (0, 0, 0, 1), fixed_base=True)
    set_joints(robot, LEGS + ARM, np.r_[Q_LEGS, Q_ARM])
    k = ARM.index(joint)
    step = -0.3 if Q_ARM[k] + 0.3 > robot_upper(robot, joint) else 0.3  # joint3 home is near its 0 limit
    target = Q_ARM.copy()
    target[k] += step
    trace = []
    for _ in range(int(0.5 / DT)):
        pd_step(robot, Q_LEGS, target)
        trace.append(robot.joint_states([joint])[0][0])
    progress = (np.array(trace) - Q_ARM[k]) / step  # 0 → 1
    after = np.abs(np.array(trace[int(0.2 / DT) - 1 :]) - target[k])
    assert after.max() < 0.03, f"{joint}: error {after.max():.4f} rad after 0.2 s"
    assert progress.max() - 1.0 < 0.5, f"{joint}: overshoot {100 * (progress.max() - 1):.0f} %"
    assert abs(robot.joint_states([joint])[1][0]) < 0.05, f"{joint} still moving"
