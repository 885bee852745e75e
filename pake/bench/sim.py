"""``pake bench sim``: the simulator loop from bare physics to end-to-end PPO, side by side.

raw   — SimWorld.step only (5 × stepSimulation + explicit PD) for the standing robot; also in
        ``workers`` processes at once, which shows how far this machine's cores scale;
env   — the full LLC env step (physics + sensing + observations + rewards), one process, as a
        vector-env worker runs it: one LLCEnv holding a worker's share of the envs
        (``env_batch`` = n_envs / workers), its MDP terms computed once per step for all of them
        (with double-buffered rollouts a worker holds two batches of half that); and
        ``env_single_*``: one env alone (num_envs = 1: eval-llc, render, the system env);
vec   — BatchedSubprocVecEnv over ``workers`` processes (batch envs), random actions;
ppo   — PPO training end to end (rollouts + updates) with the local-profile settings, with
        double-buffered rollouts (``ppo.overlap``, pake.rl.rollout) and, for comparison, with
        SB3's serial rollout loop (``ppo_serial_*``), run one after the other.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np
import torch

from pake.robot import load_spec
from pake.workers import context

# Targets on a 2-core machine (docs/design.md#benchmarks).
TARGETS = {"env_vs_raw": 0.5, "vec_env_steps_per_s": 3000, "ppo_steps_per_s": 2000}


def _timed(fn, seconds: float) -> float:
    """Calls of ``fn`` per second over at least ``seconds`` (after one warm-up call)."""
    fn()
    n, t0 = 0, time.perf_counter()
    while (dt := time.perf_counter() - t0) < seconds:
        fn()
        n += 1
    return n / dt


def _time_phases(model) -> dict[str, float]:
    """Wrap the model's rollout collection and update to accumulate their wall times."""
    split = {"rollout": 0.0, "update": 0.0}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                split[name] += time.perf_counter() - t

        return wrapper

    model.collect_rollouts = timed("rollout", model.collect_rollouts)
    model.train = timed("update", model.train)
    return split


def _raw_rate(seconds: float, barrier=None) -> float:
    """Control steps per second of bare physics + PD for the standing robot, one process."""
    from pake.sim.world import SimWorld, WorldConfig

    spec = load_spec()
    world = SimWorld(spec, WorldConfig())
    q0 = np.concatenate((spec.nominal_legs, spec.nominal_arm))
    world.reset(np.array([0.0, 0.0, spec.nominal_base_height]), np.array([0.0, 0.0, 0.0, 1.0]), q0)
    if barrier is not None:
        barrier.wait()  # every process starts its timing window at once
    rate = _timed(lambda: world.step(q0), seconds)
    world.close()
    return rate


def _rate_into(queue, fn, seconds: float, barrier) -> None:
    queue.put(fn(seconds, barrier))


def _parallel(fn, seconds: float, processes: int) -> float:
    """The summed rate of ``fn`` run in ``processes`` processes at the same time."""
    ctx = context()
    queue, barrier = ctx.Queue(), ctx.Barrier(processes)
    procs = [ctx.Process(target=_rate_into, args=(queue, fn, seconds, barrier)) for _ in range(processes)]
    for proc in procs:
        proc.start()
    rates = [queue.get() for _ in procs]
    for proc in procs:
        proc.join()
    return float(sum(rates))


def _env_rate(env, rng: np.random.Generator, seconds: float) -> float:
    """Env steps per second of an LLCEnv (all of its envs, random actions, episodes reset as
    they end), closed afterwards."""
    n = env.num_envs
    for j in range(n):
        env.reset_env(j, seed=j)
    actions = rng.normal(0.0, 0.3, (64, n, env.action_space.shape[0]))
    k = iter(range(10**12))

    def step() -> None:
        _, _, term, trunc, _ = env.step_batch(actions[next(k) % len(actions)])
        for j in np.flatnonzero(term | trunc):
            env.reset_env(j)

    rate = _timed(step, seconds) * n
    env.close()
    return rate


