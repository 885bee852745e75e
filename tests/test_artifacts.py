"""The artifact store (docs/design.md): deterministic ids, atomic builds, verification, and the
one-line refusal of missing, incomplete, corrupted, other-schema, other-kind and other-robot inputs."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import pytest
from fakes import STAGES, fake
from helpers import REPO, SPEC, URDF, stage_opts

from pake.artifacts import Artifact, ArtifactStore, artifact_id
from pake.artifacts.identity import MANIFEST_HASH, NO_MANIFEST_HASH, id_problem, manifest_hash
from pake.artifacts.store import MANIFEST, PARTIAL_PREFIX, SCHEMA_VERSION, read_manifest
from pake.errors import PakeError
from pake.robot import load_spec
from stages import gen_dataset
from stages.common import StageRun, resolve_config

ROBOT = {"name": "demo", "hash": "r" * 64}
FILES = {"a.bin": b"\x00\x01\x02" * 100, "sub/b.txt": b"hello\n", "sub/deeper/c.json": b"{}"}


ID = "local-0123456789"  # an id's form; no artifact is committed under it


def demo_id(name: str = "demo", inputs: dict | None = None) -> str:
    """The id of :func:`build`'s artifact ``name`` (its config names it)."""
    return artifact_id("local", {"x": 1, "name": name}, {k: a.id for k, a in (inputs or {}).items()}, ROBOT["hash"])


def build(
    store: ArtifactStore,
    name: str = "demo",
    kind: str = "demo",
    files: dict | None = None,
    fresh: bool = False,
    inputs: dict | None = None,
) -> Artifact:
    builder = store.begin(kind, demo_id(name, inputs), fresh=fresh)
    for rel, data in (FILES if files is None else files).items():
        (builder.dir / rel).parent.mkdir(parents=True, exist_ok=True)
        (builder.dir / rel).write_bytes(data)
    config = {"x": 1, "name": name}
    return builder.commit(config=config, inputs=inputs or {}, robot=ROBOT, metrics={"m": 2.0})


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
    art_id = demo_id()
    builder = store.begin("demo", art_id)
    assert builder.dir == tmp_path / "demo" / f"{PARTIAL_PREFIX}{art_id}"
    (builder.dir / "a.bin").write_bytes(b"data")
    final = store.path("demo", art_id)
    assert not final.exists()
    assert store.list() == [] and store.find("demo", art_id) is None
    with pytest.raises(PakeError, match="not found"):
        store.load(art_id, "demo")

    art = builder.commit(config={"x": 1, "name": "demo"}, inputs={}, robot=ROBOT, metrics={"m": 2.0})
    assert art.path == final and (final / MANIFEST).is_file()
    assert not builder.dir.exists()
    assert [p.name for p in (tmp_path / "demo").iterdir()] == [art_id]
    m = json.loads((final / MANIFEST).read_text())
    assert m["schema"] == SCHEMA_VERSION and m["kind"] == "demo" and m["id"] == art_id
    assert m["config"] == {"x": 1, "name": "demo"} and m["robot"] == ROBOT and m["metrics"] == {"m": 2.0}
    assert m["inputs"] == {} and m["created"] and m["code_version"]
    assert m["files"] == {"a.bin": {"sha256": hashlib.sha256(b"data").hexdigest(), "size": 4}}
    assert m[MANIFEST_HASH] == manifest_hash(m)
    assert [a.id for a in store.list()] == [art_id]
    assert store.load(art_id, "demo").manifest == m == art.manifest


def test_begin_resumes_a_partial_build_unless_fresh(tmp_path):
    store = ArtifactStore(tmp_path)
    (store.begin("demo", ID).dir / "kept.bin").write_bytes(b"1")
    assert (store.begin("demo", ID).dir / "kept.bin").exists()
    assert not (store.begin("demo", ID, fresh=True).dir / "kept.bin").exists()


def test_directory_without_manifest_is_not_an_artifact(tmp_path):
    store = ArtifactStore(tmp_path)
    complete = build(store, "complete")
    broken = tmp_path / "demo" / ID
    broken.mkdir()
    (broken / "a.bin").write_bytes(b"half-written")
    assert [a.id for a in store.list()] == [complete.id]
    assert store.find("demo", ID) is None
    with pytest.raises(PakeError) as exc:
        store.load(ID, "demo")
    refusal(exc, broken, "incomplete", MANIFEST)


