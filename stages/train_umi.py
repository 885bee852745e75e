"""``pake train-umi``: the Umi-on-Legs baseline (Ha et al. 2024), one PPO policy on all 18
joints tracking EE trajectories in H (docs/baselines.md).

The LLC's training machinery on :class:`pake.umi.env.UmiEnv`: SB3 PPO with the asymmetric
actor-critic, one worker process per core stepping a batch of envs, observation and reward
normalisation saved with the policy, checkpoints in the artifact's partial directory, the
learning curve (CSV and PNG) and a progress bar (:class:`stages.policy_stage.PolicyTraining`).
The trainer's curriculum level is the σ curriculum's (:mod:`pake.umi.curriculum`). Rerunning the
same command continues an interrupted run from its last checkpoint (steps, σ level, curve); only
``--force`` starts over.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

from pake.artifacts import Artifact
from pake.rl.ppo_config import PPOConfig
from pake.robot import DEFAULT_SPEC, load_spec
from pake.umi.curriculum import SigmaLevels, sigmas
from pake.umi.env import EPISODE_KEY, UmiEnv, UmiEnvConfig
from stages.common import StageOptions, StageRun, resolve_config
from stages.policy_stage import PolicyTraining, commit, finished_metrics, open_run, policy_run_started, save_summary
from stages.train_llc import locomotion_ppo

KIND = "umi"
LABEL = "train-umi"


@dataclass
class UmiTrainConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    env: UmiEnvConfig = field(default_factory=UmiEnvConfig)
    ppo: PPOConfig = field(default_factory=locomotion_ppo)  # the LLC's; the budget is the profile's


PROFILES = {
    # Seconds: proves the wiring (two iterations of a tiny rollout, short episodes), not quality.
    "smoke": {
        "ppo.total_timesteps": 512,
        "ppo.n_envs": 2,
        "ppo.n_workers": 2,
        "ppo.n_steps": 128,
        "ppo.batch_size": 128,
        "ppo.n_epochs": 2,
        "ppo.checkpoint_every": 1,
        "env.episode_s": 1.0,
        "env.settle_s": 0.3,
        "env.sigma.min_iterations": 1,
    },
    # A budget comparable to the LLC's (32 M in its first four legs, 40 M with leg 5): 30 M env
    # steps, ≈ 5 h on 2 cores at the LLC's ≈ 1.7 k steps/s with double-buffered rollouts (an
    # estimate from the LLC's runs, not measured for UMI); resumable, so it may run in sittings.
    "local": {"ppo.total_timesteps": 30_000_000, "ppo.overlap": True},
    # The LLC's paper-profile sizes (our choice: the paper states no budget for this baseline).
    "paper": {
        "ppo.total_timesteps": 9_000_000_000,
        "ppo.n_envs": 256,
        "ppo.n_workers": 16,
        "ppo.n_steps": 128,
        "ppo.batch_size": 8192,
    },
}


def make_umi_env(robot: str, env_cfg: UmiEnvConfig, index: int | list[int]) -> UmiEnv:
    """The env of vector-env slot ``index``, or one batch env holding the slots in the list
    ``index`` (a worker's envs; pake/rl/vec_env.py)."""
    return UmiEnv(load_spec(robot), env_cfg, num_envs=len(index) if isinstance(index, list) else 1)


def run(opts: StageOptions) -> Artifact:
    """Train (or continue, or find up to date) the umi artifact of this config."""
    cfg: UmiTrainConfig = resolve_config(UmiTrainConfig, PROFILES, opts)
    stage = StageRun(KIND, cfg, opts)
    if (done := stage.existing() or stage.shipped()) is not None:
        stage.console.print(f"[green]umi {stage.id} is up to date[/] ({done.path}); --force retrains it")
        return done
    root = open_run(stage, policy_run_started)
    if (finished := finished_metrics(root)) is not None:  # killed between the last save and the commit
        stage.log("the partial run had finished: committing it")
        return finish(stage, root, finished)
    env_fn = functools.partial(make_umi_env, cfg.robot, cfg.env)
    # The trainer's curriculum is the σ ladder, continued at the checkpoint's level.
    training = PolicyTraining(
        stage, cfg.ppo, cfg.seed, env_fn, env_fn, LABEL, EPISODE_KEY,
        curriculum=lambda level: SigmaLevels(cfg.env.sigma, int(level or 0)),
    )  # fmt: skip
    steps, cb, _ = training.train(root)
    metrics = {
        "env_steps": steps,
        "wall_s": round(cb.wall_s, 1),
        "curriculum_level": cb.level,
        "sigma": list(sigmas(cfg.env.sigma, (cfg.env.rewards.sigma_pos, cfg.env.rewards.sigma_orn), cb.level)),
        **cb.summary(),
    }
    save_summary(root, metrics)
    return finish(stage, root, metrics)


def finish(stage: StageRun, root: Path, metrics: dict) -> Artifact:
    rows = {k: v for k, v in metrics.items() if k.startswith(("err_ee", "fall", "reward", "curriculum", "sigma"))}
    return commit(stage, root, metrics, LABEL, rows)
