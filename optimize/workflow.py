"""A study from its settings to its last file: what ``engine-mount run`` and ``study`` do.

:func:`study_config` turns the options of a command into a study's settings; :func:`execute`
opens the backend, starts the study (or continues one that :func:`resume` loaded), advances it
to the end and runs the finishing phase: the certified optimum (checked on the FMU), the order
analysis, Table 2, the figures and run_info.json. Each step of the finishing phase is
checkpointed, and the study is marked complete only by its very last write, so a study stopped
anywhere (Ctrl-C, SIGTERM, kill -9, a full disk) is continued by ``--resume`` to exactly what
is missing, never reported "complete" without its outputs.

Bad settings raise :class:`~optimize.study.StudyError` with a one-line message; the command
line prints it.
"""
from __future__ import annotations

import dataclasses
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from . import orders, report
from .aca.constraints import Constraint, constraint_record, parse_constraints
from .designs import EVALUATION_SETTINGS, groups_of, paper_design
from .execution import aside
from .execution.local import EvaluationSettings, LocalEvaluator
from .execution.objective import operating_points
from .fmu.description import SPEED_INPUT, FMUError, ModelInterface, cycle_duration
from .fmu.design_groups import design_space as groups_design_space
from .fmu.driver import FMUDriver
from .io import atomic_write_json, file_sha256
from .study import Study, StudyConfig, StudyError, run_study

REFERENCE_STARTS = 20  # local solves behind the certified optimum drawn in the convergence figures


# -- the settings ----------------------------------------------------------------------------------
def start_speed(fixed: dict, interface: ModelInterface) -> float:
    """The single start speed [rad/s]: --set omega=W, else the FMU's start value."""
    return float(fixed.get(SPEED_INPUT, interface.start_speed()))


def horizon_for(horizon: float | None, fixed: dict, interface: ModelInterface) -> float:
    """--horizon, else one 720 deg cycle at the single start speed [s]."""
    if horizon is not None:
        if not (math.isfinite(horizon) and horizon > 0):
            raise StudyError(f"--horizon {horizon}: must be a finite time > 0 s")
        return horizon
    omega = start_speed(fixed, interface)
    if not (math.isfinite(omega) and omega > 0):
        raise StudyError(f"--set omega={omega:g}: a steady-state cycle needs a start speed > 0 rad/s (or give "
                         "--horizon)")
    return cycle_duration(omega)


def speeds_for(omega: Sequence[float] | None, horizon: float | None, fixed: dict,
               interface: ModelInterface) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(speeds [rad/s], horizon of each [s]) from --omega (one 720 deg cycle at each speed unless
    --horizon), else the single start speed with horizon_for's horizon."""
    if omega is None:
        return (start_speed(fixed, interface),), (horizon_for(horizon, fixed, interface),)
    if SPEED_INPUT in fixed:
        raise StudyError(f"--omega {','.join(f'{w:g}' for w in omega)} and --set omega={fixed[SPEED_INPUT]:g} "
                         "both give the speed: use --omega alone (--set omega=W is the single start speed)")
    if horizon is not None:
        return tuple(omega), (horizon_for(horizon, fixed, interface),) * len(omega)
    return tuple(omega), tuple(cycle_duration(w) for w in omega)


