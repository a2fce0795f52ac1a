"""Worker processes and the Dask cluster give exactly the results of one process."""
from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from optimize.cli import main
from optimize.execution import local
from optimize.execution.local import EvaluationSettings, LocalEvaluator
from optimize.fmu.description import cycle_duration
from optimize.io import file_sha256
from optimize.study import Study, StudyConfig, run_study
from optimize.workflow import certified_optimum, mode_table, order_analyses

# with a short polish: its generations go through every backend too
SHORT = ["--iterations", "4", "--polish", "48", "--runs", "2", "--crossover", "0.6", "0.8", "--mutation", "0.03",
         "--no-progress"]
HORIZON = cycle_duration(159.0)
SPEEDS = (100.0, 159.0, 250.0)
THREE_SPEEDS = ["--omega", "100,159,250", "--set", "gas_pressure_scale=0.5"]
SPEED_SETTINGS = dict(fixed={"gas_pressure_scale": 0.5}, speeds=SPEEDS,
                      horizons=tuple(cycle_duration(w) for w in SPEEDS))


def one_process_study(fmu_path, out, *arguments) -> bytes:
    """results.json of a study whose runs all advance in this process (no helper beside it)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(local, "usable_cores", lambda: 1)
        assert main(["study", "--fmu", str(fmu_path), "--out", str(out), *arguments]) == 0
    return (out / "results.json").read_bytes()


@pytest.fixture(scope="module")
def reference_results(fmu_path, tmp_path_factory):
    return one_process_study(fmu_path, tmp_path_factory.mktemp("one-process"), *SHORT)


def random_designs(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, 1, (n, 4)), rng.uniform(0, 360, (n, 4))])


@pytest.mark.parametrize("workers", ["2", "3"])
def test_a_study_gives_the_results_of_one_process_with_any_number_of_workers(fmu_path, reference_results, tmp_path,
                                                                            workers):
    """The runs stay in their workers (three workers: sets of 2, 1 and 1 of the 4 runs); the
    results are the bytes of one process, and so is the final checkpoint."""
    assert all(r["polish"]["evaluations"] == 48 for r in json.loads(reference_results)["runs"])
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, "--workers", workers]) == 0
    assert (tmp_path / "results.json").read_bytes() == reference_results


@pytest.fixture(scope="module")
def three_speed_results(fmu_path, tmp_path_factory):
    return one_process_study(fmu_path, tmp_path_factory.mktemp("three-speeds"), *SHORT, *THREE_SPEEDS)


def test_a_three_speed_study_gives_the_same_results_with_two_workers(fmu_path, three_speed_results, tmp_path):
    results = json.loads(three_speed_results)
    assert results["settings"]["speeds_rad_s"] == list(SPEEDS)
    assert all(len(r["best"]["peak_dynamic_mount_displacement_per_speed"]) == 3 for r in results["runs"])
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, *THREE_SPEEDS,
                 "--workers", "2"]) == 0
    assert (tmp_path / "results.json").read_bytes() == three_speed_results


def one_run(fmu_path):
    return ["run", "--fmu", str(fmu_path), "--iterations", "3", "--no-progress", *THREE_SPEEDS]


@pytest.fixture(scope="module")
def one_run_results(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("one-run")
    assert main([*one_run(fmu_path), "--out", str(out)]) == 0
    return (out / "results.json").read_bytes()


def test_one_run_on_two_workers_splits_its_design_speed_evaluations(fmu_path, one_run_results, tmp_path):
    """Fewer runs than workers: the runs advance in this process and their (design, speed)
    evaluations are split over the workers; the run is the run of one process."""
    assert main([*one_run(fmu_path), "--out", str(tmp_path), "--workers", "2"]) == 0
    assert (tmp_path / "results.json").read_bytes() == one_run_results
    assert "peak_outputs" in json.loads(one_run_results)["runs"][0]["best"]


def test_design_speed_evaluations_split_over_workers_give_the_values_of_one(fmu_path):
    designs = random_designs(7, seed=5)
    designs[3, 0] = 1.5  # rejected by the FMU at every speed
    settings = EvaluationSettings(str(fmu_path), HORIZON, **SPEED_SETTINGS)
    with LocalEvaluator(settings, workers=1) as one, LocalEvaluator(settings, workers=2) as two:
        a, b = one.evaluate(designs), two.evaluate(designs)
        described = two.describe(designs[:2])
        assert described == one.describe(designs[:2])
    assert np.array_equal(a.values, b.values, equal_nan=True) and np.array_equal(
        a.per_speed, b.per_speed, equal_nan=True
    )
    assert a.errors == b.errors and a.failed == [3]
    assert b.errors[3].startswith("at omega = 100 rad/s: ") and "balancer_mass_1 = 1.5 kg is not allowed" in b.errors[3]
    assert np.array_equal(b.values, np.max(b.per_speed, axis=1), equal_nan=True)
    for k in (0, 1):  # describe reads every peak output: the objective among them is the same number
        assert described[k][0]["peak_dynamic_mount_displacement"] == b.per_speed[k].tolist()


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as local_cluster:
        yield local_cluster


def test_dask_cluster_gives_the_results_of_one_process(fmu_path, reference_results, tmp_path, cluster):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT,
                 "--scheduler", cluster.scheduler_address]) == 0
    assert (tmp_path / "results.json").read_bytes() == reference_results


def test_a_three_speed_study_on_dask_gives_the_results_of_one_process(fmu_path, three_speed_results, tmp_path,
                                                                      cluster):
    assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, *THREE_SPEEDS,
                 "--scheduler", cluster.scheduler_address]) == 0
    assert (tmp_path / "results.json").read_bytes() == three_speed_results


def test_one_run_on_dask_spreads_its_design_speed_evaluations(fmu_path, one_run_results, tmp_path, cluster):
    assert main([*one_run(fmu_path), "--out", str(tmp_path), "--scheduler", cluster.scheduler_address]) == 0
    assert (tmp_path / "results.json").read_bytes() == one_run_results


def test_design_speed_evaluations_on_dask_give_the_values_of_one_process(fmu_path, cluster):
    from distributed import Client

    from optimize.execution.dask import DaskEvaluator

    designs = random_designs(9, seed=6)
    settings = EvaluationSettings(str(fmu_path), HORIZON, **SPEED_SETTINGS)
    with Client(cluster.scheduler_address) as client, \
            DaskEvaluator(settings, cluster.scheduler_address, client=client) as ev:
        result, described = ev.evaluate(designs), ev.describe(designs[:1])
    with LocalEvaluator(settings, workers=1) as single:
        expected, expected_description = single.evaluate(designs), single.describe(designs[:1])
    assert np.array_equal(result.values, expected.values) and np.array_equal(result.per_speed, expected.per_speed)
    assert described == expected_description


def _kill_soon(pid, delay):
    """Kill ``pid`` after ``delay`` seconds from a thread; the thread's ``killed_at`` says when."""
    def kill():
        time.sleep(delay)
        os.kill(pid, signal.SIGKILL)
        thread.killed_at = time.monotonic()

    thread = threading.Thread(target=kill)
    thread.start()
    return thread


