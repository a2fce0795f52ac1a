"""Evaluating designs on the FMU, in this process or in worker processes (two Backends).

:class:`InProcessBackend` holds one :class:`~optimize.fmu.driver.FMUDriver` in this process.
:class:`ProcessPoolBackend` has worker processes that each hold one for their life (created by
the pool's initialiser from an FMU extracted once by the parent), which evaluates a design at
every speed of the settings (:class:`optimize.execution.objective.DesignEvaluator`). Both are
subclasses of :class:`~.backend.MapBackend`: a batch's (design, speed) evaluations are cut into one
contiguous chunk per worker; ``submit``/``submit_group`` send whole ACA runs, whose ask/tell
then runs in the workers too (with fewer runs than workers, the runs' (design, speed)
evaluations are split instead). Results come back in order, so they do not depend on the number
of workers. A worker that dies is replaced and its chunk evaluated again (evaluation is
deterministic, so nothing changes). :func:`LocalEvaluator` picks one of the two.

A failed candidate is returned as NaN with the FMU's message beside it; it is never scored as
+inf. The optimiser treats NaN as "not an improvement" and the study records the message.
"""
from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

import fmpy
from threadpoolctl import threadpool_limits

from .. import interrupts
from ..aca import AntColonyOptimizer
from ..aca.constraints import Constraint
from ..fmu.description import DEFAULT_OBJECTIVE, DesignSpace, ModelInterface
from ..fmu.driver import FMUDriver
from ..io import extraction_directory, remove_extraction
from .backend import Future, MapBackend, run_task
from .generation import advance_runs, run_summary
from .objective import DesignEvaluator, OperatingPoint, operating_points
from .orphans import exit_with_parent

# Worker processes must not fight over the cores with BLAS threads, and single-threaded BLAS
# keeps results bit-identical between one process and several (this process is limited with
# threadpoolctl when it evaluates itself).
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "ENGINE_MOUNT_FMU_QUIET": "1"}
MAX_POOL_REBUILDS = 3


@dataclass(frozen=True)
class EvaluationSettings:
    """Everything a worker needs to evaluate designs (picklable)."""

    fmu: str
    horizon: float                          # simulated time per evaluation [s] (at each speed unless horizons)
    fixed: Mapping[str, Any] = field(default_factory=dict)
    unzip_directory: str | None = None
    objective: str = DEFAULT_OBJECTIVE      # the peak output minimised (worst case over the speeds)
    speeds: tuple[float, ...] = ()          # start values of omega [rad/s]; () = the start speed of fixed / the FMU
    horizons: tuple[float, ...] = ()        # simulated time at each speed [s]; () = horizon at each
    design_space: tuple[str, ...] | None = None  # the design-space groups (None: the FMU's default)
    interface: ModelInterface | None = None  # the FMU's model description, read once and handed down
    constraints: tuple[Constraint, ...] = ()  # on FMU outputs, by Deb's feasibility rules (optimize.aca.constraints)
    design: DesignSpace | None = None       # the design variables set per design; None = the FMU's declared ones

    @property
    def points(self) -> tuple[OperatingPoint, ...]:
        return operating_points(self.speeds, self.horizons, self.horizon)

    def model_interface(self) -> ModelInterface:
        """The model description handed down, else the FMU's, read with this design space."""
        return self.interface or ModelInterface.read(self.fmu, self.design_space)


def design_evaluator(settings: EvaluationSettings, instance_name: str = "evaluator") -> DesignEvaluator:
    """One FMU driver, set up once, for every design and speed of these settings."""
    interface = settings.model_interface()
    if settings.design is not None:  # another design space (the mount rates, --vary): its names are set per design
        interface = dataclasses.replace(interface, design=settings.design)
    driver = FMUDriver(settings.fmu, settings.fixed, instance_name=instance_name,
                       unzip_directory=settings.unzip_directory, interface=interface)
    return DesignEvaluator(driver, settings.points, settings.objective, settings.constraints)


_WORKER: dict[str, Any] = {}


def _worker_start(settings: EvaluationSettings) -> None:
    # Ctrl-C reaches the whole process group: the parent handles it and shuts the pool down, so a
    # worker finishes its task quietly instead of dying with a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    interrupts.release((signal.SIGINT,))  # held since the spawn (a pending one is discarded: ignored)
    exit_with_parent()
    os.environ.update(SINGLE_THREAD_ENV)
    _WORKER["evaluator"] = design_evaluator(settings, instance_name=f"worker-{os.getpid()}")


