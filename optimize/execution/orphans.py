"""Worker processes that do not outlive the process that started them.

A worker killed with its parent (SIGTERM, SIGKILL, the OOM killer) would otherwise keep running
its task, keep the caller's stdout and stderr open (a caller that reads them to the end hangs)
and keep multiprocessing's resource tracker alive through the pipe they share with it.
"""
from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def exit_with_parent() -> None:
    """Make this (spawned) process end as soon as its parent does.

    Linux: the kernel sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``), also while
    this process is inside a long native call. The signal follows the parent *thread* that started
    this process: the worker pool is started from the parent's main thread, which lives as long
    as the parent. Elsewhere a daemon thread waits on the parent's sentinel (a pipe the parent
    holds open for its life) and exits when it closes. If the parent died before either was in
    place, this process is already an orphan and exits at once.
    """
    parent = multiprocessing.parent_process()
    expected = parent.pid if parent is not None else os.getppid()
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != expected:
        os._exit(1)
    if not armed and parent is not None:
        threading.Thread(target=_exit_when_closed, args=(parent.sentinel,), name="parent-watch", daemon=True).start()


def _exit_when_closed(sentinel: int) -> None:
    from multiprocessing.connection import wait

    wait([sentinel])
    os._exit(1)
