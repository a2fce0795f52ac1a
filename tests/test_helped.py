"""A study's helper child advances runs beside this process (HelpedBackend, the default with
one worker on two cores): the results are the bytes of this process alone, and a helper that
fails or dies costs time, never a result."""
from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest
from test_parallel import SHORT, finish, one_process_study, study_from_results

import optimize.study
from optimize.execution import aside, local
from optimize.study import run_study

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the helper is forked")


# test_parallel's study with 20 iterations: enough rounds that the helper, once it has loaded the
# FMU (its first task), takes a share of them
LONGER = [*SHORT[:SHORT.index("--iterations")], "--iterations", "20", *SHORT[SHORT.index("--iterations") + 2:]]


@pytest.fixture(scope="module")
def one_process(fmu_path, tmp_path_factory):
    return one_process_study(fmu_path, tmp_path_factory.mktemp("one-process"), *LONGER)


def helped_study(fmu_path, design_space, reference: bytes, out, monkeypatch, on_send=None, warm=True):
    """The reference's study run on a HelpedBackend with a helper of its own (with ``warm``, its
    FMU loaded before the study), one round per task; ``on_send(backend, n)`` after the n-th task
    sent to the helper (one is out at a time). Returns the backend's counts and the helper."""
    monkeypatch.setattr(optimize.study, "CHECKPOINT_INTERVAL_S", 0.0)  # many tasks
    study, settings = study_from_results(fmu_path, design_space, json.loads(reference), out)
    helper = aside.helper()
    assert helper is not None, "no helper could be forked (a thread in this process?)"
    try:
        # the FMU loaded there first (an empty task), as a study's helper has imported matplotlib
        # by the time the runs are under way: then it keeps pace with this process, task for task
        if warm:
            assert helper.submit(local._helper_resident, settings, "warm-up", [], 0.0)
            assert helper.result(0) == (True, ([], 0))
        with local.LocalEvaluator(settings, workers=1, helper=helper) as backend:
            assert isinstance(backend, local.HelpedBackend)
            if on_send is not None:
                send = backend._send

                def spied(task):
                    sent = send(task)
                    if sent:
                        on_send(backend, backend.helper_tasks + 1)
                    return sent

                monkeypatch.setattr(backend, "_send", spied)
            run_study(study, backend)
            finish(study, backend, fmu_path)
            counts = backend.helper_tasks, backend.resident_rebuilds
    finally:
        helper.stop()
    return counts, helper


def test_the_helper_takes_tasks_and_the_results_are_the_bytes_of_one_process(
        fmu_path, design_space, one_process, tmp_path, monkeypatch):
    (tasks, rebuilt), _ = helped_study(fmu_path, design_space, one_process, tmp_path, monkeypatch)
    runs = len(json.loads(one_process)["runs"])
    assert tasks >= 5, f"the helper did {tasks} tasks"
    assert rebuilt >= runs  # each run built once, and again wherever a group changed hands
    assert (tmp_path / "results.json").read_bytes() == one_process


_HELPER_TASK = local._helper_resident
_calls = [0]


def _third_task_hangs(*arguments):
    """The helper's task, except that the third of the study's hangs (where the kill finds it)."""
    _calls[0] += bool(arguments[2])  # not the warm-up, which has no runs
    if _calls[0] == 3:
        time.sleep(60)
    return _HELPER_TASK(*arguments)


def test_a_helper_killed_mid_study_leaves_its_task_to_this_process_with_unchanged_results(
        fmu_path, design_space, one_process, tmp_path, monkeypatch):
    monkeypatch.setattr(local, "_helper_resident", _third_task_hangs)  # sent by name: the forked child has it too

    def kill_at_the_third(backend, sent):
        if sent == 3:
            os.kill(backend._helper.pid, signal.SIGKILL)  # while it holds the task just sent

    started = time.monotonic()
    (tasks, _), helper = helped_study(fmu_path, design_space, one_process, tmp_path, monkeypatch,
                                      on_send=kill_at_the_third)
    assert tasks == 2 and helper.exitcode == -signal.SIGKILL
    assert time.monotonic() - started < 50  # the hanging task was not waited for
    assert (tmp_path / "results.json").read_bytes() == one_process


def _failing_task(*arguments):
    raise RuntimeError("the helper's FMU could not be loaded")


def test_a_helper_whose_task_fails_leaves_it_to_this_process_with_unchanged_results(
        fmu_path, design_space, one_process, tmp_path, monkeypatch, capfd):
    monkeypatch.setattr(local, "_helper_resident", _failing_task)  # sent by name: the forked child has it too
    (tasks, _), helper = helped_study(fmu_path, design_space, one_process, tmp_path, monkeypatch, warm=False)
    assert tasks == 0 and helper.exitcode == 1
    assert "the helper's FMU could not be loaded" in capfd.readouterr().err  # its traceback, as a worker's
    assert (tmp_path / "results.json").read_bytes() == one_process


@pytest.mark.parametrize("cores", [1, 2])
def test_a_study_with_one_worker_uses_its_helper_only_where_a_second_core_is_free(fmu_path, monkeypatch, cores):
    # on one core the helper would only take turns with this process, at the cost of the pipe
    monkeypatch.setattr(local, "usable_cores", lambda: cores)
    settings = local.EvaluationSettings(str(fmu_path), 0.04)
    with local.LocalEvaluator(settings, workers=1, helper=object()) as backend:
        assert isinstance(backend, local.HelpedBackend) == (cores == 2)
        assert (backend.workers, backend.resident) == ((2, True) if cores == 2 else (1, False))
