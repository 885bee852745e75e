""":class:`pake.knf.trainer.KnfTrainer` on its own, without the stage: a run stopped after a
checkpoint and continued from it in a fresh trainer ends with exactly the weights of a run that
went straight through, and the hooks see what the stage shows."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from helpers import make_dataset

from pake.artifacts import ArtifactStore
from pake.dataset.store import Dataset
from pake.knf.normalize import Normalizer
from pake.knf.train import load_checkpoint
from pake.knf.trainer import KnfTrainer, TrainerHooks
from pake.robot import load_spec
from stages.train_knf import FlowConfig, KnfConfig

# The tiny flow and schedule of tests/test_knf_train.py: a checkpoint every 10 steps.
CFG = KnfConfig(flow=FlowConfig(hidden=16), steps=40, batch=64, lr_step=20, holdout_rows=500, val_poses=40,
                val_samples=2, val_every=20, ckpt_every=10, log_every=10)  # fmt: skip


class Recorder(TrainerHooks):
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.tags: set[str] = set()
        self.progress_steps: list[int] = []

    def log(self, message: str) -> None:
        self.lines.append(message)

    def scalar(self, tag: str, value: float, step: int) -> None:
        self.tags.add(tag)

    def progress(self, step: int, nll: float, samples_per_s: float, val: dict[str, float]) -> None:
        self.progress_steps.append(step)


@pytest.fixture(scope="module")
def make_trainer(tmp_path_factory):
    root = tmp_path_factory.mktemp("knf-trainer")
    make_dataset(root, "n_pairs=6000", "shard_size=2000", "fk_batch=500")
    art = ArtifactStore(root).list()[0]
    spec = load_spec()
    data = Dataset.open(art.path)
    normalizer = Normalizer.from_dataset(spec, art.metrics["stats"]["pose"])
    torch.set_num_threads(1)
    return lambda: KnfTrainer(CFG, data, normalizer, spec)


def test_interrupted_and_resumed_fit_gives_the_weights_of_a_straight_one(make_trainer, tmp_path: Path):
    straight, hooks = make_trainer(), Recorder()
    val = straight.fit(hooks=hooks)
    assert straight.step == 40 and hooks.progress_steps == [10, 20, 30, 40]
    assert {"train/nll", "train/lr", "val/nll", "val/pos_mm_median_z0"} <= hooks.tags
    assert set(val) >= {"nll", "pos_mm_median_z0", "pos_mm_median_tanh"}

    ckpt = tmp_path / "checkpoint.safetensors"
    first = make_trainer()
    first.fit(17, checkpoint=ckpt)  # "killed" at step 17: the checkpoint on disk is step 10's
    state = load_checkpoint(ckpt)
    assert state["step"] == 10 and state["config"] == straight.config_dict
    resumed = make_trainer()
    resumed.load_state_dict(state)
    assert resumed.step == 10
    resumed.fit(checkpoint=ckpt)

    a, b = straight.flow.state_dict(), resumed.flow.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    opt_a, opt_b = straight.opt.state_dict()["state"], resumed.opt.state_dict()["state"]
    assert all(torch.equal(opt_a[i][m], opt_b[i][m]) for i in opt_a for m in ("exp_avg", "exp_avg_sq"))
    assert load_checkpoint(ckpt)["step"] == 40  # the config's last step always checkpoints


def test_a_fit_with_nothing_left_validates_and_a_model_file_resumes_without_moments(make_trainer, tmp_path: Path):
    trained = make_trainer()
    trained.fit(20)
    path = tmp_path / "knf.safetensors"
    trained.knf().save(path, step=trained.step, config=trained.config_dict)
    other = make_trainer()
    other.load_state_dict(load_checkpoint(path))  # weights and step only
    assert other.step == 20 and not other.opt.state_dict()["state"]
    hooks = Recorder()
    assert other.fit(20, hooks=hooks) == trained.validation_metrics()
    assert len(hooks.lines) == 1 and hooks.lines[0].startswith("step 20: validation nll ")