def study_config(interface: ModelInterface, sha256: str, *, fixed: dict, objective: str,
                 omega: Sequence[float] | None, horizon: float | None, iterations: int, runs: int, seed: int,
                 grid: Sequence[tuple[float, float]], polish: int, design_space: Sequence[str] = ("crank",),
                 vary: Sequence[str] = (), constraints: Sequence[str] = (), preset: str = "") -> StudyConfig:
    """A new study's settings: ``fixed`` parameters already checked against the FMU, the speeds
    of ``omega`` (or the single start speed), the (crossover, mutation) ``grid``, ``polish``
    evaluations of the pattern search after each run (0: the paper's ACA alone); the
    ``design_space`` groups and ``vary`` ranges (optimize.fmu.design_groups), the ``constraints``
    on FMU outputs (optimize.aca.constraints), the ``preset`` that ``fixed`` started from."""
    omegas, horizons = speeds_for(omega, horizon, fixed, interface)
    try:
        space = groups_design_space(interface, design_space, vary)
        reals = [n for n, v in interface.variables.items() if v.causality == "output" and v.type == "Real"]
        parsed = parse_constraints(constraints, reals)
    except ValueError as error:
        raise StudyError(str(error)) from None
    overlap = sorted(set(space.names) & set(fixed))
    if overlap:
        raise StudyError(f"--set {overlap[0]}: {overlap[0]} is a design variable of this design space")
    units = {name: interface.variables[name].unit for name in interface.peak_outputs()}
    aca = {"polish_evaluations": polish} if polish else {}
    return StudyConfig(sha256, space, horizons[0], iterations, runs, seed, tuple(grid), fixed, aca=aca,
                       objective=objective, speeds=omegas, horizons=horizons, units=units,
                       constraints=tuple(c.expression for c in parsed), preset=preset,
                       design_space_groups=() if tuple(design_space) == ("crank",) else tuple(design_space))


def resume(fmu: Path, out: Path) -> Study:
    """The study saved in ``out``, to be continued with ``fmu`` (which must be the FMU it started with)."""
    study = Study.load(out)
    if study.config.fmu_sha256 != file_sha256(fmu):
        raise StudyError(f"--fmu {fmu} is not the FMU this study was started with (sha256 differs); "
                         "rebuild the same sources or start a new study")
    return study


def open_backend(settings: EvaluationSettings, workers: int = 1, scheduler: str | None = None, helper=None):
    """Where the study's designs are evaluated: the Dask cluster of ``scheduler``, else ``workers``
    local processes (1: this process, and ``helper``, a study's helper child, beside it)."""
    if scheduler:
        from .execution.dask import DaskEvaluator

        try:
            return DaskEvaluator(settings, scheduler)
        except RuntimeError as error:
            raise StudyError(str(error)) from None
    try:
        return LocalEvaluator(settings, workers=workers, helper=helper)
    except FMUError as error:  # e.g. fmi2Instantiate refused: the FMU's own words
        raise StudyError(str(error)) from None


# -- the finishing phase ---------------------------------------------------------------------------
def certified_arguments(config: StudyConfig) -> tuple:
    """The arguments of optimize.reduced.certified_reference for these settings."""
    return ({k: v for k, v in config.fixed.items() if k != SPEED_INPUT}, list(config.horizons_s), config.objective,
            list(config.speeds) or None, tuple(config.design.names), REFERENCE_STARTS)


def solve_certified(config: StudyConfig):
    """The in-process part of the certified optimum (optimize.reduced) of these settings:
    ``(D*, its dual lower bound, its design)``, or the note (a str) saying why it cannot be
    computed. A study solves it in a child forked from its own process (the same libraries and
    BLAS limits: the same double; solved in a process started afresh it once differed in its
    last bits, docs/performance.md), and gets back only these numbers: the Reference itself would
    make this process import scipy.optimize to unpickle it."""
    from .reduced import certified_reference

    reference = certified_reference(*certified_arguments(config))
    if isinstance(reference, str):
        return reference
    return float(reference.value), float(reference.lower_bound), [float(v) for v in reference.design]


def certified_optimum(study: Study, evaluator, solved=None) -> dict:
    """The certified global optimum of the study's objective (optimize.reduced), checked against
    the FMU: its design, evaluated by the FMU, must give D*. An FMU that is not this
    installation's model gives a record saying so instead. ``solved``: solve_certified of the
    study's settings if it was computed already (None: computed here)."""
    config = study.config
    if config.constraints:
        return {"value": None, "note": "not computed: the certificate covers balancer designs without constraints"}
    solved = solve_certified(config) if solved is None else solved
    if isinstance(solved, str):
        return {"value": None, "note": solved}
    value, lower_bound, design = solved
    design = np.asarray(design, dtype=float)
    fmu_value = float(evaluator.evaluate(design[None, :]).values[0])
    if not abs(fmu_value - value) <= 1e-9 * value:
        return {"value": None, "note": f"the FMU gives {fmu_value!r} for the in-process model's optimal design, "
                                     f"not {value!r}: it is not this installation's model"}
    return {"value": value, "lower_bound": lower_bound, "design": config.design.record(design),
            "method": "optimize.reduced: convex reduced problem, agreeing local solves and a dual "
                      f"lower bound ({REFERENCE_STARTS} starts)"}


