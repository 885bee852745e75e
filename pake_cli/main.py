"""``pake``: the PAKE pipeline from the command line.

Stages read input artifacts and write one versioned artifact each (see README: the stage DAG).
Errors in input are reported on one line with a non-zero exit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from pake import __version__
from pake.errors import PakeError
from pake_cli import options as o

app = typer.Typer(
    name="pake",
    help="PAKE: whole-body loco-manipulation with partial kinematic embeddings — a reproducible pipeline.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
artifacts_app = typer.Typer(help="List, show and verify artifacts.", no_args_is_help=True)
dataset_app = typer.Typer(help="Look into dataset artifacts.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks: each measures one thing side by side with its baseline.", no_args_is_help=True)
app.add_typer(artifacts_app, name="artifacts")
app.add_typer(dataset_app, name="dataset")
app.add_typer(bench_app, name="bench")

out = Console()
err = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        out.print(f"pake {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """PAKE pipeline: gen-dataset → train-knf, train-llc → train-hlc → evaluate."""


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

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    art = store.load(ref, "dataset", deep=False)
    out_dir = out_dir or store.root / "reports" / art.id
    table, files = inspect_dataset(art, out_dir, max_points=max_points)
    out.print(table)
    for f in files:
        out.print(f"wrote {f}")


@artifacts_app.command("list")
def artifacts_list(artifacts_dir: o.ArtifactsDir = None) -> None:
    """All complete artifacts under the artifact root."""
    from pake.artifacts import ArtifactStore

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    table = Table(title=f"artifacts in {store.root}")
    for col in ("kind", "id", "created", "code", "files", "size [MB]", "inputs"):
        table.add_column(col)
    for a in store.list():
        m = a.manifest
        size = sum(f["size"] for f in m["files"].values()) / 1e6
        inputs = ", ".join(f"{k}={v['id']}" for k, v in m["inputs"].items())
        table.add_row(a.kind, a.id, m["created"], m.get("code_version", "?"), str(len(m["files"])), f"{size:,.1f}", inputs)
    out.print(table)


@artifacts_app.command("show")
def artifacts_show(
    ref: Annotated[str, typer.Argument(help="Artifact id, kind/id or path.")],
    artifacts_dir: o.ArtifactsDir = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the whole manifest as JSON.")] = False,
) -> None:
    """The manifest of one artifact: config, inputs, robot, metrics, files."""
    from pake.artifacts import ArtifactStore
    from pake.artifacts.store import read_manifest

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    path = store.resolve(ref)
    m = read_manifest(path)
    if as_json:
        print(json.dumps(m, indent=2))
        return
    out.print(f"[bold]{m['kind']} {m['id']}[/]  ({path})")
    out.print(f"created {m['created']}  code {m.get('code_version')}  schema {m['schema']}")
    out.print(f"robot {m['robot'].get('name')}  spec hash {str(m['robot'].get('hash'))[:12]}")
    out.print("inputs: " + (", ".join(f"{k}={v['kind']}/{v['id']}" for k, v in m["inputs"].items()) or "none"))
    out.print("config:")
    out.print_json(json.dumps(m["config"]))
    metrics = {k: v for k, v in m.get("metrics", {}).items() if k != "stats"}
    out.print("metrics:")
    out.print_json(json.dumps(metrics))
    size = sum(f["size"] for f in m["files"].values())
    out.print(f"files: {len(m['files'])} ({size / 1e6:,.1f} MB)")


@artifacts_app.command("verify")
def artifacts_verify(
    ref: Annotated[Optional[str], typer.Argument(help="Artifact id, kind/id or path [default: all].")] = None,
    artifacts_dir: o.ArtifactsDir = None,
) -> None:
    """Recompute every file hash; exit 1 if any artifact is incomplete or corrupted."""
    from pake.artifacts import ArtifactStore
    from pake.artifacts.store import Artifact, read_manifest

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    if ref is None:
        arts = store.list()
    else:
        path = store.resolve(ref)
        arts = [Artifact(path, read_manifest(path))]
    bad = 0
    for a in arts:
        problems = a.verify(deep=True)
        if problems:
            bad += 1
            err.print(f"[red]FAIL[/] {a.kind}/{a.id}: {'; '.join(problems[:5])}")
        else:
            out.print(f"[green]ok[/]   {a.kind}/{a.id} ({len(a.manifest['files'])} files)")
    if not arts:
        out.print(f"no artifacts under {store.root}")
    if bad:
        raise PakeError(f"{bad} of {len(arts)} artifacts failed verification")


@bench_app.command("fk")
def bench_fk(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    batch: Annotated[int, typer.Option(help="FK batch size for both implementations.")] = 16_384,
    e2e_pairs: Annotated[int, typer.Option(help="Pairs in the end-to-end gen-dataset run.")] = 20_000_000,
    workers: Annotated[int, typer.Option(help="Worker processes for the end-to-end run.")] = 2,
    seconds: Annotated[float, typer.Option(help="Minimum timing window per measurement [s].")] = 2.0,
) -> None:
    """Our FK vs pytorch-kinematics on the same chain and batch, and gen-dataset end to end."""
    from pake.bench.fk import bench_fk as run_bench
    from pake.bench.report import emit

    emit(run_bench(batch=batch, e2e_pairs=e2e_pairs, workers=workers, seconds=seconds), as_json, out, err)


def main() -> None:
    """Console entry point: PakeError → one line on stderr, exit 1."""
    try:
        app()
    except PakeError as exc:
        err.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        err.print("interrupted: partial work is kept; rerun the same command to resume")
        sys.exit(130)


if __name__ == "__main__":
    main()
