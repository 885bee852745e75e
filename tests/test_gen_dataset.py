"""``pake gen-dataset`` (docs/dataset.md): reproducible shards whatever the worker count or split,
resume after an interruption, correct data and metadata, up-to-date no-op, and the
``artifacts`` / ``dataset inspect`` commands on the result."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
from helpers import TINY, assert_no_artifact, chunk_file, error_line, make_dataset, run_cli, run_main

from pake.artifacts import Artifact, ArtifactStore
from pake.dataset import store as ds
from pake.dataset.sampling import chunk_seed, sample_uniform
from pake.dataset.store import Dataset
from pake.kinematics import PartialChain
from pake.kinematics.self_collision import ArmBodyCollision
from pake.robot import load_spec
from stages import gen_dataset

N_SHARDS = 4  # TINY: 1000 pairs in shards of 300


def data_hashes(art: Artifact) -> dict[str, str]:
    """Hashes of the data files (zarr chunks and metadata, shard markers) — everything but the log."""
    return {r: f["sha256"] for r, f in art.manifest["files"].items() if r != "log.txt"}


def arrays(art: Artifact) -> tuple[np.ndarray, np.ndarray]:
    data = Dataset.open(art.path)
    return data.q[:], data.pose[:]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Artifact:
    """A tiny dataset built the plain way (one worker, one run): what every other route must equal."""
    return make_dataset(tmp_path_factory.mktemp("reference"))


def flip_byte(path, offset: int = 100) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


# ---- (a) reproducibility --------------------------------------------------------------------
def test_same_seed_is_byte_identical_other_seed_differs(tmp_path, reference):
    again = make_dataset(tmp_path / "again")
    assert again.id == reference.id
    assert data_hashes(again) == data_hashes(reference)
    q0, p0 = arrays(reference)
    q1, p1 = arrays(again)
    assert q0.tobytes() == q1.tobytes() and p0.tobytes() == p1.tobytes()

    other = make_dataset(tmp_path / "other", seed=1)
    assert other.id != reference.id
    q2, _ = arrays(other)
    assert not np.any(np.all(q2 == q0, axis=1))  # not a single row in common


def test_shards_are_independent_of_the_dataset_size(tmp_path, reference):
    """Shard s depends on (seed, s) only: a smaller dataset is a prefix of a larger one."""
    small = make_dataset(tmp_path, "n_pairs=600")
    q_ref, p_ref = arrays(reference)
    q, p = arrays(small)
    assert np.array_equal(q, q_ref[:600]) and np.array_equal(p, p_ref[:600])


def test_workers_do_not_change_the_data(tmp_path, reference):
    two = make_dataset(tmp_path, workers=2)
    assert two.id == reference.id
    assert two.metrics["workers"] == 2
    assert data_hashes(two) == data_hashes(reference)


def test_shard_parts_then_plain_run_equal_a_single_run(tmp_path, reference):
    for part in ("0/2", "1/2"):
        assert make_dataset(tmp_path, shard=part) is None  # a part never commits
        assert_no_artifact(tmp_path)
    log = io.StringIO()
    art = make_dataset(tmp_path, log=log)
    assert "resuming: 4 of 4 shards already complete" in log.getvalue()
    assert "generating 0 pairs in 0 shards" in log.getvalue()
    assert art.id == reference.id
    assert data_hashes(art) == data_hashes(reference)
    assert art.verify() == []


# ---- (b) resume -----------------------------------------------------------------------------
def test_resume_after_a_part_makes_only_the_missing_shards(tmp_path, reference):
    store = ArtifactStore(tmp_path)
    assert make_dataset(tmp_path, shard="0/2") is None
    partial = store.partial_dir("dataset", reference.id)
    assert sorted(p.name for p in (partial / ds.SHARD_DIR).iterdir()) == ["00000.json", "00002.json"]
    done = [ds.marker_path(partial, s) for s in (0, 2)] + [
        chunk_file(partial, a, s) for a in ("q", "pose") for s in (0, 2)
    ]
    mtimes = [p.stat().st_mtime_ns for p in done]

    log = io.StringIO()
    art = make_dataset(tmp_path, log=log)
    assert "resuming: 2 of 4 shards already complete" in log.getvalue()
    assert "generating 400 pairs in 2 shards" in log.getvalue()  # shards 1 (300 rows) and 3 (100 rows)
    moved = [art.path / p.relative_to(partial) for p in done]
    assert [p.stat().st_mtime_ns for p in moved] == mtimes  # the first part's shards were not rewritten
    assert not partial.exists()
    assert data_hashes(art) == data_hashes(reference)
    log_txt = (art.path / "log.txt").read_text()  # the artifact's log keeps both runs
    assert "part 0/2 done" in log_txt and "resuming: 2 of 4" in log_txt


def test_resume_after_an_interruption(tmp_path, monkeypatch, reference):
    real = gen_dataset._make_shard
    made = []

    def interrupted(job):
        if len(made) == 2:
            raise KeyboardInterrupt
        made.append(job[2])
        return real(job)

    monkeypatch.setattr(gen_dataset, "_make_shard", interrupted)
    with pytest.raises(KeyboardInterrupt):
        make_dataset(tmp_path)
    assert_no_artifact(tmp_path)
    monkeypatch.setattr(gen_dataset, "_make_shard", real)
    log = io.StringIO()
    art = make_dataset(tmp_path, log=log)
    assert "resuming: 2 of 4 shards already complete" in log.getvalue()
    assert data_hashes(art) == data_hashes(reference)


@pytest.mark.parametrize(
    "damage",
    ["flipped-byte", "truncated-chunk", "deleted-chunk", "garbage-marker", "empty-marker", "other-shard-marker"],
)
def test_a_damaged_shard_in_a_partial_build_is_regenerated(tmp_path, reference, damage):
    assert make_dataset(tmp_path, shard="0/2") is None
    partial = ArtifactStore(tmp_path).partial_dir("dataset", reference.id)
    chunk = chunk_file(partial, "pose", 2)
    if damage == "flipped-byte":
        flip_byte(chunk)
    elif damage == "truncated-chunk":
        chunk.write_bytes(chunk.read_bytes()[:17])
    elif damage == "deleted-chunk":
        chunk.unlink()
    elif damage == "garbage-marker":
        ds.marker_path(partial, 2).write_bytes(b"{not json \xff")
    elif damage == "empty-marker":
        ds.marker_path(partial, 2).write_text("{}")
    else:  # a marker copied over from another shard must not stand for this one
        ds.marker_path(partial, 2).write_text(ds.marker_path(partial, 0).read_text())
    log = io.StringIO()
    art = make_dataset(tmp_path, log=log)
    assert "resuming: 1 of 4 shards already complete" in log.getvalue()
    assert "generating 700 pairs in 3 shards" in log.getvalue()
    assert art.verify() == []
    assert data_hashes(art) == data_hashes(reference)


def test_a_chunk_write_killed_midway_leaves_nothing_in_the_artifact(tmp_path, reference):
    """zarr writes a chunk to a temporary ``<chunk>.<uuid>.partial`` and renames it; a writer
    killed in between leaves that file behind, and the finished artifact must not carry it."""
    assert make_dataset(tmp_path, shard="0/2") is None
    partial = ArtifactStore(tmp_path).partial_dir("dataset", reference.id)
    chunk = chunk_file(partial, "q", 1)
    chunk.parent.mkdir(parents=True, exist_ok=True)
    leftover = chunk.with_name(f"{chunk.name}.ae314a885b6c4f50b5d9f3412e3a4a28.partial")
    leftover.write_bytes(b"half a chunk")
    log = io.StringIO()
    art = make_dataset(tmp_path, log=log)
    assert "removed 1 unfinished write(s)" in log.getvalue()
    assert art.verify() == []
    assert data_hashes(art) == data_hashes(reference)


# ---- (c) data correctness -------------------------------------------------------------------
def test_pose_is_the_fk_of_q_and_values_are_in_range(reference):
    spec = load_spec()
    q, pose = arrays(reference)
    assert q.dtype == pose.dtype == np.float32 and q.shape == (1000, 9) and pose.shape == (1000, 7)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(pose))
    chain = PartialChain.from_spec(spec)
    with torch.inference_mode():
        expected = chain.pose(torch.from_numpy(q)).numpy()
        exact = chain.pose(torch.from_numpy(q).double()).numpy()
    assert np.abs(pose - expected).max() < 1e-5
    assert np.abs(pose[:, :3] - exact[:, :3]).max() < 1e-5  # float32 data vs float64 FK of the same q

    quat = pose[:, 3:]
    assert np.abs(np.linalg.norm(quat, axis=1) - 1).max() < 1e-5
    assert np.all(quat[:, 0] >= 0)
    low, high = spec.ref_low.astype(np.float32), spec.ref_high.astype(np.float32)
    assert np.all(q >= low) and np.all(q <= high)
    width = high - low  # uniform: 1000 samples cover each range to within a few percent of its ends
    assert np.all(q.min(0) - low < 0.02 * width) and np.all(high - q.max(0) < 0.02 * width)
    assert np.allclose(q.mean(0), (low + high) / 2, atol=0.05 * width)


def test_store_layout_and_attributes_name_columns_units_ranges_frame(reference):
    import zarr

    spec = load_spec()
    group = zarr.open_group(reference.path / ds.ZARR_DIR, mode="r")
    assert group.metadata.zarr_format == 3
    assert group["q"].chunks == (300, 9) and group["pose"].chunks == (300, 7)
    attrs = dict(group.attrs)
    assert (
        attrs["q_columns"]
        == ["height", "roll", "pitch", "joint1", "joint2", "joint3", "joint4", "joint5", "joint6"]
        == list(spec.ref_names)
    )
    assert attrs["q_units"] == ["m"] + ["rad"] * 8
    assert attrs["q_low"] == pytest.approx(spec.ref_low.tolist()) and attrs["q_high"] == pytest.approx(
        spec.ref_high.tolist()
    )
    assert attrs["q_low"][:3] == pytest.approx([0.30, -0.26, -0.26])
    assert attrs["q_high"][:3] == pytest.approx([0.50, 0.26, 0.26])
    assert attrs["pose_columns"] == ["x", "y", "z", "qw", "qx", "qy", "qz"]
    assert attrs["pose_units"] == ["m", "m", "m", "1", "1", "1", "1"]
    assert "heading frame" in attrs["frame"] and "w >= 0" in attrs["quaternion"]
    assert attrs["robot"] == spec.name and attrs["ee_link"] == spec.ee_link


def test_manifest_metrics_and_shard_markers_match_the_data(reference):
    q, pose = arrays(reference)
    m = reference.metrics
    assert m["n_pairs"] == 1000 and m["n_shards"] == N_SHARDS
    assert m["stats"]["q"]["min"] == pytest.approx(q.min(0).tolist())
    assert m["stats"]["pose"]["max"] == pytest.approx(pose.max(0).tolist())
    assert m["stats"]["q"]["mean"] == pytest.approx(q.astype(np.float64).mean(0).tolist(), abs=1e-6)
    assert m["stats"]["pose"]["std"] == pytest.approx(pose.astype(np.float64).std(0).tolist(), abs=1e-6)
    assert m["ee_min"] == pytest.approx(pose[:, :3].min(0).tolist())
    for s in range(N_SHARDS):
        marker = json.loads(ds.marker_path(reference.path, s).read_text())
        assert (marker["shard"], marker["start"], marker["rows"]) == (s, 300 * s, min(300, 1000 - 300 * s))
        for rel, digest in marker["files"].items():
            assert reference.manifest["files"][rel]["sha256"] == digest


def test_no_reference_has_its_arm_in_the_body_and_the_rejected_share_is_recorded(reference):
    import zarr

    q, _ = arrays(reference)
    check = ArmBodyCollision.from_spec(load_spec())
    assert not check.check_reference(q).any()
    share = reference.metrics["self_collision_rejected_share"]
    counts = reference.metrics["stats"]["self_collision"]
    assert 0.01 < share < 0.15 and counts["rejected_share"] == share  # ~5 % of uniform arm postures collide
    assert counts["checked"] - counts["rejected"] >= 1000 and counts["rejected"] == round(share * counts["checked"])
    attrs = dict(zarr.open_group(reference.path / ds.ZARR_DIR, mode="r").attrs)["self_collision"]
    assert attrs["enabled"] is True and attrs["rejected_share"] == share and attrs["body_links"][0] == "trunk"


def test_without_rejection_the_rows_are_the_plain_uniform_draws(tmp_path, reference):
    art = make_dataset(tmp_path, "reject_self_collision=false")
    assert art.id != reference.id
    q, pose = arrays(art)
    spec = load_spec()
    low, high = (torch.tensor(v, dtype=torch.float32) for v in (spec.ref_low, spec.ref_high))
    first = sample_uniform(low, high, 128, chunk_seed(0, 0, 0))  # TINY: shard 0, chunk 0 = rows 0..127
    assert np.array_equal(q[:128], first.numpy())
    assert ArmBodyCollision.from_spec(spec).check_reference(q).any()
    assert art.metrics["self_collision_rejected_share"] is None
    assert Dataset.open(art.path).attrs["self_collision"] == {"enabled": False}


# ---- (d) up to date / --force ---------------------------------------------------------------
def test_up_to_date_run_is_a_noop_and_force_rebuilds(tmp_path):
    art = make_dataset(tmp_path)
    manifest = art.path / "manifest.json"
    before = manifest.stat().st_mtime_ns
    log = io.StringIO()
    again = make_dataset(tmp_path, log=log)
    assert again.id == art.id and again.manifest == art.manifest
    assert "is up to date" in log.getvalue()
    assert manifest.stat().st_mtime_ns == before
    assert sorted(p.name for p in (tmp_path / "dataset").iterdir()) == [art.id]  # no partial dir made

    (art.path / "planted.txt").write_text("not part of any build")
    rebuilt = make_dataset(tmp_path, force=True)
    assert rebuilt.id == art.id and not (rebuilt.path / "planted.txt").exists()
    assert manifest.stat().st_mtime_ns != before
    assert data_hashes(rebuilt) == data_hashes(art) and rebuilt.verify() == []
    assert sorted(p.name for p in (tmp_path / "dataset").iterdir()) == [art.id]


# ---- (e) pake artifacts list / show / verify ------------------------------------------------
def test_artifacts_list_show_verify(tmp_path, monkeypatch, capsys):
    art = make_dataset(tmp_path)
    root = ["--artifacts-dir", str(tmp_path)]
    code, out, _ = run_main(monkeypatch, capsys, "artifacts", "list", *root)
    assert code == 0 and art.id in out and "dataset" in out
    code, out, _ = run_main(monkeypatch, capsys, "artifacts", "show", art.id, *root)
    assert code == 0 and f"dataset {art.id}" in out and '"n_pairs": 1000' in out
    code, out, _ = run_main(monkeypatch, capsys, "artifacts", "show", f"dataset/{art.id}", "--json", *root)
    assert code == 0 and json.loads(out) == art.manifest
    for ref in ([art.id], [str(art.path)], []):
        code, out, err = run_main(monkeypatch, capsys, "artifacts", "verify", *ref, *root)
        assert code == 0 and f"ok   dataset/{art.id}" in out and not err

    flip_byte(chunk_file(art.path, "q", 1))
    code, _, err = run_main(monkeypatch, capsys, "artifacts", "verify", *root)
    assert code == 1
    error_line(err, "1 of 1 artifacts failed", str(art.path), "data.zarr/q/c/1/0: hash mismatch")

    proc = run_cli("artifacts", "verify", art.id, *root)  # the real console script, once
    assert proc.returncode == 1
    error_line(proc.stderr, str(art.path), "hash mismatch")


def test_verify_flags_an_artifact_whose_manifest_is_corrupted(tmp_path, monkeypatch, capsys):
    art = make_dataset(tmp_path)
    (tmp_path / "reports" / art.id).mkdir(parents=True)  # not an artifact (no manifest): ignored
    (art.path / "manifest.json").write_text('{"schema": 1, "kind": "dat')
    code, _, err = run_main(monkeypatch, capsys, "artifacts", "verify", "--artifacts-dir", tmp_path)
    assert code == 1
    error_line(err, str(art.path), "corrupted manifest.json")


# ---- (f) pake dataset inspect ---------------------------------------------------------------
def test_dataset_inspect_writes_pngs(tmp_path, monkeypatch, capsys, reference):
    out_dir = tmp_path / "report"
    code, out, _ = run_main(
        monkeypatch, capsys, "dataset", "inspect", str(reference.path), "--out", out_dir, "--max-points", 2000
    )
    assert code == 0
    for name in ("histograms.png", "ee_scatter.png"):
        png = out_dir / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
        assert f"wrote {png}" in out
    for column in ("height", "joint6", "qw"):
        assert column in out
    assert "EE workspace bounds" in out
    assert sorted(p.name for p in reference.path.parent.iterdir()) == [reference.id]  # input untouched


def test_a_report_directory_does_not_shadow_the_artifact(tmp_path, monkeypatch, capsys):
    """``dataset inspect`` writes to <artifacts>/reports/<id> by default; the id must stay usable."""
    art = make_dataset(tmp_path)
    (tmp_path / "reports" / art.id).mkdir(parents=True)
    (tmp_path / "reports" / art.id / "histograms.png").write_bytes(b"png")
    for cmd in (["artifacts", "show", art.id], ["artifacts", "verify", art.id]):
        code, out, err = run_main(monkeypatch, capsys, *cmd, "--artifacts-dir", tmp_path)
        assert code == 0, err
        assert art.id in out


def test_tiny_profile_sizes_used_here():
    """The tests above rely on this split: 4 shards of 300, the last one 100 rows."""
    plan = ds.ShardPlan(1000, 300)
    assert TINY[:2] == ("n_pairs=1000", "shard_size=300")
    assert plan.n_shards == N_SHARDS and plan.rows(3) == (900, 1000)
