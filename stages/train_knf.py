"""``pake train-knf``: the Kinematic Normalizing Flow (paper Sec. III-B.2) from a dataset artifact.

Streams the dataset's zarr shards (one shard in memory at a time), trains by maximum likelihood
with SoftFlow noise, AdamW, step decay, gradient-norm clipping and a NaN guard, validates on
held-out rows, checkpoints, and writes a ``knf`` artifact: ``knf.safetensors`` (weights, normaliser,
hyperparameters), TensorBoard scalars in ``tb/``, the log and the final validation metrics.
Rerunning an interrupted command resumes from the partial artifact's checkpoint.

The training loop is :class:`pake.knf.trainer.KnfTrainer`; this module is what is around it: the
config and its profiles, the inputs, the up-to-date check, where a run resumes from, the artifact
and what it reports.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from rich.progress import Progress, TaskID
from torch.utils.tensorboard import SummaryWriter

from pake.artifacts import Artifact, ArtifactStore
from pake.dataset.store import POSE_COLUMNS, Dataset
from pake.errors import PakeError
from pake.knf.decode import MODEL_FILE
from pake.knf.normalize import Normalizer
from pake.knf.train import load_checkpoint
from pake.knf.trainer import KnfTrainer, TrainerHooks, build_flow
from pake.robot import DEFAULT_SPEC, RobotSpec, load_spec
from stages.common import StageOptions, StageRun, resolve_config, summary_table

# build_flow lives with the trainer; pake/bench/knf.py takes it from here, with the config.
__all__ = ["PROFILES", "FlowConfig", "KnfConfig", "build_flow", "check_dataset", "run"]

KIND = "knf"
CHECKPOINT = "checkpoint.safetensors"
METRICS_FILE = "metrics.json"
LR_MAX = 2.5e-4  # NaN losses upstream at lr ≥ 5e-4 (docs/knf.md#learning-rate-and-schedule)
# Config keys that may differ between a run and the one it resumes from (--resume).
RESUMABLE_DIFF = {"steps", "val_every", "ckpt_every", "log_every", "max_nan_skips"}


@dataclass
class FlowConfig:
    """The flow's architecture: GLOW affine couplings with fixed permutations (pake/knf/flow.py)."""

    n_layers: int = 12  # coupling layers (paper Sec. III-B.2)
    width: int = 12  # flow width: the 9-D reference padded with 3 noise dimensions (paper Sec. III-B.2)
    # Coefficient-net width: local, sized by measurement (docs/knf.md#how-the-local-profile-was-sized);
    # paper 1024 (Sec. III-B.2).
    hidden: int = 256
    n_hidden: int = 3  # hidden layers per coefficient net (paper Sec. III-B.2)
    clamp: float = 2.5  # soft clamp of the log-scales (IKFlow's rnvp_clamp)


@dataclass
class KnfConfig:
    """One train-knf run: the robot, the seed, the flow and the optimisation schedule."""

    robot: str = DEFAULT_SPEC
    seed: int = 0
    flow: FlowConfig = field(default_factory=FlowConfig)
    steps: int = 40_000  # optimisation steps (local: docs/knf.md#how-the-local-profile-was-sized)
    batch: int = 512
    lr: float = 2.5e-4  # AdamW; at most LR_MAX
    lr_gamma: float = 0.8  # step decay: lr · lr_gamma^(step // lr_step)
    lr_step: int = 5_000
    weight_decay: float = 1.8e-5  # IKFlow's
    grad_clip: float = 1.0  # max gradient norm
    softflow_sigma: float = 1e-3  # SoftFlow noise std in normalised units (IKFlow paper / train.py)
    pad_noise: float = 1e-3  # std of the padding columns (IKFlow's ml_loss_fn)
    # bfloat16 autocast for the coefficient nets (weights stay float32): off, because its gain
    # depends on the CPU. `pake bench knf`, batch 512: 6,381 vs 5,597 samples/s (float32) on a
    # CPU with AMX, but 128 vs 2,535 on an AMD EPYC without it, 20x slower.
    bf16: bool = False
    holdout_rows: int = 20_000  # the dataset's last rows: validation only, never trained on
    val_poses: int = 500
    val_samples: int = 10  # samples per validation pose at 0.7·tanh latent
    val_every: int = 2_000
    ckpt_every: int = 1_000
    log_every: int = 50
    max_nan_skips: int = 100  # abort after this many skipped non-finite steps

    def validate(self) -> None:
        f = self.flow
        for key, n in (("steps", self.steps), ("batch", self.batch), ("lr_step", self.lr_step),
                       ("val_every", self.val_every), ("ckpt_every", self.ckpt_every), ("log_every", self.log_every),
                       ("val_poses", self.val_poses), ("val_samples", self.val_samples),
                       ("holdout_rows", self.holdout_rows), ("flow.n_layers", f.n_layers),
                       ("flow.hidden", f.hidden), ("flow.n_hidden", f.n_hidden)):  # fmt: skip
            if n <= 0:
                raise PakeError(f"{key}={n}: expected a positive integer")
        if not 0 < self.lr <= LR_MAX:
            raise PakeError(f"lr={self.lr}: expected 0 < lr <= {LR_MAX} (higher rates make flow training diverge)")
        if not 0 < self.lr_gamma <= 1:
            raise PakeError(f"lr_gamma={self.lr_gamma}: expected 0 < lr_gamma <= 1")
        for key, x in (("grad_clip", self.grad_clip), ("flow.clamp", f.clamp)):
            if not x > 0:
                raise PakeError(f"{key}={x}: expected a positive number")
        for key, x in (("softflow_sigma", self.softflow_sigma), ("pad_noise", self.pad_noise),
                       ("weight_decay", self.weight_decay), ("max_nan_skips", self.max_nan_skips)):  # fmt: skip
            if x < 0:
                raise PakeError(f"{key}={x}: expected a non-negative number")
        if self.val_poses > self.holdout_rows:
            raise PakeError(f"val_poses={self.val_poses}: more than holdout_rows={self.holdout_rows}")


