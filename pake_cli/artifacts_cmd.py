"""``pake artifacts list | show | verify | ship``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from pake.errors import PakeError
from pake_cli import options as o
from pake_cli.app import app, err, out

artifacts_app = typer.Typer(help="List, show, verify and ship artifacts.", no_args_is_help=True)
app.add_typer(artifacts_app, name="artifacts")


@artifacts_app.command("list")
def artifacts_list(artifacts_dir: o.ArtifactsDir = None) -> None:
    """All complete artifacts under the artifact root; exit 1 if a manifest cannot be read."""
    from pake.artifacts import ArtifactStore

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    arts = store.list()
    unreadable = store.unreadable()
    table = Table(title=f"artifacts in {store.root}")
    for col in ("kind", "id", "created", "code", "files", "size [MB]", "inputs"):
        # kind and id are what users copy into other commands: never elide them on narrow output.
        keep = {"kind": [a.kind for a in arts], "id": [a.id for a in arts]}.get(col)
        table.add_column(col, no_wrap=keep is not None, min_width=max(map(len, keep), default=None) if keep else None)
    for a in arts:
        m = a.manifest
        size = sum(f["size"] for f in m["files"].values()) / 1e6
        inputs = ", ".join(f"{k}={v['id']}" for k, v in m["inputs"].items())
        table.add_row(
            a.kind,
            a.id,
            m.get("created", "?"),
            m.get("code_version", "?"),
            str(len(m["files"])),
            f"{size:,.1f}",
            inputs,
        )
    out.print(table)
    if unreadable:  # listed as what they are: not artifacts, and not to be passed over in silence
        raise PakeError(f"{len(unreadable)} manifest(s) under {store.root} cannot be read: {'; '.join(unreadable)}")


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
    """Recompute every file hash and check each manifest against its own hash and its id; exit 1
    if any artifact is incomplete, corrupted or edited. A manifest written before manifests were
    hashed passes with a warning (its metrics cannot be checked)."""
    from pake.artifacts import ArtifactStore
    from pake.artifacts.store import Artifact, read_manifest

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    bad: list[str] = []
    if ref is None:
        arts = store.list()
        bad = store.unreadable()  # committed once, manifest damaged since
        for problem in bad:
            err.print(f"[red]FAIL[/] {escape(problem)}", soft_wrap=True)
    else:
        path = store.resolve(ref)
        arts = [Artifact(path, read_manifest(path))]
    total = len(arts) + len(bad)
    for a in arts:
        problems = a.verify(deep=True)
        if problems:
            bad.append(f"{a.path} ({'; '.join(problems[:3])})")
            err.print(f"[red]FAIL[/] {a.kind}/{a.id}: {escape('; '.join(problems[:5]))}", soft_wrap=True)
        else:
            note = "".join(f"; [yellow]warning[/]: {escape(w)}" for w in a.warnings())
            out.print(f"[green]ok[/]   {a.kind}/{a.id} ({len(a.manifest['files'])} files{note})")
    if not total:
        out.print(f"no artifacts under {store.root}")
    if bad:  # the one error line names what failed, so `... 2>&1 | tail -1` is enough to act on
        raise PakeError(f"{len(bad)} of {total} artifacts failed verification: {', '.join(bad)}")


@artifacts_app.command("ship")
def artifacts_ship(
    ref: Annotated[str, typer.Argument(help="Artifact id, kind/id or path.")],
    to: Annotated[
        Path, typer.Option("--to", help="New directory to copy it into, e.g. artifacts/pretrained/hlc-local.")
    ],
    with_training: Annotated[
        bool,
        typer.Option(
            "--with-training",
            help="Keep the policies' training state (training.safetensors: critic, optimiser), for an "
            "artifact that someone will continue training; left out by default.",
        ),
    ] = False,
    artifacts_dir: o.ArtifactsDir = None,
) -> None:
    """Copy a finished artifact for shipping: its manifest and files, checked in full before and
    after; its TensorBoard logs (tb/) are left out where a learning-curve CSV holds their scalars,
    and so is the policies' training state unless --with-training (both optional parts: the copy
    verifies whole without them).
    Stages then install it by its id (docs/artifacts.md#shipped-artifacts).

    A partial run (its .partial-<id> directory, even while it trains) ships whole but for tb/,
    to --to artifacts/pretrained/<kind>-partial-<id>, replacing an earlier ship of it: the same
    stage command continues it from there on another machine."""
    from pake.artifacts import ArtifactStore
    from pake.artifacts.store import MANIFEST, Artifact, partial_ship_name, read_manifest, ship, ship_partial

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    path = store.resolve(ref)
    if path.is_dir() and not (path / MANIFEST).exists():
        if with_training:
            raise PakeError("--with-training: a partial run ships with its training state anyway")
        run = ship_partial(path, to)
        what = f"the partial {partial_ship_name(run.kind, run.id)}"
    else:
        copied = ship(Artifact(path, read_manifest(path)), to, with_training)
        what = f"{copied.kind}/{copied.id}"
    size = sum(f.stat().st_size for f in to.rglob("*") if f.is_file())
    out.print(f"shipped {what} to {to} ({size / 2**20:.1f} MiB)", soft_wrap=True)
