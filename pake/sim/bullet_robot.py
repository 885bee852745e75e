"""Load the robot into a PyBullet client, ready for explicit torque control.

Loading choices (docs/robot.md#what-the-simulator-does-with-it):
- ``URDF_USE_INERTIA_FROM_FILE`` (else PyBullet recomputes inertia from the collision shapes)
  and ``URDF_USE_IMPLICIT_CYLINDER`` (true cylinders, not convex hulls); fixed links are NOT
  merged, so the toes, ``gripperStator`` and the EE link ``gripperMover`` keep their own ids.
- PyBullet joint damping is zeroed on every joint (the Z1 URDF's ``damping`` 1.0 / 2.0 would
  otherwise fight the explicit PD; any damping wanted belongs in the PD law's kd).
- Link linear/angular damping is zeroed too (PyBullet's default 0.04 is an artificial drag on
  every link; dissipation comes only from the PD kd and the contacts).
- Every link's lateral friction is 1.0 (PyBullet's default for a URDF without ``<contact>`` is
  0.5, and Bullet multiplies the two bodies' coefficients), so a contact's friction is the
  other body's: the ground's friction setting is the effective foot–ground coefficient.
- With ``self_collision`` = (arm links, body links), the robot collides with itself in those
  pairs only (``URDF_USE_SELF_COLLISION``, every other pair of its links filtered out).
- The default velocity motors are switched off (VELOCITY_CONTROL, force 0), so torques sent
  with TORQUE_CONTROL act alone. Those torques last one ``stepSimulation``: re-send each step.
  (The simulated world drives the joints through the velocity motors instead, each physics step:
  see ``pake.sim.actuator``.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

LOAD_FLAGS = p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER
LINK_FRICTION = 1.0  # the neutral element of Bullet's product of the two bodies' coefficients


@dataclass
class BulletRobot:
    client_id: int
    body_id: int
    fixed_base: bool
    joints: dict[str, int]  # every joint (fixed ones included) -> PyBullet joint index
    links: dict[str, int]  # every link -> PyBullet link index (the base link is -1)
    movable: list[str]  # non-fixed joints in PyBullet order (= the URDF order)

    def joint_indices(self, names: Sequence[str]) -> list[int]:
        return [self.joints[n] for n in names]

    def link_index(self, name: str) -> int:
        return self.links[name]

    def base_link_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose (xyz, xyzw quaternion) of the base LINK frame (the URDF ``trunk`` frame).

        ``getBasePositionAndOrientation`` reports the base's inertial (CoM, principal-axes) frame.
        """
        cid = self.client_id
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=cid)
        local_pos, local_orn = p.getDynamicsInfo(self.body_id, -1, physicsClientId=cid)[3:5]
        inv_pos, inv_orn = p.invertTransform(local_pos, local_orn, physicsClientId=cid)
        pos, orn = p.multiplyTransforms(pos, orn, inv_pos, inv_orn, physicsClientId=cid)
        return np.array(pos), np.array(orn)

    def joint_states(self, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of the named joints."""
        states = p.getJointStates(self.body_id, self.joint_indices(names), physicsClientId=self.client_id)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def apply_torques(self, names: Sequence[str], tau: np.ndarray) -> None:
        """TORQUE_CONTROL for one physics step (PyBullet does not clip to the URDF effort)."""
        p.setJointMotorControlArray(
            self.body_id,
            self.joint_indices(names),
            p.TORQUE_CONTROL,
            forces=[float(t) for t in tau],
            physicsClientId=self.client_id,
        )

    def gravity_torques(self, names: Sequence[str], q_movable: Sequence[float] | None = None) -> np.ndarray:
        """Joint torques that hold the current configuration (or ``q_movable``, all movable joints
        in PyBullet order, to skip reading the joint states again) against gravity.

        Inverse dynamics with zero joint velocities and accelerations (and, for a floating
        base, zero base acceleration at the current base pose; PyBullet then wants the full
        7 + n position and 6 + n velocity vectors). Exact gravity compensation for the arm:
        its torques do not depend on how the base is held, only on the base orientation.
        With a fixed base PyBullet ignores the base orientation, so keep it upright there.
        """
        q = list(q_movable) if q_movable is not None else list(self.joint_states(self.movable)[0])
        pos = list(q)
        n_dof = len(q)
        if not self.fixed_base:  # the base pose here is the trunk's inertial frame, as ID expects
            base_pos, base_orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client_id)
            pos = list(base_pos) + list(base_orn) + pos
            n_dof += 6
        zeros = [0.0] * n_dof
        tau = p.calculateInverseDynamics(self.body_id, pos, zeros, zeros, physicsClientId=self.client_id)
        tau_joints = dict(zip(self.movable, tau[n_dof - len(q) :]))
        return np.array([tau_joints[n] for n in names])


def load_robot(
    client_id: int,
    urdf_path: str | Path,
    base_pos: Sequence[float] = (0.0, 0.0, 0.0),
    base_orn: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    fixed_base: bool = False,
    self_collision: tuple[Sequence[str], Sequence[str]] | None = None,
) -> BulletRobot:
    """Load the URDF with the base link frame at ``base_pos`` / ``base_orn`` (xyzw quaternion);
    ``self_collision`` = (group A, group B): link names that collide across the two groups."""
    flags = LOAD_FLAGS | (p.URDF_USE_SELF_COLLISION if self_collision else 0)
    body = p.loadURDF(
        str(urdf_path),
        list(base_pos),
        list(base_orn),
        useFixedBase=fixed_base,
        flags=flags,
        physicsClientId=client_id,
    )
    joints: dict[str, int] = {}
    links = {p.getBodyInfo(body, physicsClientId=client_id)[0].decode(): -1}
    movable: list[str] = []
    for i in range(p.getNumJoints(body, physicsClientId=client_id)):
        info = p.getJointInfo(body, i, physicsClientId=client_id)
        name, kind, link = info[1].decode(), info[2], info[12].decode()
        joints[name], links[link] = i, i
        if kind != p.JOINT_FIXED:
            movable.append(name)
    for i in links.values():
        p.changeDynamics(
            body,
            i,
            jointDamping=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
            lateralFriction=LINK_FRICTION,
            physicsClientId=client_id,
        )
    if self_collision:
        _filter_self_collision(client_id, body, links, *self_collision)
    p.setJointMotorControlArray(
        body, [joints[n] for n in movable], p.VELOCITY_CONTROL, forces=[0.0] * len(movable), physicsClientId=client_id
    )
    return BulletRobot(client_id, body, fixed_base, joints, links, movable)


def _filter_self_collision(
    cid: int, body: int, links: dict[str, int], group_a: Sequence[str], group_b: Sequence[str]
) -> None:
    """Keep only the (A, B) link pairs of the robot's self-collision."""
    keep = {frozenset((links[a], links[b])) for a in group_a for b in group_b}
    ids = sorted(links.values())
    for k, i in enumerate(ids):
        for j in ids[k + 1 :]:
            if frozenset((i, j)) not in keep:
                p.setCollisionFilterPair(body, body, i, j, 0, physicsClientId=cid)


def pd_torque(
    q: np.ndarray,
    qd: np.ndarray,
    q_target: np.ndarray,
    kp: np.ndarray | float,
    kd: np.ndarray | float,
    effort_limit: np.ndarray | float,
    tau_ff: np.ndarray | None = None,
) -> np.ndarray:
    """Explicit PD torque ``kp (q_target - q) - kd qd + tau_ff``, clipped to ±``effort_limit``."""
    tau = np.asarray(kp) * (np.asarray(q_target) - np.asarray(q)) - np.asarray(kd) * np.asarray(qd)
    if tau_ff is not None:
        tau = tau + np.asarray(tau_ff)
    limit = np.asarray(effort_limit)
    return np.clip(tau, -limit, limit)
