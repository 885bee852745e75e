"""The simulated world: a plane and the robot, explicit PD at 500 Hz under a 100 Hz policy.

This layer knows physics only — no commands, rewards or observations (those are MDP terms in
``pake/mdp``). One control step = ``substeps`` physics steps, each re-sending PD torques with
TORQUE_CONTROL (a PyBullet torque lasts one ``stepSimulation``), clipped to the effort limits
(paper Sec. III-C.1; PyBullet enforces no URDF effort limit itself).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from pake.errors import PakeError
from pake.robot import RobotSpec
from pake.sim.bullet_robot import load_robot


@dataclass
class WorldConfig:
    physics_dt: float = 0.002  # 500 Hz physics and PD (paper Sec. III-C.1)
    substeps: int = 5  # → 100 Hz policy (Sec. III-C.1)
    solver_iterations: int = 50  # PyBullet's default; fewer did not speed up this robot measurably
    joint_friction_velocity: float = 0.05  # rad/s: tanh smoothing of the Coulomb joint friction
    gui: bool = False

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.substeps


@dataclass
class RobotState:
    """Everything the MDP terms read, sampled once per control step (world frame, SI)."""

    base_pos: np.ndarray  # (3,) trunk link frame origin
    base_quat: np.ndarray  # (4,) x, y, z, w (PyBullet order) of the trunk link frame
    base_lin_vel: np.ndarray  # (3,) world
    base_ang_vel: np.ndarray  # (3,) world
    q: np.ndarray  # (18,) actuated joints in spec order
    qd: np.ndarray  # (18,)
    tau: np.ndarray  # (18,) motor torques of the last physics step
    power: float  # mean Σ|τ·q̇| over the control step [W]
    foot_pos: np.ndarray  # (4, 3)
    foot_vel: np.ndarray  # (4, 3)
    foot_contact: np.ndarray  # (4,) bool
    ee_pos: np.ndarray  # (3,)
    ee_quat: np.ndarray  # (4,) x, y, z, w
    ee_lin_vel: np.ndarray  # (3,)
    ee_ang_vel: np.ndarray  # (3,)
    fall_contact: bool  # a link listed as fall contact touches the ground


class SimWorld:
    """One PyBullet client holding a plane and one robot, stepped by explicit PD."""

    def __init__(self, spec: RobotSpec, cfg: WorldConfig, fall_contact_links: tuple[str, ...] = ()):
        self.spec, self.cfg = spec, cfg
        self.cid = p.connect(p.GUI if cfg.gui else p.DIRECT)
        cid = self.cid
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(cfg.physics_dt, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=cid)
        self.plane = p.loadURDF(str(_plane_urdf()), physicsClientId=cid)
        self.robot = load_robot(cid, spec.urdf_path, base_pos=(0.0, 0.0, spec.nominal_base_height))
        self.body = self.robot.body_id
        self.joint_ids = self.robot.joint_indices(spec.actuated)
        self.arm_slice = slice(len(spec.legs), len(spec.actuated))
        self.foot_ids = [self.robot.link_index(f) for f in spec.feet]
        self.ee_id = self.robot.link_index(spec.ee_link)
        self.fall_ids = {self.robot.link_index(n) for n in fall_contact_links}
        self.kp = np.concatenate([np.full(len(spec.legs), spec.legs_kp), spec.arm_kp])
        self.kd = np.concatenate([np.full(len(spec.legs), spec.legs_kd), spec.arm_kd])
        self.effort = np.concatenate([spec.legs_effort, spec.arm_effort])
        self._kp, self._kd, self._effort = self.kp.tolist(), self.kd.tolist(), self.effort.tolist()
        self._zeros = [0.0] * len(spec.actuated)
        self.joint_friction = np.zeros(len(spec.actuated))
        com = p.getDynamicsInfo(self.body, -1, physicsClientId=cid)[3:5]
        self._com_local = (tuple(com[0]), tuple(com[1]))
        self._com_inv = p.invertTransform(*self._com_local)
        self._tau = np.zeros(len(spec.actuated))
        self._q = [0.0] * len(spec.actuated)
        # Inverse dynamics works in PyBullet's joint order; the spec's order must be the same.
        if list(self.robot.movable) != list(spec.actuated):
            raise PakeError(f"{spec.urdf_path}: movable joints {self.robot.movable} differ from the spec order")

    # ---- configuration ----------------------------------------------------------------
    def set_ground_friction(self, mu: float) -> None:
        """Lateral friction of the ground (Bullet multiplies it with the feet's 1.0)."""
        p.changeDynamics(self.plane, -1, lateralFriction=float(mu), physicsClientId=self.cid)

    def set_joint_friction(self, friction: np.ndarray) -> None:
        """Coulomb friction torque [N·m] per actuated joint, acting against the joint velocity."""
        self.joint_friction = np.asarray(friction, dtype=np.float64)

    def reset(self, base_pos: np.ndarray, base_quat: np.ndarray, q: np.ndarray) -> None:
        """Place the trunk link frame at ``base_pos`` / ``base_quat`` (xyzw) at rest, joints at ``q``."""
        pos, orn = p.multiplyTransforms(base_pos, base_quat, *self._com_local)
        p.resetBasePositionAndOrientation(self.body, pos, orn, physicsClientId=self.cid)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
        for jid, v in zip(self.joint_ids, q):
            p.resetJointState(self.body, jid, float(v), 0.0, physicsClientId=self.cid)
        self._tau[:] = 0.0
        self._q = [float(v) for v in q]
        # Contacts are otherwise those of the last step before the reset.
        p.performCollisionDetection(physicsClientId=self.cid)

    # ---- stepping ---------------------------------------------------------------------
    def gravity_torques(self) -> np.ndarray:
        """Torques holding the current configuration against gravity (arm feed-forward), from the
        last physics step's joint positions."""
        return self.robot.gravity_torques(self.spec.actuated, self._q)

    def step(self, q_target: np.ndarray, tau_ff: np.ndarray | None = None) -> float:
        """One control step: ``substeps`` × (read joints, PD + feed-forward, clip, friction,
        stepSimulation). Returns the mean mechanical power Σ|τ·q̇| [W].

        The per-joint law runs on Python floats: for 18 joints that is ~30 % faster than small
        numpy arrays, and this loop runs 500 times per simulated second."""
        body, ids, cid = self.body, self.joint_ids, self.cid
        v0, tanh = self.cfg.joint_friction_velocity, math.tanh
        ff = self._zeros if tau_ff is None else tau_ff.tolist()
        gains = list(zip(self._kp, self._kd, self._effort, self.joint_friction.tolist(), q_target.tolist(), ff))
        power = 0.0
        for _ in range(self.cfg.substeps):
            states = p.getJointStates(body, ids, physicsClientId=cid)
            tau, applied = [], []
            for (q, qd, _, _), (kp, kd, limit, fric, target, u) in zip(states, gains):
                t = kp * (target - q) - kd * qd + u
                t = limit if t > limit else (-limit if t < -limit else t)
                tau.append(t)
                applied.append(t - fric * tanh(qd / v0))
                power += abs(t * qd)
            p.setJointMotorControlArray(body, ids, p.TORQUE_CONTROL, forces=applied, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
        self._tau = np.array(tau)
        self._q = [s[0] for s in states]
        return power / self.cfg.substeps

    # ---- sensing ----------------------------------------------------------------------
    def state(self, power: float = 0.0) -> RobotState:
        body, cid = self.body, self.cid
        com_pos, com_orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        base_pos, base_quat = p.multiplyTransforms(com_pos, com_orn, *self._com_inv)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        states = p.getJointStates(body, self.joint_ids, physicsClientId=cid)
        links = p.getLinkStates(
            body, self.foot_ids + [self.ee_id], computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=cid
        )
        contact = np.zeros(len(self.foot_ids), dtype=bool)
        fall = False
        for c in p.getContactPoints(bodyA=body, bodyB=self.plane, physicsClientId=cid):
            link = c[3]
            if link in self.fall_ids:
                fall = True
            elif link in self.foot_ids:
                contact[self.foot_ids.index(link)] = True
        ee = links[-1]
        feet = links[:-1]
        return RobotState(
            base_pos=np.asarray(base_pos),
            base_quat=np.asarray(base_quat),
            base_lin_vel=np.asarray(lin),
            base_ang_vel=np.asarray(ang),
            q=np.fromiter((s[0] for s in states), float, len(states)),
            qd=np.fromiter((s[1] for s in states), float, len(states)),
            tau=self._tau.copy(),
            power=power,
            foot_pos=np.array([f[4] for f in feet]),
            foot_vel=np.array([f[6] for f in feet]),
            foot_contact=contact,
            ee_pos=np.asarray(ee[4]),
            ee_quat=np.asarray(ee[5]),
            ee_lin_vel=np.asarray(ee[6]),
            ee_ang_vel=np.asarray(ee[7]),
            fall_contact=fall,
        )

    def close(self) -> None:
        if p.isConnected(self.cid):
            p.disconnect(self.cid)


def _plane_urdf():
    from pathlib import Path

    return Path(pybullet_data.getDataPath()) / "plane.urdf"
