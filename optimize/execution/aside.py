"""Work done in a forked child beside this process, on the machine's other core: the study's
figures (report.write_outputs) and its certified optimum (workflow.execute), each seconds of
single-threaded Python whose inputs this process already holds.

A child is forked only where that is safe: on a platform with fork and while this process has
no other thread (whose locks the child could inherit held); otherwise :func:`start` returns
None and the caller does the work itself. The fork happens with Ctrl-C and SIGTERM held back
(interrupts.held): fork's callbacks run Python in this process, and an interrupt raised there
would be dropped. One that arrives meanwhile is raised once the child exists, and the caller
then stops it (:meth:`Aside.stop`).

The child takes no part in an interrupt: it ignores Ctrl-C (which reaches the whole process
group) and SIGTERM, so that it never prints (the command's one line is the parent's) and never
half-handles one. The parent stops it when it is interrupted, and the kernel when the parent
dies (killed with SIGKILL, as the workers are: optimize/execution/orphans.py).
"""
from __future__ import annotations

import multiprocessing
import signal
import threading
from pathlib import Path
from typing import Any

from .. import interrupts


class Aside:
    """``function(*arguments)`` running in a forked child; with ``returns``, its return value
    comes back (pickled) through a pipe."""

    def __init__(self, process, receiver=None):
        self.process = process
        self._receiver = receiver

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def exitcode(self) -> int | None:
        return self.process.exitcode

    def join(self) -> None:
        self.process.join()

    def result(self) -> tuple[bool, Any]:
        """``(True, value)`` once the child returned ``value``; ``(False, None)`` if it failed or
        died (the caller then computes the value itself)."""
        try:
            value = self._receiver.recv()  # before join: a large value would fill the pipe
        except (EOFError, OSError):
            value = _FAILED
        finally:
            self._receiver.close()
        self.process.join()
        if value is _FAILED or isinstance(value, _Failure) or self.process.exitcode != 0:
            return False, None
        return True, value

    def stop(self, targets=()) -> None:
        """End the child at once and remove what it was writing: the temporary files of the
        atomic writes of ``targets`` it may have been in the middle of (``.NAME.*.tmp``, see
        optimize/io.py). Its finished files are whole (written atomically) and stay."""
        self.process.kill()
        self.process.join()
        if self._receiver is not None:
            self._receiver.close()
        for target in targets:
            target = Path(target)
            for temporary in target.parent.glob(f".{target.name}.*.tmp"):
                temporary.unlink(missing_ok=True)


class _Failure:
    """What the child sends when the function raised: the parent computes the value itself."""


_FAILED = object()


def start(function, *arguments, returns: bool = False) -> Aside | None:
    """``function(*arguments)`` started in a forked child, or None where that is not safe (see
    the module's docstring)."""
    if "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() > 1:
        return None
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False) if returns else (None, None)
    process = context.Process(target=_run_in_child, args=(sender, function, *arguments), daemon=True)
    child = Aside(process, receiver)
    try:
        with interrupts.held():
            process.start()
    except BaseException:
        if process.pid is not None:
            child.stop()
        raise
    finally:
        if sender is not None:
            sender.close()  # the child's copy is the pipe's only writer: EOF when it dies
    return child


def _run_in_child(sender, function, *arguments) -> None:
    from .orphans import exit_with_parent

    for signum in interrupts.SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    exit_with_parent()
    interrupts.release()  # the block the fork was made under (a pending signal is discarded: ignored)
    if sender is None:
        function(*arguments)
        return
    try:
        value = function(*arguments)
    except Exception:
        sender.send(_Failure())
        raise
    sender.send(value)