def _worker_task(task: str, chunk):
    return run_task(_WORKER["evaluator"], task, chunk)


class ResidentRuns:
    """The optimisers of the runs one process advances for a study, kept between its tasks (a
    worker's, a helper's, or this process's share of a study's runs)."""

    def __init__(self):
        self.token: str | None = None
        self.held: dict = {}  # run key -> (its state JSON as last returned, its optimiser)

    def advance(self, evaluator, token: str, runs: list[tuple], budget_s: float) -> tuple[list, int]:
        """Advance ``runs`` ((key, state JSON) pairs) for about ``budget_s`` (see advance_runs):
        an optimiser is rebuilt from its state only if it is not held here in exactly that state
        (the first task, a run another process advanced, a worker that replaced a dead one), so
        the results never depend on where a task ran. Returns the runs' Advanced without the
        optimisers, and how many were rebuilt."""
        if self.token != token:  # another study: its runs are no longer wanted
            self.held.clear()
            self.token = token
        optimizers, rebuilt = [], 0
        for key, state in runs:
            kept = self.held.get(key)
            if kept is not None and kept[0] == state:
                optimizers.append(kept[1])
            else:
                optimizers.append(AntColonyOptimizer.from_state_dict(json.loads(state)))
                rebuilt += 1
        advanced = advance_runs(optimizers, evaluator.evaluate, evaluator.describe, generations=sys.maxsize,
                                budget_s=budget_s)
        for (key, _), optimizer, result in zip(runs, optimizers, advanced):
            if result.stopped:
                self.held.pop(key, None)
            else:
                self.held[key] = (result.state_json, optimizer)
        return [result._replace(optimizer=None, summary=run_summary(optimizer))
                for optimizer, result in zip(optimizers, advanced)], rebuilt


def _worker_resident(token: str, runs: list[tuple], budget_s: float) -> tuple[list, int]:
    """A worker's task: ``runs`` advanced by the optimisers it keeps (ResidentRuns.advance)."""
    return _WORKER.setdefault("resident", ResidentRuns()).advance(_WORKER["evaluator"], token, runs, budget_s)


def _helper_resident(settings: EvaluationSettings, token: str, runs: list[tuple], budget_s: float) -> tuple[list, int]:
    """A study helper's task (optimize.execution.aside.helper, forked before the FMU was loaded
    anywhere): as a worker's, with the FMU loaded here on the first one, under one BLAS thread."""
    if "evaluator" not in _WORKER:
        os.environ.update(SINGLE_THREAD_ENV)
        _WORKER["blas"] = threadpool_limits(limits=1, user_api="blas")
        _WORKER["evaluator"] = design_evaluator(settings, instance_name=f"helper-{os.getpid()}")
    return _worker_resident(token, runs, budget_s)


def _worker_pid(hold: float) -> int:
    time.sleep(hold)  # keeps this worker busy so that the pool starts the next one
    return os.getpid()


class _WorkerExecutor(ProcessPoolExecutor):
    """A process pool whose workers take no SIGINT from their first instruction, and whose
    parent loses no signal while it starts one.

    Each worker is spawned, and entered in the pool's table, with the signals held
    (interrupts.held): SIGINT is blocked in this thread for the fork and exec (a blocked signal
    stays blocked across exec), so a Ctrl-C while a worker still imports numpy and the FMU cannot
    print its traceback, and _worker_start then ignores it and ends the block. In the parent a
    signal meanwhile is kept and raised once the worker is in the table, where shutting the pool
    down stops it. (Ignoring SIGINT for the instant instead, as before, lost a Ctrl-C then; one
    raised before the worker was in the table left a process nobody stopped.)"""

    def _spawn_process(self):
        with interrupts.held((signal.SIGINT,)):
            super()._spawn_process()


