"""What the trained PPO stages (train-llc, train-umi, train-hlc) share around the runner.

One resume protocol for all three: a run works in its partial directory and a killed run is
continued by rerunning its command (only ``--force`` starts over). A partial directory whose run
has not started (each stage says what that means: no checkpoint or final policy; train-hlc: no
finished half-phase) takes a partial run of the same id shipped with the repository, so a long
training continues across machines. A policy goes on from the run's own checkpoint, else from the policy
it warm-starts from, else from scratch; the commit is safe to repeat.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from pake.artifacts import Artifact
from pake.artifacts.atomic import remove_dir, write_atomic
from pake.errors import PakeError
from pake.mdp.curriculum import Curriculum
from pake.rl.callbacks import (
    CHECKPOINT_DIR,
    CURVE_FILE,
    TrainingCallback,
    load_checkpoint_state,
    save_checkpoint,
    truncate_curve,
)
from pake.rl.curves import plot_run
from pake.rl.policy_io import POLICY_JSON, save_policy
from pake.rl.ppo_config import PPOConfig
from pake.rl.training import PPORunner, RunOutput, build_model, make_vec_env, resume_model
from stages.common import StageRun, shown, summary_table

SUMMARY_FILE = "train_summary.json"  # written last: with the final policy, the run is finished


def open_run(stage: StageRun, started: Callable[[Path], bool]) -> Path:
    """The run's partial directory. A rerun continues what it holds; while it holds nothing
    (``started`` is false) a shipped partial run of this id is copied in."""
    root = stage.begin(fresh=stage.opts.force).dir
    if not started(root) and not stage.opts.force and (shipped := stage.shipped_partial()) is not None:
        shutil.copytree(shipped, root, dirs_exist_ok=True)
        stage.log(f"continuing the run shipped in {shown(shipped, stage.store)}")
    return root


def finished_metrics(root: Path) -> dict | None:
    """The metrics of a run whose final policy and summary are saved (it is only left to commit)."""
    try:
        return json.loads((root / SUMMARY_FILE).read_text()) if (root / POLICY_JSON).is_file() else None
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def policy_run_started(root: Path) -> bool:
    """A one-policy run (LLC, UMI) has started once it holds a checkpoint or its final policy."""
    return finished_metrics(root) is not None or load_checkpoint_state(root) is not None


@dataclass(frozen=True)
class WarmStart:
    """A finished policy a run continues from (train-llc's ``--init-from`` and its legs): its
    step counter, wall time, curriculum level and learning curve carry over."""

    art: Artifact
    flag: str = "--init-from"

    def state(self) -> dict:
        m = self.art.metrics
        return {
            "num_timesteps": int(m["env_steps"]),
            "wall_s": float(m.get("wall_s", 0.0)),
            "curriculum_level": m.get("curriculum_level"),
        }


@dataclass
class PolicyTraining:
    """One PPO policy trained to ``ppo.total_timesteps`` in a stage's partial directory.

    ``curriculum`` builds the run's curriculum at the level it continues from (None: a run from
    before the level was saved; see :class:`~pake.mdp.curriculum.Curriculum`); ``label`` names
    the progress bar and the TensorBoard run; ``episode_key`` is the env's episode-summary key.
    """

    stage: StageRun
    ppo: PPOConfig
    seed: int
    env_fn: Callable
    batch_fn: Callable
    label: str
    episode_key: str
    curriculum: Callable[[int | None], Curriculum]

    def train(self, root: Path, warm: WarmStart | None = None) -> tuple[int, TrainingCallback, Curriculum]:
        """Train from the run's checkpoint, else from ``warm``, else from scratch; the final
        policy is saved into ``root``. Returns the step count, the callback and the curriculum."""
        torch.set_num_threads(self.ppo.torch_threads)
        p, log = self.ppo, self.stage.log
        state = load_checkpoint_state(root)
        if state is None:
            log(f"no checkpoint in the partial directory; starting from {warm.flag if warm else 'scratch'}")
        venv = make_vec_env(self.env_fn, p, self.seed, self.batch_fn)
        try:
            model, state = self._model(root, venv, state, warm)
            done = int(state["num_timesteps"]) if state else 0
            remaining = max(p.total_timesteps - done, 0)
            log(
                f"training {remaining:,} env steps: {p.n_envs} envs on {p.n_workers} workers, "
                f"rollout {p.n_envs * p.n_steps:,}, actor {list(p.pi)}, critic {list(p.vf)}"
            )
            curriculum = self.curriculum(state.get("curriculum_level") if state else 0)
            with self.stage.progress() as progress:
                runner = PPORunner(
                    model, p, RunOutput(root, progress, log=log), self.episode_key, curriculum=curriculum,
                    wall_s0=float(state["wall_s"]) if state else 0.0,
                )  # fmt: skip
                # A continued run draws fresh episodes: PPO re-seeds the env with the saved seed otherwise.
                cb = runner.learn(
                    remaining, self.label, seed=self.seed + done, continues=state is not None, total=p.total_timesteps
                )
            save_checkpoint(model, root, cb.wall_s, cb.level)
            save_policy(model, venv, root, training=True)
        finally:
            venv.close()
        return int(model.num_timesteps), cb, curriculum

    def _model(self, root: Path, venv, state: dict | None, warm: WarmStart | None):
        """The model and the state it continues from: checkpoint, warm start or a fresh model."""
        p, curve, tb = self.ppo, root / CURVE_FILE, root / "tb"
        if state is not None:
            model = resume_model(root / CHECKPOINT_DIR, venv, tb, p, self.seed)
            if model.num_timesteps != state["num_timesteps"]:
                raise PakeError(
                    f"{root / CHECKPOINT_DIR}: checkpoint is inconsistent (model at {model.num_timesteps:,} "
                    f"steps, state at {state['num_timesteps']:,}); --force starts the run over"
                )
            truncate_curve(curve, state["num_timesteps"])
            self.stage.log(f"resuming from step {state['num_timesteps']:,} ({state['wall_s']:.0f} s of training)")
            return model, state
        if warm is not None:
            try:
                model = resume_model(warm.art.path, venv, tb, p, self.seed)
            except PakeError as e:  # e.g. the observation/action layouts differ
                raise PakeError(f"{warm.flag} {warm.art.id}: {e}") from None
            if (warm.art.path / CURVE_FILE).exists():
                shutil.copyfile(warm.art.path / CURVE_FILE, curve)
            state = warm.state()
            self.stage.log(f"{warm.flag} {warm.art.id}: continuing its policy from step {state['num_timesteps']:,}")
            return model, state
        curve.unlink(missing_ok=True)
        return build_model(p, self.seed, venv, tb), None


def save_summary(root: Path, metrics: dict) -> None:
    """The finished run's metrics, written after its final policy (see :func:`finished_metrics`)."""
    write_atomic(root / SUMMARY_FILE, json.dumps(metrics, indent=2))


def commit(stage: StageRun, root: Path, metrics: dict, label: str, rows: dict) -> Artifact:
    """Drop the checkpoint (the saved policies supersede it), plot the curves and commit, then
    print the summary (``rows`` after the artifact, steps and wall time). Every step is safe to
    repeat, so a run killed in here is committed by the next rerun."""
    remove_dir(root / CHECKPOINT_DIR)
    if any(root.glob("learning_curve*.csv")):
        plot_run(root)
    art = stage.commit(metrics)
    head = {"artifact": str(art.path), "env steps": metrics["env_steps"], "wall time [s]": metrics["wall_s"]}
    stage.console.print(summary_table(f"{label} {art.id}", {**head, **rows}))
    return art
