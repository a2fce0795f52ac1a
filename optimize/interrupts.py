"""Ctrl-C and SIGTERM end a command the same way: an exception that unwinds it (so that worker
processes are stopped and temporary files removed on the way out), one line, exit status
128 + the signal's number (130, 143).

This module imports nothing heavy: :func:`install` runs before the first import of numpy,
scipy or fmpy, so a Ctrl-C during start-up is as quiet as one during the study.
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading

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


_state = {"first": None, "reported": False, "held": 0}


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
    if _state["held"]:
        return  # raised when the held section ends (held)
    # the outermost frame of model code on the stack (the model imports, calls numpy, logs...)
    outermost, here = None, frame
    while here is not None:
        if _inside_model(here):
            outermost = here
        here = here.f_back
    if outermost is None or outermost.f_back is None:
        raise Interrupted(_state["first"])
    _raise_on_return_to(outermost.f_back)


# Python code that C calls while the FMU runs in this process: the model itself (run by the FMU's
# binary, which turns an exception into fmi2Error) and the logger callback (ctypes prints an
# exception raised in a callback and drops it). An interrupt that lands there is raised in the
# first frame outside, when it next runs a line.
# (The physics package alone is not the FMU: this process imports it for the certified optimum.)
MODEL_MODULES = ("EngineMount", "pythonfmu")
CALLBACKS = {("optimize.fmu.driver", "logger")}


def _inside_model(frame) -> bool:
    module = frame.f_globals.get("__name__", "")
    return (module.split(".")[0] in MODEL_MODULES or (module, frame.f_code.co_name) in CALLBACKS
            or "/resources/" in frame.f_code.co_filename.replace("\\", "/"))


def _raise_on_return_to(outer) -> None:
    def local(traced, event, arg):
        if traced is outer and event in ("line", "return", "exception"):
            sys.settrace(None)
            outer.f_trace = None
            raise Interrupted(_state["first"])
        return local

    outer.f_trace = local
    outer.f_trace_lines = True
    sys.settrace(lambda traced, event, arg: None)  # tracing on; frames other than ``outer`` untraced


def reported() -> None:
    """The command has said it was interrupted (one line): signals from now on are ignored."""
    _state["reported"] = True


def pending() -> int | None:
    """The signal that has arrived and the command has not reported yet (None: none)."""
    return None if _state["reported"] else _state["first"]


def check() -> None:
    """Raise the interrupt again if a signal has arrived and the command has not reported it.

    The handler raises at whatever Python line runs when the signal arrives, and that line can
    be Python called by C code that drops the exception or turns it into another: fork's
    callbacks and weakref callbacks print it and go on, pybind11 turns it into an ImportError
    while a module initialises (which an optional import then catches) or a ValueError inside
    matplotlib's renderer, ``PyObject_HasAttr`` clears it. The signal itself is never forgotten:
    a study calls this at every round and before every write, so a dropped interrupt stops it
    there, before anything is saved after the signal."""
    if not _state["reported"] and _state["first"] is not None:
        raise Interrupted(_state["first"])


@contextlib.contextmanager
def held(signals=SIGNALS):
    """Ctrl-C and SIGTERM held back while a child process is made, and raised when it exists.

    Python-level: the handler only records a signal meanwhile (also one the kernel delivers to
    another thread), so nothing is raised inside fork's callbacks (which drop it) or between
    the spawn of a worker and the hand-over of its start-up data. Kernel-level, in the main
    thread: the signals are blocked (not ignored: one that arrives stays pending and is
    delivered when the block ends), and a child inherits the block, across exec too, until it
    has its own dispositions (:func:`release`)."""
    if threading.current_thread() is not threading.main_thread():  # handlers run in the main thread only
        yield
        return
    before = None
    _state["held"] += 1
    try:
        if hasattr(signal, "pthread_sigmask"):
            before = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
        yield
    finally:
        if before is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)  # a pending signal is handled (recorded) here
        _state["held"] -= 1
    check()


def release(signals=SIGNALS) -> None:
    """End the block a child process inherited from :func:`held` (its dispositions set)."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, signals)


def install() -> None:
    """Ctrl-C and SIGTERM raise :class:`Interrupted` in the main thread."""
    for signum in SIGNALS:
        signal.signal(signum, _stop)


def ignore() -> None:
    """Ctrl-C and SIGTERM are ignored from here on (the command has finished)."""
    for signum in SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
