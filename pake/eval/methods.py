"""The methods that ``pake evaluate`` compares. Each is one registry entry: the kind of artifact it
runs (``pake evaluate --method NAME=ARTIFACT``), a check that the artifact is one it can run, and
a function that builds an environment which tracks a given EE target and velocity command on its
own (``step_batch(None)``, ``reset_env``) and reports per-episode errors in
``info["hlc_episode"]``: ``errors`` averaged after the settling time and ``errors_all`` averaged
over every step from the start (what an episode that falls before settling is scored by; see
docs/evaluate.md). A baseline (VBC-like, UMI-on-Legs-like) is one more entry with its own env
builder, of the signature ``build(inputs, num_envs=1)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pake.hlc.env import HLCEnvConfig, SystemEnv, env_latent_search
from pake.rl.frozen import FrozenPolicy
from pake.robot import RobotSpec


@dataclass(frozen=True)
class MethodInputs:
    """What a method's env builder may use: the robot, the env config it runs in (its own
    artifact's, with the evaluation's episode timing), its artifact directory and, for a
    method that needs one, the KNF (the artifact's own ``knf`` input) and the artifact root."""

    spec: RobotSpec
    env: HLCEnvConfig
    artifact: Path  # the method's own artifact directory (of kind Method.kind)
    knf_ref: str | None = None  # the KNF artifact's path, where Method.knf is not "none"
    artifacts_dir: str | None = None  # the artifact root the KNF is loaded from
    # The constant latent the z = 0 methods decode at instead of 0 (pake latent-headroom); None: 0.
    latent: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Method:
    """One evaluated method. ``check`` gets the artifact's config and says why this method cannot
    run it (one phrase), or returns None."""

    name: str
    description: str
    kind: str  # the artifact kind it runs: "hlc" or "llc"
    build: Callable[..., SystemEnv]  # (inputs: MethodInputs, num_envs: int = 1) -> env of num_envs envs
    check: Callable[[dict], str | None] = lambda config: None  # default: any artifact of its kind
    # Where its KNF comes from: "input" (the KNF the artifact was trained with, its input "knf"),
    # "flag" (``pake evaluate --knf``: an LLC artifact records none) or "none" (a baseline).
    knf: Literal["input", "flag", "none"] = "input"


def _knf(inp: MethodInputs):
    from pake.knf.decode import Knf

    if inp.knf_ref is None or inp.artifacts_dir is None:
        raise ValueError("this method needs a KNF: MethodInputs.knf_ref and artifacts_dir")
    return Knf.load(inp.knf_ref, inp.artifacts_dir, inp.spec)


def _pake(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    """The HLC (``hlc/``) choosing z (around the latent search's where ``env.hlc_prior`` says so),
    the KNF decoding, the fine-tuned LLC (``llc/``) tracking."""
    llc, hlc = FrozenPolicy.load(inp.artifact / "llc"), FrozenPolicy.load(inp.artifact / "hlc")
    knf = _knf(inp)
    search = env_latent_search(inp.spec, inp.env, knf) if inp.env.hlc_prior == "search" else None
    return SystemEnv(
        inp.spec, inp.env, knf, llc_policy=llc, hlc_policy=hlc, learner=None, num_envs=num_envs, latent_search=search
    )


def _zero_latent(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    """The KNF decoded at z = 0, the artifact's ``llc/`` tracking: no HLC."""
    return _at_zero(inp, FrozenPolicy.load(inp.artifact / "llc"), num_envs)


def _pretrained_at_zero(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    """The KNF decoded at z = 0, a stage-2 LLC artifact (its policy at the root) tracking: the
    system before any stage-3 fine-tuning."""
    return _at_zero(inp, FrozenPolicy.load(inp.artifact), num_envs)


def _at_zero(inp: MethodInputs, llc: FrozenPolicy, num_envs: int) -> SystemEnv:
    fixed = None if inp.latent is None else np.asarray(inp.latent)
    return SystemEnv(
        inp.spec,
        inp.env,
        _knf(inp),
        llc_policy=llc,
        hlc_policy=None,
        learner=None,
        num_envs=num_envs,
        fixed_latent=fixed,
    )


def _latent_search(inp: MethodInputs, num_envs: int = 1) -> SystemEnv:
    """The KNF decoded at the latent search's z for each EE target (the artifact's
    ``env.latent_search`` settings), the artifact's ``llc/`` tracking."""
    knf = _knf(inp)
    search = env_latent_search(inp.spec, inp.env, knf)
    llc = FrozenPolicy.load(inp.artifact / "llc")
    return SystemEnv(
        inp.spec, inp.env, knf, llc_policy=llc, hlc_policy=None, learner=None, num_envs=num_envs, latent_search=search
    )


def _vbc(inp: MethodInputs, num_envs: int = 1):
    """VBC: the pretrained LLC's legs with the torso at nominal, a DLS IK arm (pake/eval/vbc.py)."""
    from pake.eval.vbc import build_vbc

    return build_vbc(inp, num_envs)


def _umi(inp: MethodInputs, num_envs: int = 1):
    """Umi-on-Legs: one end-to-end policy for all 18 joints, no velocity command (pake/umi/)."""
    from pake.umi.eval import build_umi

    return build_umi(inp, num_envs)


def _with_hlc(config: dict) -> str | None:
    return "is a (−)HLC ablation run (ablation = true), it has no HLC" if config.get("ablation") else None


def _large_hlc(config: dict) -> str | None:
    if (why := _with_hlc(config)) is not None:
        return why
    return None if config.get("size", "large") == "large" else f"has an HLC of size {config.get('size')!r}, not 'large'"


def _small_hlc(config: dict) -> str | None:
    if (why := _with_hlc(config)) is not None:
        return why
    return None if config.get("size") == "small" else f"has an HLC of size {config.get('size')!r}, not 'small'"


def _ablation(config: dict) -> str | None:
    if not config.get("ablation"):
        return "was trained with an HLC (ablation = false), not the (−)HLC ablation"
    if config.get("ablation_latent", "zero") != "zero":
        return (
            "had its LLC fine-tuned at the latent search's z (ablation_latent = 'search'), not at z = 0;"
            " run it as 'Latent search'"
        )
    return None


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("PAKE", "HLC in the KNF latent space + fine-tuned LLC (paper Sec. III-D)", "hlc", _pake, _large_hlc),
        Method("HLC-small", "PAKE with the smaller HLC network (paper Sec. IV-B)", "hlc", _pake, _small_hlc),
        Method(
            "(-)HLC",
            "ablation: stage 3 trained without an HLC, its LLC run with the KNF at z = 0 (paper Sec. IV-B)",
            "hlc",
            _zero_latent,
            _ablation,
        ),
        Method(
            "(-)HLC on PAKE's LLC",
            "diagnostic: the KNF at z = 0 on PAKE's fine-tuned LLC (the same artifact, its HLC left out)",
            "hlc",
            _zero_latent,
            _with_hlc,
        ),
        Method(
            "Latent search",
            "not the paper's: z per EE target, searched for the most nominal decoded torso (pake/hlc/latent_search.py),"
            " on the artifact's fine-tuned LLC",
            "hlc",
            _latent_search,
        ),
        Method(
            "LLC at z=0",
            "diagnostic: the KNF (pake evaluate --knf) at z = 0 on a pretrained LLC, before stage 3",
            "llc",
            _pretrained_at_zero,
            knf="flag",
        ),
        Method(
            "VBC",
            "baseline (Liu et al. 2024): RL legs (the pretrained LLC, torso at nominal) + DLS IK arm",
            "llc",
            _vbc,
            knf="none",
        ),
        Method(
            "Umi-on-Legs",
            "baseline (Ha et al. 2024): one end-to-end PPO policy for all joints, EE targets in the body frame",
            "umi",
            _umi,
            knf="none",
        ),
    )
}
