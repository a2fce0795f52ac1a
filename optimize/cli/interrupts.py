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


_state = {"first": None, "reported": False}


def _stop(signum, frame) -> None:
    # Until the command has reported the interrupt, every signal raises again, as the first one:
    # the FMU's binary catches a KeyboardInterrupt raised inside the model, ends that call with
    # fmi2Error and re-arms it (PyErr_SetInterrupt, which runs this handler as for SIGINT), so
    # the interrupt must not be lost there, and a SIGTERM must stay a SIGTERM. Once reported,
    # further signals are ignored: they could only cut the last clean-up short and print from it.
    if _state["reported"]:
        return
    if _state["first"] is None:
        _state["first"] = signum
    raise Interrupted(_state["first"])


def reported() -> None:
    """The command has said it was interrupted (one line): signals from now on are ignored."""
    _state["reported"] = True


def install() -> None:
    """Ctrl-C and SIGTERM raise :class:`Interrupted` in the main thread."""
    for signum in SIGNALS:
        signal.signal(signum, _stop)


def ignore() -> None:
    """Ctrl-C and SIGTERM are ignored from here on (the command has finished)."""
    for signum in SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
