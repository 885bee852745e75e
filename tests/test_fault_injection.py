"""Real stage processes killed mid-work: the plain rerun keeps what was done and finishes, and
the result verifies (and equals an uninterrupted run where the stage is deterministic).

train-knf and train-llc have their own such tests (tests/test_knf_train.py, tests/test_llc.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from helpers import REPO, copy_inputs

from pake.artifacts import ArtifactStore

ENV = {**os.environ, "PYTHONPATH": str(REPO)}
DATA = ["n_pairs=60000", "shard_size=5000", "fk_batch=1000"]


def pake(*args: str) -> list[str]:
    return [sys.executable, "-m", "pake_cli.main", *args]


def kill_when(args: list[str], ready: Callable[[], bool], sig: int, timeout: float = 120) -> None:
    """Start ``args`` in a process group of its own and send ``sig`` to the group once
    ``ready()`` holds (polled); fails if it never does."""
    proc = subprocess.Popen(
        args, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline, seen = time.time() + timeout, False
    try:
        while time.time() < deadline and proc.poll() is None and not (seen := ready()):
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, sig)
        proc.wait(timeout=60)
    assert seen, "the process ended or timed out before the kill point"


def rerun(args: list[str]) -> subprocess.CompletedProcess:
    done = subprocess.run(args, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def only_artifact(root: Path, kind: str):
    (path,) = [d for d in (root / kind).iterdir() if not d.name.startswith(".")]
    return ArtifactStore(root).load(path.name, kind)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_gen_dataset_killed_after_some_shards_resumes_to_the_same_data(tmp_path, sig):
    args = pake("gen-dataset", "--profile", "smoke", "--workers", "2", *[a for s in DATA for a in ("--set", s)])
    kill_when(
        [*args, "--artifacts-dir", str(tmp_path / "a")],
        lambda: len(list((tmp_path / "a" / "dataset").glob(".partial-*/shards/*"))) >= 2,
        sig,
    )
    rerun([*args, "--artifacts-dir", str(tmp_path / "a")])
    rerun([*args, "--artifacts-dir", str(tmp_path / "b")])
    a, b = only_artifact(tmp_path / "a", "dataset"), only_artifact(tmp_path / "b", "dataset")
    assert a.id == b.id and not a.verify()
    data = {k: v["sha256"] for k, v in a.manifest["files"].items() if k.startswith("data.zarr/")}
    assert data == {k: v["sha256"] for k, v in b.manifest["files"].items() if k.startswith("data.zarr/")}


@pytest.fixture(scope="module")
def knf_and_llc(smoke_stack, tmp_path_factory):
    """The shared smoke KNF and LLC (tests/conftest.py), copied into a root without their HLC."""
    s = smoke_stack
    root = copy_inputs(s, tmp_path_factory.mktemp("inputs"), s.dataset, s.knf, s.llc)
    return root, s.knf, s.llc


def test_train_hlc_killed_after_a_half_phase_continues_on_the_plain_rerun(knf_and_llc):
    root, knf, llc = knf_and_llc
    args = pake("train-hlc", "--profile", "smoke", "--artifacts-dir", str(root), "--knf", knf.id, "--llc", llc.id)

    def one_half_phase_done() -> bool:
        for f in (root / "hlc").glob(".partial-*/phase_state.json"):
            try:
                return len(json.loads(f.read_text())["done"]) >= 1
            except (json.JSONDecodeError, OSError):
                return False
        return False

    kill_when(args, one_half_phase_done, signal.SIGKILL)
    rerun(args)
    art = only_artifact(root, "hlc")
    assert not art.verify()
    assert (art.path / "log.txt").read_text().count("training the LLC") == 1  # not trained again
