"""UMI as a method of ``pake evaluate``: the frozen UMI policy driving its env, which is reset and
stepped as a system env is (``reset_env(j, seed, options)``, ``step_batch(None)``,
``info["hlc_episode"]``) on the evaluation's episodes.

The evaluation's episode settings (timing, world, terminations, randomisation, initial joint
noise: the llc part of the env config it passes) replace the artifact's own, so that UMI runs the
same episodes as the other methods; its observations, actions and rewards stay those it was
trained with. Its episodes have no velocity command: ``options["velocity"]`` is ignored and the
velocity errors are NaN (n/a in the tables).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pake.artifacts.store import read_manifest
from pake.config import from_dict
from pake.hlc.env import HLCEnvConfig
from pake.llc.env import LLCEnvConfig
from pake.rl.frozen import FrozenPolicy
from pake.robot import RobotSpec
from pake.umi.env import EPISODE_KEY, UmiEnv, UmiEnvConfig

if TYPE_CHECKING:  # the registry imports this module
    from pake.eval.methods import MethodInputs

SYSTEM_EPISODE_KEY = "hlc_episode"  # what pake evaluate reads (the system env's key)
NO_COMMAND_ERRORS = ("vel_xy", "yaw_rate")  # UMI has no velocity command: NaN, n/a in the tables
# The llc settings that define an evaluation episode (stages/evaluate.py's EPISODE_SETTINGS
# without the velocity command ranges, which UMI has no use for).
EPISODE_FIELDS = ("world", "terminations", "randomization", "init_joint_noise", "episode_s", "settle_s")


class UmiPolicyEnv(UmiEnv):
    """A :class:`UmiEnv` whose ``step_batch(None)`` runs its frozen policy, with each finished
    episode's summary also under ``hlc_episode``, its velocity errors NaN."""

    def __init__(self, spec: RobotSpec, cfg: UmiEnvConfig, policy: FrozenPolicy, num_envs: int = 1):
        super().__init__(spec, cfg, num_envs=num_envs)
        self.policy = policy

    def step_batch(self, actions: np.ndarray | None = None):
        if actions is None:
            actions = self.policy(self.observation_batch())
        obs, reward, terminated, truncated, infos = super().step_batch(actions)
        none = dict.fromkeys(NO_COMMAND_ERRORS, float("nan"))
        for info in infos:
            if (ep := info.get(EPISODE_KEY)) is not None:
                errors, errors_all = {**ep["errors"], **none}, {**ep["errors_all"], **none}
                info[SYSTEM_EPISODE_KEY] = {**ep, "errors": errors, "errors_all": errors_all}
        return obs, reward, terminated, truncated, infos


def artifact_env(artifact: Path) -> UmiEnvConfig:
    """The env config a umi artifact was trained with (its manifest's ``config.env``)."""
    manifest = read_manifest(artifact)
    return from_dict(UmiEnvConfig, manifest["config"]["env"], source=f"umi {artifact} config:")


def with_episodes(cfg: UmiEnvConfig, llc: LLCEnvConfig) -> UmiEnvConfig:
    """``cfg`` with the episode settings of ``llc`` (:data:`EPISODE_FIELDS`)."""
    return dataclasses.replace(cfg, **{k: getattr(llc, k) for k in EPISODE_FIELDS})


def episode_env(cfg: UmiEnvConfig, reference: HLCEnvConfig | None = None) -> HLCEnvConfig:
    """The system env config whose llc part carries a umi config's episode settings (inside the
    reference method's system settings, if any): what pake evaluate compares between methods."""
    base = reference if reference is not None else HLCEnvConfig()
    llc = dataclasses.replace(base.llc, **{k: getattr(cfg, k) for k in EPISODE_FIELDS})
    return dataclasses.replace(base, llc=llc)


def build_umi(inputs: MethodInputs, num_envs: int = 1) -> UmiPolicyEnv:
    """The UMI env of ``num_envs`` robots on the evaluation's episodes, driven by the policy of
    the umi artifact ``inputs.artifact``."""
    cfg = with_episodes(artifact_env(inputs.artifact), inputs.env.llc)
    return UmiPolicyEnv(inputs.spec, cfg, FrozenPolicy.load(inputs.artifact), num_envs=num_envs)