def test_inputs_are_recorded_with_their_content_hash(tmp_path):
    store = ArtifactStore(tmp_path)
    upstream = build(store, "up", kind="dataset")
    down = build(store, "down", inputs={"dataset": upstream})
    assert down.manifest["inputs"] == {
        "dataset": {"kind": "dataset", "id": upstream.id, "content_hash": upstream.content_hash}
    }
    assert down.id == demo_id("down", {"dataset": upstream}) != demo_id("down")  # the input's id is in the id


# ---- verification ---------------------------------------------------------------------------
def test_verify_detects_truncated_modified_and_missing_files(tmp_path):
    store = ArtifactStore(tmp_path)
    cases = {}
    for name in ("truncated", "modified", "missing"):
        art = build(store, name)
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
        store.load(cases["truncated"].id, "demo", deep=False)
    refusal(exc, cases["truncated"].path, "size")


def test_content_hash_follows_file_hashes(tmp_path):
    store = ArtifactStore(tmp_path)
    a, b = build(store, "a"), build(store, "b")
    assert a.content_hash == b.content_hash  # same files, other id
    c = build(store, "c", files={**FILES, "a.bin": b"other"})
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
    art = build(store, "knf", kind="knf")
    for ref in (str(art.path), art.id):  # by path and by bare id
        with pytest.raises(PakeError) as exc:
            store.load(ref, "dataset")
        refusal(exc, art.path, "'knf'", "'dataset'")
    assert store.load(art.id, "knf").id == art.id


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
    art = build(store, "abc", kind="dataset")
    assert store.resolve(str(art.path)) == art.path
    assert store.resolve(f"dataset/{art.id}") == art.path
    assert store.resolve(art.id) == art.path
    # a report (or any directory without a manifest) that shares the id does not shadow the artifact
    (tmp_path / "reports" / art.id).mkdir(parents=True)
    assert store.resolve(art.id) == art.path
    build(store, "abc", kind="knf")  # the kind is not part of the id
    with pytest.raises(PakeError, match="ambiguous"):
        store.resolve(art.id)
    assert store.resolve(art.id, kind="knf") == store.path("knf", art.id)


def test_force_rebuild_replaces_the_existing_artifact(tmp_path):
    store = ArtifactStore(tmp_path)
    old = build(store, files={"a.bin": b"old", "stale.txt": b"only in the old build"})
    new = build(store, files={"a.bin": b"new"}, fresh=True)
    assert new.path == old.path
    assert (new.path / "a.bin").read_bytes() == b"new" and not (new.path / "stale.txt").exists()
    assert sorted(p.name for p in (tmp_path / "demo").iterdir()) == [old.id]  # no .partial- / .old- left
    assert store.load(old.id, "demo").manifest["files"] == new.manifest["files"]
    assert new.content_hash != old.content_hash


def test_force_rebuild_killed_mid_swap_keeps_the_old_artifact(tmp_path, monkeypatch):
    """A rebuild killed between moving the old artifact aside and moving the new one in
    (pake/artifacts/atomic.py): the old one is whole, and the rerun's commit puts the new one
    in place with nothing left over."""
    from pake.artifacts import atomic

    store = ArtifactStore(tmp_path)
    old = build(store, files={"a.bin": b"old"})
    real, calls = os.replace, []

    def replace(src, dst):  # the manifest's rename and moving the old one aside go through
        calls.append(Path(dst).name)
        if Path(src).name.startswith(PARTIAL_PREFIX) or Path(dst).name == old.id:
            raise OSError("killed")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError, match="killed"):
        build(store, files={"a.bin": b"new"})
    monkeypatch.undo()
    aside = atomic.aside_path(old.path)
    assert calls == [MANIFEST, aside.name, old.id, old.id] and not old.path.exists()
    assert (aside / "a.bin").read_bytes() == b"old" and read_manifest(aside)["files"] == old.manifest["files"]
    assert store.list() == []  # the aside is hidden, never taken for an artifact
    new = build(store, files={"a.bin": b"new"})  # the rerun resumes its partial directory
    assert (new.path / "a.bin").read_bytes() == b"new" and store.load(old.id, "demo").content_hash == new.content_hash
    assert sorted(p.name for p in (tmp_path / "demo").iterdir()) == [old.id]