def order_analyses(fmu: Path, config: StudyConfig, results: dict) -> list[dict]:
    """The engine orders of the unbalanced engine, the paper's Table 2 design and the study's best
    design over the steady cycle at each speed of the study (optimize.orders)."""
    try:
        groups = groups_of(config.design.names)
    except ValueError:
        return [{"note": "not computed: the order analysis compares balancer designs (crank, lanchester groups)"}]
    best = report.chosen_run(results)["best"]
    space = config.design
    designs = {"unbalanced": space.unbalanced}
    if (paper := paper_design(space)) is not None:  # the paper's design, no shafts
        designs[orders.PAPER_LABEL] = paper
    designs["optimum"] = space.from_record(best)
    fixed = {k: v for k, v in config.fixed.items() if k not in EVALUATION_SETTINGS}
    try:
        return [orders.order_analysis(fmu, fixed, omega, designs, design_space=groups)
                for omega in config.speeds]
    except orders.OrderAnalysisError as error:
        return [{"note": f"not computed: {error}"}]


def mode_table(config: StudyConfig, results: dict) -> dict:
    """The rigid-body modes of the study's best design (optimize.modes): what a mount-rate design
    changes, and what an engineer reads decoupling from, beside every study's result."""
    from .modes import ModesError, modal_table

    best = config.design.from_record(report.chosen_run(results)["best"])
    fixed = {k: v for k, v in config.fixed.items() if k not in EVALUATION_SETTINGS}
    try:
        return {"design": "best found", **modal_table({**fixed, **dict(zip(config.design.names, best.tolist()))})}
    except ModesError as error:
        return {"note": f"not computed: {error}"}


def constraint_values(fmu: Path, config: StudyConfig, design) -> list[dict]:
    """Each constraint's output at the study's best design, at every speed, on a fresh FMU instance."""
    constraints = [Constraint.parse(text) for text in config.constraints]
    names = list(dict.fromkeys(c.name for c in constraints))
    interface = dataclasses.replace(ModelInterface.read(fmu), design=config.design)
    values: dict[str, list[float]] = {name: [] for name in names}
    with FMUDriver(fmu, dict(config.fixed), instance_name="constraints", interface=interface) as driver:
        references = driver.references(names)
        for point in operating_points(config.speeds, config.horizons, config.horizon):
            for name, value in zip(names, driver.peak(design, point.horizon, point.omega, references)):
                values[name].append(value)
    return constraint_record(constraints, values)


def write_outputs(study: Study, helpers, run_info: dict) -> dict:
    """What the finishing phase writes beside results.json (``helpers``: report.write_outputs');
    the study is marked complete by the last write, after every other file is in place (so that
    an interrupted finish is redone)."""
    out = study.out
    study.finished = True
    results = study.results()
    report.write_outputs(results, out, helpers)  # Table 2, the convergence and order figures, report.html
    atomic_write_json(out / "run_info.json", run_info)
    study.save()
    return results


