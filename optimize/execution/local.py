"""Evaluating designs on the FMU, in this process or in worker processes (a Backend).

Each worker process holds one :class:`~optimize.fmu.driver.FMUDriver` for its life (created by the pool's
initialiser from an FMU extracted once by the parent), which evaluates a design at every speed
of the settings (:class:`optimize.execution.objective.DesignEvaluator`). ``evaluate`` splits the
(design, speed) evaluations of a batch into one contiguous chunk per worker; ``submit``/
``submit_group`` send whole ACA runs, whose ask/tell then runs in the workers too (with fewer
runs than workers, the runs' (design, speed) evaluations are split instead). Results come back
in order, so they do not depend on the number of workers. A worker that dies is replaced and its
chunk evaluated again (evaluation is deterministic, so nothing changes).

A failed candidate is returned as NaN with the FMU's message beside it; it is never scored as
+inf. The optimiser treats NaN as "not an improvement" and the study records the message.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing.context
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

import fmpy
import numpy as np
from threadpoolctl import threadpool_limits

from ..fmu.description import DEFAULT_OBJECTIVE, ModelInterface
from ..fmu.driver import FMUDriver
from .backend import Deferred, Done
from .generation import advance_runs, split_evenly
from .objective import (
    BatchResult,
    DesignEvaluator,
    OperatingPoint,
    combine,
    combine_descriptions,
    operating_points,
    pair_chunks,
)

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

    @property
    def points(self) -> tuple[OperatingPoint, ...]:
        return operating_points(self.speeds, self.horizons, self.horizon)


def design_evaluator(settings: EvaluationSettings, instance_name: str = "evaluator") -> DesignEvaluator:
    """One FMU driver, set up once, for every design and speed of these settings."""
    interface = ModelInterface.read(settings.fmu, settings.design_space)
    driver = FMUDriver(settings.fmu, settings.fixed, instance_name=instance_name,
                       unzip_directory=settings.unzip_directory, interface=interface)
    return DesignEvaluator(driver, settings.points, settings.objective)


def evaluate_batch(evaluator: DesignEvaluator, designs: np.ndarray) -> tuple[np.ndarray, list]:
    """(worst-case values, errors) of designs (k, 8): what an optimiser is told."""
    result = evaluator.evaluate(designs)
    return result.values, result.errors


_WORKER: dict[str, Any] = {}


def _worker_start(settings: EvaluationSettings) -> None:
    # Ctrl-C reaches the whole process group: the parent handles it and shuts the pool down, so a
    # worker finishes its task quietly instead of dying with a KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(SINGLE_THREAD_ENV)
    _WORKER["evaluator"] = design_evaluator(settings, instance_name=f"worker-{os.getpid()}")


def _worker_evaluate_pairs(task: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, list]:
    designs, point_index = task
    return _WORKER["evaluator"].evaluate_pairs(designs, point_index)


def _worker_describe_pairs(task: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, list]:
    designs, point_index = task
    return _WORKER["evaluator"].describe_pairs(designs, point_index)


def _worker_advance(optimizers: list) -> list:
    evaluator = _WORKER["evaluator"]
    return advance_runs(optimizers, lambda designs: evaluate_batch(evaluator, designs), evaluator.describe)


def _worker_pid(hold: float) -> int:
    time.sleep(hold)  # keeps this worker busy so that the pool starts the next one
    return os.getpid()


class _WorkerProcess(multiprocessing.context.SpawnProcess):
    """A spawned worker that ignores SIGINT from its first instruction: the parent ignores it for
    the instant of the fork and exec (an ignored signal stays ignored across exec, and Python then
    installs no KeyboardInterrupt handler). So a Ctrl-C while a worker is still importing numpy
    and the FMU cannot print its traceback. (_worker_start ignores it too, for a worker spawned
    from another thread, where the disposition cannot be changed.)"""

    def start(self):
        if threading.current_thread() is not threading.main_thread():
            return super().start()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            return super().start()
        finally:
            signal.signal(signal.SIGINT, previous)


class _WorkerContext(multiprocessing.context.SpawnContext):
    Process = _WorkerProcess


class WorkerPool:
    """The worker processes of a LocalEvaluator: started on first use (all at once, not
    mid-study), replaced when one dies. Several Pending may share it: the first to see the broken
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
                self._executor = ProcessPoolExecutor(self.workers, mp_context=_WorkerContext(),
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

    def shutdown(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None


class LocalEvaluator:
    """Evaluates batches on this machine with ``workers`` processes (1 = in this process)."""

    def __init__(self, settings: EvaluationSettings, workers: int = 1):
        if workers < 1:
            raise ValueError(f"--workers = {workers}: must be >= 1")
        self.workers = workers
        self._directory = tempfile.mkdtemp(prefix="engine_mount_fmu_")
        fmpy.extract(settings.fmu, self._directory)  # once, shared read-only by every worker
        self.settings = dataclasses.replace(settings, fixed=dict(settings.fixed), unzip_directory=self._directory)
        self.peak_names = ModelInterface.read(settings.fmu).peak_outputs()
        self._evaluator: DesignEvaluator | None = None
        self._pool = WorkerPool(workers, self.settings) if workers > 1 else None
        self._quiet_before = os.environ.get("ENGINE_MOUNT_FMU_QUIET")
        self._blas_limit = None
        if workers == 1:
            # the FMU's messages are captured through its logger: no copy on stderr (until close)
            os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
            # one BLAS thread, as in the workers: one worker is one core, and the arithmetic is
            # the same whatever the number of workers (until close)
            self._blas_limit = threadpool_limits(limits=1, user_api="blas")
            try:
                self._evaluator = design_evaluator(self.settings)
            except BaseException:
                self.close()
                raise

    @property
    def pool_rebuilds(self) -> int:
        return 0 if self._pool is None else self._pool.rebuilds

    def worker_pids(self) -> list[int]:
        """Process ids of the live workers (for tests that kill one)."""
        return [] if self._pool is None else self._pool.pids()

    def _map_pairs(self, task, designs: np.ndarray):
        """``task`` over the (design, speed) pairs of ``designs``, one chunk per worker."""
        design_index, point_index, chunks = pair_chunks(designs, len(self.settings.points), self.workers)
        results = Pending(self._pool, task, chunks).result()
        return design_index, point_index, np.concatenate([r[0] for r in results]), [e for r in results for e in r[1]]

    def evaluate(self, designs) -> BatchResult:
        """The objective of each design (k, 8), worst case over the speeds; the (design, speed)
        evaluations are split over the workers."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        points = len(self.settings.points)
        if len(designs) == 0:
            return BatchResult(np.zeros(0), [], np.zeros((0, points)))
        if self._evaluator is not None:
            return self._evaluator.evaluate(designs)
        design_index, point_index, values, errors = self._map_pairs(_worker_evaluate_pairs, designs)
        return combine(values, errors, design_index, point_index, len(designs), points)

    def _values_and_errors(self, designs) -> tuple[np.ndarray, list]:
        result = self.evaluate(designs)
        return result.values, result.errors

    def describe(self, designs) -> list:
        """Every peak output at every speed of each design (see DesignEvaluator.describe); the
        (design, speed) evaluations are split over the workers."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        if self._evaluator is not None:
            return self._evaluator.describe(designs)
        design_index, point_index, values, errors = self._map_pairs(_worker_describe_pairs, designs)
        return combine_descriptions(values, errors, design_index, point_index, len(designs),
                                    len(self.settings.points), self.peak_names)

    @property
    def overlaps(self) -> bool:
        """True when generations run in worker processes, so the caller can work meanwhile."""
        return self._evaluator is None

    @property
    def stream_groups(self) -> int:
        """Groups of runs the study keeps in flight (0: advance all runs together). Two per
        worker, so that a worker finishing one group finds the next waiting, and no worker
        waits for the slowest group of a generation."""
        return 0 if self._evaluator is not None else 2 * self.workers

    def submit_group(self, optimizers: list) -> Pending:
        """One generation of these optimisers as a single task."""
        return Pending(self._pool, _worker_advance, [list(optimizers)], flatten=True)

    @staticmethod
    def next_completed(in_flight: dict) -> Pending:
        """Wait for the first of the in-flight groups to finish; returns its Pending."""
        by_future = {future: pending for pending in in_flight for future in pending.futures.values()}
        done, _ = concurrent.futures.wait(by_future, return_when=concurrent.futures.FIRST_COMPLETED)
        return by_future[next(iter(done))]

    def advance(self, optimizers: list) -> list:
        """One generation (ask, evaluate, tell) of each optimiser; see :meth:`submit`."""
        return self.submit(optimizers).result()

    def submit(self, optimizers: list):
        """Start one generation of each optimiser, the optimisers split over the workers (so that
        the ACA's own bookkeeping runs in parallel too); ``.result()`` waits for it. In between,
        the caller can do its own work (the study writes its checkpoint) while the workers compute."""
        if self._evaluator is not None:
            evaluator = self._evaluator
            return Done(advance_runs(optimizers, lambda d: evaluate_batch(evaluator, d), evaluator.describe))
        if len(optimizers) < self.workers:
            # fewer runs than workers: ask and tell here, and split the runs' (design, speed)
            # evaluations over the workers instead, so that every worker has work
            return Deferred(lambda: advance_runs(optimizers, self._values_and_errors, self.describe))
        chunks = split_evenly(list(optimizers), self.workers)
        return Pending(self._pool, _worker_advance, chunks, flatten=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
        if self._evaluator is not None:
            self._evaluator.close()
            self._evaluator = None
        if self._blas_limit is not None or self.workers == 1:
            if self._quiet_before is None:
                os.environ.pop("ENGINE_MOUNT_FMU_QUIET", None)
            else:
                os.environ["ENGINE_MOUNT_FMU_QUIET"] = self._quiet_before
        if self._blas_limit is not None:
            self._blas_limit.restore_original_limits()
            self._blas_limit = None
        shutil.rmtree(self._directory, ignore_errors=True)

    def __enter__(self) -> LocalEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Pending:
    """``task(chunk)`` for each chunk in the pool's worker processes, results in order.

    A worker that dies is replaced and the chunks without a result are submitted again (up to
    MAX_POOL_REBUILDS times): the tasks are deterministic, so nothing changes.
    """

    def __init__(self, pool: WorkerPool, task, chunks: list, flatten: bool = False):
        self.pool, self.task, self.chunks, self.flatten = pool, task, chunks, flatten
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
                self.futures = {i: self.executor.submit(self.task, self.chunks[i])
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
        return [item for chunk in self.results for item in chunk] if self.flatten else self.results
