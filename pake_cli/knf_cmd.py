"""KNF commands: ``pake train-knf``, ``pake eval-knf``, ``pake sample-knf`` and ``pake bench knf``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app

Threads = Annotated[
    Optional[int], typer.Option("--threads", help="torch threads [default: min(2, CPUs)]; not part of the id.")
]


@app.command("train-knf")
def train_knf(
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset artifact id or path.")],
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    stamp: o.Stamp = None,
    resume: Annotated[
        Optional[str],
        typer.Option(
            "--resume",
            help="Continue from a knf artifact (id or path) or a checkpoint file trained with the same config "
            "but fewer steps. An interrupted run resumes by itself: rerun the same command.",
        ),
    ] = None,
    threads: Threads = None,
) -> None:
    """Train the Kinematic Normalizing Flow on a dataset artifact (paper Sec. III-B.2).

    Sizes: smoke (seconds), local (this 2-core CPU, see README), paper (12 × 1024, IKFlow's schedule).
    """
    from stages import train_knf as stage

    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force), dataset, resume=resume, threads=threads)
    o.write_stamp(stamp, art.id)
