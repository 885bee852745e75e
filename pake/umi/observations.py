"""UMI's observations: the EE target now and ahead, relative to the current EE pose, beside the
LLC's proprioception (Umi-on-Legs, Ha et al. 2024).

Each target k (time t + τ_k, the trajectory read in the current heading frame H) enters as
Δp_k = p*(t + τ_k) − p_ee(t) [m] and ΔR_k = R*(t + τ_k) · R_ee(t)ᵀ as rot6d (the rotation from
the current EE orientation to the target's), both in H: 9 numbers per target. UMI observes the
targets 0.02, 0.04 and 0.06 s and 1 s ahead relative to the EE; here the current one (τ = 0) comes
first. The rest of the actor observation is the LLC's proprioception blocks (leg, arm and torso
histories, the action history, now of all 18 joints); the critic adds the LLC's privileged
blocks. The LLC's command blocks (its EE-target history, partial reference and velocity
command) are left out: UMI has no such commands.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pake.mdp.frames import rot6d
from pake.mdp.observations import EE_FRAME, Block, ObservationBuilder, ObservationConfig

# Umi-on-Legs, Ha et al. 2024 (released config, ``target_obs_times``): the future targets it
# observes [s]; the current target (0 s) first is our addition.
UMI_FUTURE_TIMES = (0.02, 0.04, 0.06, 1.0)
TARGET_TIMES = (0.0, *UMI_FUTURE_TIMES)
N_TARGETS = len(TARGET_TIMES)
COMMAND_BLOCKS = ("ee_target_history", "partial_reference", "velocity_command")  # the LLC's, not UMI's
TARGETS_AFTER = "action_history"  # the target block's place in the vector


def target_steps(control_dt: float) -> np.ndarray:
    """The target times as control steps ahead (each a whole number of steps at 100 Hz)."""
    steps = np.rint(np.asarray(TARGET_TIMES) / control_dt).astype(np.int64)
    if not np.allclose(steps * control_dt, TARGET_TIMES):
        raise ValueError(f"control_dt={control_dt}: the UMI target times {TARGET_TIMES} s are not whole steps")
    return steps


def relative_targets(
    ee_pos: np.ndarray, ee_rot: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray
) -> np.ndarray:
    """(…, K, 9): per target, Δp = p* − p_ee and rot6d(R* · R_eeᵀ), everything in H. ``ee_pos``
    (…, 3), ``ee_rot`` (…, 3, 3), ``target_pos`` (…, K, 3), ``target_rot`` (…, K, 3, 3)."""
    dp = target_pos - ee_pos[..., None, :]
    dr = target_rot @ np.swapaxes(ee_rot, -1, -2)[..., None, :, :]
    return np.concatenate((dp, rot6d(dr)), axis=-1)


class UmiObservations(ObservationBuilder):
    """The LLC's builder with its command blocks replaced by UMI's target block, which reads the
    env's relative targets when the vector is assembled (``targets()``: (…, K, 9), noise-free as
    UMI's are)."""

    def __init__(
        self,
        cfg: ObservationConfig,
        n_legs: int,
        n_arm: int,
        n_feet: int,
        targets: Callable[[], np.ndarray],
        batch: tuple[int, ...] = (),
    ):
        super().__init__(cfg, n_legs, n_arm, n_legs + n_arm, n_feet, batch)

        def read(_: bool) -> np.ndarray:
            t = targets()
            return t.reshape(*t.shape[:-2], -1)

        block = Block(
            "ee_targets",
            N_TARGETS * EE_FRAME,
            read,
            f"EE targets at t + {list(TARGET_TIMES)} s relative to the current EE, in H: p* − p_ee [m], then "
            "rot6d(R* R_eeᵀ)",
            N_TARGETS,
        )
        blocks: list[Block] = []
        for b in self.blocks:
            if b.name not in COMMAND_BLOCKS:
                blocks.append(b)
            if b.name == TARGETS_AFTER:
                blocks.append(block)
        self.blocks = tuple(blocks)
