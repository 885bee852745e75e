"""The generated Aliengo + Z1 URDF: mass, joints, kinematics, and PD behaviour in PyBullet.

Facts checked against reference/robot.md (§1 Aliengo, §3 Z1, §3.2 frame origins, §4 mount).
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

from pake.sim.bullet_robot import BulletRobot, load_robot, pd_torque

DESC = Path(__file__).resolve().parents[1] / "robot_description"
URDF = DESC / "aliengo_z1.urdf"
SPEC = tomllib.loads((DESC / "aliengo_z1.toml").read_text())
LEGS, ARM = SPEC["joints"]["legs"], SPEC["joints"]["arm"]
Q_LEGS, Q_ARM = np.array(SPEC["nominal"]["legs"]), np.array(SPEC["nominal"]["arm"])
PD, LIMITS = SPEC["pd"], SPEC["limits"]
TOTAL_MASS = 25.859  # 20.638 Aliengo + 4.4187 arm + 0.80225 gripper (robot.md)
DT = 1.0 / 500.0

EXPECTED_MOVABLE = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "upper", "lower")] + [
    f"joint{i}" for i in range(1, 7)
]
# robot.md §3.2: frame origins at q = 0 in the trunk frame (arm mounted at (0.2535, 0, 0.056)).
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
    robot.apply_torques(LEGS, pd_torque(q, qd, q_legs, PD["legs_kp"], PD["legs_kd"], LIMITS["legs_effort"]))
    q, qd = robot.joint_states(ARM)
    tau_g = robot.gravity_torques(ARM)
    robot.apply_torques(ARM, pd_torque(q, qd, q_arm, PD["arm_kp"], PD["arm_kd"], LIMITS["arm_effort"], tau_g))
    p.stepSimulation(physicsClientId=robot.client_id)


# ---------------------------------------------------------------------------------------------
# Description
# ---------------------------------------------------------------------------------------------
def test_generated_urdf_is_up_to_date():
    gen = runpy.run_path(str(DESC / "generate_urdf.py"), run_name="generate_urdf")
    assert gen["emit_urdf"]() == URDF.read_text(), "re-run robot_description/generate_urdf.py"


def test_urdf_mass_sum():
    masses = [float(m.get("value")) for m in ET.parse(URDF).getroot().iter("mass")]
    assert sum(masses) == pytest.approx(TOTAL_MASS, rel=0.01)


def test_pybullet_total_mass(client):
    robot = load_robot(client, URDF, (0, 0, 0.5), (0, 0, 0, 1), fixed_base=False)
    total = sum(p.getDynamicsInfo(robot.body_id, i, physicsClientId=client)[0] for i in robot.links.values())
    assert total == pytest.approx(TOTAL_MASS, rel=0.01)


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


def test_aliengo_part_matches_pybullet_data():
    """The Aliengo joints and inertials equal pybullet_data's aliengo.urdf (robot.md §1)."""
    ours = ET.parse(URDF).getroot()
    ref = ET.parse(Path(pybullet_data.getDataPath()) / "aliengo" / "aliengo.urdf").getroot()

    def nums(el: ET.Element | None, attr: str) -> list[float]:
        return [float(v) for v in el.get(attr, "0 0 0").split()] if el is not None else [0.0, 0.0, 0.0]

    def limits(joint: ET.Element) -> dict[str, float]:
        lim = joint.find("limit")
        return {} if lim is None else {k: float(v) for k, v in lim.attrib.items()}

    for joint in ref.iter("joint"):
        mine = ours.find(f"joint[@name='{joint.get('name')}']")
        assert mine is not None and mine.get("type") == joint.get("type"), joint.get("name")
        assert nums(mine.find("origin"), "xyz") == nums(joint.find("origin"), "xyz")
        assert nums(mine.find("axis"), "xyz") == nums(joint.find("axis"), "xyz")
        assert limits(mine) == limits(joint), joint.get("name")
    for link in ref.iter("link"):
        mine, theirs = ours.find(f"link[@name='{link.get('name')}']/inertial"), link.find("inertial")
        assert float(mine.find("mass").get("value")) == float(theirs.find("mass").get("value"))
        assert nums(mine.find("origin"), "xyz") == nums(theirs.find("origin"), "xyz")
        inertia = {k: float(v) for k, v in mine.find("inertia").attrib.items()}
        assert inertia == {k: float(v) for k, v in theirs.find("inertia").attrib.items()}, link.get("name")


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
    """PyBullet FK, fixed base at identity, q = 0: every arm frame of robot.md §3.2, EE included."""
    robot = load_robot(client, URDF, (0, 0, 0), (0, 0, 0, 1), fixed_base=True)
    for link, expected in FRAMES_AT_ZERO.items():
        state = p.getLinkState(
            robot.body_id, robot.link_index(link), computeForwardKinematics=True, physicsClientId=client
        )
        np.testing.assert_allclose(state[4], expected, atol=1e-6, err_msg=link)
        np.testing.assert_allclose(state[5], (0, 0, 0, 1), atol=1e-9, err_msg=link)


def test_centres_of_mass(client):
    """robot.md §3.3 / §4: arm CoM (folded, with gripper) in link00 and the whole-body CoM in the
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
    np.testing.assert_allclose(com(list(robot.links)), (0.035, 0.001, 0.020), atol=1e-3)


# ---------------------------------------------------------------------------------------------
# Dynamics under explicit PD at 500 Hz
# ---------------------------------------------------------------------------------------------
def test_standing_at_nominal_pose(client):
    """Nominal stance on flat ground, explicit PD for 2 s: the base settles and stays upright.

    Measured (legs kp 100 / kd 1): the trunk drops 2.75 cm at t ≈ 0.14 s while the PD picks up the
    load from zero torque, then settles at ≈ 1.93 cm (mean over the last 0.5 s). That static
    sag is what kp = 100 gives under the ≈ 13 N·m front-calf load (13 / 100 = 0.13 rad calf
    error). So the 2 cm bound applies to the settled sink; the transient peak is bounded at 3 cm.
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
    np.testing.assert_allclose(feet_z, 0.0265, atol=1e-3)  # feet touch the ground (toe r 0.0265)

    sinks, tilts = [], []
    for _ in range(int(2.0 / DT)):
        pd_step(robot, Q_LEGS, Q_ARM)
        pos, orn = robot.base_link_pose()
        up = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        sinks.append(height - pos[2])
        tilts.append(math.acos(min(1.0, up[2])))
    settled = float(np.mean(sinks[-int(0.5 / DT) :]))
    assert settled < 0.02, f"settled sink {settled:.4f} m"
    assert max(sinks) < 0.03, f"peak sink {max(sinks):.4f} m"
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