# -- the study from start to finish ------------------------------------------------------------------
def execute(fmu: Path, out: Path, config: StudyConfig | None = None, *, study: Study | None = None,
            workers: int = 1, scheduler: str | None = None, progress: Callable[[Study], Callable] | None = None,
            command: Sequence[str] = (), started: float | None = None,
            interface: ModelInterface | None = None) -> tuple[dict, float]:
    """Run a new study of ``config`` in ``out``, or continue ``study`` (see :func:`resume`), to its
    end; returns (results, wall time [s] since ``started``, a ``time.perf_counter()``).

    ``progress(study)`` makes a progress display: called with ``(study, evaluations)`` after each
    saved generation, ``close()``d when the runs stop. ``command`` is recorded in run_info.json.
    ``interface``: the FMU's model description if the caller has read it already (it is read
    once per command and handed down to every FMU driver).
    """
    started = time.perf_counter() if started is None else started
    config = study.config if study is not None else config
    declared = config.design.names == (interface or ModelInterface.read(fmu)).design.names
    settings = EvaluationSettings(str(fmu), config.horizon, dict(config.fixed), objective=config.objective,
                                  speeds=config.speeds, horizons=config.horizons, interface=interface,
                                  constraints=tuple(Constraint.parse(text) for text in config.constraints),
                                  design=None if declared else config.design)
    return _execute(fmu, out, config, study, settings, workers, scheduler, progress, command, started)


def _execute(fmu, out, config, study, settings, workers, scheduler, progress, command, started):
    # Two helpers are forked before the backend exists (whose worker pool or threads would make
    # forking unsafe) and work on the second core while the runs advance: the first solves the
    # certified optimum (it depends on the settings alone), then both import matplotlib; at the
    # end each draws half of the figures, warm (report.write_outputs). Whatever they cannot do
    # is done here.
    solving = not config.constraints and (study is None or "certified_optimum" not in study.annotations)
    helpers = [None, None]
    try:  # (an interrupt while the second is forked must stop the first: a daemon child that
        # ignores SIGTERM would keep multiprocessing's exit handler waiting for it)
        helpers[0] = aside.helper()
        if helpers[0] is not None:
            if solving:
                helpers[0].submit(solve_certified, config)
            helpers[0].submit(report.warm_figures)
            helpers[1] = aside.helper()
            if helpers[1] is not None:
                helpers[1].submit(report.warm_figures)
        return _execute_with(fmu, out, config, study, settings, workers, scheduler, progress, command, started,
                             tuple(helpers), solving)
    finally:
        for child in helpers:
            if child is not None and child.exitcode is None:
                child.stop()  # an interrupt or an error before the figures


def _solved(helper, submitted: bool):
    """The helper's solve_certified, or None (then certified_optimum solves it here)."""
    if helper is None or not submitted:
        return None
    ok, reference = helper.result()
    return reference if ok else None


def _execute_with(fmu, out, config, study, settings, workers, scheduler, progress, command, started, helpers,
                  solving):
    with open_backend(settings, workers, scheduler, helpers[1]) as evaluator:
        if study is None:
            unbalanced_peaks, message = evaluator.describe(config.design.unbalanced[None, :])[0]
            if message is not None:
                raise StudyError(f"the FMU rejects these settings: {message}")
            study = Study(config, out, max(unbalanced_peaks[config.objective]), unbalanced_peaks)
        if not study.done:
            display = progress(study) if progress is not None else None
            try:
                run_study(study, evaluator, display)
            finally:
                if display is not None:
                    display.close()
        if "certified_optimum" not in study.annotations:
            study.annotations["certified_optimum"] = certified_optimum(study, evaluator, _solved(helpers[0], solving))
            study.save()
    if config.constraints and "constraints" not in study.annotations:
        best = config.design.from_record(report.chosen_run(study.results())["best"])
        records = constraint_values(fmu, config, best)
        study.annotations["constraints"] = {"rules": "Deb (feasible beats infeasible, then the lower objective; "
                                                     "of two infeasible designs the smaller violation)",
                                            "feasible": all(r["satisfied"] for r in records), "at_best": records}
        study.save()
    if "order_analysis" not in study.annotations:
        study.annotations["order_analysis"] = order_analyses(fmu, study.config, study.results())
        study.save()
    if "modes" not in study.annotations:
        study.annotations["modes"] = mode_table(study.config, study.results())
        study.save()
    wall = time.perf_counter() - started
    results = write_outputs(study, helpers if all(helpers) else None, {
        "wall_time_s": wall, "workers": workers, "command": list(command), "python": sys.version,
        "machine": platform.platform(), "cpus": os.cpu_count()})
    return results, wall
