"""``pake``: the PAKE pipeline from the command line.

Stages read input artifacts and write one versioned artifact each (see README: the stage DAG).
Errors in input are reported on one line with a non-zero exit.
"""

from __future__ import annotations

import sys

from pake.errors import PakeError
from pake_cli import artifacts_cmd, dataset_cmd, hlc_cmd, knf_cmd, llc_cmd  # noqa: F401  (each module registers its commands)
from pake_cli.app import app, err


def main() -> None:
    """Console entry point: PakeError → one line on stderr, exit 1; Ctrl-C → a resume hint, exit 130."""
    try:
        app()
    except PakeError as exc:
        err.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        _interrupted()
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 130:  # typer turns Ctrl-C inside a command into a silent exit 130
            _interrupted()
        raise


def _interrupted() -> None:
    err.print("interrupted: partial work is kept; rerun the same command to resume", soft_wrap=True)


if __name__ == "__main__":
    main()
