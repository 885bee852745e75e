"""The simulator enforces what the robot description says: the configured foot–ground friction,
joint ranges, effort and velocity ratings, and arm–body contact."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from pake.robot import load_spec
from pake.sim.actuator import clip_effort, motor_command
from pake.sim.bullet_robot import load_robot
from pake.sim.world import SimWorld, WorldConfig

SPEC = load_spec()
Q0 = np.concatenate([SPEC.nominal_legs, SPEC.nominal_arm])
EFFORT = np.concatenate([SPEC.legs_effort, SPEC.arm_effort])
VELOCITY = np.concatenate([SPEC.legs_velocity, SPEC.arm_velocity])
G = 9.81


@pytest.fixture(scope="module")
def world():
    w = SimWorld(SPEC, WorldConfig())
    yield w
    w.close()


@pytest.mark.parametrize("mu", [0.3, 0.8, 1.5])
def test_effective_foot_friction_is_the_configured_ground_friction(world, mu):
    """Drag the standing robot (joints rigid) by a horizontal force at its four contact points,
    1.5 × the friction limit: from the acceleration, μ_eff = (F − m a) / (m g)."""
    cid, body = world.cid, world.body
    world.set_ground_friction(mu)
    world.reset(np.array([0.0, 0.0, SPEC.nominal_base_height - 0.025]), np.array([0.0, 0.0, 0.0, 1.0]), Q0)
    p.setJointMotorControlArray(
        body, world.joint_ids, p.POSITION_CONTROL, targetPositions=Q0.tolist(), forces=[1e4] * 18, physicsClientId=cid
    )
    for _ in range(200):  # settle on the ground
        p.stepSimulation(physicsClientId=cid)
    mass = sum(p.getDynamicsInfo(body, i, physicsClientId=cid)[0] for i in range(-1, p.getNumJoints(body, cid)))
    force = 1.5 * mu * mass * G
    radius = 0.0265  # the foot sphere: force at the contact point, so the drag does not tip the robot
    v = []
    for _ in range(100):
        for f in world.foot_ids:
            x, y, z = p.getLinkState(body, f, physicsClientId=cid)[0]
            p.applyExternalForce(body, f, [force / 4, 0, 0], [x, y, z - radius], p.WORLD_FRAME, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        v.append(p.getBaseVelocity(body, physicsClientId=cid)[0][0])
    t = np.arange(1, 101) * world.cfg.physics_dt
    accel = np.polyfit(t[20:], np.array(v[20:]), 1)[0]
    mu_eff = (force - mass * accel) / (mass * G)
    assert mu_eff == pytest.approx(mu, rel=0.05)
    p.setJointMotorControlArray(body, world.joint_ids, p.VELOCITY_CONTROL, forces=[0.0] * 18, physicsClientId=cid)


def test_motor_command_asks_for_the_rated_speed_with_the_torque_as_force():
    assert motor_command(12.0, 20.0) == (20.0, 12.0)
    assert motor_command(-12.0, 20.0) == (-20.0, 12.0)
    np.testing.assert_array_equal(
        clip_effort(np.array([50.0, -50.0, 3.0]), np.array([44.4, 35.0, 35.0])), [44.4, -35, 3]
    )


@pytest.fixture
def fixed_robot():
    cid = p.connect(p.DIRECT)
    p.setTimeStep(WorldConfig().physics_dt, physicsClientId=cid)
    p.setGravity(0, 0, -G, physicsClientId=cid)
    robot = load_robot(cid, SPEC.urdf_path, (0, 0, 1.0), fixed_base=True)
    yield robot
    p.disconnect(cid)


def push(robot, k: int, torque: float, seconds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Joint ``k`` pushed by ``torque`` through the speed-limited motor, as the world drives it
    (the others held by a PD), for ``seconds``: its position and velocity trace."""
    cid, ids = robot.client_id, robot.joint_indices(SPEC.actuated)
    for i, v in zip(ids, Q0):
        p.resetJointState(robot.body_id, i, float(v), 0.0, physicsClientId=cid)
    qs, qds = [], []
    for _ in range(int(seconds / WorldConfig().physics_dt)):
        st = p.getJointStates(robot.body_id, ids, physicsClientId=cid)
        tau = np.array([50.0 * (Q0[m] - st[m][0]) - st[m][1] for m in range(len(ids))])
        tau[k] = torque
        speeds, forces = zip(*(motor_command(t, v) for t, v in zip(clip_effort(tau, EFFORT), VELOCITY)))
        p.setJointMotorControlArray(
            robot.body_id, ids, p.VELOCITY_CONTROL, targetVelocities=speeds, forces=forces, physicsClientId=cid
        )
        p.stepSimulation(physicsClientId=cid)
        q, qd = p.getJointState(robot.body_id, ids[k], physicsClientId=cid)[:2]
        qs.append(q)
        qds.append(qd)
    return np.array(qs), np.array(qds)