def test_a_worker_killed_mid_batch_is_replaced_and_its_candidates_evaluated_again(fmu_path):
    designs = random_designs(90_000)  # about 0.9 s per worker at 20 us an evaluation: the kill lands in it
    with LocalEvaluator(EvaluationSettings(str(fmu_path), HORIZON), workers=2) as evaluator:
        victim = evaluator.worker_pids()[0]
        killer = _kill_soon(victim, 0.3)
        result = evaluator.evaluate(designs)
        killer.join()
        assert evaluator.pool_rebuilds == 1  # the kill landed while the batch was in flight
        assert victim not in evaluator.worker_pids()
    with LocalEvaluator(EvaluationSettings(str(fmu_path), HORIZON), workers=1) as single:
        expected = single.evaluate(designs[::97])
    assert np.array_equal(result.values[::97], expected.values)
    assert not result.failed


def test_a_worker_keeps_its_runs_between_tasks_and_rebuilds_only_what_it_does_not_hold(fmu_path, design_space):
    """The resident protocol in this process: the second task reuses the optimisers the first
    left (nothing rebuilt), a state the worker does not hold is rebuilt, and either way the runs
    end in the states of the plain generation loop (advance_runs on optimisers held here)."""
    from optimize.aca import ACAOptions, AntColonyOptimizer
    from optimize.execution.generation import advance_runs

    def fresh(seed):
        return AntColonyOptimizer(design_space.lower, design_space.upper, design_space.periodic,
                                  options=ACAOptions(iterations=3), seed=seed)

    evaluator = local.design_evaluator(EvaluationSettings(str(fmu_path), HORIZON))
    saved = dict(local._WORKER)
    try:
        local._WORKER.clear()
        local._WORKER["evaluator"] = evaluator
        runs = [(0, json.dumps(fresh(0).state_dict())), (1, json.dumps(fresh(1).state_dict()))]
        first, rebuilt = local._worker_resident("study", runs, 0.0)  # no time: one round
        assert rebuilt == 2 and [a.generations for a in first] == [1, 1] and first[0].optimizer is None
        second, rebuilt = local._worker_resident("study", [(k, a.state_json) for k, a in zip((0, 1), first)], 0.0)
        assert rebuilt == 0 and [a.generations for a in second] == [1, 1]
        # run 1 as another worker left it: a state this worker does not hold is rebuilt
        third, rebuilt = local._worker_resident("study", [(0, second[0].state_json), (1, first[1].state_json)], 60.0)
        assert rebuilt == 1 and all(a.stopped for a in third)
        # with the first two tasks, 4 generations each: the initial population and 3 iterations
        assert [a.generations for a in third] == [2, 3] and local._WORKER["resident"].held == {}
        plain = [fresh(0), fresh(1)]
        expected = advance_runs(plain, evaluator.evaluate, evaluator.describe, generations=10)
        assert [a.generations for a in expected] == [4, 4]
        assert [a.state_json for a in third] == [a.state_json for a in expected]
        assert [a.best_peaks for a in third] == [a.best_peaks for a in expected]
        assert sum(a.evaluations for a in (first[0], second[0], third[0])) == expected[0].evaluations
    finally:
        local._WORKER.clear()
        local._WORKER.update(saved)
        evaluator.close()


