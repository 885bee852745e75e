"""``pake``: the PAKE pipeline from the command line.

Stages read input artifacts and write one versioned artifact each (the stage DAG: README.md#the-pipeline).
Errors in input are reported on one line with a non-zero exit.
"""

from __future__ import annotations

import errno
import sys

from pake.errors import PakeError
from pake_cli import (  # noqa: F401  (each module registers its commands)
    artifacts_cmd,
    case_study_cmd,
    dataset_cmd,
    deploy_cmd,
    hlc_cmd,
    knf_cmd,
    llc_cmd,
    umi_cmd,
)
from pake_cli.app import app, err


def main() -> None:
    """Console entry point: PakeError or a refused file operation → one line on stderr, exit 1;
    Ctrl-C → a resume hint, exit 130."""
    try:
        app()
    except PakeError as exc:
        _error(str(exc))
    except OSError as exc:  # the file system refused (disk full, permissions): one line naming the file
        _error(describe_os_error(exc))
    except KeyboardInterrupt:
        _interrupted()
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 130:  # typer turns Ctrl-C inside a command into a silent exit 130
            _interrupted()
        raise


def describe_os_error(exc: OSError) -> str:
    """``<file>: <reason>`` of a failed file operation (a worker's too: it re-raises here)."""
    where = exc.filename if exc.filename is not None else "a file operation"
    hint = " (disk full: free space, then rerun the command to resume)" if exc.errno == errno.ENOSPC else ""
    return f"{where}: {exc.strerror or exc}{hint}"


def _error(message: str) -> None:
    err.print(f"error: {' '.join(message.splitlines())}", markup=False, highlight=False, soft_wrap=True)
    sys.exit(1)


def _interrupted() -> None:
    err.print("interrupted: partial work is kept; rerun the same command to resume", soft_wrap=True)


if __name__ == "__main__":
    main()
