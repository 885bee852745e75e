"""The PPO training callback of :class:`pake.rl.training.PPORunner`: curriculum, per-term logging,
learning curve, checkpoints, progress."""

from __future__ import annotations

import csv
import json
import math
import shutil
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from rich.progress import TaskID
from stable_baselines3.common.callbacks import BaseCallback

from pake.artifacts.atomic import recover_dir, swap_dir
from pake.rl.policy_io import save_policy

CHECKPOINT_DIR = "checkpoint"
CURVE_FILE = "learning_curve.csv"


def save_checkpoint(
    model, root: Path, wall_s: float, curriculum_level: int | None = None, tag: dict | None = None
) -> None:
    """Policy + optimiser, normaliser (safetensors + JSON, :mod:`pake.rl.policy_io`), step
    counter and curriculum level, written as one directory and swapped in
    (:func:`~pake.artifacts.atomic.swap_dir`), so the checkpoint on disk is always a consistent set.
    ``tag``: what the run needs to know the checkpoint is its own (the HLC stage's half-phase)."""
    tmp = root / f"{CHECKPOINT_DIR}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_policy(model, model.get_vec_normalize_env(), tmp, training=True)
    state = {"num_timesteps": int(model.num_timesteps), "wall_s": wall_s, **(tag or {})}
    if curriculum_level is not None:
        state["curriculum_level"] = int(curriculum_level)
    (tmp / "state.json").write_text(json.dumps(state))
    swap_dir(tmp, root / CHECKPOINT_DIR)