class WorkerPool:
    """The worker processes of a LocalEvaluator: started on first use (all at once, not
    mid-study), replaced when one dies. Several PoolTasks may share it: the first to see the broken
    executor replaces it, the others resubmit to the new one."""

    def __init__(self, workers: int, settings: EvaluationSettings):
        self.workers, self.settings = workers, settings
        self._executor: ProcessPoolExecutor | None = None
        self.rebuilds = 0

    def executor(self) -> ProcessPoolExecutor:
        if self._executor is None:
            saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
            os.environ.update(SINGLE_THREAD_ENV)  # inherited by the spawned workers before numpy loads
            try:
                # kept before the workers start, so that shutdown() stops them after a Ctrl-C
                self._executor = _WorkerExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_worker_start, initargs=(self.settings,))
                list(self._executor.map(_worker_pid, [0.2] * self.workers))
            finally:
                for key, value in saved.items():
                    if value is None:
                        os.environ.pop(key, None)
                    else:
                        os.environ[key] = value
        return self._executor

    def replace(self, broken: ProcessPoolExecutor) -> None:
        """Drop ``broken`` (if it is still the current executor); the next use starts new workers."""
        if self._executor is broken:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
            self.rebuilds += 1

    def pids(self) -> list[int]:
        return [p.pid for p in self.executor()._processes.values()]  # noqa: SLF001 - no public accessor

    def shutdown(self, wait: bool = True) -> None:
        """Stop the workers: after their running tasks (``wait``), or at once, as after Ctrl-C,
        SIGTERM or an error, where the results no longer matter and waiting would keep the
        command alive for as long as a worker takes to start (seconds of imports) or to finish
        its group of runs. A worker holds nothing to clean up (the FMU's extraction is this
        process's), so it is terminated and reaped here, before this process goes on."""
        executor, self._executor = self._executor, None
        if executor is None:
            return
        if wait:
            executor.shutdown(wait=True, cancel_futures=True)
            return
        # kept before shutdown(wait=False), which drops the executor's references to them
        workers = list(executor._processes.values())  # noqa: SLF001 - no public accessor
        manager = executor._executor_manager_thread  # noqa: SLF001 - as above
        result_queue = executor._result_queue  # noqa: SLF001 - as above
        executor.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join()
        # A worker killed while it wrote a result leaves half a message in the result pipe: the
        # executor's manager thread then waits in recv for the rest, for ever (this process holds
        # the pipe's writing end too), and the interpreter's exit waits for that thread (seen: a
        # Ctrl-C'd two-worker study printed its line and never ended, about 1 in 60). With every
        # writer closed, recv ends with EOF, the thread takes the pool for broken and ends.
        if result_queue is not None:
            result_queue._writer.close()  # noqa: SLF001
        if manager is not None:
            manager.join()


class _LocalBackend(MapBackend):
    """What both local backends share: the FMU extracted once into a directory of their own
    and its model description read once."""

    def __init__(self, settings: EvaluationSettings, workers: int):
        if workers < 1:
            raise ValueError(f"--workers = {workers}: must be >= 1")
        self.workers = workers
        self._directory = extraction_directory()
        try:
            interface = settings.model_interface()
            fmpy.extract(settings.fmu, self._directory)  # once, shared read-only by every worker
        except BaseException:
            remove_extraction(self._directory)
            raise
        self.settings = dataclasses.replace(settings, fixed=dict(settings.fixed), unzip_directory=self._directory,
                                            interface=interface)
        self.points = len(self.settings.points)
        self.peak_names = interface.peak_outputs()

    resident_rebuilds = 0  # optimisers rebuilt from their states where a resident task ran (submit_resident)

    def _count_rebuilt(self, result: tuple[list, int]) -> list:
        """A resident task's runs (ResidentRuns.advance), its rebuilds counted."""
        advanced, rebuilt = result
        self.resident_rebuilds += rebuilt
        return advanced

    def close(self) -> None:
        remove_extraction(self._directory)


