"""The artifact store (DESIGN.md §2): deterministic ids, atomic builds, verification, and the
one-line refusal of missing, incomplete, corrupted, other-schema, other-kind and other-robot inputs."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import pytest
from helpers import SPEC, URDF, stage_opts

from pake.artifacts import Artifact, ArtifactStore, artifact_id
from pake.artifacts.store import MANIFEST, PARTIAL_PREFIX, SCHEMA_VERSION, read_manifest
from pake.errors import PakeError
from pake.robot import load_spec
from stages import gen_dataset
from stages.common import StageRun, resolve_config

ROBOT = {"name": "demo", "hash": "r" * 64}
FILES = {"a.bin": b"\x00\x01\x02" * 100, "sub/b.txt": b"hello\n", "sub/deeper/c.json": b"{}"}


def build(
    store: ArtifactStore,
    art_id: str = "local-0123456789",
    kind: str = "demo",
    files: dict | None = None,
    fresh: bool = False,
    inputs: dict | None = None,
) -> Artifact:
    builder = store.begin(kind, art_id, fresh=fresh)
    for rel, data in (FILES if files is None else files).items():
        (builder.dir / rel).parent.mkdir(parents=True, exist_ok=True)
        (builder.dir / rel).write_bytes(data)
    return builder.commit(config={"x": 1}, inputs=inputs or {}, robot=ROBOT, metrics={"m": 2.0})


def refusal(exc: pytest.ExceptionInfo, path: Path, *needles: str) -> str:
    """A refusal is one line naming the artifact path (and the mismatch)."""
    msg = str(exc.value)
    assert "\n" not in msg, msg
    assert str(path) in msg, msg
    for needle in needles:
        assert needle in msg, msg
    return msg


# ---- ids ------------------------------------------------------------------------------------
def test_artifact_id_is_deterministic_and_covers_every_input():
    config = {"n_pairs": 10, "nested": {"a": [1, 2], "b": "x"}}
    base = artifact_id("local", config, {"dataset": "smoke-aaaa"}, "h" * 64)
    assert re.fullmatch(r"local-[0-9a-f]{10}", base)
    # same inputs (key order irrelevant) → same id
    reordered = {"nested": {"b": "x", "a": [1, 2]}, "n_pairs": 10}
    assert artifact_id("local", reordered, {"dataset": "smoke-aaaa"}, "h" * 64) == base
    changed = [
        artifact_id("local", {**config, "n_pairs": 11}, {"dataset": "smoke-aaaa"}, "h" * 64),
        artifact_id("local", {**config, "nested": {"a": [2, 1], "b": "x"}}, {"dataset": "smoke-aaaa"}, "h" * 64),
        artifact_id("local", config, {"dataset": "smoke-bbbb"}, "h" * 64),
        artifact_id("local", config, {"data": "smoke-aaaa"}, "h" * 64),
        artifact_id("local", config, {"dataset": "smoke-aaaa"}, "g" * 64),
    ]
    assert base not in changed and len(set(changed)) == len(changed)
    assert artifact_id("smoke", config, {"dataset": "smoke-aaaa"}, "h" * 64).startswith("smoke-")
    assert artifact_id("paper", config, {"dataset": "smoke-aaaa"}, "h" * 64).startswith("paper-")


def _stage_id(root: Path, *sets: str, profile: str = "local", seed: int | None = None) -> str:
    opts = stage_opts(root, *sets, profile=profile, seed=seed)
    cfg = resolve_config(gen_dataset.DatasetConfig, gen_dataset.PROFILES, opts)
    return StageRun(gen_dataset.KIND, cfg, opts).id


def test_stage_id_follows_resolved_config_profile_seed_and_robot(tmp_path):
    base = _stage_id(tmp_path)
    assert base == _stage_id(tmp_path) and base.startswith("local-")
    assert _stage_id(tmp_path / "elsewhere") == base  # the artifact root is not part of the id
    others = {
        _stage_id(tmp_path, "n_pairs=1000"),
        _stage_id(tmp_path, "shard_size=1000"),
        _stage_id(tmp_path, seed=1),
        _stage_id(tmp_path, "seed=1"),
    }
    assert base not in others and len(others) == 3  # --seed 1 and --set seed=1 resolve alike
    smoke = _stage_id(tmp_path, profile="smoke")
    assert smoke.startswith("smoke-") and smoke[len("smoke-") :] != base[len("local-") :]
    # --set n_pairs to the profile's own value resolves to the same config, hence the same id
    assert _stage_id(tmp_path, "n_pairs=200000", profile="smoke") == smoke


def test_robot_spec_hash_is_content_based(tmp_path):
    for name in ("same", "edited"):
        (tmp_path / name).mkdir()
        shutil.copy(URDF, tmp_path / name / URDF.name)
    shutil.copy(SPEC, tmp_path / "same" / SPEC.name)
    (tmp_path / "edited" / SPEC.name).write_text(SPEC.read_text() + "\n# a comment changes the bytes\n")
    orig = load_spec(SPEC)
    assert load_spec(tmp_path / "same" / SPEC.name).hash == orig.hash
    assert load_spec(tmp_path / "edited" / SPEC.name).hash != orig.hash
    urdf_edit = tmp_path / "same" / URDF.name
    urdf_edit.write_text(urdf_edit.read_text() + "\n<!-- edited -->\n")
    assert load_spec(tmp_path / "same" / SPEC.name).hash != orig.hash  # the URDF is hashed too


# ---- atomic build ---------------------------------------------------------------------------
def test_build_is_invisible_until_commit_then_renamed_into_place(tmp_path):
    store = ArtifactStore(tmp_path)
    builder = store.begin("demo", "local-0123456789")
    assert builder.dir == tmp_path / "demo" / f"{PARTIAL_PREFIX}local-0123456789"
    (builder.dir / "a.bin").write_bytes(b"data")
    final = store.path("demo", "local-0123456789")
    assert not final.exists()
    assert store.list() == [] and store.find("demo", "local-0123456789") is None
    with pytest.raises(PakeError, match="not found"):
        store.load("local-0123456789", "demo")

    art = builder.commit(config={"x": 1}, inputs={}, robot=ROBOT, metrics={"m": 2.0})
    assert art.path == final and (final / MANIFEST).is_file()
    assert not builder.dir.exists()
    assert [p.name for p in (tmp_path / "demo").iterdir()] == ["local-0123456789"]
    m = json.loads((final / MANIFEST).read_text())
    assert m["schema"] == SCHEMA_VERSION and m["kind"] == "demo" and m["id"] == "local-0123456789"
    assert m["config"] == {"x": 1} and m["robot"] == ROBOT and m["metrics"] == {"m": 2.0} and m["inputs"] == {}
    assert m["created"] and m["code_version"]
    assert m["files"] == {"a.bin": {"sha256": hashlib.sha256(b"data").hexdigest(), "size": 4}}
    assert [a.id for a in store.list()] == ["local-0123456789"]
    assert store.load("local-0123456789", "demo").manifest == m


def test_begin_resumes_a_partial_build_unless_fresh(tmp_path):
    store = ArtifactStore(tmp_path)
    (store.begin("demo", "x").dir / "kept.bin").write_bytes(b"1")
    assert (store.begin("demo", "x").dir / "kept.bin").exists()
    assert not (store.begin("demo", "x", fresh=True).dir / "kept.bin").exists()


def test_directory_without_manifest_is_not_an_artifact(tmp_path):
    store = ArtifactStore(tmp_path)
    build(store, "local-complete")
    broken = tmp_path / "demo" / "local-broken"
    broken.mkdir()
    (broken / "a.bin").write_bytes(b"half-written")
    assert [a.id for a in store.list()] == ["local-complete"]
    assert store.find("demo", "local-broken") is None
    with pytest.raises(PakeError) as exc:
        store.load("local-broken", "demo")
    refusal(exc, broken, "incomplete", MANIFEST)


def test_inputs_are_recorded_with_their_content_hash(tmp_path):
    store = ArtifactStore(tmp_path)
    upstream = build(store, "local-up", kind="dataset")
    down = build(store, "local-down", inputs={"dataset": upstream})
    assert down.manifest["inputs"] == {
        "dataset": {"kind": "dataset", "id": "local-up", "content_hash": upstream.content_hash}
    }


# ---- verification ---------------------------------------------------------------------------
def test_verify_detects_truncated_modified_and_missing_files(tmp_path):
    store = ArtifactStore(tmp_path)
    cases = {}
    for name in ("truncated", "modified", "missing"):
        art = build(store, f"local-{name}")
        assert art.verify() == []
        cases[name] = art
    target = "a.bin"
    with open(cases["truncated"].path / target, "r+b") as f:
        f.truncate(10)
    data = bytearray((cases["modified"].path / target).read_bytes())
    data[150] ^= 0xFF  # same size, one byte different: only the hash can tell
    (cases["modified"].path / target).write_bytes(bytes(data))
    (cases["missing"].path / "sub" / "b.txt").unlink()

    assert cases["truncated"].verify() == [f"{target}: size 10 != 300"]
    assert cases["modified"].verify(deep=False) == []
    assert cases["modified"].verify() == [f"{target}: hash mismatch"]
    assert cases["missing"].verify() == ["sub/b.txt: missing"]
    for name, art in cases.items():
        with pytest.raises(PakeError) as exc:
            store.load(art.id, "demo")
        refusal(exc, art.path, "corrupted")
    with pytest.raises(PakeError) as exc:  # a shallow load still catches a resized file
        store.load("local-truncated", "demo", deep=False)
    refusal(exc, cases["truncated"].path, "size")


def test_content_hash_follows_file_hashes(tmp_path):
    store = ArtifactStore(tmp_path)
    a, b = build(store, "local-a"), build(store, "local-b")
    assert a.content_hash == b.content_hash  # same files, other id
    c = build(store, "local-c", files={**FILES, "a.bin": b"other"})
    assert c.content_hash != a.content_hash
    files = json.loads(json.dumps(a.manifest["files"]))
    files["sub/b.txt"]["sha256"] = "0" * 64
    assert Artifact(a.path, {**a.manifest, "files": files}).content_hash != a.content_hash


# ---- refusals -------------------------------------------------------------------------------
def _edit_manifest(art: Artifact, **changes) -> None:
    m = json.loads((art.path / MANIFEST).read_text())
    m.update(changes)
    (art.path / MANIFEST).write_text(json.dumps(m))


def test_load_refuses_wrong_kind(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store, "local-knf", kind="knf")
    for ref in (str(art.path), "local-knf"):  # by path and by bare id
        with pytest.raises(PakeError) as exc:
            store.load(ref, "dataset")
        refusal(exc, art.path, "'knf'", "'dataset'")
    assert store.load("local-knf", "knf").id == "local-knf"


def test_load_refuses_other_schema(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store)
    _edit_manifest(art, schema=SCHEMA_VERSION + 1)
    with pytest.raises(PakeError) as exc:
        store.load(art.id, "demo")
    refusal(exc, art.path, f"schema {SCHEMA_VERSION + 1}", f"expected {SCHEMA_VERSION}")


def test_load_refuses_other_robot(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store)
    assert store.load(art.id, "demo", robot_hash=ROBOT["hash"]).id == art.id
    with pytest.raises(PakeError) as exc:
        store.load(art.id, "demo", robot_hash="f" * 64)
    refusal(exc, art.path, "robot 'demo'", "not the current robot spec")


@pytest.mark.parametrize(
    "text, needle",
    [
        ('{"schema": 1, "kind": ', "corrupted manifest.json"),  # truncated JSON
        ("\xff\xfe not utf-8", "corrupted manifest.json"),
        ("42", "corrupted manifest.json"),  # valid JSON, not an object
        ('{"schema": 1, "kind": "demo"}', "lacks"),
    ],
    ids=["truncated-json", "not-utf8", "not-an-object", "missing-keys"],
)
def test_load_refuses_corrupted_manifest(tmp_path, text, needle):
    store = ArtifactStore(tmp_path)
    art = build(store)
    (art.path / MANIFEST).write_bytes(text.encode("latin-1"))
    for call in (lambda: store.load(art.id, "demo"), lambda: read_manifest(art.path)):
        with pytest.raises(PakeError) as exc:
            call()
        refusal(exc, art.path, needle)
    assert store.list() == [] and store.find("demo", art.id) is None


def test_load_refuses_missing(tmp_path):
    store = ArtifactStore(tmp_path)
    with pytest.raises(PakeError) as exc:
        store.load("local-nope", "dataset")
    refusal(exc, tmp_path, "'local-nope'", "not found")
    with pytest.raises(PakeError) as exc:
        store.load(str(tmp_path / "dataset" / "gone"), "dataset")
    assert "not found" in str(exc.value)
    (tmp_path / "reports" / "local-nope").mkdir(parents=True)  # a report is not a dataset of that id
    with pytest.raises(PakeError) as exc:
        store.load("local-nope", "dataset")
    refusal(exc, tmp_path, "'local-nope'", "not found")


# ---- references and rebuilds ----------------------------------------------------------------
def test_resolve_by_path_kind_id_and_bare_id(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store, "local-abc", kind="dataset")
    assert store.resolve(str(art.path)) == art.path
    assert store.resolve("dataset/local-abc") == art.path
    assert store.resolve("local-abc") == art.path
    # a report (or any directory without a manifest) that shares the id does not shadow the artifact
    (tmp_path / "reports" / "local-abc").mkdir(parents=True)
    assert store.resolve("local-abc") == art.path
    build(store, "local-abc", kind="knf")
    with pytest.raises(PakeError, match="ambiguous"):
        store.resolve("local-abc")
    assert store.resolve("local-abc", kind="knf") == store.path("knf", "local-abc")


def test_force_rebuild_replaces_the_existing_artifact(tmp_path):
    store = ArtifactStore(tmp_path)
    old = build(store, files={"a.bin": b"old", "stale.txt": b"only in the old build"})
    new = build(store, files={"a.bin": b"new"}, fresh=True)
    assert new.path == old.path
    assert (new.path / "a.bin").read_bytes() == b"new" and not (new.path / "stale.txt").exists()
    assert sorted(p.name for p in (tmp_path / "demo").iterdir()) == [old.id]  # no .partial- / .old- left
    assert store.load(old.id, "demo").manifest["files"] == new.manifest["files"]
    assert new.content_hash != old.content_hash


def test_unwritable_root_is_a_one_line_error_naming_the_flag(tmp_path):
    (tmp_path / "afile").write_text("a regular file, so nothing can be created below it")
    store = ArtifactStore(tmp_path / "afile" / "sub")
    with pytest.raises(PakeError) as exc:
        store.begin("demo", "x")
    refusal(exc, tmp_path / "afile" / "sub", "--artifacts-dir")
