"""Evaluating batches on a Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

A worker plugin carries the FMU's bytes to every worker (so the workers need the Python
package, not a shared file system), extracts it once into the worker's local directory and
keeps one FMU instance per worker thread for the worker's life; it evaluates a design at every
speed of the settings. A batch's (design, speed) evaluations go out as a few tasks per worker
thread; results are gathered in order, so they do not depend on the cluster.
Lost workers are handled by Dask itself: their tasks are rescheduled on the remaining workers
(the scheduler's ``allowed-failures``), and a task that raised is retried (``retries``).
"""
from __future__ import annotations

import dataclasses
import os
import threading
import uuid
from pathlib import Path

import numpy as np

from ..fmu.description import ModelInterface
from .backend import Deferred
from .generation import advance_runs, split_evenly
from .local import EvaluationSettings, design_evaluator, evaluate_batch
from .objective import BatchResult, DesignEvaluator, combine, combine_descriptions, pair_chunks

PLUGIN_NAME = "engine-mount-fmu"
TASKS_PER_THREAD = 4
TASK_RETRIES = 2


try:
    from distributed import WorkerPlugin
except ImportError:  # dask is an optional dependency (pip install 'engine-mount-aca[dask]')
    WorkerPlugin = object


class FMUPlugin(WorkerPlugin):
    """Loads the FMU once per worker; one FMU instance (a DesignEvaluator) per worker thread."""

    idempotent = False

    def __init__(self, fmu_bytes: bytes, settings: EvaluationSettings):
        self.fmu_bytes = fmu_bytes
        self.settings = settings

    def setup(self, worker) -> None:
        import fmpy

        os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"
        directory = Path(worker.local_directory) / f"engine_mount_fmu_{uuid.uuid4().hex[:8]}"
        directory.mkdir(parents=True)
        self.fmu_file = directory / "EngineMount.fmu"
        self.fmu_file.write_bytes(self.fmu_bytes)
        self.unzip_directory = directory / "unzipped"
        fmpy.extract(str(self.fmu_file), str(self.unzip_directory))
        self._local = threading.local()
        self._instances: list[DesignEvaluator] = []
        self._lock = threading.Lock()

    def instance(self) -> DesignEvaluator:
        instance = getattr(self._local, "instance", None)
        if instance is None:
            settings = dataclasses.replace(
                self.settings, fmu=str(self.fmu_file), unzip_directory=str(self.unzip_directory)
            )
            instance = design_evaluator(settings, instance_name=f"dask-{threading.get_ident()}")
            self._local.instance = instance
            with self._lock:
                self._instances.append(instance)
        return instance

    def teardown(self, worker) -> None:
        for instance in getattr(self, "_instances", []):
            instance.close()


def _plugin(plugin_name: str) -> FMUPlugin:
    from distributed import get_worker

    return get_worker().plugins[plugin_name]


def _evaluate_pairs_on_worker(task: tuple[np.ndarray, np.ndarray], plugin_name: str) -> tuple[np.ndarray, list]:
    designs, point_index = task
    return _plugin(plugin_name).instance().evaluate_pairs(designs, point_index)


def _describe_pairs_on_worker(task: tuple[np.ndarray, np.ndarray], plugin_name: str) -> tuple[np.ndarray, list]:
    designs, point_index = task
    return _plugin(plugin_name).instance().describe_pairs(designs, point_index)


def _advance_on_worker(optimizers: list, plugin_name: str) -> list:
    instance = _plugin(plugin_name).instance()
    return advance_runs(optimizers, lambda designs: evaluate_batch(instance, designs), instance.describe)


class _Gathering:
    def __init__(self, client, futures):
        self.client, self.futures = client, futures

    def result(self) -> list:
        return [item for chunk in self.client.gather(self.futures) for item in chunk]


