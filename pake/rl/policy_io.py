"""A PPO policy and its observation normaliser on disk as safetensors + JSON: loading runs no code.

SB3 saves a policy as a zip whose ``data`` entry unpickles objects, and VecNormalize as a pickle:
loading either executes whatever a crafted file carries. Here a policy directory holds

- ``policy.safetensors``: the inference part, the actor (trunk, action head, log std) and the
  observation normaliser's running mean and variance per observation key;
- ``training.safetensors`` (optional): what only training needs, the critic, the Adam moments
  and the return normaliser;
- ``policy.json``: the format, the spaces' sizes and bounds, the network sizes, the normaliser's
  settings, the optimiser's hyperparameters and the step counter.

Continuing a training rebuilds SB3's objects (PPO, VecNormalize) from the run's own config and
then loads these tensors into them (:func:`restore_training`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from safetensors.torch import load_file, save_file

from pake.artifacts.store import TRAINING_STATE
from pake.errors import PakeError
from pake.safe_io import flatten_optimizer, unflatten_optimizer

FORMAT = 1
POLICY_TENSORS = "policy.safetensors"
TRAINING_TENSORS = TRAINING_STATE  # an optional part of an artifact (pake/artifacts/store.py)
POLICY_JSON = "policy.json"
POLICY_FILES = (POLICY_TENSORS, POLICY_JSON)  # what inference needs
ACTOR_PREFIXES = ("log_std", "mlp_extractor.estimator.", "mlp_extractor.policy_net.", "action_net.")
NORM, OPT, RET, EST_OPT = "normalizer.", "optimizer.", "return_normalizer.", "estimator_optimizer."
FIRST_LAYER = "mlp_extractor.policy_net.0.weight"  # the actor's input layer


@dataclass
class ObsNormalizer:
    """VecNormalize's observation normalisation, frozen: (obs − mean) / √(var + ε), clipped."""

    mean: dict[str, np.ndarray]
    var: dict[str, np.ndarray]
    clip_obs: float
    epsilon: float

    def normalize_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = dict(obs)
        for key, mean in self.mean.items():
            z = (obs[key] - mean) / np.sqrt(self.var[key] + self.epsilon)
            out[key] = np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)
        return out


# ---- saving ---------------------------------------------------------------------------------
def save_policy(model, venv, directory: Path, training: bool = True) -> None:
    """Write ``model``'s policy and ``venv``'s (a VecNormalize) statistics into ``directory``;
    ``training=False`` leaves out the critic, the optimiser state and the return statistics."""
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}
    actor = {k: v for k, v in state.items() if k.startswith(ACTOR_PREFIXES)}
    for key, rms in venv.obs_rms.items():
        actor[f"{NORM}{key}.mean"] = torch.as_tensor(rms.mean, dtype=torch.float64)
        actor[f"{NORM}{key}.var"] = torch.as_tensor(rms.var, dtype=torch.float64)
    save_file(actor, str(directory / POLICY_TENSORS))
    opt_meta: dict[str, Any] = {}
    est_meta: dict[str, Any] | None = None
    if training:
        rest = {k: v for k, v in state.items() if not k.startswith(ACTOR_PREFIXES)}
        opt_tensors, opt_meta = flatten_optimizer(model.policy.optimizer.state_dict(), OPT)
        rest.update(opt_tensors)
        if (est := getattr(model.policy, "estimator_optimizer", None)) is not None:
            est_tensors, est_meta = flatten_optimizer(est.state_dict(), EST_OPT)
            rest.update(est_tensors)
        rest[f"{RET}mean"] = torch.as_tensor(np.asarray(venv.ret_rms.mean), dtype=torch.float64).reshape(-1)
        rest[f"{RET}var"] = torch.as_tensor(np.asarray(venv.ret_rms.var), dtype=torch.float64).reshape(-1)
        save_file(rest, str(directory / TRAINING_TENSORS))
    elif (directory / TRAINING_TENSORS).exists():
        (directory / TRAINING_TENSORS).unlink()
    obs_space, act_space = model.observation_space, model.action_space
    meta = {
        "format": FORMAT,
        "observation": {k: int(s.shape[0]) for k, s in obs_space.spaces.items()},
        "action": {"low": act_space.low.tolist(), "high": act_space.high.tolist()},
        "net": {
            "pi": list(model.policy._pi),
            "vf": list(model.policy._vf),
            "sde": bool(model.use_sde),
            "estimator": model.policy._estimator,
        },
        "normalizer": {
            "keys": list(venv.obs_rms),
            "count": {k: float(r.count) for k, r in venv.obs_rms.items()},
            "clip_obs": float(venv.clip_obs),
            "clip_reward": float(venv.clip_reward),
            "epsilon": float(venv.epsilon),
            "gamma": float(venv.gamma),
            "norm_obs": bool(venv.norm_obs),
            "norm_reward": bool(venv.norm_reward),
            "return_count": float(venv.ret_rms.count),
        },
        "num_timesteps": int(model.num_timesteps),
        "optimizer": opt_meta,
        "estimator_optimizer": est_meta,
        "training_state": training,
    }
    (directory / POLICY_JSON).write_text(json.dumps(meta, indent=1) + "\n")


