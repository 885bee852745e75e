"""The methods that ``pake evaluate`` compares. Each is one registry entry: a function that builds
an environment which tracks a given EE target and velocity command on its own (``step(None)``)
and reports per-episode errors in ``info["hlc_episode"]["errors"]``. A baseline (VBC-like,
UMI-on-Legs-like) is one more entry with its own env builder."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pake.hlc.env import HLCEnvConfig, SystemEnv
from pake.rl.frozen import FrozenPolicy
from pake.robot import RobotSpec


@dataclass(frozen=True)
class MethodInputs:
    """What methods may use: the robot, the env config and the trained artifacts' directories."""

    spec: RobotSpec
    env: HLCEnvConfig
    knf_ref: str
    artifacts_dir: str
    hlc_dir: Path  # the hlc artifact: hlc/ (policy) and llc/ (fine-tuned LLC)


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    build: Callable[..., SystemEnv]  # (inputs, num_envs=1) -> a system env of num_envs envs


def _knf(inp: MethodInputs):
    from pake.knf.decode import Knf

    return Knf.load(inp.knf_ref, inp.artifacts_dir, inp.spec)


def _pake(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    llc, hlc = FrozenPolicy.load(inp.hlc_dir / "llc"), FrozenPolicy.load(inp.hlc_dir / "hlc")
    return SystemEnv(inp.spec, inp.env, _knf(inp), llc_policy=llc, hlc_policy=hlc, learner=None, num_envs=num_envs)


def _no_hlc(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    llc = FrozenPolicy.load(inp.hlc_dir / "llc")
    return SystemEnv(inp.spec, inp.env, _knf(inp), llc_policy=llc, hlc_policy=None, learner=None, num_envs=num_envs)


METHODS: dict[str, Method] = {
    "PAKE": Method("PAKE", "HLC in the KNF latent space + fine-tuned LLC (paper Sec. III-D)", _pake),
    "(-)HLC": Method("(-)HLC", "ablation: KNF decoded at z = 0, same fine-tuned LLC (paper Sec. IV-B)", _no_hlc),
}
