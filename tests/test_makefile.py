"""The Makefile DAG with an ARTIFACTS path holding a space: every stage gets the path as one
argument and the ids from the stamps. A stand-in ``pake`` records its arguments and writes the
stamp, so the whole `make all` takes a fraction of a second."""

from __future__ import annotations

import shutil
import subprocess

import pytest
from helpers import REPO

FAKE_PAKE = """#!/bin/sh
# one line per call: the arguments separated by '|', so that a split argument shows
log="$(dirname "$0")/calls.log"
printf '%s|' "$@" >> "$log"; echo >> "$log"
while [ $# -gt 0 ]; do
  if [ "$1" = "--stamp" ]; then mkdir -p "$(dirname "$2")"; echo smoke-0123456789 > "$2"; fi
  shift
done
"""


def fake_bin(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / ".installed").touch()  # newer than pyproject.toml: make creates no venv
    pake = bin_dir / "pake"
    pake.write_text(FAKE_PAKE)
    pake.chmod(0o755)
    return bin_dir


def make(bin_dir, *args: str) -> subprocess.CompletedProcess:
    """``make -C <repo> ARGS`` with the stand-in pake of ``bin_dir``."""
    cmd = ["make", "-C", str(REPO), *args, "PROFILE=smoke", f"BIN={bin_dir}"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def logged_calls(bin_dir):
    return [line.split("|")[:-1] for line in (bin_dir / "calls.log").read_text().splitlines()]


@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
def test_make_all_with_a_space_in_the_artifacts_path(tmp_path):
    bin_dir = fake_bin(tmp_path)
    artifacts = tmp_path / "my artifacts"
    proc = make(bin_dir, "all", f"ARTIFACTS={artifacts}")
    assert proc.returncode == 0, proc.stderr
    calls = logged_calls(bin_dir)
    assert not any("--no-shipped" in c for c in calls)  # make all uses what is shipped
    assert [c[0] for c in calls] == [
        "gen-dataset",
        "train-knf",
        "train-llc",
        *["train-hlc"] * 3,  # the (−)HLC ablation, then PAKE and HLC-small on its LLC
        "train-umi",
        "evaluate",
        "case-study",
    ]
    for call in calls:
        assert call[call.index("--artifacts-dir") + 1] == str(artifacts)
        assert call[call.index("--stamp") + 1].startswith(f"{artifacts}/.stamps/smoke/")
    assert calls[1][calls[1].index("--dataset") + 1] == "smoke-0123456789"
    for hlc in calls[3:6]:
        assert hlc[hlc.index("--knf") + 1] == hlc[hlc.index("--llc") + 1] == "smoke-0123456789"
    assert [a for a in calls[3] if a.startswith("ablation=")] == ["ablation=true"] and "--ablation" not in calls[3]
    for hlc in calls[4:6]:
        assert hlc[hlc.index("--ablation") + 1] == "smoke-0123456789"
    assert [a for c in calls[4:6] for a in c if a.startswith("size=")] == ["size=small"]
    # PAKE and HLC-small keep the best of z = 0 and their phases; the (−)HLC has nothing to select
    assert [a for c in calls[3:6] for a in c if a.startswith("validation_episodes=")] == ["validation_episodes=4"] * 2
    methods = [calls[7][i + 1] for i, a in enumerate(calls[7]) if a == "--method"]
    assert methods == [f"{m}=smoke-0123456789" for m in ("PAKE", "HLC-small", "(-)HLC", "VBC", "Umi-on-Legs")]
    for stage in ("dataset", "knf", "llc", "hlc", "hlc-small", "ablation", "umi", "report", "case-study"):
        assert (artifacts / ".stamps" / "smoke" / stage).read_text() == "smoke-0123456789\n"
    again = make(bin_dir, "all", f"ARTIFACTS={artifacts}")
    assert again.returncode == 0 and len((bin_dir / "calls.log").read_text().splitlines()) == len(calls)


@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
def test_make_reproduce_trains_every_stage_itself_in_its_own_root(tmp_path):
    bin_dir = fake_bin(tmp_path)
    root = tmp_path / "again"
    proc = make(bin_dir, "reproduce", f"REPRODUCE_ARTIFACTS={root}")
    assert proc.returncode == 0, proc.stderr
    calls = logged_calls(bin_dir)
    assert len(calls) == 9 and all(c[c.index("--artifacts-dir") + 1] == str(root) for c in calls)
    trained = [c for c in calls if c[0].startswith("train-")]
    assert len(trained) == 6 and all("--no-shipped" in c for c in trained)


@pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")
def test_make_all_episodes_runs_a_report_of_its_own_after_the_default_one(tmp_path):
    bin_dir = fake_bin(tmp_path)
    artifacts = tmp_path / "a"
    assert make(bin_dir, "all", f"ARTIFACTS={artifacts}").returncode == 0
    first = logged_calls(bin_dir)
    proc = make(bin_dir, "all", f"ARTIFACTS={artifacts}", "EPISODES=500")
    assert proc.returncode == 0, proc.stderr
    added = logged_calls(bin_dir)[len(first) :]
    assert [c[0] for c in added] == ["evaluate"]  # the stages are up to date, the report is another one
    assert "episodes=500" in added[0] and added[0][added[0].index("--set") + 1] == "episodes=500"
    assert added[0][added[0].index("--stamp") + 1] == f"{artifacts}/.stamps/smoke/report-500"
    assert not any(a.startswith("episodes=") for a in next(c for c in first if c[0] == "evaluate"))
