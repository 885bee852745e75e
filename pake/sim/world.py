"""The simulated world: a plane and the robot, explicit PD at 500 Hz under a 100 Hz policy.

This layer knows physics only — no commands, rewards or observations (those are MDP terms in
``pake/mdp``). One control step = ``substeps`` physics steps, each re-sending the explicit PD
torques (paper Sec. III-C.1), clipped to the effort ratings and applied through Bullet's velocity
motor so that no joint is driven past its velocity rating (``pake.sim.actuator``; PyBullet
enforces no URDF effort or velocity limit itself). Joint ranges are PyBullet's joint limits.

Contact: every robot link has lateral friction 1.0 (PyBullet's default for a URDF without
``<contact>`` is 0.5) because Bullet multiplies the two bodies' coefficients: the ground's
friction is then the effective foot–ground coefficient. Arm links collide with the trunk, hips
and thighs (the spec's ``self_collision`` groups) and with nothing else of the robot.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

from pake.errors import PakeError
from pake.robot import RobotSpec
from pake.sim.actuator import motor_command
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
    """Everything the MDP terms read, sampled once per control step (world frame, SI).

    One robot's state, or a batch of them (every field gains a leading env dimension; the LLC
    env keeps one batch for all of its worlds, and each world writes its row)."""

    base_pos: np.ndarray  # (3,) trunk link frame origin
    base_quat: np.ndarray  # (4,) x, y, z, w (PyBullet order) of the trunk link frame
    base_rot: np.ndarray  # (3, 3) the same orientation as a matrix
    base_lin_vel: np.ndarray  # (3,) world
    base_ang_vel: np.ndarray  # (3,) world
    q: np.ndarray  # (18,) actuated joints in spec order
    qd: np.ndarray  # (18,)
    tau: np.ndarray  # (18,) motor torques of the last physics step
    power: float | np.ndarray  # mean Σ|τ·q̇| over the control step [W]
    foot_pos: np.ndarray  # (4, 3)
    foot_vel: np.ndarray  # (4, 3)
    foot_contact: np.ndarray  # (4,) bool
    ee_pos: np.ndarray  # (3,)
    ee_quat: np.ndarray  # (4,) x, y, z, w
    ee_rot: np.ndarray  # (3, 3)
    ee_lin_vel: np.ndarray  # (3,)
    ee_ang_vel: np.ndarray  # (3,)
    fall_contact: bool | np.ndarray  # a link listed as fall contact touches the ground
    arm_contact: bool | np.ndarray  # the arm touches the body (the spec's self-collision pairs)

    @classmethod
    def zeros(cls, n: int, n_joints: int, n_feet: int) -> RobotState:
        """A batch of ``n`` states, to be filled by :meth:`SimWorld.state_into`."""
        shapes = {
            "base_pos": (3,), "base_quat": (4,), "base_rot": (3, 3), "base_lin_vel": (3,), "base_ang_vel": (3,),
            "q": (n_joints,), "qd": (n_joints,), "tau": (n_joints,), "power": (),
            "foot_pos": (n_feet, 3), "foot_vel": (n_feet, 3), "foot_contact": (n_feet,),
            "ee_pos": (3,), "ee_quat": (4,), "ee_rot": (3, 3), "ee_lin_vel": (3,), "ee_ang_vel": (3,),
            "fall_contact": (), "arm_contact": (),
        }  # fmt: skip
        bools = ("foot_contact", "fall_contact", "arm_contact")
        return cls(**{k: np.zeros((n, *v), dtype=bool if k in bools else float) for k, v in shapes.items()})

    def row(self, j: int) -> RobotState:
        """Robot ``j`` of a batch (views, no copies)."""
        return RobotState(**{f.name: getattr(self, f.name)[j] for f in dataclasses.fields(self)})


class SimWorld:
    """One PyBullet client holding a plane and one robot, stepped by explicit PD."""

    def __init__(self, spec: RobotSpec, cfg: WorldConfig):
        self.spec, self.cfg = spec, cfg
        self.cid = p.connect(p.GUI if cfg.gui else p.DIRECT)
        cid = self.cid
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(cfg.physics_dt, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=cid)
        self.plane = p.loadURDF(str(_plane_urdf()), physicsClientId=cid)
        self.robot = load_robot(
            cid,
            spec.urdf_path,
            base_pos=(0.0, 0.0, spec.nominal_base_height),
            self_collision=(spec.self_collision_arm, spec.self_collision_body),
        )
        self.body = self.robot.body_id
        self.joint_ids = self.robot.joint_indices(spec.actuated)
        self.arm_slice = slice(len(spec.legs), len(spec.actuated))
        self.foot_ids = [self.robot.link_index(f) for f in spec.feet]
        self.ee_id = self.robot.link_index(spec.ee_link)
        self.fall_ids = {self.robot.link_index(n) for n in spec.fall_contact}
        self.kp = np.concatenate([np.full(len(spec.legs), spec.legs_kp), spec.arm_kp])
        self.kd = np.concatenate([np.full(len(spec.legs), spec.legs_kd), spec.arm_kd])
        self.effort = np.concatenate([spec.legs_effort, spec.arm_effort])
        self.velocity = np.concatenate([spec.legs_velocity, spec.arm_velocity])
        self._kp, self._kd = self.kp.tolist(), self.kd.tolist()
        self._effort, self._velocity = self.effort.tolist(), self.velocity.tolist()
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
        """Lateral friction of the ground = the effective foot–ground coefficient (the robot's
        links have 1.0, and Bullet multiplies the two)."""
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
        """One control step: ``substeps`` × (read joints, PD + feed-forward, effort clip,
        friction, speed-limited motor, stepSimulation). Returns the mean mechanical power Σ|τ·q̇| [W].

        The per-joint law runs on Python floats: for 18 joints that is ~30 % faster than small
        numpy arrays, and this loop runs 500 times per simulated second."""
        body, ids, cid = self.body, self.joint_ids, self.cid
        v0, tanh = self.cfg.joint_friction_velocity, math.tanh
        ff = self._zeros if tau_ff is None else tau_ff.tolist()
        gains = list(
            zip(self._kp, self._kd, self._effort, self._velocity, self.joint_friction.tolist(), q_target.tolist(), ff)
        )
        power = 0.0
        for _ in range(self.cfg.substeps):
            states = p.getJointStates(body, ids, physicsClientId=cid)
            tau, speeds, forces = [], [], []
            for (q, qd, _, _), (kp, kd, effort, vmax, fric, target, u) in zip(states, gains):
                t = kp * (target - q) - kd * qd + u
                t = effort if t > effort else (-effort if t < -effort else t)
                tau.append(t)
                speed, force = motor_command(t - fric * tanh(qd / v0), vmax)
                speeds.append(speed)
                forces.append(force)
                power += abs(t * qd)
            p.setJointMotorControlArray(
                body, ids, p.VELOCITY_CONTROL, targetVelocities=speeds, forces=forces, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
        self._tau = np.array(tau)
        self._q = [s[0] for s in states]
        return power / self.cfg.substeps

    # ---- sensing ----------------------------------------------------------------------
    def state(self, power: float = 0.0) -> RobotState:
        """The robot's state now (a fresh single state; the env uses :meth:`state_into`)."""
        out = RobotState.zeros(1, len(self.joint_ids), len(self.foot_ids))
        self.state_into(out, 0, power)
        return out.row(0)

    def state_into(self, out: RobotState, j: int, power: float = 0.0) -> None:
        """Write the robot's state now into row ``j`` of the batch ``out``."""
        body, cid = self.body, self.cid
        com_pos, com_orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        base_pos, base_quat = p.multiplyTransforms(com_pos, com_orn, *self._com_inv)
        lin, ang = p.getBaseVelocity(body, physicsClientId=cid)
        states = p.getJointStates(body, self.joint_ids, physicsClientId=cid)
        links = p.getLinkStates(
            body, self.foot_ids + [self.ee_id], computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=cid
        )
        contact = out.foot_contact[j]
        contact[:] = False
        fall = False
        for c in p.getContactPoints(bodyA=body, bodyB=self.plane, physicsClientId=cid):
            link = c[3]
            if link in self.fall_ids:
                fall = True
            elif link in self.foot_ids:
                contact[self.foot_ids.index(link)] = True
        ee = links[-1]
        # ``out`` is a batch, so its scalar-per-robot fields are arrays (np.asarray: the same object).
        np.asarray(out.arm_contact)[j] = bool(p.getContactPoints(bodyA=body, bodyB=body, physicsClientId=cid))
        out.base_pos[j] = base_pos
        out.base_quat[j] = base_quat
        out.base_rot[j].flat = p.getMatrixFromQuaternion(base_quat)
        out.base_lin_vel[j] = lin
        out.base_ang_vel[j] = ang
        out.q[j] = [s[0] for s in states]
        out.qd[j] = [s[1] for s in states]
        out.tau[j] = self._tau
        np.asarray(out.power)[j] = power
        out.foot_pos[j] = [f[4] for f in links[:-1]]
        out.foot_vel[j] = [f[6] for f in links[:-1]]
        out.ee_pos[j] = ee[4]
        out.ee_quat[j] = ee[5]
        out.ee_rot[j].flat = p.getMatrixFromQuaternion(ee[5])
        out.ee_lin_vel[j] = ee[6]
        out.ee_ang_vel[j] = ee[7]
        np.asarray(out.fall_contact)[j] = fall

    def close(self) -> None:
        if p.isConnected(self.cid):
            p.disconnect(self.cid)


def _plane_urdf():
    from pathlib import Path

    return Path(pybullet_data.getDataPath()) / "plane.urdf"
