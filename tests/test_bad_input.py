"""Bad input (issue 2 item 9): every case is a non-zero exit with ONE ``error:`` line on stderr
naming the flag or file at fault, and leaves nothing that looks like a complete artifact.

Most cases go through the console entry point in-process (``pake_cli.main.main``, which owns the
PakeError → one-line translation); a few run the real command as a subprocess."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from helpers import SPEC, TINY, URDF, assert_no_artifact, chunk_file, error_line, make_dataset, run_cli, run_main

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