class InProcessBackend(_LocalBackend):
    """One FMU driver in this process, under one BLAS thread (as in a worker: the arithmetic is
    the same whatever the number of workers). The FMU's messages are captured through its
    logger, so its copy on stderr is off while the backend lives."""

    def __init__(self, settings: EvaluationSettings):
        super().__init__(settings, workers=1)
        self._quiet_before = os.environ.get("ENGINE_MOUNT_FMU_QUIET")
        os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
        self._blas_limit = threadpool_limits(limits=1, user_api="blas")
        self._evaluator: DesignEvaluator | None = None
        try:
            self._evaluator = design_evaluator(self.settings)
        except BaseException:
            self.close()
            raise

    pool_rebuilds = 0

    def worker_pids(self) -> list[int]:
        return []

    def _map(self, task: str, chunks: list) -> Future:
        """Done here and now (as the generations of a study without workers are)."""
        return Future.done([run_task(self._evaluator, task, chunk, serialise=False) for chunk in chunks])

    def close(self) -> None:
        if self._evaluator is not None:
            self._evaluator.close()
            self._evaluator = None
        if self._blas_limit is not None:
            self._blas_limit.restore_original_limits()
            self._blas_limit = None
            if self._quiet_before is None:
                os.environ.pop("ENGINE_MOUNT_FMU_QUIET", None)
            else:
                os.environ["ENGINE_MOUNT_FMU_QUIET"] = self._quiet_before
        super().close()


class _RunsTask(Future):
    """A group of runs to advance (HelpedBackend): done here when its result is asked for,
    unless it was sent to the helper first (``job``: its job number there)."""

    def __init__(self, backend: HelpedBackend, token: str, runs: list, budget_s: float):
        super().__init__(lambda: backend._finish(self))
        self.token, self.runs, self.budget_s = token, runs, budget_s
        self.helper = None
        self.job: int | None = None


class HelpedBackend(InProcessBackend):
    """This process and a study's helper (a child forked before the FMU was loaded anywhere:
    optimize.execution.aside.helper) advance the runs side by side, on two cores.

    The study cuts its runs into two groups, one per process as for a pool's workers, and hands
    out one task per group (advance it for about CHECKPOINT_INTERVAL_S). While the helper still
    does its earlier jobs (matplotlib's import), this process advances both groups in turn; once
    it is idle and both wait, the helper is sent one (the group it did last, whose optimisers it
    holds) and this process does the other meanwhile (:meth:`next_completed`). A task's states
    travel with it: a group can change hands, and the results are those of any other backend. If
    the helper fails or dies, its task and every later one are done here."""

    resident = True
    resident_groups = 2
    parts = 1  # a batch's evaluations are this process's

    def __init__(self, settings: EvaluationSettings, helper):
        super().__init__(settings)
        self.workers = 2
        self._helper = helper
        self._helper_task: _RunsTask | None = None
        self._helper_group = None  # the key of the first run of the group the helper did last
        self._here = ResidentRuns()
        self.helper_tasks = 0  # tasks the helper did

    def submit_resident(self, token: str, runs, budget_s: float) -> Future:
        return _RunsTask(self, token, list(runs), budget_s)

    def next_completed(self, in_flight: Mapping[Future, Any]) -> Future:
        """The helper's task if it has ended; else, with the helper given a waiting task if it
        is free and another waits, a waiting task (done here now); else the helper's, waited for."""
        sent = self._helper_task
        if sent is not None and sent in in_flight and sent.helper.ready(sent.job):
            return sent
        waiting = [task for task in in_flight if task.job is None]
        if len(waiting) >= 2 and self._helper_task is None:
            # the group it did last, if it waits: the helper holds its optimisers (nothing rebuilt)
            task = next((t for t in waiting if t.runs[0][0] == self._helper_group), waiting[-1])
            if self._send(task):
                waiting.remove(task)
        return waiting[0] if waiting else next(task for task in in_flight if task.job is not None)

    def _send(self, task: _RunsTask) -> bool:
        helper = self._helper
        # not while it still does its earlier jobs (matplotlib's import): the task would wait
        # there, its group with it, and the study's first checkpoint (at the first round every
        # group has done) would wait for the helper
        if helper is None or (helper.jobs_sent and not helper.ready(helper.jobs_sent - 1)):
            return False
        if not helper.submit(_helper_resident, self.settings, task.token, task.runs, task.budget_s):
            self._helper = None  # gone: everything is done here from now on
            return False
        task.helper, task.job, self._helper_task = helper, helper.jobs_sent - 1, task
        self._helper_group = task.runs[0][0]
        return True

    def _finish(self, task: _RunsTask) -> list:
        if task.job is not None:
            ok, value = task.helper.result(task.job)
            self._helper_task = None
            if ok:
                self.helper_tasks += 1
                return self._count_rebuilt(value)
            self._helper = None  # the job failed or the helper died: its task is done here, and the later ones
        return self._count_rebuilt(self._here.advance(self._evaluator, task.token, task.runs, task.budget_s))