class DaskEvaluator:
    """Evaluates batches on the Dask cluster whose scheduler is at ``address``."""

    def __init__(self, settings: EvaluationSettings, address: str, client=None):
        try:
            from distributed import Client
        except ImportError:
            raise RuntimeError("--scheduler needs dask: pip install 'engine-mount-aca[dask]'") from None
        self.settings = settings
        self._owns_client = client is None
        try:
            self.client = client or Client(address, timeout=30)
        except OSError as error:
            raise RuntimeError(f"--scheduler {address}: cannot reach the Dask scheduler ({error})") from None
        self.plugin_name = f"{PLUGIN_NAME}-{uuid.uuid4().hex[:8]}"
        plugin = FMUPlugin(Path(settings.fmu).read_bytes(), settings)
        self.client.register_plugin(plugin, name=self.plugin_name)
        self.peak_names = ModelInterface.read(settings.fmu).peak_outputs()

    def _threads(self) -> int:
        workers = self.client.scheduler_info(n_workers=-1)["workers"]
        return max(1, sum(w.get("nthreads", 1) for w in workers.values()))

    def evaluate(self, designs) -> BatchResult:
        """The objective of each design, worst case over the speeds; the (design, speed)
        evaluations are spread over the cluster."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        points = len(self.settings.points)
        if len(designs) == 0:
            return BatchResult(np.zeros(0), [], np.zeros((0, points)))
        design_index, point_index, values, errors = self._map_pairs(_evaluate_pairs_on_worker, designs)
        return combine(values, errors, design_index, point_index, len(designs), points)

    def describe(self, designs) -> list:
        """Every peak output at every speed of each design (see DesignEvaluator.describe)."""
        designs = np.atleast_2d(np.asarray(designs, dtype=float))
        design_index, point_index, values, errors = self._map_pairs(_describe_pairs_on_worker, designs)
        return combine_descriptions(values, errors, design_index, point_index, len(designs),
                                    len(self.settings.points), self.peak_names)

    def _map_pairs(self, task, designs: np.ndarray):
        """``task`` over the (design, speed) pairs of ``designs``, a few tasks per worker thread."""
        tasks = min(len(designs) * len(self.settings.points), TASKS_PER_THREAD * self._threads())
        design_index, point_index, chunks = pair_chunks(designs, len(self.settings.points), tasks)
        results = self.client.gather(self.client.map(task, chunks, plugin_name=self.plugin_name,
                                                     pure=False, retries=TASK_RETRIES))
        return design_index, point_index, np.concatenate([r[0] for r in results]), [e for r in results for e in r[1]]

    overlaps = True      # the work runs on the cluster: the study writes its checkpoint meanwhile
    stream_groups = 0    # all runs advance together, generation by generation

    @property
    def workers(self) -> int:
        return self._threads()

    def submit_group(self, optimizers: list):
        return self.submit(optimizers)

    @staticmethod
    def next_completed(in_flight):
        return next(iter(in_flight))

    def advance(self, optimizers: list) -> list:
        return self.submit(optimizers).result()

    def _values_and_errors(self, designs) -> tuple[np.ndarray, list]:
        result = self.evaluate(designs)
        return result.values, result.errors

    def submit(self, optimizers: list) -> _Gathering:
        """Start one generation of each optimiser, the runs spread over the cluster in a few tasks
        per worker thread (each task carries whole runs: their ask/tell and their evaluations).
        With fewer runs than worker threads the runs advance here and their (design, speed)
        evaluations are spread over the cluster instead."""
        if not optimizers:
            return _Gathering(self.client, [])
        if len(optimizers) < self._threads():
            return Deferred(lambda: advance_runs(optimizers, self._values_and_errors, self.describe))
        tasks = min(len(optimizers), TASKS_PER_THREAD * self._threads())
        chunks = split_evenly(list(optimizers), tasks)
        return _Gathering(self.client, self.client.map(_advance_on_worker, chunks, plugin_name=self.plugin_name,
                                                       pure=False, retries=TASK_RETRIES))

    def close(self) -> None:
        try:
            self.client.unregister_worker_plugin(self.plugin_name)
        except Exception:
            pass
        if self._owns_client:
            self.client.close()

    def __enter__(self) -> DaskEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
