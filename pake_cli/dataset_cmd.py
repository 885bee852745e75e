"""Dataset commands: ``pake gen-dataset``, ``pake dataset inspect`` and ``pake bench fk``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app, bench_app, err, out

dataset_app = typer.Typer(help="Look into dataset artifacts.", no_args_is_help=True)
app.add_typer(dataset_app, name="dataset")


@app.command("gen-dataset")
def gen_dataset(
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    stamp: o.Stamp = None,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes on this machine.")] = 2,
    shard: Annotated[
        Optional[str],
        typer.Option(
            "--shard",
            help="Make only part i of n (shards s with s %% n == i), for cluster runs; then run once without "
            "--shard to finish and commit.",
        ),
    ] = None,
) -> None:
    """Sample partial references uniformly and compute their EE poses in the heading frame (zarr shards).

    Sizes: smoke 200 k, local 25 M, paper 170 M pairs (paper Sec. III-B.1). Interrupted runs resume by shard.
    """
    from stages import gen_dataset as stage

    o.check_stamp(stamp)
    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force), workers=workers, shard=shard)
    if art is not None:
        o.write_stamp(stamp, art.id)


@dataset_app.command("inspect")
def dataset_inspect(
    ref: Annotated[str, typer.Argument(help="Dataset artifact id or path.")],
    artifacts_dir: o.ArtifactsDir = None,
    out_dir: Annotated[
        Optional[Path], typer.Option("--out", help="Where to write the PNGs [default: <artifacts>/reports/<id>].")
    ] = None,
    max_points: Annotated[int, typer.Option(help="Rows sampled for histograms and the scatter.")] = 200_000,
) -> None:
    """Per-column statistics and EE workspace bounds; writes histogram and EE-scatter PNGs."""
    from pake.artifacts import ArtifactStore
    from pake.dataset.inspect import inspect_dataset
    from pake.errors import PakeError
    from pake.output_paths import check_writable_dir

    if max_points <= 0:
        raise PakeError(f"--max-points {max_points}: expected a positive number of rows")
    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    # It reads a sample of rows only: the cheap check (manifest, file list and sizes), no hashing.
    art = store.load(ref, "dataset", deep=False)
    out_dir = out_dir or store.report_dir(art.id)
    check_writable_dir(out_dir, "--out")
    table, files = inspect_dataset(art, out_dir, max_points=max_points)
    out.print(table)
    for f in files:
        out.print(f"wrote {f}", soft_wrap=True)  # a path must stay one line to be copied


@bench_app.command("fk")
def bench_fk(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    batch: Annotated[int, typer.Option(help="FK batch size for both implementations.")] = 16_384,
    e2e_pairs: Annotated[int, typer.Option(help="Pairs in each end-to-end gen-dataset run.")] = 20_000_000,
    workers: Annotated[int, typer.Option(help="Worker processes for the end-to-end run.")] = 2,
    seconds: Annotated[float, typer.Option(help="Minimum timing window per measurement [s].")] = 2.0,
) -> None:
    """Our FK vs pytorch-kinematics on the same chain and batch, the arm–body collision check beside the FK,
    and gen-dataset end to end with and without rejecting arm–body collisions (two runs of --e2e-pairs)."""
    from pake.bench.fk import bench_fk as run_bench
    from pake.bench.report import emit

    emit(run_bench(batch=batch, e2e_pairs=e2e_pairs, workers=workers, seconds=seconds), as_json, out, err)