def study_from_results(fmu_path, design_space, results: dict, out) -> tuple[Study, EvaluationSettings]:
    """A fresh Study with the settings of ``results`` (a study's results.json), and its
    evaluation settings: to run it on a backend of a test's own making."""
    config = results["settings"]
    speeds, horizons = tuple(config["speeds_rad_s"]), tuple(config["horizons_s"])
    study_config = StudyConfig(file_sha256(fmu_path), design_space, horizons[0], config["iterations"], config["runs"],
                               config["seed"], tuple(tuple(p) for p in config["grid"]), aca=config["aca_options"],
                               objective=config["objective"], speeds=speeds, horizons=horizons,
                               units=config["units"])
    settings = EvaluationSettings(str(fmu_path), HORIZON, objective=config["objective"], speeds=speeds,
                                  horizons=horizons)
    unbalanced = results["unbalanced"]
    peaks = {name: peak["per_speed"] for name, peak in unbalanced["peak_outputs"].items()}
    return Study(study_config, out, unbalanced[config["objective"]], peaks), settings


def finish(study: Study, evaluator, fmu_path) -> None:
    """What the finishing phase adds to a study whose runs are done (optimize.workflow), saved."""
    study.annotations["certified_optimum"] = certified_optimum(study, evaluator)
    study.annotations["order_analysis"] = order_analyses(fmu_path, study.config, study.results())
    study.annotations["modes"] = mode_table(study.config, study.results())
    study.finished = True
    study.save()


