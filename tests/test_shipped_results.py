"""The shipped Table I reproduces: the shipped report's command, rerun from the shipped artifacts
on this machine, gives every one of its episodes again (slow: five methods, ≈ 20 min on 2 cores).

The whole report is rerun, not a subset: an episode's numbers depend on what it is batched with.
Each worker steps 16 episodes together, and a batched matrix product may round a row differently
in another batch (another size, or the moment a neighbour ends); 6 s of walking amplifies that
last bit to a few millimetres. The same command reproduces every episode exactly."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from helpers import REPO
from rich.console import Console

from stages import evaluate
from stages.common import StageOptions

REPORT = REPO / "artifacts" / "pretrained" / "hlc-local.eval"
# Per-episode values; float64 sums of many steps may differ in the last bits on another machine.
COLUMNS = ("ee_pos", "ee_ori", "vel_xy", "yaw_rate", "x", "y", "z")


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_the_shipped_report_reproduces_from_the_shipped_artifacts(tmp_path):
    shipped = json.loads((REPORT / "manifest.json").read_text())
    cfg = shipped["config"]
    flags = [f"{m}={shipped['inputs'][k]['id']}" for m, k in zip(cfg["methods"], cfg["artifacts"])]
    opts = StageOptions(
        profile=shipped["id"].split("-")[0],
        artifacts_dir=tmp_path,  # empty: every input comes from artifacts/pretrained by its id
        seed=cfg["seed"],
        overrides=[f"episodes={cfg['episodes']}"],  # what the shipped report ran, whatever the default
        console=Console(file=io.StringIO()),
    )
    art = evaluate.run(opts, method_flags=flags)
    assert art.id == shipped["id"]
    got, want = _rows(art.path / "episodes.csv"), _rows(REPORT / "episodes.csv")
    assert len(got) == len(want) == cfg["episodes"] * len(cfg["methods"])
    for mine, theirs in zip(got, want):
        key = (theirs["method"], theirs["episode"])
        assert (mine["method"], mine["episode"], mine["fell"]) == (*key, theirs["fell"]), key
        a, b = (np.array([float(r[c]) for c in COLUMNS]) for r in (mine, theirs))
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12, equal_nan=True), (key, a, b)