def test_unwritable_root_is_a_one_line_error_naming_the_flag(tmp_path):
    (tmp_path / "afile").write_text("a regular file, so nothing can be created below it")
    store = ArtifactStore(tmp_path / "afile" / "sub")
    with pytest.raises(PakeError) as exc:
        store.begin("demo", ID)
    refusal(exc, tmp_path / "afile" / "sub", "--artifacts-dir")


# ---- the manifest is checked like the files -------------------------------------------------
def _rewrite(art: Artifact, edit, rehash: bool = True) -> None:
    """Edit the manifest on disk; with ``rehash`` its own hash is recomputed (so that only the id
    check can tell), as a careful hand edit would."""
    m = json.loads((art.path / MANIFEST).read_text())
    edit(m)
    if rehash and MANIFEST_HASH in m:
        m[MANIFEST_HASH] = manifest_hash(m)
    (art.path / MANIFEST).write_text(json.dumps(m))


def _refused(store: ArtifactStore, art: Artifact, *needles: str, kind: str = "demo") -> None:
    """``load`` (shallow and deep) and ``verify`` refuse the artifact, naming ``needles``."""
    for deep in (False, True):
        with pytest.raises(PakeError) as exc:
            store.load(art.id, kind, deep=deep)
        refusal(exc, art.path, *needles)
    problems = Artifact(art.path, read_manifest(art.path)).verify()
    assert any(all(n in p for n in needles) for p in problems), problems


def test_shipped_manifests_pass_the_id_check():
    """Every shipped manifest reproduces its id from its config, inputs and robot hash (with the
    fields added since at their default left out, as their ids were computed). One that predates
    the manifest hash gets a warning from verify, not a failure; a converted one carries the hash."""
    shipped = sorted((REPO / "artifacts" / "pretrained").glob(f"*/{MANIFEST}"))
    assert shipped
    for m in shipped:
        art = Artifact(m.parent, read_manifest(m.parent))
        assert id_problem(art.manifest) is None, m
        assert art.verify(deep=False) == [], m
        assert art.warnings() == ([] if MANIFEST_HASH in art.manifest else [NO_MANIFEST_HASH]), m


def test_edited_metrics_are_refused_by_the_manifest_hash(tmp_path):
    """Dataset stats feed the KNF's normaliser and a report's metrics what `evaluate` prints: an
    edited digit there is no file's problem, so the manifest's own hash is what catches it."""
    store = ArtifactStore(tmp_path)
    art = build(store)
    _rewrite(art, lambda m: m["metrics"].update(m=2.5), rehash=False)
    _refused(store, art, "does not match its manifest_hash")


def test_edited_config_is_refused_by_the_id(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store)
    _rewrite(art, lambda m: m["config"].update(x=2))  # own hash recomputed: the id still tells
    _refused(store, art, f"id {art.id} is not what its config")
    other = build(store, "other")
    _rewrite(other, lambda m: m["robot"].update(hash="f" * 64))
    _refused(store, other, "is not what its config")


def test_a_manifest_without_its_hash_loads_with_a_warning(tmp_path):
    """Manifests written before the hash existed (the shipped ones): accepted, their id checked."""
    store = ArtifactStore(tmp_path)
    art = build(store)
    _rewrite(art, lambda m: m.pop(MANIFEST_HASH))
    loaded = store.load(art.id, "demo")
    assert loaded.verify() == [] and loaded.warnings() == [NO_MANIFEST_HASH]
    _rewrite(art, lambda m: m["config"].update(x=3))
    _refused(store, art, "is not what its config")


def _llc_artifact(store: ArtifactStore, config: dict) -> Artifact:
    """An llc artifact of ``config`` as the stage would id it (added fields at default left out)."""
    from pake.artifacts.identity import without_added_defaults
    from stages.train_llc import LLCTrainConfig

    art_id = artifact_id("local", without_added_defaults(config, LLCTrainConfig()), {}, ROBOT["hash"])
    builder = store.begin("llc", art_id)
    (builder.dir / "policy.zip").write_bytes(b"p")
    return builder.commit(config=config, inputs={}, robot=ROBOT)