PROFILES = {
    "smoke": {
        "flow.hidden": 64,
        "steps": 300,
        "batch": 256,
        "lr_step": 100,
        "holdout_rows": 2_000,
        "val_poses": 100,
        "val_samples": 4,
        "val_every": 150,
        "ckpt_every": 100,
        "log_every": 20,
    },
    "local": {},
    # The paper's sizes (Sec. III-B.2) with IKFlow's schedule (docs/knf.md#learning-rate-and-schedule).
    "paper": {
        "flow.hidden": 1024,
        "steps": 5_000_000,
        "batch": 512,
        "lr_step": 39_062,
        "lr_gamma": 0.9794578,
        "val_every": 20_000,
        "ckpt_every": 50_000,
        "log_every": 500,
    },
}


def check_dataset(data: Dataset, spec: RobotSpec, art: Artifact) -> None:
    """Refuse a dataset whose arrays do not have the layout train-knf reads (one line)."""
    where = f"dataset {art.id}"
    cols = list(data.attrs.get("q_columns", []))
    if cols != list(spec.ref_names) or data.q.shape[1:] != (spec.ref_dim,):
        raise PakeError(f"{where}: q columns {cols} (shape {data.q.shape}), expected {list(spec.ref_names)}")
    if list(data.attrs.get("pose_columns", [])) != list(POSE_COLUMNS) or data.pose.shape != (len(data), 7):
        raise PakeError(f"{where}: pose columns {data.attrs.get('pose_columns')}, expected {list(POSE_COLUMNS)}")
    if str(data.q.dtype) != "float32" or str(data.pose.dtype) != "float32":
        raise PakeError(f"{where}: arrays are {data.q.dtype}/{data.pose.dtype}, expected float32")
    if "stats" not in art.metrics:
        raise PakeError(f"{where}: manifest metrics lack the column statistics ('stats')")


def _compatible(state: dict, cfg_dict: dict) -> list[str]:
    """Config keys (other than the resumable ones) in which a checkpoint differs from this run."""
    other = state.get("config") if isinstance(state, dict) else None
    if not isinstance(other, dict):
        return ["<not a train-knf checkpoint>"]
    return sorted(k for k in set(cfg_dict) | set(other) if cfg_dict.get(k) != other.get(k) and k not in RESUMABLE_DIFF)


def _resume_source(ref: str, store: ArtifactStore, cfg_dict: dict, spec: RobotSpec) -> dict:
    """Weights (and optimiser state, when it is a checkpoint) of ``ref`` to continue from, after
    checking that only the resumable keys of the config differ."""
    path = Path(ref)
    if path.is_file():
        state, where = load_checkpoint(path), str(path)
    else:
        art = store.load(ref, KIND, robot_hash=spec.kinematic_hash)
        state, where = load_checkpoint(art.path / MODEL_FILE), f"knf {art.id}"
    if not isinstance(state, dict) or "state_dict" not in state:
        raise PakeError(f"--resume-from {ref}: {where} is not a train-knf checkpoint or knf model")
    diff = _compatible(state, cfg_dict)
    if diff:
        raise PakeError(f"--resume-from {ref}: {where} was trained with a different config ({', '.join(diff)})")
    if state.get("step", 0) > cfg_dict["steps"]:
        raise PakeError(f"--resume-from {ref}: {where} is at step {state['step']}, beyond steps={cfg_dict['steps']}")
    return state


