"""The processes a command leaves behind, read from /proc (Linux): for the signal and orphan tests
(tests/test_faults.py) and the interrupt bench (bench/interrupts.py), which both check that an
interrupted command leaves no process behind."""
from __future__ import annotations

import os


def children(pid: int) -> set[int]:
    found = set()
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as handle:
                found.update(int(p) for p in handle.read().split())
    except OSError:
        pass
    return found


def descendants(pid: int) -> set[int]:
    found, todo = set(), [pid]
    while todo:
        for child in children(todo.pop()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def alive(pid: int) -> bool:
    """Running and not a zombie (an orphan's zombie is reaped by init, not by us)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def survivors(family: set[int], grace_s: float) -> list[int]:
    """The processes of ``family`` still alive after up to ``grace_s`` seconds (a resource tracker
    ends a moment after its last client), each then killed so that nothing outlives the check."""
    import signal
    import time

    end = time.monotonic() + grace_s
    while time.monotonic() < end and any(alive(p) for p in family):
        time.sleep(0.05)
    left = sorted(p for p in family if alive(p))
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    return left
