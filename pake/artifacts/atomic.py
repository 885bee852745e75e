"""Crash-safe replacement of a directory or a file: how every stage puts finished work in place.

POSIX ``rename`` replaces a file in one step, but a directory only when the target is empty,
so a directory is swapped with two renames: the old one aside, then the new one in. The aside
has a fixed name (:func:`aside_path`), so that :func:`recover_dir` can undo a crash between the
two. Used by the artifact store's commit (pake/artifacts/store.py), the install of a shipped
artifact (stages/common.py), the PPO checkpoint (pake/rl/callbacks.py) and the HLC stage's
policy directories (stages/train_hlc.py); files by safetensors bundles (pake/safe_io.py),
state files, shard markers (pake/dataset/store.py), stamps, ``deploy.json`` and videos.

Nothing here calls fsync: the guarantees hold for a process that is killed, not for a power cut.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


def aside_path(final: Path) -> Path:
    """Where :func:`swap_dir` keeps ``final``'s old content during a swap. Hidden: the store's
    listings skip names that start with a dot, so it is never taken for an artifact."""
    return final.with_name(f".{final.name}.old")


def recover_dir(final: Path) -> None:
    """Undo what a crash inside :func:`swap_dir` left behind: with ``final`` missing, its old
    content (complete: only a whole ``final`` is ever moved aside) is renamed back; next to a
    ``final`` that is in place, the aside is stale and removed."""
    aside = aside_path(final)
    if not aside.is_dir():
        return
    if final.exists():
        shutil.rmtree(aside, ignore_errors=True)
    else:
        os.replace(aside, final)


def swap_dir(new: Path, final: Path) -> None:
    """Put the finished directory ``new`` at ``final`` (same file system), replacing what is there.

    A crash at any point leaves ``final`` with its complete old content or the complete new
    content. The one exception is the moment between the two renames: then ``final`` is absent
    and its old content sits complete at :func:`aside_path`, and :func:`recover_dir` (which every
    swap runs first, and which a reader resuming after a crash runs) puts it back. Besides the
    caller's own ``new`` (still there if the crash came before it was moved in, for the next run
    to reuse or clean), at most one directory is left over: the aside, which the next swap or
    :func:`recover_dir` removes or restores. An exception raised in here (rather than a kill) is
    undone at once: ``final`` holds the old content again and ``new`` is where it was.
    """
    recover_dir(final)
    aside = aside_path(final)
    moved = final.exists()
    if moved:
        os.replace(final, aside)
    try:
        os.replace(new, final)
    except BaseException:
        if moved:
            os.replace(aside, final)
        raise
    if moved:
        shutil.rmtree(aside, ignore_errors=True)


def remove_dir(final: Path) -> None:
    """Remove ``final`` and any aside a crashed swap left of it, so that neither a later
    :func:`recover_dir` brings the old content back nor a commit hashes it into an artifact."""
    shutil.rmtree(aside_path(final), ignore_errors=True)
    shutil.rmtree(final, ignore_errors=True)


@contextmanager
def atomic_path(path: Path, suffix: str = "") -> Iterator[Path]:
    """A temporary name next to ``path`` for a writer that wants a file name (safetensors,
    imageio). Renamed over ``path`` when the block ends, removed when it raises: ``path`` holds
    its old content or the whole new one, never a torn one. A kill mid-write leaves at most the
    hidden ``.<name>.tmp<pid><suffix>``; ``suffix`` ends that name (imageio picks the format by it)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with suppress(OSError):  # never mask the writer's own error
            tmp.unlink(missing_ok=True)


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old or the new content, never a torn one."""
    with atomic_path(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