def load_checkpoint_state(root: Path) -> dict | None:
    """The step counter of the last complete checkpoint (one that a swap killed midway left
    aside is put back first)."""
    recover_dir(root / CHECKPOINT_DIR)
    try:
        return json.loads((root / CHECKPOINT_DIR / "state.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def truncate_curve(path: Path, max_steps: int, after_row: int = 0) -> None:
    """Drop learning-curve rows logged after the checkpoint a run resumes from; the first
    ``after_row`` data rows (earlier phases, whose step counts started over) are kept as they are."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r]
    head = rows[: 1 + after_row]
    kept = head + [r for r in rows[1 + after_row :] if int(r[0]) <= max_steps]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(kept)


def curve_rows(path: Path) -> int:
    """Data rows of a learning curve (0 if there is none yet)."""
    if not path.exists():
        return 0
    with open(path, newline="") as f:
        return max(sum(1 for r in csv.reader(f) if r) - 1, 0)


# What the progress bar shows of the recent episodes: (summary key, label, format).
PROGRESS_FIELDS = (
    ("reward", "r", ".1f"),
    ("err_vel_xy", "v_err", ".2f"),
    ("err_height", "h_err", ".3f"),
    ("err_ee_pos", "ee_err", ".3f"),
    ("fall_rate", "fall", ".0%"),
)


def progress_text(rate: float, summary: dict) -> str:
    """The progress bar's rate column: speed and whichever of PROGRESS_FIELDS the episodes report."""
    parts = [f"{rate:,.0f} steps/s"]
    parts += [f"{label} {summary[k]:{fmt}}" for k, label, fmt in PROGRESS_FIELDS if k in summary]
    return "  ".join(parts)


class RolloutThreads(BaseCallback):
    """One torch thread while collecting rollouts, the configured number while updating.

    Rollout inference is batch-32 work: a second intra-op thread only spins on the core a worker
    process needs (measured ≈ 5 % of rollout time)."""

    def _on_training_start(self) -> None:
        self.update_threads = torch.get_num_threads()

    def _on_rollout_start(self) -> None:
        torch.set_num_threads(1)

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.update_threads)

    def _on_step(self) -> bool:
        return True


class TrainingCallback(RolloutThreads):
    """Once per PPO iteration of a :class:`~pake.rl.training.PPORunner`'s run: set λ_c from the
    runner's curriculum and advance it, log episode statistics (TensorBoard + CSV curve),
    checkpoint every ``ppo.checkpoint_every`` iterations, update the progress bar."""

    WINDOW = 200  # recent episodes the statistics average over

    def __init__(self, runner, task: TaskID):
        super().__init__()
        self.runner, self.task = runner, task
        self.curriculum = runner.curriculum
        self.wall_s0, self.t0 = runner.wall_s0, time.perf_counter()
        self.episodes: deque[dict] = deque(maxlen=self.WINDOW)
        self.last_summary: dict = {}
        self.last_desc = ""
        self.start_iteration = 0
        self.estimator_data: tuple[np.ndarray, np.ndarray] | None = None  # a rollout to fit on

    @property
    def wall_s(self) -> float:
        return self.wall_s0 + time.perf_counter() - self.t0

    @property
    def level(self) -> int:
        return self.curriculum.level

    @property
    def iteration(self) -> int:
        return self.num_timesteps // self.runner.batch

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.t_iter, self.steps_iter = time.perf_counter(), self.num_timesteps
        self.start_iteration = self.iteration
        self.curriculum.start(self.iteration)

    def _on_rollout_start(self) -> None:
        # The previous rollout has been trained on: a checkpoint now is a consistent state.
        r = self.runner
        self._fit_estimator()
        if self.iteration > self.start_iteration and self.iteration % r.ppo.checkpoint_every == 0:
            save_checkpoint(self.model, r.out.root, self.wall_s, self.level, r.out.checkpoint_tag)
            if r.out.log is not None and self.last_summary:
                r.out.log(f"step {self.num_timesteps:,}: {self.last_desc}", echo=False)
        self.training_env.env_method("set_curriculum", self.curriculum.factor)
        super()._on_rollout_start()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            ep = info.get(self.runner.episode_key)
            if ep is not None:
                self.episodes.append(ep)
        return True

    def _keep_estimator_data(self) -> None:
        """Keep the rollout's (normalised) observations for the policy's state estimator, if it
        has one: it is fitted on them once PPO has trained on the rollout (:meth:`_fit_estimator`),
        so PPO's update sees the actor's inputs it collected the rollout with."""
        from pake.rl.policy import state_estimator

        if state_estimator(self.model.policy) is None:
            return
        obs = self.model.rollout_buffer.observations  # type: ignore[attr-defined]  # on-policy: PPO's
        self.estimator_data = (obs["actor"].copy(), obs["critic"].copy())

    def _fit_estimator(self) -> None:
        """Fit the state estimator on the previous rollout, before the next one (and before a
        checkpoint, so a resumed run holds the same estimator as an uninterrupted one)."""
        data = self.estimator_data
        if data is None:
            return
        from pake.rl.estimator import EstimatorFit
        from pake.rl.policy import state_estimator

        found = state_estimator(self.model.policy)
        assert found is not None  # data is kept only for a policy with an estimator
        ppo = self.runner.ppo
        fit = EstimatorFit(*found, ppo.estimator_epochs, ppo.batch_size)
        generator = torch.Generator().manual_seed(int(self.num_timesteps))
        mse = fit.fit(torch.as_tensor(data[0]), torch.as_tensor(data[1]), generator)
        self.logger.record("train/estimator_mse", mse)
        self.estimator_data = None

    def _hold_actor_while_the_critic_warms_up(self) -> None:
        """Before PPO's update on this rollout: the actor is held while the run's steps, this
        rollout's included, are within ``ppo.critic_warmup_steps`` (set from the step count each
        time, so a resumed run holds exactly where an uninterrupted one would)."""
        from stable_baselines3.common.policies import ActorCriticPolicy

        from pake.rl.policy import hold_actor

        warmup, policy = self.runner.ppo.critic_warmup_steps, self.model.policy
        if not warmup:
            return
        assert isinstance(policy, ActorCriticPolicy)  # PPO's
        held = self.num_timesteps <= warmup
        hold_actor(policy, held)
        self.logger.record("train/actor_held", float(held))

    def summary(self) -> dict:
        eps = list(self.episodes)
        if not eps:
            return {}
        out = {
            "reward": float(np.mean([e["reward"] for e in eps])),
            "length": float(np.mean([e["length"] for e in eps])),
            "fall_rate": float(np.mean([e["fell"] for e in eps])),
            "power": float(np.mean([e["power"] for e in eps])),
        }
        for k in eps[-1]["errors"]:
            vals = [e["errors"][k] for e in eps if not math.isnan(e["errors"][k])]
            out[f"err_{k}"] = float(np.mean(vals)) if vals else float("nan")
        for k in eps[-1]["terms"]:
            out[f"term_{k}"] = float(np.mean([e["terms"].get(k, 0.0) for e in eps]))
        return out

    def _on_rollout_end(self) -> None:
        super()._on_rollout_end()
        self._keep_estimator_data()
        self._hold_actor_while_the_critic_warms_up()
        now = time.perf_counter()
        rate = (self.num_timesteps - self.steps_iter) / max(now - self.t_iter, 1e-9)
        self.t_iter, self.steps_iter = now, self.num_timesteps
        s = self.summary()
        factor = self.curriculum.factor  # λ_c, the factor this rollout was collected with
        # The first rollouts of a run hold only the episodes that ended early (falls): not worth a
        # curve point until the window has about one episode per env.
        plotted = s and len(self.episodes) >= min(self.training_env.num_envs, self.WINDOW)
        if plotted:
            for k, v in s.items():
                self.logger.record(f"{'terms' if k.startswith('term_') else 'episode'}/{k}", v)
        self.logger.record("train/curriculum", factor)
        self.logger.record("time/steps_per_s", rate)
        self.last_summary = {
            "steps": int(self.num_timesteps),
            "wall_s": round(self.wall_s, 1),
            "curriculum": factor,
            "curriculum_level": self.level,
            **s,
        }
        self.curriculum.advance(s)
        if plotted:
            self._append_curve(self.last_summary)
        self.last_desc = desc = progress_text(rate, s)
        self.runner.out.progress.update(self.task, completed=self.num_timesteps, rate=desc)

    def _append_curve(self, row: dict) -> None:
        path = self.runner.out.root / self.runner.out.curve
        new = not path.exists()
        fields = list(row)
        if not new:  # keep the columns of the file being continued
            with open(path, newline="") as f:
                fields = next(csv.reader(f), fields)
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
