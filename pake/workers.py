"""Worker pools whose workers leave Ctrl-C to their parent and die with it.

A terminal's Ctrl-C reaches every process of the foreground group: pool workers that take it
each print a KeyboardInterrupt traceback (dozens of lines for one key press), while the parent,
which alone knows what to report, is the one that must stop. Workers therefore ignore SIGINT;
the parent's pool context terminates them. On Linux a worker also asks the kernel for SIGTERM
when its parent dies, so a killed parent leaves no orphan computing on.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
from multiprocessing.pool import Pool

_PR_SET_PDEATHSIG = 1  # prctl option (linux/prctl.h)


def context() -> mp.context.ForkContext | mp.context.SpawnContext:
    """fork on Linux (workers start at once, imports inherited), spawn elsewhere."""
    return mp.get_context("fork") if sys.platform == "linux" else mp.get_context("spawn")


def worker_init() -> None:
    """Ignore Ctrl-C (the parent handles it) and die with the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform == "linux":
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        except (OSError, AttributeError):  # no prctl in this libc: the pool's terminate() still applies
            return
        parent = mp.parent_process()
        if parent is not None and os.getppid() != parent.pid:  # the parent died before prctl took effect
            os._exit(1)


def worker_pool(processes: int) -> Pool:
    """A pool of ``processes`` workers set up by :func:`worker_init`; use it as a context manager,
    whose exit terminates the workers, on an exception (Ctrl-C in the parent) too."""
    return context().Pool(processes, initializer=worker_init)