def test_added_fields_at_default_and_removed_fields_in_the_id(tmp_path):
    """The id hashes id_dict(config) (added fields at default left out) while the manifest has the
    full config; a key a class has since removed was hashed when it was built, so it still counts."""
    from pake.config import from_dict, id_dict, to_dict
    from stages.train_llc import LLCTrainConfig

    store = ArtifactStore(tmp_path)
    cfg = LLCTrainConfig()
    assert not cfg.ppo.overlap and "overlap" not in id_dict(cfg)["ppo"]  # an added field at its default
    art = _llc_artifact(store, to_dict(cfg))
    assert art.id == artifact_id("local", id_dict(cfg), {}, ROBOT["hash"])
    assert store.load(art.id, "llc").id == art.id
    _rewrite(art, lambda m: m["config"]["ppo"].update(overlap=True))  # now it is not at its default
    _refused(store, art, "is not what its config", kind="llc")

    older = to_dict(cfg)
    older["env"]["terminations"]["fall_contact_links"] = ["trunk"]  # in REMOVED_FIELDS since
    old = _llc_artifact(store, older)
    assert old.id != art.id and store.load(old.id, "llc").id == old.id
    assert from_dict(LLCTrainConfig, old.config) == cfg  # the removed key is ignored on use
    _rewrite(old, lambda m: m["config"]["env"]["terminations"].pop("fall_contact_links"))
    _refused(store, old, "is not what its config", kind="llc")


def test_a_stage_cannot_commit_a_manifest_that_misses_its_id(tmp_path):
    store = ArtifactStore(tmp_path)
    builder = store.begin("demo", ID)
    (builder.dir / "a.bin").write_bytes(b"a")
    with pytest.raises(PakeError, match="not committed"):
        builder.commit(config={"x": 1}, inputs={}, robot=ROBOT)
    assert store.find("demo", ID) is None


# ---- inputs are the content their dependants were built from -------------------------------
def test_an_input_replaced_under_the_same_id_is_refused(tmp_path):
    store = ArtifactStore(tmp_path)
    knf = build(store, "knf", kind="knf", files={"knf.pt": b"trained"})
    hlc = build(store, "hlc", kind="hlc", inputs={"knf": knf})
    assert store.load_input(hlc, "knf", "knf").id == knf.id
    replaced = build(store, "knf", kind="knf", files={"knf.pt": b"another"}, fresh=True)
    assert replaced.id == knf.id and replaced.verify() == []  # a sound artifact of its own
    with pytest.raises(PakeError) as exc:
        store.load_input(hlc, "knf", "knf")
    refusal(exc, replaced.path, f"not the knf hlc {hlc.id} was built from", "replaced under the same id")
    with pytest.raises(PakeError, match="records no dataset input"):
        store.load_input(hlc, "dataset", "dataset")


# ---- ids are ids, never paths ---------------------------------------------------------------
@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda m: m.update(id="../../elsewhere"), "'../../elsewhere' is not an artifact id"),
        (lambda m: m.update(id="local-0123456789/../x"), "is not an artifact id"),
        (lambda m: m.update(kind="../demo"), "is not a plain name"),
        (lambda m: m["inputs"]["dataset"].update(id="../../dataset/x"), "inputs.dataset.id"),
        (lambda m: m["inputs"]["dataset"].update(id="/tmp"), "inputs.dataset.id"),
        (lambda m: m["files"].update({"../outside.bin": m["files"]["a.bin"]}), "'../outside.bin'"),
        (lambda m: m["files"].update({"/etc/passwd": m["files"]["a.bin"]}), "'/etc/passwd'"),
        (lambda m: m["files"].update({"sub/./b.txt": m["files"]["sub/b.txt"]}), "'sub/./b.txt'"),
        (lambda m: m["files"]["a.bin"].update(size="300"), "a.bin has no size"),
        (lambda m: m.update(metrics=[1]), "metrics is not an object"),
    ],
    ids=["id-up", "id-path", "kind", "input-id-up", "input-id-abs", "file-up", "file-abs", "file-dot", "size", "metrics"],
)  # fmt: skip
def test_manifest_ids_and_file_keys_that_are_paths_are_refused(tmp_path, edit, needle):
    store = ArtifactStore(tmp_path)
    up = build(store, "up", kind="dataset")
    art = build(store, inputs={"dataset": up})
    _rewrite(art, edit)
    with pytest.raises(PakeError) as exc:
        store.load(str(art.path), "demo")
    refusal(exc, art.path, "malformed manifest.json", needle)
    with pytest.raises(PakeError) as exc:
        read_manifest(art.path)
    assert needle in str(exc.value)
    assert [a.id for a in store.list()] == [up.id]
    assert any(needle in p for p in store.unreadable())


