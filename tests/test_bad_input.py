"""Bad input (docs/design.md#errors): every case is a non-zero exit with ONE ``error:`` line on stderr
naming the flag or file at fault, and leaves nothing that looks like a complete artifact.

Most cases go through the console entry point in-process (``pake_cli.main.main``, which owns the
PakeError → one-line translation); a few run the real command as a subprocess."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from fakes import fake, fake_pipeline
from helpers import SPEC, TINY, URDF, assert_no_artifact, chunk_file, error_line, make_dataset, run_cli, run_main

from pake.artifacts import ArtifactStore
from stages import gen_dataset


@pytest.fixture
def pake(monkeypatch, capsys):
    """``pake(*args)`` → (exit code, stdout, stderr) through ``main()``, in-process."""
    return lambda *args: run_main(monkeypatch, capsys, *args)


def gen(pake, root: Path, *args: str) -> str:
    """A gen-dataset run that must fail cleanly; returns its error line."""
    code, out, err = pake("gen-dataset", "--artifacts-dir", root, "--workers", "1", *args)
    assert code == 1, (out, err)
    line = error_line(err)
    assert_no_artifact(root)
    return line


def robot_copy(tmp_path: Path, spec_edit=None, urdf_edit=None) -> Path:
    """A copy of the robot description under tmp_path, optionally edited; returns the spec path."""
    d = tmp_path / "robot"
    d.mkdir()
    spec, urdf = d / SPEC.name, d / URDF.name
    spec.write_text(spec_edit(SPEC.read_text()) if spec_edit else SPEC.read_text())
    urdf.write_text(urdf_edit(URDF.read_text()) if urdf_edit else URDF.read_text())
    return spec


def sets(*items: str) -> list[str]:
    return [arg for item in (*TINY, *items) for arg in ("--set", item)]


# ---- dataset size -----------------------------------------------------------------------------
@pytest.mark.parametrize("n", ["0", "-5"])
def test_non_positive_n_pairs(pake, tmp_path, n):
    line = gen(pake, tmp_path, *sets(f"n_pairs={n}"))
    assert f"n_pairs={n}" in line and "positive" in line


@pytest.mark.parametrize("item", ["shard_size=0", "fk_batch=-1"])
def test_non_positive_shard_or_batch_size(pake, tmp_path, item):
    line = gen(pake, tmp_path, *sets(item))
    assert item.split("=")[0] in line


def test_non_positive_n_pairs_real_process(tmp_path):
    proc = run_cli("gen-dataset", "--artifacts-dir", tmp_path, "--set", "n_pairs=0")
    assert proc.returncode == 1
    error_line(proc.stderr, "n_pairs=0")
    assert_no_artifact(tmp_path)


# ---- shard spec -------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", ["3/2", "2/2", "-1/2", "0/0", "1/-2", "1/x", "x/2", "1", "1/2/3", "", "½/2"])
def test_shard_spec_out_of_range_or_malformed(pake, tmp_path, spec):
    line = gen(pake, tmp_path, *sets(), "--shard", spec)
    assert line.startswith(f"error: --shard {spec!r}")


def test_shard_count_larger_than_the_number_of_shards(pake, tmp_path):
    line = gen(pake, tmp_path, *sets(), "--shard", "0/5")  # TINY has 4 shards
    assert "--shard 0/5" in line and "4 shards" in line


def test_shard_spec_real_process(tmp_path):
    proc = run_cli("gen-dataset", "--artifacts-dir", tmp_path, *sets(), "--shard", "3/2")
    assert proc.returncode == 1
    error_line(proc.stderr, "--shard '3/2'", "0 <= i < n")
    assert_no_artifact(tmp_path)


def test_zero_workers(pake, tmp_path):
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, *sets(), "--workers", "0")
    assert code == 1
    error_line(err, "--workers 0")
    assert_no_artifact(tmp_path)


# ---- config -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "n_pairs=abc"], "--set n_pairs='abc'"),
        (["--set", "n_pair=10"], "--set n_pair: unknown key"),
        (["--set", "n_pairs"], "--set 'n_pairs': expected key=value"),
        (["--profile", "huge"], "--profile 'huge'"),
    ],
)
def test_bad_config(pake, tmp_path, args, needle):
    assert needle in gen(pake, tmp_path, *args)


# ---- unwritable artifacts directory ------------------------------------------------------------
def test_artifacts_dir_below_a_regular_file(pake, tmp_path):
    (tmp_path / "afile").write_text("a regular file: nothing can be created below it, even by root")
    root = tmp_path / "afile" / "sub"
    line = gen(pake, root, *sets())
    assert f"--artifacts-dir {root}" in line and "cannot create" in line
    assert (tmp_path / "afile").read_text().startswith("a regular file")


def test_artifacts_dir_is_a_regular_file(pake, tmp_path):
    root = tmp_path / "afile"
    root.write_text("not a directory")
    line = gen(pake, root, *sets())
    assert f"--artifacts-dir {root}" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_read_only_artifacts_dir(pake, tmp_path):
    root = tmp_path / "ro"
    root.mkdir()
    root.chmod(0o500)
    try:
        line = gen(pake, root, *sets())
    finally:
        root.chmod(0o700)
    assert f"--artifacts-dir {root}" in line


# ---- robot description -------------------------------------------------------------------------
def test_spec_naming_a_joint_the_urdf_lacks(pake, tmp_path):
    spec = robot_copy(tmp_path, spec_edit=lambda t: t.replace('"FR_hip_joint"', '"FR_hop_joint"', 1))
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec) in line and "'FR_hop_joint'" in line and URDF.name in line


def test_spec_naming_a_link_the_urdf_lacks(pake, tmp_path):
    spec = robot_copy(tmp_path, spec_edit=lambda t: t.replace('ee_link = "gripperMover"', 'ee_link = "hand"', 1))
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec) in line and "'hand'" in line


def test_urdf_that_does_not_parse(pake, tmp_path):
    spec = robot_copy(tmp_path, urdf_edit=lambda t: t[: len(t) // 2])  # truncated mid-element
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec.parent / URDF.name) in line and "does not parse" in line


def test_urdf_that_is_missing(pake, tmp_path):
    spec = robot_copy(tmp_path)
    (spec.parent / URDF.name).unlink()
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec.parent / URDF.name) in line and "not found" in line


def test_urdf_with_a_malformed_number(pake, tmp_path):
    spec = robot_copy(tmp_path, urdf_edit=lambda t: re.sub(r'<mass value="[^"]*"', '<mass value="abc"', t, count=1))
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec.parent / URDF.name) in line


@pytest.mark.parametrize(
    "edit, encoding, needle",
    [
        (lambda t: t.replace("[joints]", "[joints", 1), "utf-8", "not valid TOML"),
        (lambda t: "name = 'twice'\n" + t, "utf-8", "not valid TOML"),
        (lambda t: "# \xff\n" + t, "latin-1", "not valid TOML"),  # not UTF-8
        (lambda t: t.replace("schema = 1", "schema = 2", 1), "utf-8", "schema 2"),
    ],
    ids=["unclosed-table", "duplicate-key", "not-utf8", "other-schema"],
)
def test_spec_that_is_not_valid_toml(pake, tmp_path, edit, encoding, needle):
    spec = robot_copy(tmp_path)
    spec.write_bytes(edit(SPEC.read_text()).encode(encoding, errors="replace"))
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec) in line and needle in line


def test_spec_that_is_missing(pake, tmp_path):
    spec = tmp_path / "nowhere.toml"
    line = gen(pake, tmp_path / "artifacts", *sets(f"robot={spec}"))
    assert str(spec) in line and "not found" in line


# ---- damaged finished dataset ------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncated", "flipped-byte", "deleted"])
def test_damaged_shard_of_a_finished_dataset(pake, tmp_path, damage):
    art = make_dataset(tmp_path)
    chunk = chunk_file(art.path, "pose", 2)
    rel = str(chunk.relative_to(art.path))
    if damage == "truncated":
        chunk.write_bytes(chunk.read_bytes()[:-1])
    elif damage == "flipped-byte":
        data = bytearray(chunk.read_bytes())
        data[-1] ^= 0x01
        chunk.write_bytes(bytes(data))
    else:
        chunk.unlink()
    for ref in ([art.id], []):
        code, _, err = pake("artifacts", "verify", *ref, "--artifacts-dir", tmp_path)
        assert code == 1
        error_line(err, str(art.path), rel)
    if damage != "flipped-byte":  # a stage's (shallow) input check catches a resized or lost file
        code, _, err = pake("dataset", "inspect", art.id, "--artifacts-dir", tmp_path, "--out", tmp_path / "r")
        assert code == 1
        error_line(err, str(art.path), "corrupted", rel)
        assert not (tmp_path / "r").exists()


def test_damaged_shard_real_process(tmp_path):
    art = make_dataset(tmp_path)
    chunk = chunk_file(art.path, "q", 0)
    chunk.write_bytes(chunk.read_bytes()[:100])
    proc = run_cli("artifacts", "verify", "--artifacts-dir", tmp_path)
    assert proc.returncode == 1
    error_line(proc.stderr, str(art.path), "data.zarr/q/c/0/0: size 100 != 10800")


def test_unknown_artifact(pake, tmp_path):
    for cmd in (
        ["artifacts", "show", "local-nope"],
        ["artifacts", "verify", "local-nope"],
        ["dataset", "inspect", "local-nope"],
    ):
        code, _, err = pake(*cmd, "--artifacts-dir", tmp_path)
        assert code == 1
        error_line(err, "'local-nope'", "not found")


def test_incomplete_artifact_is_refused(pake, tmp_path):
    art = make_dataset(tmp_path)
    (art.path / "manifest.json").unlink()  # what a crash between writing files and committing looks like
    for cmd in (["artifacts", "show", art.id], ["artifacts", "verify", art.id], ["dataset", "inspect", art.id]):
        code, _, err = pake(*cmd, "--artifacts-dir", tmp_path)
        assert code == 1
        error_line(err, str(art.path), "incomplete")


# ---- interruption ------------------------------------------------------------------------------
def test_interrupted_run_leaves_no_complete_artifact(pake, tmp_path, monkeypatch):
    real = gen_dataset._make_shard
    calls = []

    def interrupted(job):
        if calls:
            raise KeyboardInterrupt
        calls.append(job)
        return real(job)

    monkeypatch.setattr(gen_dataset, "_make_shard", interrupted)
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, "--workers", "1", *sets())
    assert code == 130 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("interrupted: partial work is kept")
    assert_no_artifact(tmp_path)
    assert [p.name.startswith(".partial-") for p in (tmp_path / "dataset").iterdir()] == [True]
    monkeypatch.setattr(gen_dataset, "_make_shard", real)
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, "--workers", "1", *sets())
    assert code == 0 and "resuming: 1 of 4 shards already complete" in err


# ---- seeds, PPO settings and episode lengths: refused before any work ---------------------------
ID = "smoke-0123456789"  # an id's form, of no artifact: every case fails before anything is loaded
STAGE_ARGS = {
    "gen-dataset": ["gen-dataset", *sets()],
    "train-knf": ["train-knf", "--dataset", ID],
    "train-llc": ["train-llc"],
    "train-hlc": ["train-hlc", "--knf", ID, "--llc", ID],
    "evaluate": ["evaluate", "--hlc", ID],
}


def refused_up_front(pake, root: Path, args: list[str], *needles: str) -> str:
    """A stage refused before it did anything: exit 1, one line, not even a partial directory."""
    code, out, err = pake(*args, "--artifacts-dir", root)
    assert code == 1, (out, err)
    line = error_line(err, *needles)
    assert not root.exists() or list(root.rglob("*")) == [], list(root.rglob("*"))
    return line


@pytest.mark.parametrize("stage", list(STAGE_ARGS))
def test_negative_seed(pake, tmp_path, stage):
    refused_up_front(pake, tmp_path / "a", [*STAGE_ARGS[stage], "--seed", "-1"], "--seed -1", "expected a seed")
    refused_up_front(pake, tmp_path / "b", [*STAGE_ARGS[stage], "--set", "seed=-1"], "seed=-1")


@pytest.mark.parametrize(
    "stage, item",
    [
        ("train-llc", "ppo.learning_rate=1e9"),
        ("train-llc", "ppo.learning_rate=-1"),
        ("train-llc", "ppo.gamma=5"),
        ("train-llc", "ppo.n_epochs=0"),
        ("train-llc", "ppo.batch_size=0"),
        ("train-llc", "ppo.ent_coef=nan"),
        ("train-hlc", "hlc_ppo.learning_rate=1e9"),
        ("train-hlc", "llc_ppo.gamma=5"),
        ("train-hlc", "hlc_ppo.n_epochs=0"),
    ],
)
def test_ppo_settings_out_of_range(pake, tmp_path, stage, item):
    key = item.split("=")[0]
    line = refused_up_front(pake, tmp_path / "a", [*STAGE_ARGS[stage], "--set", item], key, "expected")
    assert "Traceback" not in line


@pytest.mark.parametrize(
    "stage, item",
    [
        ("train-llc", "env.episode_s=-1"),
        ("train-llc", "env.settle_s=30"),  # longer than the episode: no error would be averaged
        ("train-llc", "env.commands.arm_uniform_prob=1.5"),
        ("train-hlc", "env.llc.episode_s=-1"),
        ("train-hlc", "env.latent_scale=nan"),
        ("train-hlc", "env.decimation=0"),
        ("evaluate", "episode_s=-1"),
        ("evaluate", "settle_s=-1"),
        ("evaluate", "workers=0"),
    ],
)
def test_episode_and_env_settings_out_of_range(pake, tmp_path, stage, item):
    refused_up_front(pake, tmp_path / "a", [*STAGE_ARGS[stage], "--set", item], item.split("=")[0])


def test_negative_threads_and_zero_workers(pake, tmp_path):
    refused_up_front(pake, tmp_path / "a", [*STAGE_ARGS["train-knf"], "--threads", "-1"], "--threads -1")
    code, _, err = pake("eval-llc", "--llc", ID, "--workers", "0", "--artifacts-dir", tmp_path)
    assert code == 1
    error_line(err, "--workers 0", "at least 1")


# ---- outputs that cannot be written: refused before any work ------------------------------------
def test_unwritable_stamp_is_refused_before_the_stage_runs(pake, tmp_path):
    (tmp_path / "afile").write_text("a regular file: nothing can be created below it")
    stamp = tmp_path / "afile" / "dataset"
    root = tmp_path / "artifacts"
    refused_up_front(pake, root, ["gen-dataset", *sets(), "--stamp", str(stamp)], f"--stamp {stamp}", "not a directory")
    line = refused_up_front(pake, root, ["train-llc", "--stamp", str(tmp_path)], "--stamp", "is a directory")
    assert str(tmp_path) in line


def test_unwritable_out_is_refused(pake, tmp_path):
    (tmp_path / "afile").write_text("a regular file")
    bad = tmp_path / "afile" / "sub"
    art = make_dataset(tmp_path / "artifacts")
    root = ["--artifacts-dir", tmp_path / "artifacts"]
    for cmd in (
        ["dataset", "inspect", art.id, "--out", bad],
        ["eval-llc", "--llc", ID, "--out", bad],  # before the LLC is even looked for
        ["eval-knf", "--knf", ID, "--out", bad],
        ["sample-knf", "--knf", ID, "--poses", tmp_path / "p.npy", "--out", bad / "refs.npy"],
        ["render", "--llc", ID, "--out", bad / "v.gif"],
    ):
        code, _, err = pake(*cmd, *root)
        assert code == 1, cmd
        error_line(err, "--out", str(tmp_path / "afile"), "not a directory")
    assert not (tmp_path / "artifacts" / "reports").exists()


# ---- nonsense arguments -------------------------------------------------------------------------
@pytest.mark.parametrize("args, needle", [(["--scale", "nan"], "--scale nan"), (["--scale", "-1"], "--scale -1"),
                                          (["--seed", "-3"], "--seed -3")])  # fmt: skip
def test_sample_knf_nonsense_latent_scale_or_seed(pake, tmp_path, args, needle):
    out = tmp_path / "refs.npy"
    code, _, err = pake("sample-knf", "--knf", ID, "--poses", tmp_path / "p.npy", "--out", out, *args)
    assert code == 1
    error_line(err, needle)
    assert not out.exists()


def test_disk_full_in_gen_dataset_is_one_line(pake, tmp_path, monkeypatch):
    import errno

    from pake.dataset import store as ds

    def full(root, shard, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(root / "data.zarr" / "q" / "c" / str(shard)))

    monkeypatch.setattr(ds, "write_shard", full)
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, "--workers", "1", *sets())
    assert code == 1
    error_line(err, "data.zarr/q/c/0", "No space left on device", "free space")
    assert_no_artifact(tmp_path)


def test_a_damaged_finished_dataset_is_not_taken_as_up_to_date(pake, tmp_path):
    """gen-dataset's up-to-date check compares the file list and sizes: cheap, and enough to see a
    lost or truncated shard (a flipped byte needs `pake artifacts verify`)."""
    art = make_dataset(tmp_path)
    chunk = chunk_file(art.path, "pose", 1)
    rel = str(chunk.relative_to(art.path))
    chunk.unlink()
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, "--workers", "1", *sets())
    assert code == 1
    error_line(err, str(art.path), f"{rel}: missing", "--force rebuilds it")
    code, _, err = pake("gen-dataset", "--artifacts-dir", tmp_path, "--workers", "1", "--force", *sets())
    assert code == 0 and ArtifactStore(tmp_path).load(art.id, "dataset").id == art.id


# ---- eval-llc --commands ----------------------------------------------------------------------------
@pytest.fixture
def llc_root(tmp_path) -> tuple[Path, str]:
    """A placeholder llc artifact: eval-llc reads its config and refuses a commands file before
    loading the policy."""
    return tmp_path, fake(tmp_path, "llc").id


@pytest.mark.parametrize(
    "name, data, needles",
    [
        ("cmds.csv", bytes(range(256)), ["not a text file"]),
        ("cmds.npy", b"\x93NUMPY\x01\x00v\x00{'descr': '<f8'}", ["not a text file"]),
        ("cmds.json", b"\x89PNG\r\n\x1a\n\x00\x00", ["not a text file"]),
        ("cmds.csv", b"vx,vy,wz,h,roll,pitch,joint_1\n0,0,0,0.45,0,0,0.3\n", ["'joint_1'", "joint1", "unknown column"]),
        ("cmds.json", b'[{"vx": 0, "vy": 0, "wz": 0, "h": 0.45, "roll": 0, "pitch": 0, "Joint2": 0.1}]', ["'Joint2'"]),
        ("cmds.csv", b"vx,vy,wz,h,roll,pitch\n0,0,0,0.45,0,0,7\n", ["row 1 has more values"]),
    ],
    ids=["binary", "npy", "png-as-json", "misspelt-csv", "misspelt-json", "extra-value"],
)
def test_bad_commands_file(pake, llc_root, name, data, needles):
    root, llc = llc_root
    path = root / name
    path.write_bytes(data)
    code, _, err = pake("eval-llc", "--llc", llc, "--commands", path, "--artifacts-dir", root)
    assert code == 1
    error_line(err, f"--commands {path}", *needles)
    assert not (root / "reports").exists()


# ---- reports and manifests ----------------------------------------------------------------------
def test_evaluate_refuses_a_damaged_or_edited_report(pake, tmp_path):
    arts = fake_pipeline(tmp_path)
    report = arts["report"]
    args = ["evaluate", "--profile", "smoke", "--hlc", arts["hlc"].id, "--artifacts-dir", tmp_path]
    code, out, _ = pake(*args, "--json")
    assert code == 0 and '"mean": 0.436' in out  # an up-to-date report is printed, not rebuilt
    manifest = json.loads((report.path / "manifest.json").read_text())
    manifest["metrics"]["table"]["PAKE"]["errors"]["ee_pos"]["mean"] = 0.036
    (report.path / "manifest.json").write_text(json.dumps(manifest))
    code, _, err = pake(*args, "--json")
    assert code == 1
    error_line(err, str(report.path), "manifest_hash", "--force rebuilds it")

    arts = fake_pipeline(tmp_path)  # the same ids, rebuilt
    (arts["report"].path / "table_i.md").unlink()
    code, _, err = pake(*args)
    assert code == 1
    error_line(err, str(arts["report"].path), "table_i.md: missing", "--force rebuilds it")


def test_evaluate_refuses_a_knf_replaced_under_the_same_id(pake, tmp_path):
    arts = fake_pipeline(tmp_path)
    replaced = fake(tmp_path, "knf", inputs={"dataset": arts["dataset"]}, files={"knf.pt": b"other weights"})
    assert replaced.id == arts["knf"].id and replaced.content_hash != arts["knf"].content_hash
    code, _, err = pake("evaluate", "--profile", "smoke", "--hlc", arts["hlc"].id, "--artifacts-dir", tmp_path)
    assert code == 1
    error_line(err, str(replaced.path), f"not the knf hlc {arts['hlc'].id} was built from")


def test_malformed_manifest_in_artifacts_list(pake, tmp_path):
    good, bad = fake(tmp_path, "llc"), fake(tmp_path, "dataset")
    manifest = json.loads((bad.path / "manifest.json").read_text())
    manifest["files"]["placeholder.bin"] = "not a file record"
    (bad.path / "manifest.json").write_text(json.dumps(manifest))
    code, out, err = pake("artifacts", "list", "--artifacts-dir", tmp_path)
    assert code == 1 and good.id in out
    error_line(err, str(bad.path), "malformed manifest.json", "placeholder.bin has no sha256")


def test_bare_knf_file_inside_an_artifact_is_checked(pake, tmp_path):
    import numpy as np

    art = fake(tmp_path, "knf", inputs={"dataset": fake(tmp_path, "dataset")}, files={"knf.pt": b"w" * 64})
    poses = tmp_path / "p.npy"
    np.save(poses, np.array([[0.3, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]]))
    (art.path / "knf.pt").write_bytes(b"w" * 63)
    out = tmp_path / "refs.npy"
    code, _, err = pake("sample-knf", "--knf", art.path / "knf.pt", "--poses", poses, "--out", out)
    assert code == 1
    error_line(err, str(art.path), "knf.pt: size 63 != 64")
    (art.path / "knf.pt").write_bytes(b"v" * 64)  # same size: the file it reads is hashed
    code, _, err = pake("sample-knf", "--knf", art.path / "knf.pt", "--poses", poses, "--out", out)
    assert code == 1
    error_line(err, str(art.path), "knf.pt: hash mismatch")
    assert not out.exists()
