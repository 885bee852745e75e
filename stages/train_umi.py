"""``pake train-umi``: the Umi-on-Legs baseline (Ha et al. 2024), one PPO policy on all 18
joints tracking EE trajectories in H (docs/baselines.md).

The LLC's training machinery on :class:`pake.umi.env.UmiEnv`: SB3 PPO with the asymmetric
actor-critic, one worker process per core stepping a batch of envs, observation and reward
normalisation saved with the policy, checkpoints in the artifact's partial directory, the
learning curve (CSV and PNG) and a progress bar (:class:`pake.rl.training.PPORunner`). The
trainer's curriculum level is the σ curriculum's (:mod:`pake.umi.curriculum`). Rerunning the same command continues an interrupted
run from its last checkpoint (steps, σ level, curve); only ``--force`` starts over.
"""

from __future__ import annotations

import functools
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pake.artifacts import Artifact
from pake.artifacts.atomic import remove_dir, write_atomic
from pake.rl.callbacks import (
    CHECKPOINT_DIR,
    CURVE_FILE,
    load_checkpoint_state,
    save_checkpoint,
    truncate_curve,
)
from pake.rl.curves import plot_run
from pake.rl.policy_io import save_policy
from pake.rl.ppo_config import PPOConfig
from pake.rl.training import PPORunner, build_model, make_vec_env, resume_model
from pake.robot import DEFAULT_SPEC, load_spec
from pake.umi.curriculum import SigmaLevels, sigmas
from pake.umi.env import EPISODE_KEY, UmiEnv, UmiEnvConfig
from stages.common import StageOptions, StageRun, resolve_config, shown, summary_table
from stages.train_llc import SUMMARY_FILE, finished_metrics, locomotion_ppo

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
    root = stage.begin(fresh=opts.force).dir
    if (finished := finished_metrics(root)) is not None:  # killed between the last save and the commit
        stage.log("the partial run had finished: committing it")
        return finish(stage, root, finished)
    state = load_checkpoint_state(root)
    if state is None and not opts.force and (shipped := stage.shipped_partial()) is not None:
        shutil.copytree(shipped, root, dirs_exist_ok=True)
        state = load_checkpoint_state(root)
        stage.log(f"continuing the run shipped in {shown(shipped, stage.store)}")
    metrics = train_run(stage, cfg, root, state)
    write_atomic(root / SUMMARY_FILE, json.dumps(metrics, indent=2))
    return finish(stage, root, metrics)


def train_run(stage: StageRun, cfg: UmiTrainConfig, root: Path, state: dict | None) -> dict:
    """PPO from the checkpoint ``state`` (None: from scratch) up to the budget; the final policy
    is saved into ``root``; returns the artifact's metrics."""
    torch.set_num_threads(cfg.ppo.torch_threads)
    p = cfg.ppo
    env_fn = functools.partial(make_umi_env, cfg.robot, cfg.env)
    venv = make_vec_env(env_fn, p, cfg.seed, env_fn)
    try:
        if state is not None:
            model = resume_model(root / CHECKPOINT_DIR, venv, root / "tb", p, cfg.seed)
            truncate_curve(root / CURVE_FILE, state["num_timesteps"])
            stage.log(f"resuming from step {state['num_timesteps']:,} ({state['wall_s']:.0f} s of training)")
        else:
            stage.log("no checkpoint in the partial directory; starting from scratch")
            (root / CURVE_FILE).unlink(missing_ok=True)
            model = build_model(p, cfg.seed, venv, root / "tb")
        done = int(state["num_timesteps"]) if state else 0
        stage.log(
            f"training {max(p.total_timesteps - done, 0):,} env steps: {p.n_envs} envs on {p.n_workers} workers, "
            f"rollout {p.n_envs * p.n_steps:,}, actor {list(p.pi)}, critic {list(p.vf)}"
        )
        with stage.progress() as progress:
            cb = learn(model, cfg, root, progress, stage, state)
        save_checkpoint(model, root, cb.wall_s, cb.level)
        save_policy(model, venv, root, training=True)
    finally:
        venv.close()
    return {
        "env_steps": int(model.num_timesteps),
        "wall_s": round(cb.wall_s, 1),
        "curriculum_level": cb.level,
        "sigma": list(sigmas(cfg.env.sigma, (cfg.env.rewards.sigma_pos, cfg.env.rewards.sigma_orn), cb.level)),
        **cb.summary(),
    }


def learn(model, cfg: UmiTrainConfig, root: Path, progress, stage: StageRun, state: dict | None):
    """``model.learn`` up to ``ppo.total_timesteps`` under the trainer's per-iteration callback,
    its curriculum the σ ladder (continued at the checkpoint's level)."""
    p = cfg.ppo
    done = int(state["num_timesteps"]) if state else 0
    curriculum = SigmaLevels(cfg.env.sigma, int(state.get("curriculum_level") or 0) if state else 0)
    runner = PPORunner(
        model, root, p, progress, EPISODE_KEY, log=stage.log, curriculum=curriculum,
        wall_s0=state["wall_s"] if state else 0.0,
    )  # fmt: skip
    # A resumed run draws fresh episodes: PPO re-seeds the env with the saved seed otherwise.
    return runner.learn(
        max(p.total_timesteps - done, 0), LABEL, seed=cfg.seed + done, continues=state is not None,
        total=p.total_timesteps,
    )  # fmt: skip


def finish(stage: StageRun, root: Path, metrics: dict) -> Artifact:
    """Drop the checkpoint (the final policy supersedes it), plot the curve and commit; safe to
    repeat, so a run killed in here is committed by the next rerun."""
    remove_dir(root / CHECKPOINT_DIR)
    if (root / CURVE_FILE).exists():
        plot_run(root)
    art = stage.commit(metrics)
    rows = {"artifact": str(art.path), "env steps": metrics["env_steps"], "wall time [s]": metrics["wall_s"]}
    rows.update({k: v for k, v in metrics.items() if k.startswith(("err_ee", "fall", "reward", "curriculum", "sigma"))})
    stage.console.print(summary_table(f"{LABEL} {art.id}", rows))
    return art