def bench_sim(seconds: float, n_envs: int, workers: int, ppo_iterations: int) -> dict:
    from pake.bench.report import result
    from pake.llc.env import LLCEnv, LLCEnvConfig
    from pake.rl.vec_env import BatchedSubprocVecEnv
    from stages.train_llc import LLCTrainConfig, make_batch, make_env

    spec = load_spec()
    torch.set_num_threads(1)
    raw = _raw_rate(seconds)
    raw_parallel = _parallel(_raw_rate, seconds, workers)

    rng = np.random.default_rng(0)
    env_batch = max(n_envs // max(workers, 1), 1)
    env_rate = _env_rate(LLCEnv(spec, LLCEnvConfig(), num_envs=env_batch), rng, seconds)
    env_single_rate = _env_rate(LLCEnv(spec, LLCEnvConfig()), rng, seconds)

    vec = BatchedSubprocVecEnv(
        functools.partial(make_env, str(spec.path), LLCEnvConfig()),
        n_envs,
        workers,
        functools.partial(make_batch, str(spec.path), LLCEnvConfig()),
        two_part=False,
    )
    vec.seed(0)
    vec.reset()
    act_shape = vec.action_space.shape
    assert act_shape is not None  # a Box
    batch = rng.normal(0.0, 0.3, (n_envs, *act_shape)).astype(np.float32)
    vec_rate = _timed(lambda: vec.step(batch), seconds) * n_envs
    vec.close()

    cfg = LLCTrainConfig()
    cfg.ppo.n_envs, cfg.ppo.n_workers = n_envs, workers
    cfg.ppo.batch_size = min(cfg.ppo.batch_size, n_envs * cfg.ppo.n_steps)
    per_iter = cfg.ppo.n_envs * cfg.ppo.n_steps
    ppo = {overlap: _bench_ppo(cfg, overlap, ppo_iterations) for overlap in (False, True)}

    metrics = {
        "raw_steps_per_s": round(raw),
        "raw_parallel_steps_per_s": round(raw_parallel),
        "env_steps_per_s": round(env_rate),
        "env_single_steps_per_s": round(env_single_rate),
        "vec_env_steps_per_s": round(vec_rate),
        "ppo_steps_per_s": round(ppo[True]["rate"]),
        "ppo_serial_steps_per_s": round(ppo[False]["rate"]),
        "n_envs": n_envs,
        "env_batch": env_batch,
        "workers": workers,
        "ppo_rollout": per_iter,
        "ppo_epochs": cfg.ppo.n_epochs,
        # where an iteration's time goes: collecting the rollout (env steps + inference) vs updating
        **{
            f"ppo{tag}_{k}_s_per_iter": ppo[o][k]
            for o, tag in ((True, ""), (False, "_serial"))
            for k in ("rollout", "update")
        },
    }
    ratios = {
        "env_vs_raw": round(env_rate / raw, 3),
        "env_single_vs_raw": round(env_single_rate / raw, 3),
        # How this machine's cores scale (1 = perfectly): bare physics in ``workers`` processes
        # at once; and the vector env against ``workers`` single-process (batch) envs.
        "raw_parallel_scaling": round(raw_parallel / (workers * raw), 3),
        "vec_vs_env": round(vec_rate / (workers * env_rate), 3),
        "ppo_vs_serial": round(ppo[True]["rate"] / ppo[False]["rate"], 3),
    }
    return result("sim", metrics, ratios, TARGETS)


def _bench_ppo(cfg, overlap: bool, iterations: int) -> dict[str, float]:
    """Env steps per second of PPO training and an iteration's rollout / update seconds."""
    from pake.rl.callbacks import RolloutThreads
    from pake.rl.training import build_model, make_vec_env
    from stages.train_llc import batch_fn, env_fn

    ppo = dataclasses.replace(cfg.ppo, overlap=overlap)
    torch.set_num_threads(ppo.torch_threads)
    venv = make_vec_env(env_fn(cfg), ppo, cfg.seed, batch_fn=batch_fn(cfg))
    try:
        model = build_model(ppo, cfg.seed, venv, tb_dir=None)
        per_iter = ppo.n_envs * ppo.n_steps
        model.learn(per_iter)  # warm-up iteration (first rollout, allocator, threads)
        split = _time_phases(model)
        t0 = time.perf_counter()
        model.learn(per_iter * iterations, reset_num_timesteps=False, callback=RolloutThreads())
        rate = per_iter * iterations / (time.perf_counter() - t0)
    finally:
        venv.close()
    return {"rate": rate, **{k: round(v / iterations, 2) for k, v in split.items()}}
