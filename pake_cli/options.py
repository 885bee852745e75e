"""Options shared by every stage command, declared once."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Optional

import typer

from pake.artifacts.atomic import write_atomic
from pake.errors import PakeError
from pake.output_paths import check_writable_file
from stages.common import StageOptions

Profile = Annotated[
    str,
    typer.Option("--profile", "-p", help="Size profile: smoke (CI, minutes), local (this machine), paper (GPU sizes)."),
]
ArtifactsDir = Annotated[
    Optional[Path],
    typer.Option(
        "--artifacts-dir", help="Artifact root [default: $PAKE_ARTIFACTS or ./artifacts].", show_default=False
    ),
]
Seed = Annotated[
    Optional[int], typer.Option("--seed", help="The one seed for all randomness (part of the artifact id).")
]
Set = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a config value, e.g. --set n_pairs=1000000 (repeatable; part of the id)."),
]
Force = Annotated[bool, typer.Option("--force", help="Rebuild even if an up-to-date artifact exists.")]
NoShipped = Annotated[
    bool,
    typer.Option(
        "--no-shipped",
        help="Train from scratch: ignore the artifacts and partial runs shipped in artifacts/pretrained/ "
        "(what make reproduce passes).",
    ),
]
Stamp = Annotated[
    Optional[Path], typer.Option("--stamp", help="Write the resulting artifact id to this file (for make).")
]


def artifacts_root(path: Optional[Path]) -> Path:
    return path if path is not None else Path(os.environ.get("PAKE_ARTIFACTS", "artifacts"))


def stage_options(
    profile: str, artifacts_dir: Optional[Path], seed: Optional[int], overrides, force: bool, no_shipped: bool = False
) -> StageOptions:
    return StageOptions(
        profile=profile,
        artifacts_dir=artifacts_root(artifacts_dir),
        seed=seed,
        overrides=list(overrides or []),
        force=force,
        shipped=not no_shipped,
    )


def check_stamp(stamp: Optional[Path]) -> None:
    """Refuse an unwritable ``--stamp`` before the stage runs, not after hours of work."""
    if stamp is not None:
        check_writable_file(stamp, "--stamp")


def write_stamp(stamp: Optional[Path], art_id: str) -> None:
    """Atomically write the id, so make sees a stamp only for a finished artifact."""
    if stamp is None:
        return
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(stamp, art_id + "\n")
    except OSError as exc:
        raise PakeError(f"--stamp {stamp}: cannot write ({exc.strerror})") from None