# ---- loading --------------------------------------------------------------------------------
def read_meta(directory: Path) -> dict:
    """The policy's JSON, checked for its format; a one-line error names what is wrong."""
    d = Path(directory)
    if not (d / POLICY_JSON).is_file() and (d / "policy.zip").is_file():
        raise PakeError(
            f"policy {d}: in the old pickle-based format (policy.zip, vecnormalize.pkl), which pake no longer "
            "loads because unpickling runs code; retrain it, or convert it with the pake release that wrote it"
        )
    for name in POLICY_FILES:
        if not (d / name).is_file():
            raise PakeError(f"policy {d}: missing {name}")
    try:
        meta = json.loads((d / POLICY_JSON).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PakeError(f"policy {d}: {POLICY_JSON} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PakeError(f"policy {d}: {POLICY_JSON} has format {meta.get('format')!r}, expected {FORMAT}")
    return meta


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except Exception as exc:  # noqa: BLE001 — any unreadable file is one user-facing error
        raise PakeError(f"policy {path.parent}: cannot read {path.name} ({type(exc).__name__}: {exc})") from None


def spaces_of(meta: dict) -> tuple[spaces.Dict, spaces.Box]:
    obs = spaces.Dict({k: spaces.Box(-np.inf, np.inf, (n,), np.float32) for k, n in meta["observation"].items()})
    act = meta["action"]
    return obs, spaces.Box(np.array(act["low"], np.float32), np.array(act["high"], np.float32), dtype=np.float32)


def load_actor(directory: Path):
    """The policy network with the actor's weights (the critic is left at its initialisation) and
    the frozen observation normaliser, for inference."""
    from pake.rl.policy import AsymmetricActorCriticPolicy

    d = Path(directory)
    meta = read_meta(d)
    tensors = _tensors(d / POLICY_TENSORS)
    obs_space, act_space = spaces_of(meta)
    net = meta["net"]
    policy = AsymmetricActorCriticPolicy(  # gSDE's log_std is a matrix: the network must match it
        obs_space, act_space, lambda _: 0.0, pi=net["pi"], vf=net["vf"], use_sde=bool(net.get("sde", False)),
        estimator=net.get("estimator"),
    )  # fmt: skip
    weights = {k: v for k, v in tensors.items() if not k.startswith(NORM)}
    _load_weights(policy, weights, d, actor_only=True)
    n = meta["normalizer"]
    norm = ObsNormalizer(
        mean={k: tensors[f"{NORM}{k}.mean"].numpy() for k in n["keys"]},
        var={k: tensors[f"{NORM}{k}.var"].numpy() for k in n["keys"]},
        clip_obs=float(n["clip_obs"]),
        epsilon=float(n["epsilon"]),
    )
    policy.set_training_mode(False)
    return policy, norm, meta


def _load_weights(policy, weights: dict[str, torch.Tensor], where: Path, actor_only: bool) -> None:
    expected = policy.state_dict()
    wanted = {k for k in expected if k.startswith(ACTOR_PREFIXES)} if actor_only else set(expected)
    missing, unexpected = wanted - set(weights), set(weights) - set(expected)
    bad = [k for k in set(weights) & set(expected) if weights[k].shape != expected[k].shape]
    if missing or unexpected or bad:
        raise PakeError(
            f"policy {where}: tensors do not fit the network (missing {sorted(missing)[:3]}, "
            f"unexpected {sorted(unexpected)[:3]}, wrong shape {sorted(bad)[:3]})"
        )
    policy.load_state_dict(weights, strict=not actor_only)


def restore_training(model, venv, directory: Path, with_optimizer: bool = True) -> int:
    """Load a saved policy (actor, critic, optimiser) and normaliser statistics into a freshly
    built ``model`` and its VecNormalize ``venv``; returns the saved step counter. The spaces must
    match (an LLC of another robot version with the same layouts passes)."""
    d = Path(directory)
    meta = read_meta(d)
    if not (d / TRAINING_TENSORS).is_file():
        raise PakeError(f"policy {d}: has no {TRAINING_TENSORS} (an inference-only policy cannot continue training)")
    obs_space, act_space = spaces_of(meta)
    mine = {k: int(s.shape[0]) for k, s in model.observation_space.spaces.items()}
    if mine != meta["observation"] or act_space.shape != model.action_space.shape:
        raise PakeError(
            f"policy {d}: observation {meta['observation']} / action {list(act_space.shape)} do not fit this env "
            f"({mine} / {list(model.action_space.shape)})"
        )
    actor, rest = _tensors(d / POLICY_TENSORS), _tensors(d / TRAINING_TENSORS)
    weights = {k: v for k, v in {**actor, **rest}.items() if not k.startswith((NORM, OPT, RET, EST_OPT))}
    opt = unflatten_optimizer({k: v for k, v in rest.items() if k.startswith(OPT)}, meta["optimizer"], OPT)
    policy = model.policy
    widen = policy._estimator is not None and not meta["net"].get("estimator")
    if widen:  # a policy without an estimator continued with one: its actor starts as it was
        weights, opt = _widened(policy, weights, opt)
    _load_weights(policy, weights, d, actor_only=False)
    if with_optimizer:
        policy.optimizer.load_state_dict(opt)
        if policy.estimator_optimizer is not None and meta.get("estimator_optimizer"):
            est = {k: v for k, v in rest.items() if k.startswith(EST_OPT)}
            policy.estimator_optimizer.load_state_dict(unflatten_optimizer(est, meta["estimator_optimizer"], EST_OPT))
    n = meta["normalizer"]
    for key in n["keys"]:
        rms = venv.obs_rms[key]
        rms.mean = actor[f"{NORM}{key}.mean"].numpy().copy()
        rms.var = actor[f"{NORM}{key}.var"].numpy().copy()
        rms.count = float(n["count"][key])
    venv.ret_rms.mean = rest[f"{RET}mean"].numpy().reshape(np.shape(venv.ret_rms.mean)).copy()
    venv.ret_rms.var = rest[f"{RET}var"].numpy().reshape(np.shape(venv.ret_rms.var)).copy()
    venv.ret_rms.count = float(n["return_count"])
    model.num_timesteps = int(meta["num_timesteps"])
    return model.num_timesteps


def _widened(policy, weights: dict[str, torch.Tensor], opt: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """The saved weights and PPO optimiser state of a policy without a state estimator, fitted to
    ``policy``, which has one: the actor's input layer gets zero columns for the estimate (so the
    actor acts exactly as saved until PPO moves them), Adam's moments for them start at zero, and
    the estimator keeps its fresh initialisation."""
    mine = policy.state_dict()
    weights = dict(weights)
    old = weights[FIRST_LAYER]
    extra = mine[FIRST_LAYER].shape[1] - old.shape[1]
    weights[FIRST_LAYER] = torch.cat((old, old.new_zeros(old.shape[0], extra)), dim=1)
    weights.update({k: v for k, v in mine.items() if k.startswith("mlp_extractor.estimator.")})
    first = policy.mlp_extractor.policy_net[0].weight
    index = next(i for i, p in enumerate(policy.optimizer.param_groups[0]["params"]) if p is first)
    state = opt["state"].get(index)
    if state is not None:
        for name in ("exp_avg", "exp_avg_sq"):
            t = state[name]
            state[name] = torch.cat((t, t.new_zeros(t.shape[0], extra)), dim=1)
    return weights, opt


def zero_action_mean(directory: Path) -> None:
    """Set the saved policy's action layer to zero, so that its deterministic action is 0 in
    every state (for the HLC: z = 0, stage 3's start; pake/hlc/selection.py). The std, the
    normaliser and the rest of the network are kept; the training state is left as it was."""
    path = Path(directory) / POLICY_TENSORS
    tensors = _tensors(path)
    for key in [k for k in tensors if k.startswith("action_net.")]:
        tensors[key] = torch.zeros_like(tensors[key])
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp))
    tmp.replace(path)  # whole or not at all