class ProcessPoolBackend(_LocalBackend):
    """``workers`` processes, each holding one FMU driver for its life."""

    overlaps = True  # generations run in the workers: the caller can work meanwhile
    resident = True  # the study's runs stay in the workers (submit_resident)

    def __init__(self, settings: EvaluationSettings, workers: int):
        super().__init__(settings, workers)
        self._pool = WorkerPool(workers, self.settings)

    @property
    def stream_groups(self) -> int:
        """Groups of runs the study keeps in flight: two per worker, so that a worker finishing
        one group finds the next waiting, and no worker waits for the slowest group of a generation."""
        return 2 * self.workers

    @property
    def pool_rebuilds(self) -> int:
        return self._pool.rebuilds

    def worker_pids(self) -> list[int]:
        """Process ids of the live workers (for tests that kill one)."""
        return self._pool.pids()

    def _map(self, task: str, chunks: list) -> Future:
        pending = PoolTasks(self._pool, _worker_task, [(task, chunk) for chunk in chunks])
        return Future(pending.result, lambda: pending.futures.values())

    def submit_resident(self, token: str, runs, budget_s: float) -> Future:
        """The runs ((key, state JSON) pairs) advanced for about ``budget_s`` in one worker, which
        keeps their optimisers for the next task (see _worker_resident); their states always
        travel along, so a task that reaches another worker, or a replacement for a dead one,
        rebuilds them and gives the same results."""
        pending = PoolTasks(self._pool, _worker_resident, [(token, list(runs), budget_s)])
        return Future(pending.result, lambda: pending.futures.values(), self._resident_result)

    def _resident_result(self, results: list) -> list:
        return self._count_rebuilt(results[0])  # the one task's (advanced, rebuilt)

    def close(self, wait: bool = True) -> None:
        self._pool.shutdown(wait)
        super().close()

    def __exit__(self, kind, *exc) -> None:
        self.close(wait=kind is None)  # stopped by an exception: the workers at once


def LocalEvaluator(settings: EvaluationSettings, workers: int = 1,  # noqa: N802 - the backend's name since the first release
                   helper=None) -> InProcessBackend | ProcessPoolBackend:
    """The local backend for ``workers`` processes: this process for 1 (with ``helper``, a
    study's helper child, beside it where a second core is free: HelpedBackend), else a pool."""
    if workers < 1:
        raise ValueError(f"--workers = {workers}: must be >= 1")
    if workers > 1:
        return ProcessPoolBackend(settings, workers)
    if helper is not None and usable_cores() >= 2:
        return HelpedBackend(settings, helper)
    return InProcessBackend(settings)


def usable_cores() -> int:
    """The cores this process may run on (its affinity, where the platform says)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


class PoolTasks:
    """``task(*chunk)`` for each chunk in the pool's worker processes, results in order (the
    process-pool side of a :class:`~.backend.Future`).

    A worker that dies is replaced and the chunks without a result are submitted again (up to
    MAX_POOL_REBUILDS times): the tasks are deterministic, so nothing changes.
    """

    def __init__(self, pool: WorkerPool, task, chunks: list):
        self.pool, self.task, self.chunks = pool, task, chunks
        self.results: list = [None] * len(chunks)
        self.done = [False] * len(chunks)
        self.rebuilds = 0
        self.futures: dict = {}
        self.executor = None
        self._submit()

    def _submit(self) -> None:
        while True:
            self.executor = self.pool.executor()
            try:
                self.futures = {i: self.executor.submit(self.task, *self.chunks[i])
                                for i in range(len(self.chunks)) if not self.done[i]}
                return
            except BrokenProcessPool:
                self._rebuild()

    def _rebuild(self) -> None:
        self.pool.replace(self.executor)
        self.rebuilds += 1
        if self.rebuilds > MAX_POOL_REBUILDS:
            raise RuntimeError(f"worker processes died {self.rebuilds} times in one batch; giving up") from None

    def result(self) -> list:
        while True:
            try:
                for i, future in self.futures.items():
                    if not self.done[i]:
                        self.results[i] = future.result()
                        self.done[i] = True
                break
            except BrokenProcessPool:
                # A worker died (killed, out of memory): replace the pool, redo what is missing.
                self._rebuild()
                self._submit()
        return self.results