def test_outputs_and_builds_stay_inside_the_store(tmp_path):
    store = ArtifactStore(tmp_path)
    assert store.report_dir(f"eval-llc-{ID}") == tmp_path / "reports" / f"eval-llc-{ID}"
    for name in ("../x", "a/b", "..", "/tmp/x"):
        with pytest.raises(PakeError, match="not a plain name"):
            store.report_dir(name)
    for art_id in ("../x", "local-01234/../../x", "x"):
        with pytest.raises(PakeError, match="is not an artifact id"):
            store.begin("demo", art_id)
    with pytest.raises(PakeError, match="not a plain name"):
        store.begin("../demo", ID)
    assert list(tmp_path.iterdir()) == []


def test_symlinked_files_are_refused(tmp_path):
    store = ArtifactStore(tmp_path)
    art = build(store)
    outside = tmp_path / "outside.bin"
    outside.write_bytes((art.path / "a.bin").read_bytes())  # same bytes: only the link tells
    (art.path / "a.bin").unlink()
    (art.path / "a.bin").symlink_to(outside)
    _refused(store, art, "a.bin: a symbolic link")
    linked_dir = build(store, "dir")
    shutil.move(linked_dir.path / "sub", tmp_path / "sub-outside")
    (linked_dir.path / "sub").symlink_to(tmp_path / "sub-outside")
    _refused(store, linked_dir, "sub/b.txt: a symbolic link")

    builder = store.begin("demo", demo_id("linked"))
    (builder.dir / "link.bin").symlink_to(outside)
    with pytest.raises(PakeError, match="is a symbolic link"):
        builder.commit(config={"x": 1, "name": "linked"}, inputs={}, robot=ROBOT)


# ---- cheap checks where a command reads little ----------------------------------------------
def test_a_file_given_on_its_own_is_checked_with_its_artifact(tmp_path):
    """``--knf path/knf.pt`` is read bare: if it sits in an artifact, that artifact is checked
    shallowly and the file itself by its hash (it is read anyway)."""
    store = ArtifactStore(tmp_path)
    art = build(store, "knf", kind="knf", files={"knf.pt": b"weights" * 100, "log.txt": b"log"})
    assert store.file_artifact(art.path / "knf.pt", "knf").id == art.id
    lone = tmp_path / "mine" / "knf.pt"
    lone.parent.mkdir()
    lone.write_bytes(b"a user's own checkpoint")
    assert store.file_artifact(lone, "knf") is None
    data = bytearray((art.path / "knf.pt").read_bytes())
    data[3] ^= 0xFF
    (art.path / "knf.pt").write_bytes(bytes(data))
    with pytest.raises(PakeError) as exc:
        store.file_artifact(art.path / "knf.pt", "knf")
    refusal(exc, art.path, "knf.pt: hash mismatch")
    (art.path / "log.txt").unlink()
    with pytest.raises(PakeError) as exc:
        store.file_artifact(art.path / "knf.pt", "knf")
    refusal(exc, art.path, "log.txt: missing")


# ---- stages: the up-to-date check and shipped artifacts ------------------------------------
def _stage(root: Path, kind: str = "dataset") -> StageRun:
    cls, profiles = STAGES[kind]
    opts = stage_opts(root, profile="smoke")
    return StageRun(kind, resolve_config(cls, profiles, opts), opts)


def test_the_up_to_date_check_refuses_a_damaged_artifact(tmp_path):
    """A stage finding its artifact built checks it cheaply (manifest, file list, sizes) rather
    than taking a damaged one as up to date."""
    art = fake(tmp_path, "dataset", files={"a.bin": b"abc", "b.bin": b"def"})
    assert _stage(tmp_path).existing().id == art.id
    (art.path / "a.bin").write_bytes(b"ab")
    (art.path / "b.bin").unlink()
    with pytest.raises(PakeError) as exc:
        _stage(tmp_path).existing()
    msg = refusal(exc, art.path, "a.bin: size 2 != 3", "b.bin: missing")
    assert msg.endswith("--force rebuilds it")


