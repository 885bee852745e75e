"""The evaluation's episodes and their runner, shared by ``pake evaluate`` and by stage 3's
validation of its HLC (pake/hlc/selection.py).

An episode is a fixed EE target (the FK of a uniform random partial reference) or, with
``targets="bezier"``, a moving one on a random rational Bézier curve as in HLC training, and a
fixed velocity command, the same for every method under one seed. A method (pake/eval/methods.py)
runs them ``lockstep`` at a time in one batched system env per worker; each episode gives one
record of its errors (docs/evaluate.md: every episode enters every number).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np
import torch

from pake.eval.methods import METHODS, MethodInputs
from pake.eval.metrics import succeeded
from pake.eval.report import METRICS
from pake.hlc.bezier import RationalBezier, sample_trajectory, uniform_references
from pake.hlc.env import HLCEnvConfig, sample_velocity
from pake.kinematics import PartialChain
from pake.robot import RobotSpec
from pake.workers import worker_pool

# Table I's episodes: 6 s, scored after 2 s of settling (Sec. IV-C).
EPISODE_S = 6.0
SETTLE_S = 2.0
LOCKSTEP = 16  # episodes a worker steps together (batched KNF decodes and inference)
TARGETS = ("fixed", "bezier")  # Table I's fixed EE targets (Sec. IV-B), or training's moving ones (Sec. III-D)
VELOCITY_STREAM = 1  # episode i's velocity command draws from (seed, i, 1); its Bézier curve from (seed, i)


class EpisodeSettings(Protocol):
    """What defines a set of episodes (``EvaluateConfig``, the HLC's validation episodes)."""

    @property
    def seed(self) -> int: ...
    @property
    def episodes(self) -> int: ...
    @property
    def episode_s(self) -> float: ...
    @property
    def settle_s(self) -> float: ...
    @property
    def targets(self) -> str: ...


def with_timing(env: HLCEnvConfig, timing: EpisodeSettings) -> HLCEnvConfig:
    """A copy of a method's env whose episodes last and settle as ``timing`` says: the method
    keeps the interface it was trained with, the protocol sets the clock."""
    llc = dataclasses.replace(env.llc, episode_s=timing.episode_s, settle_s=timing.settle_s)
    return dataclasses.replace(env, llc=llc)


def episode_specs(cfg: EpisodeSettings, spec: RobotSpec, env: HLCEnvConfig) -> list[dict]:
    """The targets and commands of every episode: a pure function of the seed (shared by methods).
    Episode i is the same whatever the episode count, so a 200-episode report holds the first 200
    episodes of a 500-episode one: targets fill row by row, commands and curves draw per episode."""
    rng = np.random.default_rng(cfg.seed)
    chain = PartialChain.from_spec(spec)
    refs = uniform_references(spec, rng, cfg.episodes)
    with torch.no_grad():
        poses = chain.pose(torch.as_tensor(refs)).numpy()
    out = []
    for i in range(cfg.episodes):
        p, q = poses[i, :3], poses[i, 3:]
        traj, target = RationalBezier(np.tile(p, (4, 1)), np.ones(4), q, q, cfg.episode_s), poses[i]
        if cfg.targets == "bezier":  # its own stream: the velocity commands stay those of fixed targets
            curve_rng = np.random.default_rng((cfg.seed, i))
            traj = sample_trajectory(chain, spec, curve_rng, cfg.episode_s, env.bezier_weights)
            target = traj.pose(cfg.settle_s)  # where the moving target is when scoring starts
        out.append(
            {
                "index": i,
                "seed": cfg.seed * 1_000_003 + i,
                "target": target,
                "velocity": sample_velocity(np.random.default_rng((cfg.seed, i, VELOCITY_STREAM)), env.llc),
                "trajectory": traj,
            }
        )
    return out


def record(name: str, ep: dict, summary: dict) -> dict:
    """One episode of one method. Its errors are those after settling; an episode that ended
    (fell) before the settling time did is scored by its errors over all its steps instead."""
    settled_errs, whole = summary["errors"], summary.get("errors_all", {})
    # Settled: the EE errors after settling exist (a method without a velocity command, Umi-on-Legs,
    # has NaN velocity errors throughout).
    settled = all(np.isfinite(settled_errs[k]) for k in ("ee_pos", "ee_ori"))
    errs = {k: float(settled_errs[k] if settled else whole.get(k, np.nan)) for k in METRICS}
    return {
        "method": name,
        "episode": ep["index"],
        **errs,
        "fell": summary["fell"],
        "settled": settled,
        "success": bool(
            succeeded(np.array([summary["fell"]]), np.array([errs["ee_pos"]]), np.array([errs["ee_ori"]]))[0]
        ),
        "arm_contact": summary["arm_contact"],
        "x": ep["target"][0],
        "y": ep["target"][1],
        "z": ep["target"][2],
    }


def run_share(job) -> list[dict]:
    """One worker's episodes of one method, ``lockstep`` at a time in one batched system env (its
    KNF decodes, policy inference and LLC terms run once per step for all of them). Each episode
    is seeded on its own, so the grouping changes no targets or commands; once the queue is
    empty, slots without an episode step on idle (their results unused)."""
    name, inputs, items, lockstep = job
    torch.set_num_threads(1)
    env = METHODS[name].build(inputs, num_envs=max(1, min(lockstep, len(items))))
    queue, active, records = list(items), {}, []

    def start(j: int) -> None:
        ep = queue.pop(0)
        env.reset_env(j, seed=ep["seed"], options={"trajectory": ep["trajectory"], "velocity": ep["velocity"]})
        active[j] = ep

    for j in range(env.num_envs):
        start(j)
    while active:
        _, _, terminated, truncated, infos = env.step_batch(None)
        for ended in np.flatnonzero(terminated | truncated):
            slot = int(ended)
            if slot in active:
                records.append(record(name, active.pop(slot), infos[slot]["hlc_episode"]))
                if queue:
                    start(slot)
    env.close()
    return records


def run_episodes(name: str, inputs: MethodInputs, episodes: list[dict], workers: int, lockstep: int) -> list[dict]:
    """Every episode of one method, shared out over ``workers`` processes; records by episode."""
    shares = [episodes[w::workers] for w in range(workers)]
    jobs = [(name, inputs, share, lockstep) for share in shares if share]
    if len(jobs) == 1:
        records = run_share(jobs[0])
    else:
        with worker_pool(len(jobs)) as pool:  # Ctrl-C: one line from the parent, the workers end with it
            records = [r for group in pool.map(run_share, jobs) for r in group]
    return sorted(records, key=lambda r: r["episode"])
