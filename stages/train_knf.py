"""``pake train-knf``: the Kinematic Normalizing Flow (paper Sec. III-B.2) from a dataset artifact.

Streams the dataset's zarr shards (one shard in memory at a time), trains by maximum likelihood
with SoftFlow noise, AdamW, step decay, gradient-norm clipping and a NaN guard, validates on
held-out rows, checkpoints, and writes a ``knf`` artifact: ``knf.safetensors`` (weights, normaliser,
hyperparameters), TensorBoard scalars in ``tb/``, the log and the final validation metrics.
Rerunning an interrupted command resumes from the partial artifact's checkpoint.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from pake.artifacts import Artifact, ArtifactStore
from pake.dataset.store import POSE_COLUMNS, Dataset
from pake.errors import PakeError
from pake.knf import train as T
from pake.knf.decode import MODEL_FILE, Knf
from pake.knf.flow import KnfFlow
from pake.knf.normalize import COND_DIM, Normalizer
from pake.robot import DEFAULT_SPEC
from stages.common import StageOptions, StageRun, pretrained_dirs, resolve_config, summary_table

KIND = "knf"
CHECKPOINT = "checkpoint.safetensors"
LR_MAX = 2.5e-4  # NaN losses upstream at lr ≥ 5e-4 (reference/knf.md §6, IKFlow issues #13, #23)
# Config keys that may differ between a run and the one it resumes from (--resume).
RESUMABLE_DIFF = {"steps", "val_every", "ckpt_every", "log_every", "max_nan_skips"}


@dataclass
class FlowConfig:
    n_layers: int = 12  # coupling layers (paper Sec. III-B.2)
    width: int = 12  # flow width: the 9-D reference padded with 3 noise dimensions (paper Sec. III-B.2)
    hidden: int = 256  # coefficient-net width: local, sized by measurement (README); paper 1024 (Sec. III-B.2)
    n_hidden: int = 3  # hidden layers per coefficient net (paper Sec. III-B.2)
    clamp: float = 2.5  # soft clamp of the log-scales (IKFlow's rnvp_clamp)


@dataclass
class KnfConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    flow: FlowConfig = field(default_factory=FlowConfig)
    steps: int = 40_000  # optimisation steps (local: see README for the sizing)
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
        for key, v in (("steps", self.steps), ("batch", self.batch), ("lr_step", self.lr_step),
                       ("val_every", self.val_every), ("ckpt_every", self.ckpt_every), ("log_every", self.log_every),
                       ("val_poses", self.val_poses), ("val_samples", self.val_samples),
                       ("holdout_rows", self.holdout_rows), ("flow.n_layers", f.n_layers),
                       ("flow.hidden", f.hidden), ("flow.n_hidden", f.n_hidden)):  # fmt: skip
            if v <= 0:
                raise PakeError(f"{key}={v}: expected a positive integer")
        if not 0 < self.lr <= LR_MAX:
            raise PakeError(f"lr={self.lr}: expected 0 < lr <= {LR_MAX} (higher rates make flow training diverge)")
        if not 0 < self.lr_gamma <= 1:
            raise PakeError(f"lr_gamma={self.lr_gamma}: expected 0 < lr_gamma <= 1")
        for key, v in (("grad_clip", self.grad_clip), ("flow.clamp", f.clamp)):
            if not v > 0:
                raise PakeError(f"{key}={v}: expected a positive number")
        for key, v in (("softflow_sigma", self.softflow_sigma), ("pad_noise", self.pad_noise),
                       ("weight_decay", self.weight_decay), ("max_nan_skips", self.max_nan_skips)):  # fmt: skip
            if v < 0:
                raise PakeError(f"{key}={v}: expected a non-negative number")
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
    # The paper's sizes (Sec. III-B.2) with IKFlow's schedule (reference/knf.md §6).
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


def check_dataset(data: Dataset, spec, art: Artifact) -> None:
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


def build_flow(cfg: KnfConfig, ref_dim: int) -> KnfFlow:
    if cfg.flow.width < ref_dim:
        raise PakeError(f"flow.width={cfg.flow.width}: must be at least the reference dimension {ref_dim}")
    torch.manual_seed(cfg.seed)
    f = cfg.flow
    return KnfFlow(f.width, COND_DIM + 1, f.n_layers, f.hidden, f.n_hidden, f.clamp, perm_seed=cfg.seed)


def _compatible(state: dict, cfg_dict: dict) -> list[str]:
    """Config keys (other than the resumable ones) in which a checkpoint differs from this run."""
    other = state.get("config") if isinstance(state, dict) else None
    if not isinstance(other, dict):
        return ["<not a train-knf checkpoint>"]
    return sorted(k for k in set(cfg_dict) | set(other) if cfg_dict.get(k) != other.get(k) and k not in RESUMABLE_DIFF)


def _resume_source(ref: str, store: ArtifactStore, cfg_dict: dict, spec) -> dict:
    """Weights (and optimiser state, when it is a checkpoint) of ``ref`` to continue from, after
    checking that only the resumable keys of the config differ."""
    path = Path(ref)
    if path.is_file():
        state, where = T.load_checkpoint(path), str(path)
    else:
        art = store.load(ref, KIND, robot_hash=spec.kinematic_hash)
        state, where = T.load_checkpoint(art.path / MODEL_FILE), f"knf {art.id}"
    if not isinstance(state, dict) or "state_dict" not in state:
        raise PakeError(f"--resume-from {ref}: {where} is not a train-knf checkpoint or knf model")
    diff = _compatible(state, cfg_dict)
    if diff:
        raise PakeError(f"--resume-from {ref}: {where} was trained with a different config ({', '.join(diff)})")
    if state.get("step", 0) > cfg_dict["steps"]:
        raise PakeError(f"--resume-from {ref}: {where} is at step {state['step']}, beyond steps={cfg_dict['steps']}")
    return state


def find_pretrained(store: ArtifactStore, art_id: str) -> Artifact | None:
    """A shipped knf artifact with exactly this id (so ``make all`` does not retrain it)."""
    for d in pretrained_dirs(store):
        if (d / art_id / "manifest.json").is_file():
            return ArtifactStore(d.parent).load(str(d / art_id), KIND)
    return None


def find_resumable(store: ArtifactStore, cfg_dict: dict, robot_hash: str) -> Artifact | None:
    """The finished knf artifact with the most steps that this run can continue (``--resume``)."""
    best: tuple[int, Artifact] | None = None
    for d in [store.root / KIND, *pretrained_dirs(store)]:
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
    from pake.robot import load_spec

    spec = load_spec(cfg.robot)
    data_art = store.load(dataset, "dataset", robot_hash=spec.kinematic_hash)
    data = Dataset.open(data_art.path)
    check_dataset(data, spec, data_art)
    if cfg.holdout_rows >= len(data):
        raise PakeError(f"holdout_rows={cfg.holdout_rows}: dataset {data_art.id} has only {len(data)} pairs")
    stage = StageRun(KIND, cfg, opts, inputs={"dataset": data_art})
    done = stage.existing() or (None if opts.force else find_pretrained(store, stage.id))
    if done is not None:
        stage.console.print(f"[green]knf {stage.id} is up to date[/] ({done.path}); --force retrains it")
        return done

    threads = threads or min(2, os.cpu_count() or 1)
    torch.set_num_threads(threads)
    normalizer = Normalizer.from_dataset(spec, data_art.metrics["stats"]["pose"])
    try:
        dev = torch.device(device)
        torch.empty(0, device=dev)
    except (RuntimeError, AssertionError) as exc:
        raise PakeError(f"--device {device!r}: not available ({str(exc).splitlines()[0]})") from None
    flow = build_flow(cfg, spec.ref_dim).to(dev)
    opt = torch.optim.AdamW(flow.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    stream = T.ShardStream(data, normalizer, cfg.batch, cfg.seed, cfg.holdout_rows)
    q_val, pose_val = T.holdout(data, cfg.holdout_rows)

    builder = stage.begin()
    ckpt_path = builder.dir / CHECKPOINT
    step, guard, train_s = 0, T.NanGuard(cfg.max_nan_skips), 0.0
    source = None
    if ckpt_path.exists():
        source = T.load_checkpoint(ckpt_path)
        stage.log(f"resuming from {CHECKPOINT} at step {source['step']}")
    elif resume_from is not None or resume:
        ref = resume_from
        if ref is None and (found := find_resumable(store, stage.config_dict, spec.kinematic_hash)) is not None:
            ref = str(found.path)
        if ref is None:
            stage.log("--resume: no checkpoint or shorter knf artifact of this config; starting from scratch")
        else:
            source = _resume_source(ref, store, stage.config_dict, spec)
            stage.log(f"resuming from {ref} at step {source.get('step', 0)}")
    if source is not None:
        flow.load_state_dict(source["state_dict"])
        if "optimizer" in source:
            opt.load_state_dict(source["optimizer"])
        else:
            stage.log("no optimiser state in the source: AdamW moments restart from zero")
        step, train_s = int(source.get("step", 0)), float(source.get("train_s", 0.0))
        guard.skipped = int(source.get("nan_skipped", 0))

    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(builder.dir / "tb"), purge_step=step if step else None)

    def cpu_knf() -> Knf:
        """The model as the HLC gets it: on the CPU (a copy when training elsewhere)."""
        return Knf(flow if dev.type == "cpu" else copy.deepcopy(flow).cpu(), normalizer, spec)

    n_params = sum(p.numel() for p in flow.parameters())
    stage.log(
        f"training {n_params / 1e6:.2f} M parameters on {stream.n_train:,} pairs "
        f"({stream.per_epoch:,} batches of {cfg.batch} per epoch) on {dev}, {threads} thread(s), "
        f"steps {step:,} → {cfg.steps:,}"
    )

    def checkpoint() -> None:
        T.save_checkpoint(
            ckpt_path,
            {"state_dict": flow.state_dict(), "optimizer": opt.state_dict(), "step": step, "train_s": train_s,
             "nan_skipped": guard.skipped, "config": stage.config_dict},
        )  # fmt: skip

    def validation() -> dict:
        val = T.validate(cpu_knf(), q_val, pose_val, cfg.val_poses, cfg.val_samples, cfg.seed)
        for k, v in val.items():
            writer.add_scalar(f"val/{k}", v, step)
        stage.log(f"step {step}: validation " + ", ".join(f"{k} {v:.4g}" for k, v in val.items()), echo=False)
        return val

    val: dict = {}
    losses: list[float] = []
    window_t, window_n = time.perf_counter(), 0
    with stage.progress() as progress:
        task = progress.add_task("train-knf", total=cfg.steps, completed=step, rate="")
        batches = stream.batches(step)
        while step < cfg.steps:
            t0 = time.perf_counter()
            x, c = T.softflow_inputs(
                next(batches), cfg.flow.width, cfg.softflow_sigma, cfg.pad_noise, T.step_generator(cfg.seed, step)
            )
            x, c = x.to(dev, non_blocking=True), c.to(dev, non_blocking=True)
            for group in opt.param_groups:
                group["lr"] = T.lr_at(step, cfg.lr, cfg.lr_gamma, cfg.lr_step)
            loss, grad_norm = T.guarded_step(flow, opt, guard, x, c, cfg.grad_clip, cfg.bf16, step)
            if loss is not None:
                losses.append(loss)
            else:
                stage.log(f"step {step}: non-finite loss/gradient skipped ({guard.skipped} so far)", echo=False)
            step += 1
            train_s += time.perf_counter() - t0
            window_n += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                rate = window_n * cfg.batch / max(time.perf_counter() - window_t, 1e-9)
                nll = sum(losses) / max(len(losses), 1)
                writer.add_scalar("train/nll", nll, step)
                writer.add_scalar("train/lr", opt.param_groups[0]["lr"], step)
                writer.add_scalar("train/grad_norm", grad_norm, step)
                writer.add_scalar("train/nan_skipped", guard.skipped, step)
                writer.add_scalar("train/samples_per_s", rate, step)
                shown = f"nll {nll:.3f}" + (f"  z0 {val['pos_mm_median_z0']:.1f} mm" if val else "")
                progress.update(task, completed=step, rate=f"{shown}  {rate:,.0f} samples/s")
                losses, window_t, window_n = [], time.perf_counter(), 0
            if step % cfg.val_every == 0 or step == cfg.steps:
                val = validation()
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                checkpoint()
    if not val:  # resumed at its last step (e.g. a snapshot of a longer run): validate what is saved
        val = validation()
    writer.close()

    cpu_knf().save(builder.dir / MODEL_FILE, step=step, config=stage.config_dict)
    ckpt_path.unlink()  # optimiser state: 2× the weights, not needed to use or (approximately) resume the model
    metrics = {
        "steps": step,
        "samples": step * cfg.batch,
        "epochs": round(step / stream.per_epoch, 3),
        "train_s": round(train_s, 1),
        "threads": threads,
        "params": n_params,
        "nan_skipped": guard.skipped,
        "val": val,
    }
    (builder.dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    art = stage.commit(metrics)
    size = (art.path / MODEL_FILE).stat().st_size
    stage.console.print(
        summary_table(
            f"train-knf {art.id}",
            {
                "artifact": str(art.path),
                "dataset": data_art.id,
                "parameters": n_params,
                "steps": step,
                "training wall time [s]": train_s,
                "skipped non-finite steps": guard.skipped,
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