def test_a_shipped_artifact_is_installed_only_after_a_full_verify(tmp_path):
    built = fake(tmp_path / "elsewhere", "dataset", files={"a.bin": b"abc" * 50})
    for case in ("flipped", "intact"):
        root = tmp_path / case
        shipped = root / "pretrained" / "dataset-smoke"
        shutil.copytree(built.path, shipped)
        if case == "flipped":  # same size: only hashing the files can tell
            data = bytearray((shipped / "a.bin").read_bytes())
            data[7] ^= 0x01
            (shipped / "a.bin").write_bytes(bytes(data))
            with pytest.raises(PakeError) as exc:
                _stage(root).shipped()
            refusal(exc, shipped, "a.bin: hash mismatch")
            assert not (root / "dataset").exists() or list((root / "dataset").iterdir()) == []
        else:
            no_shipped = _stage(root)
            no_shipped.opts.shipped = False  # --no-shipped (make reproduce): trained here instead
            assert no_shipped.shipped() is None and no_shipped.shipped_partial() is None
            art = _stage(root).shipped()
            assert art.path == root / "dataset" / built.id and ArtifactStore(root).load(built.id, "dataset")


def test_every_loader_finds_a_shipped_artifact_by_its_id(tmp_path):
    """An id that is not in the store is looked up among the shipped artifacts (``pretrained/``,
    any directory name): ``pake eval-knf --knf ID`` and a dependant's recorded input alike."""
    built = fake(tmp_path / "elsewhere", "dataset", files={"a.bin": b"abc"})
    root = tmp_path / "store"
    shutil.copytree(built.path, root / "pretrained" / "dataset-local")
    store = ArtifactStore(root)
    assert store.load(built.id, "dataset").path == (root / "pretrained" / "dataset-local").resolve()
    with pytest.raises(PakeError, match="not found"):
        store.load("local-0000000000", "dataset")
    # A store holding its own copy of the id loads that one, never the shipped one.
    shutil.copytree(built.path, root / "dataset" / built.id)
    assert store.load(built.id, "dataset").path == root / "dataset" / built.id


def test_an_artifact_ships_without_its_training_state_and_stays_whole(tmp_path):
    """``pake artifacts ship``: the copy leaves the TensorBoard logs and the policies' training
    state (the optional parts) out, verifies in full and loads by its id; a missing required file, or a present but damaged
    training state, is still refused."""
    from pake.artifacts.store import ship

    files = {"llc/policy.safetensors": b"actor" * 10, "llc/training.safetensors": b"critic" * 100, "log.txt": b"x",
             "tb/hlc_0/events.out.tfevents.1": b"scalars", "learning_curve_hlc.csv": b"step"}  # fmt: skip
    art = fake(tmp_path / "store", "hlc", files=files)
    slim = ship(art, tmp_path / "pretrained" / "hlc-local")
    assert (
        not (slim.path / "llc" / "training.safetensors").exists() and (slim.path / "llc/policy.safetensors").is_file()
    )
    assert not (slim.path / "tb").exists()  # TensorBoard logs: the curve CSV holds their scalars
    knf = fake(tmp_path / "store", "knf", files={"knf.safetensors": b"w", "tb/events.out.tfevents.1": b"s"})
    assert (
        ship(knf, tmp_path / "pretrained" / "knf-local").path / "tb/events.out.tfevents.1"
    ).is_file()  # its only curve
    assert slim.verify() == [] and slim.content_hash == art.content_hash and slim.id == art.id
    full = ship(art, tmp_path / "pretrained" / "hlc-full", with_training=True)
    assert (full.path / "llc" / "training.safetensors").read_bytes() == files["llc/training.safetensors"]
    assert not (full.path / "tb").exists() and full.verify() == []
    with pytest.raises(PakeError, match="already exists"):
        ship(art, slim.path)
    (full.path / "llc" / "training.safetensors").write_bytes(b"critiC" * 100)  # present: still checked
    assert full.verify() == ["llc/training.safetensors: hash mismatch"]
    (slim.path / "log.txt").unlink()
    assert slim.verify(deep=False) == ["log.txt: missing"]
