"""Shared helpers for the artifact, config, gen-dataset and bad-input tests.

Stages run in-process (``stages.gen_dataset.run``) with a silent console, and the CLI runs either
in-process through ``pake_cli.main.main`` (its PakeError handling included) or, where the real
console script matters, as a subprocess — each of those costs about a second of imports.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from rich.console import Console

from pake.artifacts import Artifact, ArtifactStore
from stages import gen_dataset
from stages.common import StageOptions

REPO = Path(__file__).resolve().parents[1]
SPEC = REPO / "robot_description" / "aliengo_z1.toml"
URDF = REPO / "robot_description" / "aliengo_z1.urdf"


def default_sigint() -> None:
    """``preexec_fn`` for a child that a test interrupts with SIGINT: a shell's background job
    (``make test &``) starts with SIGINT ignored, which its children inherit, and Python then
    installs no KeyboardInterrupt handler; Ctrl-C at a terminal never meets that state."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


TINY = ("n_pairs=1000", "shard_size=300", "fk_batch=128")  # 4 shards, the last one short, 3 FK chunks each


def stage_opts(
    root: Path,
    *sets: str,
    profile: str = "local",
    seed: int | None = None,
    force: bool = False,
    log: io.StringIO | None = None,
) -> StageOptions:
    """Options for an in-process stage run; its console output goes to ``log`` (or nowhere)."""
    console = Console(file=log if log is not None else io.StringIO(), width=200)
    return StageOptions(
        profile=profile, artifacts_dir=root, seed=seed, overrides=list(sets), force=force, console=console
    )


def make_dataset(
    root: Path,
    *sets: str,
    workers: int = 1,
    shard: str | None = None,
    seed: int | None = None,
    force: bool = False,
    log: io.StringIO | None = None,
) -> Artifact | None:
    """A tiny dataset (``TINY`` unless ``sets`` override it) built in-process under ``root``."""
    return gen_dataset.run(
        stage_opts(root, *TINY, *sets, seed=seed, force=force, log=log), workers=workers, shard=shard
    )


def run_main(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """``pake ARGS`` through the console entry point, in-process: (exit code, stdout, stderr)."""
    from pake_cli.main import main

    monkeypatch.setattr(sys, "argv", ["pake", *map(str, args)])
    capsys.readouterr()
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """``pake ARGS`` as a real process (``python -m pake_cli.main``), as a user would see it."""
    env = {**os.environ, "COLUMNS": "200", "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "pake_cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=120,
    )


def error_line(stderr: str, *needles: str) -> str:
    """The one ``error:`` line of a failed command: exactly one, last on stderr, no traceback, and
    naming every one of ``needles`` (the flag, file or artifact at fault)."""
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1, f"expected one 'error:' line, got:\n{stderr}"
    assert lines[-1] == errors[0], f"the error line must be the last line on stderr:\n{stderr}"
    for needle in needles:
        assert str(needle) in errors[0], f"{needle!r} not named in {errors[0]!r}"
    return errors[0]


def assert_no_artifact(root: Path) -> None:
    """Nothing under ``root`` looks like a complete artifact (no ``<kind>/<id>/manifest.json``)."""
    if not root.is_dir():
        return
    assert not list(root.glob("*/*/manifest.json"))
    assert ArtifactStore(root).list() == []


def chunk_file(art_dir: Path, array: str = "q", shard: int = 0) -> Path:
    """The zarr chunk file holding one shard of ``array`` (of a finished or partial dataset)."""
    import zarr

    from pake.dataset import store as ds

    rels = ds.chunk_files(zarr.open_group(art_dir / ds.ZARR_DIR, mode="r"), shard)
    return art_dir / rels[("q", "pose").index(array)]


class Payload:
    """Unpickling this creates ``marker``: what a crafted artifact's pickle would do (any code)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@dataclass(frozen=True)
class SmokeStack:
    root: Path
    dataset: Artifact
    knf: Artifact
    llc: Artifact
    hlc: Artifact


def copy_inputs(stack: SmokeStack, root: Path, *arts: Artifact) -> Path:
    """A fresh artifact root holding copies of ``arts`` (each under its kind and id)."""
    for art in arts:
        shutil.copytree(art.path, root / art.kind / art.id)
    return root
