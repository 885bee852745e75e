"""PPO plumbing shared by the LLC and HLC stages: vector env + normaliser, model, training run."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from pake.mdp.curriculum import CurriculumConfig, curriculum_factor
from pake.rl.callbacks import CURVE_FILE, TrainingCallback
from pake.rl.ppo_config import PPOConfig


def make_vec_env(
    env_fn: Callable[[int], gym.Env],
    ppo: PPOConfig,
    seed: int,
    batch_fn: Callable[[list[int]], gym.Env] | None = None,
):
    """The batched vector env under a fresh VecNormalize (:func:`resume_model` loads saved
    statistics into it); with ``batch_fn`` each worker steps its envs as batch envs (see
    :mod:`pake.rl.vec_env`), two of them when ``ppo.overlap`` double-buffers the rollouts."""
    from stable_baselines3.common.vec_env import VecNormalize

    from pake.rl.vec_env import BatchedSubprocVecEnv

    venv = BatchedSubprocVecEnv(env_fn, ppo.n_envs, ppo.n_workers, batch_fn, two_part=ppo.overlap)
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=True, norm_reward=ppo.norm_reward, clip_obs=ppo.clip_obs, gamma=ppo.gamma)


def _algorithm(overlap: bool):
    """SB3's PPO, or the same with double-buffered rollouts (``ppo.overlap``)."""
    from stable_baselines3 import PPO

    from pake.rl.rollout import OverlappedPPO

    return OverlappedPPO if overlap else PPO


def build_model(ppo: PPOConfig, seed: int, venv, tb_dir: Path | None):
    """SB3 PPO with the asymmetric actor-critic and a linear learning-rate decay."""
    from pake.rl.policy import AsymmetricActorCriticPolicy

    lr0, lr1 = ppo.learning_rate, ppo.lr_final
    return _algorithm(ppo.overlap)(
        AsymmetricActorCriticPolicy,
        venv,
        learning_rate=lambda f: lr1 + (lr0 - lr1) * f,  # f: remaining progress 1 → 0
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        max_grad_norm=ppo.max_grad_norm,
        target_kl=ppo.target_kl,
        policy_kwargs={"pi": ppo.pi, "vf": ppo.vf, "log_std_init": ppo.log_std_init},
        tensorboard_log=str(tb_dir) if tb_dir is not None else None,
        seed=seed,
        device="cpu",
        verbose=0,
    )


def resume_model(directory: Path, venv, tb_dir: Path | None, ppo: PPOConfig, seed: int):
    """A saved policy (actor, critic, optimiser, normaliser statistics, step counter) continuing
    on ``venv`` under this run's PPO settings: SB3's PPO is built from ``ppo`` and the saved
    tensors are loaded into it (:func:`pake.rl.policy_io.restore_training`; no unpickling)."""
    from pake.rl.policy_io import restore_training

    model = build_model(ppo, seed, venv, tb_dir)
    restore_training(model, venv, directory)
    return model


def train(
    model,
    steps: int,
    root: Path,
    ppo: PPOConfig,
    curriculum: CurriculumConfig | None,
    progress,
    label: str,
    episode_key: str,
    wall_s0: float = 0.0,
    reset_num_timesteps: bool = True,
    total: int | None = None,
    log: Callable[..., None] | None = None,
    curve: str = CURVE_FILE,
    seed: int | None = None,
    gate: Callable[[dict], bool] | None = None,
    level0: int | None = None,
) -> TrainingCallback:
    """``model.learn`` for ``steps`` more env steps with the per-iteration callback; a progress
    task of ``total`` steps (default: the model's step count + ``steps``). ``gate`` and
    ``level0``: see :class:`TrainingCallback`."""
    batch = ppo.n_envs * ppo.n_steps
    schedule = (lambda _: 1.0) if curriculum is None else functools.partial(curriculum_factor, curriculum)
    done = 0 if reset_num_timesteps else int(model.num_timesteps)
    task = progress.add_task(label, total=total or done + steps, completed=done, rate="")
    cb = TrainingCallback(
        root,
        schedule,
        batch,
        ppo.checkpoint_every,
        progress,
        task,
        wall_s0=wall_s0,
        episode_key=episode_key,
        log=log,
        curve=curve,
        gate=gate,
        level0=level0,
    )
    if seed is not None:
        # PPO(seed=…) and PPO.load re-seed the env with the saved seed; a resumed run or a new
        # training phase must draw fresh episodes, so the caller passes a seed of its own.
        model.set_random_seed(seed)
    if steps > 0:
        model.learn(steps, callback=cb, reset_num_timesteps=reset_num_timesteps, tb_log_name=label)
    return cb