def test_a_study_survives_a_dead_worker_with_unchanged_results(fmu_path, design_space, reference_results, tmp_path,
                                                               monkeypatch):
    import optimize.study

    # one round per task, so that the study makes many tasks and a worker dies holding runs
    monkeypatch.setattr(optimize.study, "CHECKPOINT_INTERVAL_S", 0.0)
    study, settings = study_from_results(fmu_path, design_space, json.loads(reference_results), tmp_path)
    with LocalEvaluator(settings, workers=2) as evaluator:
        class KillingBackend:
            """The evaluator as the study drives it (each worker's runs kept in it, task after
            task), with one worker killed while the sixth task is in flight: the runs it held
            are rebuilt from the states the task carries."""
            workers, overlaps, stream_groups = evaluator.workers, evaluator.overlaps, evaluator.stream_groups
            resident, resident_groups = evaluator.resident, evaluator.resident_groups
            next_completed = staticmethod(evaluator.next_completed)
            submitted = 0

            def advance(self, optimizers):
                return evaluator.advance(optimizers)

            def submit(self, optimizers):
                return evaluator.submit(optimizers)

            def submit_resident(self, token, runs, budget_s):
                self.submitted += 1
                pending = evaluator.submit_resident(token, runs, budget_s)
                if self.submitted == 6:
                    os.kill(evaluator.worker_pids()[1], signal.SIGKILL)
                return pending

        backend = KillingBackend()
        run_study(study, backend)
        assert evaluator.pool_rebuilds >= 1 and backend.submitted > 6
        assert evaluator.resident_rebuilds > len(study.runs)  # the dead worker's runs were rebuilt
        finish(study, evaluator, fmu_path)
    assert (tmp_path / "results.json").read_bytes() == reference_results
    assert study.done


def test_a_dask_worker_killed_mid_batch_is_retried_by_dask(fmu_path, cluster):
    from distributed import Client

    from optimize.execution.dask import DaskEvaluator

    # long enough that the kill lands mid-batch: about 0.8 s on two free cores at ~20 us per design
    designs = random_designs(80_000, seed=3)
    settings = EvaluationSettings(str(fmu_path), HORIZON)
    with Client(cluster.scheduler_address) as client, \
            DaskEvaluator(settings, cluster.scheduler_address, client=client) as ev:
        ev.evaluate(designs[:50])  # plugin set up on both workers
        victim = sorted(client.run(os.getpid).values())[0]
        killer = _kill_soon(victim, 0.2)
        result = ev.evaluate(designs)
        finished = time.monotonic()
        killer.join()
        assert killer.killed_at < finished  # the worker died while the batch was in flight
        client.wait_for_workers(2, timeout=60)  # the nanny replaced it
        assert victim not in client.run(os.getpid).values()
    with LocalEvaluator(EvaluationSettings(str(fmu_path), HORIZON), workers=1) as single:
        expected = single.evaluate(designs[::89])
    assert np.array_equal(result.values[::89], expected.values)
    assert not result.failed


@pytest.mark.parametrize("resume_workers", ["1", "2"])
def test_a_study_stopped_mid_way_on_two_workers_resumes_to_the_bytes_of_one_process(
        fmu_path, reference_results, tmp_path, monkeypatch, resume_workers):
    """Stopped (Ctrl-C) right after its third checkpoint while the workers hold the runs, at
    wherever each run had got to, and resumed with one or two workers: the results of one
    uninterrupted process."""
    import optimize.study

    monkeypatch.setattr(optimize.study, "CHECKPOINT_INTERVAL_S", 0.0)  # a task of one round, a checkpoint each
    real_save, saves = optimize.study.Study.save, []

    def save_then_stop(study):
        real_save(study)
        saves.append(study.generation)
        if len(saves) == 3 and not study.done:
            raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(optimize.study.Study, "save", save_then_stop)
        assert main(["study", "--fmu", str(fmu_path), "--out", str(tmp_path), *SHORT, "--workers", "2"]) == 130
    checkpoint = json.loads((tmp_path / "checkpoint.json").read_text())
    assert checkpoint["generation"] > 0 and not checkpoint["finished"]
    assert json.loads((tmp_path / "results.json").read_text())["status"] == "running"
    assert main(["study", "--fmu", str(fmu_path), "--resume", str(tmp_path), "--no-progress",
                 "--workers", resume_workers]) == 0
    assert (tmp_path / "results.json").read_bytes() == reference_results
