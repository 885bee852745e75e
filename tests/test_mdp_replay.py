"""A seeded LLC trajectory replayed against a recorded fixture, bit for bit (float64 sums to 1e-12).

The fixture (``tests/data/llc_replay.npz``) holds, per control step of two batched envs, the
actions, the actor and critic observations, the reward and every weighted reward term, the
terminations and the tracking errors. Replaying the recorded actions must reproduce every array
exactly (``np.array_equal``; the float64 rewards, terms and errors to within 1e-12, since
another CPU or NumPy build may round their last bit differently): a refactor of ``pake/mdp`` or
of the LLC env that is meant to change no number is checked to change none. The trajectory crosses an episode end (reset mid-run), runs
at a curriculum factor λ_c between λ_0 and 1, and replaces one env's partial reference mid-episode
the way the HLC drives the LLC (``LLCEnv.set_reference``).

A change that is meant to alter the trajectory (a new term, another default) regenerates the
fixture with :func:`regenerate` — ``.venv/bin/python tests/test_mdp_replay.py`` — and says so in
its commit. The recorded actions come from the shipped LLC policy (``artifacts/pretrained``), so
the robot walks and the foot terms see touchdowns; the replay itself needs no policy.

The trajectory is bit-identical across processes and thread counts (PyBullet in DIRECT mode is
deterministic, and every random draw comes from the envs' seeded generators). Another NumPy or
PyBullet build, or a CPU with other SIMD kernels, may round differently in the last bit (hence
the tolerance on the float64 sums); an observation that differs right after an upgrade, with no
code change, calls for :func:`regenerate`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.robot import load_spec

SPEC = load_spec()
FIXTURE = Path(__file__).parent / "data" / "llc_replay.npz"
POLICY = Path(__file__).resolve().parents[1] / "artifacts" / "pretrained" / "llc-local"
CFG = LLCEnvConfig(episode_s=0.2, settle_s=0.1)  # 20-step episodes: the run crosses a reset
N_ENVS = 2
STEPS = 30
SEEDS = (11, 12)
CURRICULUM = 0.6  # λ_c between λ_0 = 0.3 and 1: the λ_c-scaled terms and the command ranges move
# float64 arrays (rewards, terms, errors) may differ in the last bits on another CPU or NumPy
# build (measured: ≤ 2.6e-15); any change of a formula moves them by far more than this.
ULP_TOLERANCE = 1e-12
SET_REFERENCE_AT = 8  # step at which env 1's partial reference is replaced (the HLC's way)
REFERENCE = np.r_[0.45, 0.05, -0.04, SPEC.nominal_arm + 0.1]


def _reference_pose(env: LLCEnv) -> np.ndarray:
    """EE pose (x, y, z, qw, qx, qy, qz in H) of :data:`REFERENCE`: what the HLC passes along."""
    with torch.no_grad():
        return env.sampler.chain.pose(torch.as_tensor(REFERENCE[None], dtype=torch.float64))[0].numpy()


def rollout(actions: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The seeded trajectory: ``actions`` (STEPS, N_ENVS, n_legs) replayed, or, without them, the
    shipped LLC policy's actions (recorded in the result)."""
    policy = None
    if actions is None:
        from pake.rl.frozen import FrozenPolicy

        policy = FrozenPolicy.load(POLICY)
    env = LLCEnv(SPEC, CFG, num_envs=N_ENVS)
    try:
        env.set_curriculum(CURRICULUM)
        for j, seed in enumerate(SEEDS):
            env.reset_env(j, seed=seed)
        obs = env.observation_batch()
        rec: dict[str, list[np.ndarray]] = {k: [] for k in ("actions", "actor", "critic", "reward", "terminated")}
        rec.update({k: [] for k in ("truncated", "errors", "reset_actor", "reset_critic")})
        terms: dict[str, list[np.ndarray]] = {name: [] for name in env.reward.names}
        rec["actor"].append(obs["actor"])
        rec["critic"].append(obs["critic"])
        for t in range(STEPS):
            if t == SET_REFERENCE_AT:
                env.set_reference(REFERENCE, _reference_pose(env), j=1)
            a = policy(env.observation_batch()) if policy is not None else actions[t]
            obs, reward, terminated, truncated, _ = env.step_batch(a)
            rec["actions"].append(np.asarray(a, dtype=np.float32))
            rec["actor"].append(obs["actor"])
            rec["critic"].append(obs["critic"])
            rec["reward"].append(reward)
            rec["terminated"].append(terminated)
            rec["truncated"].append(truncated)
            rec["errors"].append(env.tracking_errors())
            _, parts = env.reward(env.context)
            for name in terms:
                terms[name].append(parts[name])
            for j in np.flatnonzero(terminated | truncated):
                env.reset_env(int(j))  # the env's generator continues: no reseed
            after = env.observation_batch()
            rec["reset_actor"].append(after["actor"])
            rec["reset_critic"].append(after["critic"])
    finally:
        env.close()
    out = {k: np.stack(v) for k, v in rec.items()}
    out.update({f"term_{name}": np.stack(v) for name, v in terms.items()})
    out["term_names"] = np.array(list(terms))
    return out


def regenerate(path: Path = FIXTURE) -> None:
    """Record the trajectory with the shipped LLC policy's actions and write it to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **rollout())


def test_replay_reproduces_the_recorded_trajectory_bit_for_bit():
    with np.load(FIXTURE, allow_pickle=False) as f:
        want = dict(f)
    got = rollout(want["actions"])
    assert sorted(got) == sorted(want)
    assert want["terminated"].any() or want["truncated"].any()  # the run crosses an episode end
    assert not any(np.array_equal(want[f"term_{n}"], np.zeros_like(want[f"term_{n}"])) for n in want["term_names"])
    for key in sorted(want):
        if want[key].dtype == np.float64:  # sums of many terms: the last bit may differ by machine
            assert np.allclose(got[key], want[key], rtol=ULP_TOLERANCE, atol=ULP_TOLERANCE), f"{key} differs"
        else:
            assert np.array_equal(got[key], want[key]), f"{key} differs from the recorded trajectory"


if __name__ == "__main__":
    regenerate()
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size / 1024:.0f} KiB)")
