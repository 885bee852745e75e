"""The typer application objects and consoles shared by the command modules."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.console import Console

from pake import __version__

app = typer.Typer(
    name="pake",
    help="PAKE: whole-body loco-manipulation with partial kinematic embeddings — a reproducible pipeline.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # help texts are plain: units such as [m/s] are not markup
)
bench_app = typer.Typer(
    help="Benchmarks: each measures one thing side by side with its baseline.", no_args_is_help=True
)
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