@pytest.mark.parametrize("joint", SPEC.actuated)
def test_joint_range_holds_under_a_push(fixed_robot, joint):
    """1 s of a 20 N·m push toward each end of the range ends within 0.05 rad of the limit."""
    k = SPEC.actuated.index(joint)
    j = SPEC.urdf.joints[joint]
    for sign, limit in ((1.0, j.upper), (-1.0, j.lower)):
        q, _ = push(fixed_robot, k, 20.0 * sign)
        assert sign * (q[-1] - limit) < 0.05, f"{joint}: ends {sign * (q[-1] - limit):.3f} rad past {limit:.3f}"
        assert np.max(sign * (q - limit)) < 0.05, f"{joint}: overshoots {np.max(sign * (q - limit)):.3f} rad"


@pytest.mark.parametrize("joint", SPEC.actuated)
def test_velocity_rating_bounds_the_joint_speed(joint):
    """In zero gravity a joint pushed at its full effort rating speeds up to its velocity rating
    and no further, light arm links included."""
    cid = p.connect(p.DIRECT)
    try:
        p.setTimeStep(WorldConfig().physics_dt, physicsClientId=cid)
        robot = load_robot(cid, SPEC.urdf_path, (0, 0, 1.0), fixed_base=True)
        k = SPEC.actuated.index(joint)
        _, qd = push(robot, k, float(EFFORT[k]), seconds=0.3)
        assert np.abs(qd).max() < 1.01 * VELOCITY[k], f"{joint}: {np.abs(qd).max():.2f} rad/s"
        assert np.abs(qd).max() > 0.5 * VELOCITY[k], f"{joint} never got going"
    finally:
        p.disconnect(cid)


def test_world_torques_respect_effort_ratings(world):
    """A far-away target saturates the PD: no applied torque exceeds its effort rating."""
    world.set_ground_friction(0.8)
    world.reset(np.array([0.0, 0.0, SPEC.nominal_base_height]), np.array([0.0, 0.0, 0.0, 1.0]), Q0)
    far = Q0 + np.where(np.arange(18) % 2 == 0, 2.0, -2.0)
    saturated = False
    for _ in range(10):
        world.step(far)
        tau = world.state().tau
        assert np.all(np.abs(tau) <= EFFORT + 1e-9)
        saturated |= bool(np.any(np.isclose(np.abs(tau), EFFORT)))
    assert saturated


def test_arm_collides_with_the_body_and_legs_do_not_collide_with_each_other(world):
    """Turned into the trunk, the gripper touches it; no leg–leg or arm–arm pair is reported."""
    world.reset(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), Q0)
    cid, body = world.cid, world.body
    # The arm turned backwards and down: the gripper ends 9 cm deep in the trunk.
    into_trunk = dict(zip(SPEC.arm, (2.36, 2.5, -0.72, 0.82, 0.75, -2.28)))
    for name, v in into_trunk.items():
        p.resetJointState(body, world.robot.joints[name], v, 0.0, physicsClientId=cid)
    p.setGravity(0, 0, 0, physicsClientId=cid)
    p.stepSimulation(physicsClientId=cid)  # contacts (unlike closest points) respect the collision filter
    p.setGravity(0, 0, -G, physicsClientId=cid)
    pairs = {(c[3], c[4]) for c in p.getContactPoints(body, body, physicsClientId=cid)}
    arm = {world.robot.link_index(n) for n in SPEC.self_collision_arm}
    other = {world.robot.link_index(n) for n in SPEC.self_collision_body}
    assert pairs, "the gripper should touch the trunk"
    for a, b in pairs:
        assert (a in arm and b in other) or (b in arm and a in other), (a, b)
