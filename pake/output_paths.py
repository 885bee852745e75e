"""Output locations (``--out``, ``--stamp``) checked before any work starts, so that an hour of
computing does not end in a traceback about a directory that cannot be written.

The check creates nothing: a failed command leaves no empty output directory behind. It finds the
nearest existing ancestor of the path and asks whether a directory can be made or written there.
"""

from __future__ import annotations

import os
from pathlib import Path

from pake.errors import PakeError


def check_writable_dir(path: Path, flag: str, given: Path | None = None) -> None:
    """``path`` is, or can be created as, a directory this process can write into (``given``:
    the path the user named, when ``path`` is its directory)."""
    path = Path(path)
    given = path if given is None else given
    if path.exists() and not path.is_dir():
        raise PakeError(f"{flag} {given}: {path} exists and is not a directory")
    existing = path
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise PakeError(f"{flag} {given}: {existing} is not a directory, nothing can be created below it")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PakeError(f"{flag} {given}: {existing} is not writable")


def check_writable_file(path: Path, flag: str) -> None:
    """``path`` can be written as a file (its directory can be made or written, it is no directory)."""
    path = Path(path)
    if path.is_dir():
        raise PakeError(f"{flag} {path}: is a directory, expected a file path")
    if path.exists() and not os.access(path, os.W_OK):
        raise PakeError(f"{flag} {path}: is not writable")
    check_writable_dir(path.parent, flag, given=path)
