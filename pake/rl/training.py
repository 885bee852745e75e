"""PPO plumbing shared by the LLC and HLC stages: vector env + normaliser, model, the runner."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
from rich.progress import Progress

from pake.mdp.curriculum import Curriculum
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


def build_model(
    ppo: PPOConfig, seed: int, venv, tb_dir: Path | None, zero_mean: bool = False, estimator: dict | None = None
):
    """SB3 PPO with the asymmetric actor-critic and a linear learning-rate decay; with
    ``zero_mean`` the untrained policy's mean action is 0 in every state (:func:`zero_mean_actions`).
    The state estimator is ``estimator`` (a saved policy's, as its policy.json has it), else a new
    one of ``ppo.estimator``'s sizes on the env's ``critic_slice`` of the estimated block."""
    from pake.rl.policy import AsymmetricActorCriticPolicy, zero_mean_actions

    lr0, lr1 = ppo.learning_rate, ppo.lr_final
    policy_kwargs: dict = {"pi": ppo.pi, "vf": ppo.vf, "log_std_init": ppo.log_std_init}
    if estimator is None and ppo.estimator:
        from pake.rl.estimator import ESTIMATED_BLOCK

        (target,) = venv.env_method("critic_slice", ESTIMATED_BLOCK, indices=[0])
        estimator = {"hidden": list(ppo.estimator), "target": list(target), "learning_rate": ppo.estimator_lr}
    if estimator:
        policy_kwargs["estimator"] = estimator
    model = _algorithm(ppo.overlap)(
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
        use_sde=ppo.use_sde,
        sde_sample_freq=ppo.sde_sample_freq,
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(tb_dir) if tb_dir is not None else None,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    if zero_mean:
        zero_mean_actions(model.policy)
    return model


def resume_model(directory: Path, venv, tb_dir: Path | None, ppo: PPOConfig, seed: int):
    """A saved policy (actor, critic, optimiser, normaliser statistics, step counter) continuing
    on ``venv`` under this run's PPO settings: SB3's PPO is built from ``ppo`` and the saved
    tensors are loaded into it (:func:`pake.rl.policy_io.restore_training`; no unpickling). A
    saved state estimator is kept; ``ppo.estimator`` on a policy without one adds one."""
    from pake.rl.policy_io import read_meta, restore_training

    saved = read_meta(directory)["net"].get("estimator")  # kept as saved (e.g. in stage-3 fine-tuning)
    model = build_model(ppo, seed, venv, tb_dir, estimator=saved)
    restore_training(model, venv, directory)
    return model


@dataclass
class RunOutput:
    """Where a PPO run writes and how it reports: its directory (checkpoints and the learning
    curve ``curve`` in it), the progress display, the stage's log, and a tag every checkpoint's
    state.json carries (the HLC stage's half-phase)."""

    root: Path
    progress: Progress
    log: Callable[..., None] | None = None
    curve: str = CURVE_FILE
    checkpoint_tag: dict | None = None


class PPORunner:
    """A stage's PPO training run (rsl_rl's ``OnPolicyRunner`` shape): the model and its PPO
    settings, where it writes (:class:`RunOutput`), the per-episode info it reads
    (``episode_key``), the curriculum it drives and the wall time it continues from.
    :meth:`learn` trains for more steps and may be called again (the HLC stage's phases)."""

    def __init__(
        self,
        model,
        ppo: PPOConfig,
        out: RunOutput,
        episode_key: str,
        curriculum: Curriculum | None = None,
        wall_s0: float = 0.0,
    ):
        self.model, self.ppo, self.out, self.episode_key = model, ppo, out, episode_key
        self.curriculum = curriculum or Curriculum()
        self.wall_s0 = wall_s0

    @property
    def batch(self) -> int:
        return self.ppo.n_envs * self.ppo.n_steps

    def learn(
        self, steps: int, label: str, seed: int | None = None, continues: bool = False, total: int | None = None
    ) -> TrainingCallback:
        """``model.learn`` for ``steps`` more env steps with the per-iteration callback, under a
        progress task of ``total`` steps (default: what is done + ``steps``). ``continues``: the
        model's step count goes on (a resumed run) instead of counting from 0 (a new phase)."""
        done = int(self.model.num_timesteps) if continues else 0
        task = self.out.progress.add_task(label, total=total or done + steps, completed=done, rate="")
        cb = TrainingCallback(self, task)
        if seed is not None:
            # PPO(seed=…) and PPO.load re-seed the env with the saved seed; a resumed run or a new
            # training phase must draw fresh episodes, so the caller passes a seed of its own.
            self.model.set_random_seed(seed)
        if steps > 0:
            self.model.learn(steps, callback=cb, reset_num_timesteps=not continues, tb_log_name=label)
        self.wall_s0 = cb.wall_s
        return cb
