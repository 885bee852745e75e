"""Deployment commands: ``pake export`` and ``pake bench deploy`` (docs/deploy.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app, bench_app, err, out

Hlc = Annotated[
    str,
    typer.Option(
        "--hlc", help="hlc artifact id or path (also one shipped in artifacts/pretrained/); its KNF is read from it."
    ),
]


@app.command("export")
def export(
    hlc: Hlc,
    out_dir: Annotated[Path, typer.Option("--out", help="Directory for the ONNX graphs and deploy.json.")],
    artifacts_dir: o.ArtifactsDir = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print deploy.json on stdout.")] = False,
) -> None:
    """Export the deployed stack as ONNX: hlc.onnx, knf_decoder.onnx, llc.onnx and deploy.json
    (and latent_search.onnx, latent_refine.onnx for an HLC on the latent search).

    Observation normalisation, action clips, the latent map and the leg-target offsets are inside
    the graphs; deploy.json gives the observation layout, rates, joint order and artifact hashes.
    Each graph is checked in ONNX Runtime against the torch path before deploy.json is written.
    """
    from pake.deploy.export import DEPLOY_JSON, export, load_stack
    from pake.output_paths import check_writable_dir
    from stages.common import summary_table

    check_writable_dir(out_dir, "--out")
    desc = export(load_stack(hlc, o.artifacts_root(artifacts_dir)), out_dir)
    if as_json:
        print(json.dumps(desc))
        return
    rows = {k: a["id"] for k, a in desc["artifacts"].items() if isinstance(a, dict) and "id" in a}
    rows.update({g["file"]: g["sha256"][:16] for g in desc["graphs"].values()})
    rows["max |onnxruntime - torch|"] = max(desc["check"]["max_abs_diff"].values())
    rows["description"] = str(out_dir / DEPLOY_JSON)
    out.print(summary_table(f"export {hlc}", rows))


@bench_app.command("deploy")
def bench_deploy(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    hlc: Annotated[
        Optional[str],
        typer.Option("--hlc", help="hlc artifact id or path [default: untrained networks of the trained sizes]."),
    ] = None,
    artifacts_dir: o.ArtifactsDir = None,
    steps: Annotated[int, typer.Option(help="Control steps timed per form.", min=10)] = 2000,
) -> None:
    """Latency of one control step of the deployed stack (HLC, KNF decoder, LLC) at batch 1 on one
    CPU thread, p50 and p99: pake's torch objects, the exported modules in torch, ONNX Runtime."""
    from pake.bench.deploy import bench_deploy as run_bench
    from pake.bench.report import emit

    emit(run_bench(hlc, str(o.artifacts_root(artifacts_dir)), steps), as_json, out, err)
