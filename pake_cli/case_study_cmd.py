"""``pake case-study``: the paper's case study (Sec. IV-C, Fig. 6) of a trained system."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app, out

# What --out receives: the artifact's outputs a reader opens (the manifest and log stay in it).
OUTPUTS = ("case_study.md", "case_study.json", "timeseries.png", "timeseries.csv", "system.gif")


@app.command("case-study")
def case_study(
    hlc: Annotated[str, typer.Option("--hlc", help="HLC artifact id or path (its KNF is read from its manifest).")],
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    stamp: o.Stamp = None,
    out_dir: Annotated[
        Optional[Path], typer.Option("--out", help="Also copy the outputs (summary, JSON, figure, CSV, GIF) here.")
    ] = None,
) -> None:
    """Walk 30 s under Lissajous velocity commands while three EE trajectories start at 0, 10, 20 s.

    Writes a case-study artifact: time-series figure, per-trajectory convergence times (EE error
    within 5 cm and 5°) and mean errors, a GIF and case_study.md (paper Sec. IV-C).
    """
    from pake.output_paths import check_writable_dir
    from stages import case_study as stage

    o.check_stamp(stamp)
    if out_dir is not None:
        check_writable_dir(out_dir, "--out")
    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force), hlc)
    o.write_stamp(stamp, art.id)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        for name in OUTPUTS:
            shutil.copyfile(art.path / name, out_dir / name)
    out.print((art.path / "case_study.md").read_text(), markup=False)
    out.print(f"case study: {art.path / 'case_study.md'}", soft_wrap=True)
