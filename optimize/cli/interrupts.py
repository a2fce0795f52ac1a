"""Ctrl-C and SIGTERM end a command the same way: an exception that unwinds it (so that worker
processes are stopped and temporary files removed on the way out), one line, exit status
128 + the signal's number (130, 143).

This module imports nothing heavy: :func:`install` runs before the first import of numpy,
scipy or fmpy, so a Ctrl-C during start-up is as quiet as one during the study.
"""
from __future__ import annotations

import signal

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A command stopped by a signal (a KeyboardInterrupt, so everything that cleans up after
    Ctrl-C cleans up after SIGTERM too)."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.signum = signum


def exit_status(error: BaseException) -> int:
    """128 + the signal's number (a plain KeyboardInterrupt is SIGINT's)."""
    return 128 + int(getattr(error, "signum", signal.SIGINT))


def verb(error: BaseException) -> str:
    return "terminated" if getattr(error, "signum", signal.SIGINT) == signal.SIGTERM else "interrupted"


def _stop(signum, frame) -> None:
    # Only the first signal unwinds the command: while it cleans up (workers stopped, temporary
    # files removed, the directory lock released) a second Ctrl-C or SIGTERM would cut that
    # short and print a traceback from inside the cleanup. kill -9 still ends it at once.
    for other in SIGNALS:
        signal.signal(other, signal.SIG_IGN)
    raise Interrupted(signum)


def install() -> None:
    """Ctrl-C and SIGTERM raise :class:`Interrupted` in the main thread."""
    for signum in SIGNALS:
        signal.signal(signum, _stop)


def ignore() -> None:
    """Ctrl-C and SIGTERM are ignored from here on (the command has finished)."""
    for signum in SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
