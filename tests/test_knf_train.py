"""``pake train-knf`` / ``sample-knf`` / ``eval-knf`` (docs/knf.md) on a tiny dataset and a
tiny flow: the artifact and its manifest, the NaN guard, exact resume after an interruption,
``--resume`` from a shorter run, decoding and refinement, and the bad-input paths."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import REPO, error_line, make_dataset, run_main, stage_opts

from pake.artifacts import ArtifactStore
from pake.dataset.store import Dataset
from pake.errors import PakeError
from pake.knf import Knf
from pake.knf import train as T
from pake.knf.metrics import pose_errors
from stages import train_knf

DATA = ("n_pairs=6000", "shard_size=2000", "fk_batch=500")
# 12 couplings as in the paper, but 16-wide coefficient nets: about 50 ms of training per 10 steps.
TINY_KNF = ("flow.hidden=16", "steps=40", "batch=64", "lr_step=20", "holdout_rows=500", "val_poses=40",
            "val_samples=2", "val_every=20", "ckpt_every=10", "log_every=10")  # fmt: skip


def knf_sets(*extra: str) -> list[str]:
    return [*TINY_KNF, *extra]


def train(root: Path, dataset: str, *extra: str, resume: bool = False, resume_from: str | None = None, force=False):
    opts = stage_opts(root, *knf_sets(*extra), force=force)
    return train_knf.run(opts, dataset, resume=resume, resume_from=resume_from, threads=1)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("knf")
    make_dataset(root, *DATA)
    return root


@pytest.fixture(scope="module")
def dataset_id(data_root) -> str:
    return ArtifactStore(data_root).list()[0].id


@pytest.fixture(scope="module")
def trained(data_root, dataset_id):
    return train(data_root, dataset_id)


@pytest.fixture
def pake(monkeypatch, capsys):
    return lambda *args: run_main(monkeypatch, capsys, *args)


# ---- the artifact -------------------------------------------------------------------------
def test_train_knf_writes_a_knf_artifact(trained, data_root, dataset_id):
    m = trained.manifest
    assert m["kind"] == "knf" and trained.id.startswith("local-")
    assert m["inputs"]["dataset"]["id"] == dataset_id and m["inputs"]["dataset"]["content_hash"]
    assert m["config"]["flow"]["n_layers"] == 12 and m["config"]["flow"]["width"] == 12
    assert "knf.safetensors" in m["files"] and "log.txt" in m["files"] and "checkpoint.safetensors" not in m["files"]
    assert any(f.startswith("tb/events.out.tfevents") for f in m["files"])  # TensorBoard scalars
    assert m["metrics"]["steps"] == 40 and m["metrics"]["nan_skipped"] == 0
    assert {"nll", "pos_mm_median_z0", "pos_mm_median_tanh"} <= set(m["metrics"]["val"])
    assert ArtifactStore(data_root).load(trained.id, "knf").verify() == []
    again = train(data_root, dataset_id)  # up to date: nothing is retrained
    assert again.id == trained.id and again.manifest["created"] == m["created"]


def test_tensorboard_scalars(trained):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(trained.path / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/nll", "train/lr", "train/grad_norm", "val/nll", "val/pos_mm_median_z0"} <= tags
    lrs = [e.value for e in events.Scalars("train/lr")]
    assert lrs[0] == pytest.approx(2.5e-4) and lrs[-1] == pytest.approx(2.5e-4 * 0.8)  # step decay at 20


def test_decode_and_sample_api(trained):
    knf = Knf.load(trained.path)
    q_true = knf.low + (knf.high - knf.low) * torch.rand(8, 9, generator=torch.Generator().manual_seed(0))
    poses = knf.chain.pose(q_true)
    z = torch.zeros(8, knf.latent_dim)
    a, b = knf.decode(z, poses), knf.decode(z, poses)
    assert a.shape == (8, 9) and torch.equal(a, b)  # z = 0 is deterministic
    assert bool(((a >= knf.low) & (a <= knf.high)).all())
    one = knf.decode(z[:1], poses[:1])
    assert torch.allclose(one, a[:1], atol=1e-5)  # batch 1 works and agrees
    refined = knf.decode(z, poses, refine=3)
    assert bool(((refined >= knf.low) & (refined <= knf.high)).all())
    before, after = pose_errors(knf.chain, a, poses)[0], pose_errors(knf.chain, refined, poses)[0]
    assert float(after.median()) < 0.5 * float(before.median())
    samples = knf.sample(poses, 5, latent="gaussian", generator=torch.Generator().manual_seed(1))
    assert samples.shape == (8, 5, 9) and float(samples.std(dim=1).mean()) > 0
    with pytest.raises(PakeError, match="decode: expected z"):
        knf.decode(torch.zeros(8, 9), poses)


# ---- NaN guard ------------------------------------------------------------------------------
def test_nan_guard_skips_counts_and_aborts(trained):
    knf = Knf.load(trained.path)
    flow = knf.flow.requires_grad_(True)
    opt = torch.optim.AdamW(flow.parameters(), lr=1e-4)
    before = [p.detach().clone() for p in flow.parameters()]
    guard = T.NanGuard(limit=2)
    x, c = torch.randn(32, 12), torch.randn(32, 10)
    bad = x.clone()
    bad[3, 4] = float("nan")
    for k in range(2):
        loss, _ = T.guarded_step(flow, opt, guard, bad, c, 1.0, False, step=k)
        assert loss is None and guard.skipped == k + 1
    assert all(torch.equal(p, q) for p, q in zip(before, flow.parameters()))  # nothing was applied
    loss, _ = T.guarded_step(flow, opt, guard, x, c, 1.0, False, step=2)
    assert loss is not None and not all(torch.equal(p, q) for p, q in zip(before, flow.parameters()))
    with pytest.raises(PakeError, match=r"3 non-finite losses or gradients by step 3 \(max_nan_skips=2\)"):
        T.guarded_step(flow, opt, guard, bad, c, 1.0, False, step=3)


# ---- resume ---------------------------------------------------------------------------------
def _state(art) -> dict:
    return T.load_checkpoint(art.path / "knf.safetensors")["state_dict"]


def test_interrupted_run_resumes_exactly(tmp_path, trained, data_root, dataset_id):
    """Kill a real train-knf process after its first checkpoint; rerunning the same command
    resumes from it and ends with exactly the weights of the uninterrupted run."""
    root = tmp_path / "store"
    (root / "dataset").mkdir(parents=True)
    os.symlink(data_root / "dataset" / dataset_id, root / "dataset" / dataset_id)
    args = [sys.executable, "-m", "pake_cli.main", "train-knf", "--dataset", dataset_id, "--artifacts-dir", str(root),
            "--threads", "1", *[a for s in knf_sets("steps=120") for a in ("--set", s)]]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = None
    deadline = time.time() + 60
    try:
        while time.time() < deadline and proc.poll() is None:
            found = list((root / "knf").glob(".partial-*/checkpoint.safetensors"))
            if found:
                ckpt = found[0]
                break
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert ckpt is not None, "no checkpoint appeared"
    step = T.load_checkpoint(ckpt)["step"]
    assert 0 < step < 120
    resumed = train(root, dataset_id, "steps=120")
    assert f"resuming from checkpoint.safetensors at step {step}" in (resumed.path / "log.txt").read_text()
    straight = train(tmp_path / "straight", str(data_root / "dataset" / dataset_id), "steps=120")
    assert straight.id == resumed.id
    a, b = _state(resumed), _state(straight)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_run_killed_while_committing_keeps_its_finished_model(tmp_path, trained, data_root, dataset_id, monkeypatch):
    """The checkpoint is removed before the commit; a kill in between leaves the model file, and
    the rerun commits it instead of training from step 0."""
    root = tmp_path / "store"
    (root / "dataset").mkdir(parents=True)
    os.symlink(data_root / "dataset" / dataset_id, root / "dataset" / dataset_id)

    def killed(self, metrics):
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(train_knf.StageRun, "commit", killed)
        with pytest.raises(KeyboardInterrupt):
            train(root, dataset_id)
    (partial,) = (root / "knf").glob(".partial-*")
    assert not (partial / train_knf.CHECKPOINT).exists() and (partial / train_knf.MODEL_FILE).exists()
    again = train(root, dataset_id)
    log = (again.path / "log.txt").read_text()
    assert "resuming from the finished knf.safetensors at step 40" in log and "steps 40 → 40" in log
    assert again.id == trained.id and again.metrics["train_s"] > 0
    a, b = _state(again), _state(trained)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_from_a_shorter_artifact(tmp_path, trained, data_root, dataset_id):
    longer = train(data_root, dataset_id, "steps=60", resume_from=trained.id)
    assert longer.manifest["metrics"]["steps"] == 60
    log = (longer.path / "log.txt").read_text()
    assert f"resuming from {trained.id} at step 40" in log and "AdamW moments restart" in log
    with pytest.raises(PakeError, match=r"--resume-from .*different config \(lr\)"):
        train(data_root, dataset_id, "steps=60", "lr=1e-4", resume_from=trained.id, force=True)
    with pytest.raises(PakeError, match="is at step 40, beyond steps=30"):
        train(data_root, dataset_id, "steps=30", resume_from=trained.id, force=True)


def test_resume_finds_the_longest_shorter_artifact_and_pretrained_ones_count_as_built(
    tmp_path, trained, data_root, dataset_id
):
    """A KNF shipped in pretrained/ is up to date for make (installed into the store after its
    check, as every stage's), and --resume continues a shorter one."""
    root = tmp_path / "store"
    (root / "dataset").mkdir(parents=True)
    os.symlink(data_root / "dataset" / dataset_id, root / "dataset" / dataset_id)
    (root / "pretrained").mkdir()
    shutil.copytree(trained.path, root / "pretrained" / trained.id)
    same = train(root, dataset_id)
    assert same.path == root / "knf" / trained.id and not same.verify()
    shutil.rmtree(same.path)  # --resume also finds a shorter one among the shipped
    longer = train(root, dataset_id, "steps=50", resume=True)
    assert f"resuming from {root / 'pretrained' / trained.id} at step 40" in (longer.path / "log.txt").read_text()
    fresh = train(root, dataset_id, "steps=30", "lr=2e-4", resume=True)  # nothing compatible: from scratch
    assert "starting from scratch" in (fresh.path / "log.txt").read_text()


# ---- CLI: sample-knf and eval-knf --------------------------------------------------------------
def test_sample_knf_cli(pake, tmp_path, trained, data_root):
    knf = Knf.load(trained.path)
    q = knf.low + (knf.high - knf.low) * torch.rand(3, 9, generator=torch.Generator().manual_seed(5))
    poses = tmp_path / "poses.npy"
    np.save(poses, knf.chain.pose(q.double()).numpy())
    out = tmp_path / "refs.npy"
    code, stdout, err = pake("sample-knf", "--knf", trained.path, "--poses", poses, "--n", 4, "--out", out,
                             "--refine", 2, "--artifacts-dir", data_root)  # fmt: skip
    assert code == 0, err
    refs = np.load(out)
    assert refs.shape == (3, 4, 9) and refs.dtype == np.float32
    assert np.all(refs >= knf.low.numpy() - 1e-6) and np.all(refs <= knf.high.numpy() + 1e-6)


def test_eval_knf_cli_json(pake, tmp_path, trained, data_root):
    out = tmp_path / "eval"
    sets = ["n_poses=12", "n_samples=4", "timing_poses=3", "timing_repeats=1", "plot_samples=6"]
    code, stdout, err = pake("eval-knf", "--knf", trained.id, "--artifacts-dir", data_root, "--out", out, "--json",
                             *[a for s in sets for a in ("--set", s)])  # fmt: skip
    assert code == 0, err
    result = json.loads(stdout)
    assert set(result["modes"]) == {"z0", "gauss0.75", "tanh0.7"}
    for entry in result["modes"].values():
        for variant in ("plain", "refine3", "refine3+clear"):
            e = entry[variant]
            assert {"mean", "median", "p90"} <= set(e["pos_mm"]) and {"mean", "median", "p90"} <= set(e["rot_deg"])
            assert set(e["diversity"]) == {"torso", "arm"} and e["ms_per_1000"] > 0
            assert 0.0 <= e["self_collision_pct"] <= 100.0
            assert 0.0 <= e["self_collision_pct_clear_poses"] <= 100.0
        assert entry["refine3"]["outside_limits_pct"] == 0.0
        assert entry["refine3"]["pos_mm"]["median"] < entry["plain"]["pos_mm"]["median"]
        # Clearance only moves references out of the body, never into it, and keeps their poses.
        assert entry["refine3+clear"]["self_collision_pct"] <= entry["refine3"]["self_collision_pct"]
        assert entry["refine3+clear"]["outside_limits_pct"] == 0.0
    assert result["modes"]["z0"]["plain"]["diversity"]["arm"] == 0.0
    assert result["modes"]["z0"]["stability"]["deterministic"] is True
    assert json.loads((out / "eval_knf.json").read_text()) == result
    assert (out / "errors.png").stat().st_size > 0 and (out / "redundancy.png").stat().st_size > 0
    code, stdout, err = pake("eval-knf", "--knf", trained.id, "--artifacts-dir", data_root, "--out", out,
                             *[a for s in sets for a in ("--set", s)])  # fmt: skip
    assert code == 0, err
    assert "tanh0.7" in stdout and "refine3" in stdout and "z = 0: deterministic True" in stdout
    assert "arm in" in stdout and "body" in stdout  # the self-collision column (its header may wrap)


# ---- bad input --------------------------------------------------------------------------------
def test_poses_of_the_wrong_shape_or_non_unit_quaternions(pake, tmp_path, trained):
    bad_shape, non_unit = tmp_path / "six.npy", tmp_path / "nonunit.npy"
    np.save(bad_shape, np.zeros((4, 6)))
    np.save(non_unit, np.array([[0.3, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.8, 0.9, 0.1, 0.0, 0.0]]))
    for path, needle in ((bad_shape, "got shape (4, 6)"), (non_unit, "row 1 has a non-unit quaternion"),
                         (tmp_path / "missing.npy", "cannot read")):  # fmt: skip
        code, _, err = pake("sample-knf", "--knf", trained.path, "--poses", path, "--out", tmp_path / "r.npy")
        assert code == 1
        error_line(err, f"--poses {path}", needle)
    assert not (tmp_path / "r.npy").exists()


def test_unavailable_device_is_refused(pake, data_root, dataset_id):
    code, _, err = pake("train-knf", "--dataset", dataset_id, "--artifacts-dir", data_root, "--device", "nosuch",
                        *[a for s in knf_sets("steps=7") for a in ("--set", s)])  # fmt: skip
    assert code == 1
    error_line(err, "--device 'nosuch': not available")


def test_wrong_dataset_schema_is_refused(pake, tmp_path, trained, data_root, dataset_id):
    # Not a dataset at all.
    code, _, err = pake("train-knf", "--dataset", trained.id, "--artifacts-dir", data_root)
    assert code == 1
    error_line(err, "is a 'knf' artifact, expected 'dataset'")
    # A dataset artifact of another schema version.
    copy = tmp_path / "dataset" / dataset_id
    copy.parent.mkdir()
    shutil.copytree(data_root / "dataset" / dataset_id, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["schema"] = 99
    (copy / "manifest.json").write_text(json.dumps(manifest))
    code, _, err = pake("train-knf", "--dataset", dataset_id, "--artifacts-dir", tmp_path)
    assert code == 1
    error_line(err, "schema 99, expected 1")
    assert not (tmp_path / "knf").exists()


def test_dataset_with_other_columns_is_refused(data_root, dataset_id):
    from dataclasses import replace

    from pake.robot import load_spec

    art = ArtifactStore(data_root).load(dataset_id, "dataset")
    data = Dataset.open(art.path)
    spec = load_spec()
    train_knf.check_dataset(data, spec, art)  # the real one passes
    swapped = replace(data, attrs={**data.attrs, "q_columns": ["roll", "height", *data.attrs["q_columns"][2:]]})
    with pytest.raises(PakeError, match=rf"dataset {dataset_id}: q columns \['roll', 'height'"):
        train_knf.check_dataset(swapped, spec, art)


@pytest.mark.parametrize(
    "item, needle",
    [("lr=5e-4", "lr=0.0005: expected 0 < lr <= 0.00025"), ("flow.width=8", "flow.width=8: must be at least"),
     ("steps=0", "steps=0: expected a positive integer"), ("holdout_rows=6000", "holdout_rows=6000: dataset")],
)  # fmt: skip
def test_bad_config_is_refused(pake, data_root, dataset_id, item, needle):
    code, _, err = pake("train-knf", "--dataset", dataset_id, "--artifacts-dir", data_root,
                        *[a for s in knf_sets(item) for a in ("--set", s)])  # fmt: skip
    assert code == 1
    error_line(err, needle)
