"""Work done in a forked child beside this process, on the machine's other core: the study's
figures (report.write_outputs) and its certified optimum (workflow.execute), each seconds of
single-threaded Python whose inputs this process already holds.

A child is forked only where that is safe: on a platform with fork and while this process has
no other thread (whose locks the child could inherit held); otherwise :func:`start` and
:func:`helper` return None and the caller does the work itself. The fork happens with Ctrl-C
and SIGTERM held back (interrupts.held): fork's callbacks run Python in this process, and an
interrupt raised there would be dropped. One that arrives meanwhile is raised once the child
exists, and the caller then stops it (:meth:`Aside.stop`).

A child runs the jobs it is sent, one after another, and with ``returns`` sends each one's
value back: a *helper* (:func:`helper`) is forked early, does its first jobs (the certified
optimum; importing matplotlib) while this process runs the ACA, and is sent its last job when
its inputs exist (the figures), warm. A job that raises ends the child (its traceback on
stderr, as multiprocessing prints a target's); the caller then does that job itself.

The child takes no part in an interrupt: it ignores Ctrl-C (which reaches the whole process
group) and SIGTERM, so that it never prints (the command's one line is the parent's) and never
half-handles one. The parent stops it when it is interrupted, and the kernel when the parent
dies (killed with SIGKILL, as the workers are: optimize/execution/orphans.py).
"""
from __future__ import annotations

import atexit
import multiprocessing
import multiprocessing.util  # its exit handler registered before this module's (which then runs first)
import signal
import threading
import traceback
import weakref
from pathlib import Path
from typing import Any

from .. import interrupts

# Every child not yet joined. At exit multiprocessing terminates its daemon children with
# SIGTERM, which these ignore, and then waits for them: one the caller did not stop (a path that
# missed it) would keep the command from ending. This handler, registered after multiprocessing's
# (atexit runs last-registered first), kills them before.
_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _kill_live_children() -> None:
    for child in list(_LIVE):
        if child.exitcode is None:
            child.stop()


class Aside:
    """A forked child and the pipes to it: jobs go out, with ``returns`` their values come back."""

    def __init__(self, process, jobs, values=None):
        self.process = process
        self._jobs = jobs
        self._values = values
        self.jobs_sent = 0       # the next job's number (jobs are numbered from 0 as sent)
        self._received = 0       # values received so far: the values of jobs 0 .. _received - 1
        self._unread: dict = {}  # job number -> its value, received and not yet taken by result()
        self._taken: set = set()  # numbers of the jobs whose value result() has given

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def exitcode(self) -> int | None:
        return self.process.exitcode

    def submit(self, function, *arguments) -> bool:
        """Send ``function(*arguments)`` (picklable: a module-level function) as the next job;
        False if the child is gone (its job is then the caller's)."""
        try:
            self._jobs.send((function, arguments))  # pickled whole before anything is written
        except Exception:  # a closed pipe, the child died, or the job cannot be pickled
            return False
        self.jobs_sent += 1  # this job is number jobs_sent - 1
        return True

    def result(self, job: int | None = None) -> tuple[bool, Any]:
        """The value of job number ``job`` (default: the first whose value has not been taken),
        waited for: ``(True, value)``, or ``(False, None)`` if the job failed or the child died
        (the caller then does that job itself). Values of earlier jobs that arrive meanwhile are
        kept for their own call, so that two callers (the study's runs and its figures) can
        share one helper."""
        if job is None:
            job = next(k for k in range(self.jobs_sent + 1) if k not in self._taken)
        if job in self._taken:
            raise ValueError(f"the value of job {job} has been taken already")
        self._taken.add(job)
        while job not in self._unread:
            if not self._receive():
                return False, None
        value = self._unread.pop(job)
        return (False, None) if isinstance(value, _Failure) else (True, value)

    def ready(self, job: int) -> bool:
        """Job number ``job`` has ended (its value, or the child's end, is here): ``result(job)``
        will not wait."""
        try:
            while job >= self._received and self._values.poll():
                if not self._receive():
                    return True
        except (EOFError, OSError):
            return True
        return job < self._received

    def _receive(self) -> bool:
        """One more value from the child (False: the child is gone, or the pipe closed)."""
        try:
            value = self._values.recv()
        except (EOFError, OSError):
            return False
        self._unread[self._received] = value
        self._received += 1
        return True

    def finish(self) -> None:
        """No more jobs: the child ends after the ones sent."""
        try:
            self._jobs.send(None)
        except (OSError, ValueError):
            pass

    def join(self) -> None:
        self.process.join()

    def stop(self, targets=()) -> None:
        """End the child at once and remove what it was writing: the temporary files of the
        atomic writes of ``targets`` it may have been in the middle of (``.NAME.*.tmp``, see
        optimize/io.py). Its finished files are whole (written atomically) and stay."""
        self.process.kill()
        self.process.join()
        for pipe in (self._jobs, self._values):
            if pipe is not None:
                pipe.close()
        for target in targets:
            target = Path(target)
            for temporary in target.parent.glob(f".{target.name}.*.tmp"):
                temporary.unlink(missing_ok=True)


class _Failure:
    """What the child sends when a job raised."""


def helper(returns: bool = True) -> Aside | None:
    """A forked child waiting for jobs (:meth:`Aside.submit`), or None where forking is not safe."""
    if "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() > 1:
        return None
    context = multiprocessing.get_context("fork")
    jobs_out, jobs_in = context.Pipe(duplex=False)  # (receiving end, sending end)
    values_out, values_in = context.Pipe(duplex=False) if returns else (None, None)
    process = context.Process(target=_serve, args=(jobs_out, values_in), daemon=True)
    child = Aside(process, jobs_in, values_out)
    try:
        with interrupts.held():
            process.start()
            _LIVE.add(child)
    except BaseException:
        if process.pid is not None:
            child.stop()
        raise
    finally:  # the child holds the other ends: EOF on each side when the other is gone
        jobs_out.close()
        if values_in is not None:
            values_in.close()
    return child


def start(function, *arguments, returns: bool = False) -> Aside | None:
    """``function(*arguments)`` started in a forked child that ends after it, or None where
    that is not safe (see the module's docstring)."""
    child = helper(returns)
    if child is not None:
        child.submit(function, *arguments)
        child.finish()
    return child


def _serve(jobs, values) -> None:
    from .orphans import exit_with_parent

    for signum in interrupts.SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    exit_with_parent()
    interrupts.release()  # the block the fork was made under (a pending signal is discarded: ignored)
    while True:
        try:
            job = jobs.recv()
        except EOFError:  # the parent is gone or closed the pipe
            return
        if job is None:
            return
        function, arguments = job
        try:
            value = function(*arguments)
        except Exception:
            traceback.print_exc()
            if values is not None:
                values.send(_Failure())
            raise SystemExit(1) from None
        if values is not None:
            values.send(value)
