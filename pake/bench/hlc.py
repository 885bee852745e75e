"""``pake bench hlc``: the whole-system env (HLC → KNF → LLC) stepped one env at a time vs a
batch of envs in one env object (:meth:`SystemEnv.step_batch`: one batched KNF decode, one
batched frozen-LLC inference and the LLC's MDP terms once per LLC step), in one process, as a
vector-env worker steps one half of its envs in HLC training; and the same batch with its KNF
decodes in torch instead of ONNX Runtime (pake/knf/onnx_decoder.py)."""

from __future__ import annotations

import time

import numpy as np
import torch

from pake.bench.report import result
from pake.robot import load_spec


def _untrained_llc(spec):
    """A freshly initialised local-profile LLC (speed does not depend on the weights)."""
    from pake.rl.frozen import FrozenPolicy
    from pake.rl.training import build_model, make_vec_env
    from stages.train_llc import LLCTrainConfig, env_fn

    cfg = LLCTrainConfig()
    cfg.ppo.n_envs, cfg.ppo.n_workers, cfg.ppo.n_steps, cfg.ppo.batch_size = 1, 0, 64, 64
    venv = make_vec_env(env_fn(cfg), cfg.ppo, 0)
    policy = FrozenPolicy(build_model(cfg.ppo, 0, venv, None).policy, venv)
    venv.close()
    return policy


def bench_hlc(knf_ref: str | None, llc_ref: str | None, artifacts_dir: str, n_envs: int, seconds: float) -> dict:
    from pake.bench.knf import untrained_knf
    from pake.hlc.env import HLCEnvConfig, SystemEnv
    from pake.knf.decode import Knf
    from pake.knf.onnx_decoder import TorchDecoder
    from pake.rl.frozen import FrozenPolicy

    spec = load_spec()
    torch.set_num_threads(1)  # as in a vector-env worker
    knf = Knf.load(knf_ref, artifacts_dir, spec) if knf_ref else untrained_knf(spec)
    if llc_ref:
        from pake.artifacts import ArtifactStore

        llc = FrozenPolicy.load(ArtifactStore(artifacts_dir).load(llc_ref, "llc", robot_hash=spec.hash).path)
    else:
        llc = _untrained_llc(spec)
    envs = [SystemEnv(spec, HLCEnvConfig(), knf, llc_policy=llc, learner="hlc") for _ in range(n_envs)]
    batch = SystemEnv(spec, HLCEnvConfig(), knf, llc_policy=llc, learner="hlc", num_envs=n_envs)
    for i, e in enumerate(envs):
        e.reset(seed=i)
        batch.reset_env(i, seed=i)
    rng = np.random.default_rng(0)
    actions = rng.normal(0.0, 1.0, (64, n_envs, knf.latent_dim))

    def run(step_all, reset) -> float:
        """HLC steps per second (all envs counted) over ``seconds``."""
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < seconds or n == 0:
            done = step_all(actions[n % len(actions)])
            for j in np.flatnonzero(done):
                reset(j)
            n += 1
        return n * n_envs / dt

    def step_singles(acts) -> np.ndarray:
        return np.array([r[2] or r[3] for r in (e.step(a) for e, a in zip(envs, acts))])

    def step_batch(acts) -> np.ndarray:
        _, _, terminated, truncated, _ = batch.step_batch(acts)
        return terminated | truncated

    single = run(step_singles, lambda j: envs[j].reset())
    batched = run(step_batch, lambda j: batch.reset_env(j))
    batch.decoder = TorchDecoder(knf)  # the same batched env, its decodes in torch
    batched_torch = run(step_batch, lambda j: batch.reset_env(j))
    for e in [*envs, batch]:
        e.close()
    decimation = HLCEnvConfig().decimation
    metrics = {
        "single_hlc_steps_per_s": round(single),
        "batched_hlc_steps_per_s": round(batched),
        "batched_llc_steps_per_s": round(batched * decimation),
        "batched_torch_decode_hlc_steps_per_s": round(batched_torch),
        "n_envs": n_envs,
        "decimation": decimation,
        "knf": knf_ref or "untrained local-profile flow",
        "llc": llc_ref or "untrained local-profile policy",
    }
    ratios = {
        "batched_vs_single": round(batched / single, 2),
        "onnx_vs_torch_decode": round(batched / batched_torch, 2),
    }
    return result("hlc", metrics, ratios)