def find_resumable(store: ArtifactStore, cfg_dict: dict, robot_hash: str, shipped: bool = True) -> Artifact | None:
    """The finished knf artifact with the most steps that this run can continue (``--resume``),
    in the store or (``shipped``) among the shipped ones."""
    best: tuple[int, Artifact] | None = None
    for d in [store.root / KIND, *(store.shipped_dirs() if shipped else [])]:
        for m in sorted(d.glob("*/manifest.json")) if d.is_dir() else []:
            try:
                art = ArtifactStore(d.parent).load(str(m.parent), KIND, robot_hash=robot_hash, deep=False)
            except PakeError:
                continue
            steps = art.metrics.get("steps", 0)
            if not _compatible({"config": art.config}, cfg_dict) and steps <= cfg_dict["steps"]:
                if best is None or steps > best[0]:
                    best = (steps, art)
    return best[1] if best else None


def _open_dataset(store: ArtifactStore, ref: str, spec: RobotSpec, cfg: KnfConfig) -> tuple[Artifact, Dataset]:
    """The dataset artifact and its arrays, refused (one line) unless train-knf can read them."""
    data_art = store.load(ref, "dataset", robot_hash=spec.kinematic_hash)
    data = Dataset.open(data_art.path)
    check_dataset(data, spec, data_art)
    if cfg.holdout_rows >= len(data):
        raise PakeError(f"holdout_rows={cfg.holdout_rows}: dataset {data_art.id} has only {len(data)} pairs")
    return data_art, data


def _device(name: str) -> torch.device:
    """``--device``, refused (one line) when torch cannot allocate on it."""
    try:
        dev = torch.device(name)
        torch.empty(0, device=dev)
    except (RuntimeError, AssertionError) as exc:
        raise PakeError(f"--device {name!r}: not available ({str(exc).splitlines()[0]})") from None
    return dev


def _resume_state(
    stage: StageRun, store: ArtifactStore, spec: RobotSpec, resume: bool, resume_from: str | None
) -> dict | None:
    """What this run continues from: the partial directory's checkpoint if there is one (an
    interrupted run), else ``resume_from`` or, with ``resume``, the longest compatible artifact."""
    assert stage.builder is not None
    ckpt_path, model_path = stage.builder.dir / CHECKPOINT, stage.builder.dir / MODEL_FILE
    if ckpt_path.exists():
        source = load_checkpoint(ckpt_path)
        stage.log(f"resuming from {CHECKPOINT} at step {source['step']}")
        return source
    if model_path.exists():  # killed while committing, after the checkpoint was removed
        source = load_checkpoint(model_path)
        metrics = json.loads((stage.builder.dir / METRICS_FILE).read_text())
        source.update(train_s=metrics["train_s"], nan_skipped=metrics["nan_skipped"])
        stage.log(f"resuming from the finished {MODEL_FILE} at step {source['step']}")
        return source
    if resume_from is None and not resume:
        return None
    ref = resume_from
    if (
        ref is None
        and (found := find_resumable(store, stage.config_dict, spec.kinematic_hash, stage.opts.shipped)) is not None
    ):
        ref = str(found.path)
    if ref is None:
        stage.log("--resume: no checkpoint or shorter knf artifact of this config; starting from scratch")
        return None
    source = _resume_source(ref, store, stage.config_dict, spec)
    stage.log(f"resuming from {ref} at step {source.get('step', 0)}")
    return source


class _StageHooks(TrainerHooks):
    """The trainer's reports: the artifact's log file (not the console), TensorBoard, the progress bar."""

    def __init__(self, stage: StageRun, writer: SummaryWriter, bar: Progress, task: TaskID) -> None:
        self.stage, self.writer, self.bar, self.task = stage, writer, bar, task

    def log(self, message: str) -> None:
        self.stage.log(message, echo=False)

    def scalar(self, tag: str, value: float, step: int) -> None:
        self.writer.add_scalar(tag, value, step)

    def progress(self, step: int, nll: float, samples_per_s: float, val: dict[str, float]) -> None:
        shown = f"nll {nll:.3f}" + (f"  z0 {val['pos_mm_median_z0']:.1f} mm" if val else "")
        self.bar.update(self.task, completed=step, rate=f"{shown}  {samples_per_s:,.0f} samples/s")


