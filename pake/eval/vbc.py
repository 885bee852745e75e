"""VBC (Liu et al. 2024, "Visual Whole-Body Control") as a method of ``pake evaluate``: a
decoupled controller, the legs and the arm each on their own (docs/baselines.md).

- Legs: our pretrained LLC tracks the velocity command with the torso command held at nominal
  (the spec's standing height, roll = pitch = 0): the torso is not used for reaching.
- Arm: damped-least-squares IK towards the EE target (:mod:`pake.kinematics.dls_ik`), a few steps
  per 100 Hz policy step from the *measured* arm joints and trunk pose, the result the arm's PD
  target (the partial reference's arm joints).

The env is the system env (:class:`SystemEnv`) without a KNF or an HLC: only how the partial
reference is produced differs (:meth:`VbcEnv.initial_reference`, :meth:`VbcEnv.references`), so
VBC is driven, scored and summarised exactly as PAKE is.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from pake.hlc.env import HLCEnvConfig, SystemEnv
from pake.kinematics.dls_ik import N_TORSO, ArmIK, target_in_base
from pake.kinematics.rotations import quat_to_matrix
from pake.rl.frozen import FrozenPolicy
from pake.robot import RobotSpec

if TYPE_CHECKING:  # the registry imports this module
    from pake.eval.methods import MethodInputs

# DLS steps per policy step, each from where the last one left the joints; the first from the
# measured ones. VBC takes one per control step (Liu et al. 2024): a tracking law, not a solver.
IK_ITERATIONS_PER_STEP = 1


class VbcEnv(SystemEnv):
    """``num_envs`` robots: the frozen LLC on the legs at a nominal torso, DLS IK on the arm."""

    def __init__(
        self,
        spec: RobotSpec,
        cfg: HLCEnvConfig,
        llc_policy: FrozenPolicy,
        num_envs: int = 1,
        iterations: int = IK_ITERATIONS_PER_STEP,
    ):
        super().__init__(spec, cfg, None, llc_policy=llc_policy, hlc_policy=None, learner=None, num_envs=num_envs)
        self.ik = ArmIK.from_spec(spec)
        self.iterations = iterations
        self.torso = np.array([spec.nominal_base_height, 0.0, 0.0])  # h, roll, pitch commanded throughout

    def initial_reference(self, pose: np.ndarray) -> np.ndarray:
        """Every episode starts at the nominal torso and the arm's home posture, where the IK
        then begins (the system env starts the arm at this reference's joints)."""
        return np.concatenate((self.torso, self.robot.nominal_arm))

    def references(self, rows: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Nominal torso; arm joints = ``iterations`` DLS steps from the measured arm joints
        towards the EE targets ``poses`` (in H), moved into the trunk frame by the measured trunk
        pose (height, roll, pitch in H)."""
        c = self.llc.context
        torso = torch.as_tensor(c.torso[rows], dtype=torch.float64)
        q_arm = torch.as_tensor(c.state.q[rows, self.llc.n_legs :], dtype=torch.float64)
        poses_t = torch.as_tensor(poses, dtype=torch.float64)
        with torch.no_grad():
            p_b, r_b = target_in_base(torso, poses_t[:, :3], quat_to_matrix(poses_t[:, 3:]))
            arm = self.ik.solve(q_arm, p_b, r_b, self.iterations).numpy()
        return np.concatenate((np.broadcast_to(self.torso, (len(rows), N_TORSO)), arm), axis=-1)


def build_vbc(inputs: MethodInputs, num_envs: int = 1) -> VbcEnv:
    """The VBC env of ``num_envs`` robots, its legs driven by the LLC in ``inputs.artifact``."""
    return VbcEnv(inputs.spec, inputs.env, FrozenPolicy.load(inputs.artifact), num_envs=num_envs)
