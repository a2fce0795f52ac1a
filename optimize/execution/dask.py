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

from .backend import Future, MapBackend, run_task
from .local import EvaluationSettings, design_evaluator
from .objective import DesignEvaluator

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
            interface = dataclasses.replace(self.settings.interface, path=self.fmu_file)
            settings = dataclasses.replace(self.settings, fmu=str(self.fmu_file),
                                           unzip_directory=str(self.unzip_directory), interface=interface)
            instance = design_evaluator(settings, instance_name=f"dask-{threading.get_ident()}")
            self._local.instance = instance
            with self._lock:
                self._instances.append(instance)
        return instance

    def teardown(self, worker) -> None:
        for instance in getattr(self, "_instances", []):
            instance.close()


def _task_on_worker(chunk, task: str, plugin_name: str):
    from distributed import get_worker

    return run_task(get_worker().plugins[plugin_name].instance(), task, chunk)


class DaskEvaluator(MapBackend):
    """Evaluates batches on the Dask cluster whose scheduler is at ``address``."""

    overlaps = True      # the work runs on the cluster: the study writes its checkpoint meanwhile
    stream_groups = 0    # all runs advance together, generation by generation

    def __init__(self, settings: EvaluationSettings, address: str, client=None):
        try:
            from distributed import Client
        except ImportError:
            raise RuntimeError("--scheduler needs dask: pip install 'engine-mount-aca[dask]'") from None
        interface = settings.model_interface()
        self.settings = dataclasses.replace(settings, interface=interface)
        self.points = len(settings.points)
        self.peak_names = interface.peak_outputs()
        self._owns_client = client is None
        try:
            self.client = client or Client(address, timeout=30)
        except OSError as error:
            raise RuntimeError(f"--scheduler {address}: cannot reach the Dask scheduler ({error})") from None
        self.plugin_name = f"{PLUGIN_NAME}-{uuid.uuid4().hex[:8]}"
        plugin = FMUPlugin(Path(settings.fmu).read_bytes(), self.settings)
        self.client.register_plugin(plugin, name=self.plugin_name)

    @property
    def workers(self) -> int:
        """Worker threads of the cluster (read each time: workers come and go)."""
        workers = self.client.scheduler_info(n_workers=-1)["workers"]
        return max(1, sum(w.get("nthreads", 1) for w in workers.values()))

    @property
    def parts(self) -> int:
        return TASKS_PER_THREAD * self.workers

    def _map(self, task: str, chunks: list) -> Future:
        """``task`` on each chunk on the cluster; a task that raised is retried, a lost worker's
        tasks rescheduled by Dask."""
        futures = self.client.map(_task_on_worker, chunks, task=task, plugin_name=self.plugin_name, pure=False,
                                  retries=TASK_RETRIES)
        return Future(lambda: self.client.gather(futures))

    def close(self) -> None:
        try:
            self.client.unregister_worker_plugin(self.plugin_name)
        except Exception:
            pass
        if self._owns_client:
            self.client.close()