def run(
    opts: StageOptions,
    dataset: str,
    resume: bool = False,
    resume_from: str | None = None,
    threads: int | None = None,
    device: str = "cpu",
) -> Artifact:
    """Train (or resume, or find up to date) the KNF on ``dataset``; returns the knf artifact.

    An interrupted run always continues from its partial directory's checkpoint (exactly).
    ``resume`` otherwise continues the finished artifact of this config with the most steps (in
    the store or shipped in ``pretrained/``); ``resume_from`` names the artifact or checkpoint.
    ``device`` trains elsewhere than on the CPU (e.g. "cuda" for the paper profile); validation
    and the saved model stay on the CPU. Neither device nor threads is part of the id.
    """
    cfg: KnfConfig = resolve_config(KnfConfig, PROFILES, opts)
    store = ArtifactStore(opts.artifacts_dir)
    spec = load_spec(cfg.robot)
    data_art, data = _open_dataset(store, dataset, spec, cfg)
    stage = StageRun(KIND, cfg, opts, inputs={"dataset": data_art})
    done = stage.existing() or stage.shipped()
    if done is not None:
        stage.console.print(f"[green]knf {stage.id} is up to date[/] ({done.path}); --force retrains it")
        return done

    threads = threads or min(2, os.cpu_count() or 1)
    torch.set_num_threads(threads)
    normalizer = Normalizer.from_dataset(spec, data_art.metrics["stats"]["pose"])
    trainer = KnfTrainer(cfg, data, normalizer, spec, _device(device))
    builder = stage.begin()
    source = _resume_state(stage, store, spec, resume, resume_from)
    if source is not None:
        trainer.load_state_dict(source)
        if "optimizer" not in source:
            stage.log("no optimiser state in the source: AdamW moments restart from zero")

    writer = SummaryWriter(str(builder.dir / "tb"), purge_step=trainer.step if trainer.step else None)
    stream = trainer.stream
    stage.log(
        f"training {trainer.n_params / 1e6:.2f} M parameters on {stream.n_train:,} pairs "
        f"({stream.per_epoch:,} batches of {cfg.batch} per epoch) on {trainer.device}, {threads} thread(s), "
        f"steps {trainer.step:,} → {cfg.steps:,}"
    )
    with stage.progress() as bar:
        task = bar.add_task("train-knf", total=cfg.steps, completed=trainer.step, rate="")
        val = trainer.fit(hooks=_StageHooks(stage, writer, bar, task), checkpoint=builder.dir / CHECKPOINT)
    writer.close()
    return _commit(stage, trainer, val, data_art, threads)


def _commit(stage: StageRun, trainer: KnfTrainer, val: dict[str, float], data_art: Artifact, threads: int) -> Artifact:
    """The model file, the metrics and the manifest; then the summary table."""
    assert stage.builder is not None
    out = stage.builder.dir
    trainer.knf().save(out / MODEL_FILE, step=trainer.step, config=stage.config_dict)
    metrics: dict[str, Any] = {
        "steps": trainer.step,
        "samples": trainer.step * trainer.cfg.batch,
        "epochs": round(trainer.step / trainer.stream.per_epoch, 3),
        "train_s": round(trainer.train_s, 1),
        "threads": threads,
        "params": trainer.n_params,
        "nan_skipped": trainer.guard.skipped,
        "val": val,
    }
    (out / METRICS_FILE).write_text(json.dumps(metrics, indent=2) + "\n")
    # The optimiser state (2× the weights) is not needed to use or (approximately) resume the
    # model. A run killed from here to the commit resumes from the model and these metrics.
    (out / CHECKPOINT).unlink(missing_ok=True)
    art = stage.commit(metrics)
    size = (art.path / MODEL_FILE).stat().st_size
    stage.console.print(
        summary_table(
            f"train-knf {art.id}",
            {
                "artifact": str(art.path),
                "dataset": data_art.id,
                "parameters": trainer.n_params,
                "steps": trainer.step,
                "training wall time [s]": trainer.train_s,
                "skipped non-finite steps": trainer.guard.skipped,
                "val NLL": val.get("nll", math.nan),
                "val median pos err, z=0 [mm]": val.get("pos_mm_median_z0", math.nan),
                "val median rot err, z=0 [deg]": val.get("rot_deg_median_z0", math.nan),
                "val median pos err, 0.7·tanh [mm]": val.get("pos_mm_median_tanh", math.nan),
                "val median rot err, 0.7·tanh [deg]": val.get("rot_deg_median_tanh", math.nan),
                f"{MODEL_FILE} [MB]": size / 1e6,
            },
        )
    )
    return art
