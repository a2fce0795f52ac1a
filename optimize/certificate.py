"""The certified optimum solved in a process of its own while a study runs.

It depends on the study's settings alone, not on its runs (optimize.reduced), so it need not
wait for them: :class:`SolvedAside` starts a process that solves it on the machine's other core
(or beside the workers) and hands the Reference back through a pipe. This module imports
nothing heavy: the process imports optimize.reduced (and scipy) itself, this one never has to.
"""
from __future__ import annotations


def solve(connection, arguments: tuple) -> None:
    """optimize.reduced.certified_reference(*arguments) sent through ``connection``: the entry
    point of the process; it dies with its parent."""
    from .execution.orphans import exit_with_parent
    from .reduced import certified_reference

    exit_with_parent()
    connection.send(certified_reference(*arguments))
    connection.close()


class SolvedAside:
    """optimize.reduced.certified_reference(*arguments) in a process started like a worker:
    spawned (it inherits no open file, so not the lock on the output directory), SIGINT ignored
    (the command handles Ctrl-C and stops it), one BLAS thread as this process would limit it, and
    it dies with this process.
    ``result()`` is its Reference or note, or None if it could not run or failed: the caller then
    solves it itself, so nothing depends on the process but the time."""

    def __init__(self, arguments: tuple):
        from .execution.local import _WorkerContext

        context = _WorkerContext()
        self._receiver, sender = context.Pipe(duplex=False)
        self._child = context.Process(target=solve, args=(sender, arguments), daemon=True)
        # the BLAS threads as in this process (limited to one inside certified_reference): a
        # process whose OpenBLAS starts with one thread can round D* differently in the last bits
        try:
            self._child.start()
        except OSError:
            self._child = None
        finally:
            sender.close()

    def result(self):
        """The Reference or note, once the process has sent it (None if it could not)."""
        if self._child is None:
            return None
        try:
            value = self._receiver.recv()
        except (EOFError, OSError):
            value = None
        self._child.join()
        return value if self._child.exitcode == 0 else None

    def close(self) -> None:
        """Stop the process if it still runs (the study stopped before it was needed)."""
        self._receiver.close()
        if self._child is not None:
            if self._child.is_alive():
                self._child.terminate()
            self._child.join()
