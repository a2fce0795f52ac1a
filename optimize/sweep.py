"""``engine-mount sweep``: the three steady-state peaks of EngineMount.fmu against engine speed.

At each of N equally spaced speeds, one FMU evaluation per design: the start value of ``omega``
is that speed, ``start_in_steady_state`` is true and one step covers one 720 deg cycle
(4 pi / omega), so the peaks are those of the periodic steady state (:mod:`optimize.steady`).
Designs: the unbalanced engine (all balancer masses 0) and, with ``--design RESULTS_DIR``, the
best design of that study. Outputs (docs/sweep.md): ``sweep.csv`` (layout :data:`CSV_COLUMNS`),
``sweep.png`` and ``sweep.json`` (settings, designs, natural frequencies), each written
atomically; ``sweep.csv`` is written last, so a directory holding it holds a complete sweep.

The library functions (:func:`run_sweep`, :func:`sweep_csv`, :func:`sweep_figure`) take plain
values and neither parse arguments nor print; :func:`main` is the command line on top.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import fmpy
import numpy as np

from .io import atomic_write_bytes, atomic_write_text
from fmu_src.simulation import PEAK_OUTPUTS

from .designs import EVALUATION_SETTINGS, UNBALANCED, DesignError, check_design, design_record, load_best_design
from .evaluation import SINGLE_THREAD_ENV  # one BLAS thread: same arithmetic in workers and here
from .fmu_runner import EvaluationError, FMUInstance
from .steady import captured_fmu_messages, steady_state_peaks

SCHEMA = "engine-mount-aca/sweep/1"
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
PEAK_UNITS = {"peak_mount_displacement": "m", "peak_dynamic_mount_displacement": "m",
              "peak_dynamic_mount_force": "N"}
# Evaluation settings a sweep fixes itself: the speed, the steady start, and the peak window
# (the whole cycle), so --set must not change them.
SWEEP_SETTINGS = EVALUATION_SETTINGS  # omega, start_in_steady_state, settle_time
RESONANCE_ORDERS = (0.5, 1.0, 2.0)  # engine orders whose crossings with the mount modes are drawn
LOG_SCALE_RATIO = 30.0  # a panel whose values span more than this factor gets a log axis


def csv_columns(labels: Sequence[str]) -> list[str]:
    """``omega_rad_s, speed_rpm``, then per design label the three peaks with their units."""
    return ["omega_rad_s", "speed_rpm"] + [f"{label}_{name}_{PEAK_UNITS[name]}"
                                          for label in labels for name in PEAK_OUTPUTS]


CSV_COLUMNS = csv_columns(["unbalanced", "design"])  # the layout with --design (without: the first 5)


class SweepError(RuntimeError):
    """An evaluation of the sweep failed: ``omega``, ``label`` and the FMU's ``message``."""

    def __init__(self, omega: float, label: str, message: str):
        super().__init__(f"omega = {omega:g} rad/s, design {label!r}: {message}")
        self.omega, self.label, self.message = omega, label, message


def speeds(low: float, high: float, count: int) -> np.ndarray:
    """``count`` equally spaced speeds from ``low`` to ``high`` inclusive [rad/s]."""
    return np.linspace(float(low), float(high), int(count))


def parse_speed_range(text: str) -> tuple[float, float, int]:
    """``LOW:HIGH:N`` -> (low, high, n); ValueError with a one-line reason naming the rule broken."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"{text!r} is not LOW:HIGH:N (speeds in rad/s, N the number of speeds)")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{text!r}: LOW and HIGH must be numbers (rad/s)") from None
    try:
        count = int(parts[2])
    except ValueError:
        raise ValueError(f"{text!r}: N must be an integer >= 2") from None
    if not (math.isfinite(low) and low > 0.0):
        raise ValueError(f"{text!r}: LOW must be a finite speed > 0 rad/s (omega = 0 is a stopped engine, "
                         "which has no steady cycle)")
    if not (math.isfinite(high) and high > low):
        raise ValueError(f"{text!r}: HIGH must be a finite speed > LOW = {low:g} rad/s")
    if count < 2:
        raise ValueError(f"{text!r}: N must be an integer >= 2, got {count}")
    return low, high, count


@dataclass
class SweepResult:
    omega: np.ndarray                                   # (n,) rad/s
    peaks: dict[str, np.ndarray] = field(default_factory=dict)   # label -> (n, 3) in PEAK_OUTPUTS order
    designs: dict[str, tuple] = field(default_factory=dict)      # label -> 8-vector

    @property
    def rpm(self) -> np.ndarray:
        return self.omega * RPM_PER_RAD_S


# -- evaluation ------------------------------------------------------------------------------------
def _evaluate_tasks(instance: FMUInstance, fixed: Mapping[str, Any], tasks) -> list:
    """(peaks or None, message or None) for each (label, design, omega)."""
    out = []
    for _, design, omega in tasks:
        try:
            out.append((steady_state_peaks(instance, fixed, omega, design), None))
        except EvaluationError as error:
            out.append((None, error.message))
    return out


_WORKER: dict[str, Any] = {}


def _worker_start(fmu: str, fixed: dict, directory: str) -> None:
    _WORKER["instance"] = FMUInstance(fmu, fixed, instance_name=f"sweep-{os.getpid()}", unzip_directory=directory)
    _WORKER["fixed"] = fixed


def _worker_evaluate(tasks) -> list:
    return _evaluate_tasks(_WORKER["instance"], _WORKER["fixed"], tasks)


def evaluate_cycles(fmu: str | Path, fixed: Mapping[str, Any], tasks: Sequence[tuple], workers: int = 1) -> list:
    """Evaluate independent steady-state cycles ``(label, design, omega)``; results in task order.

    One FMU instance per process, reset per evaluation; with ``workers`` > 1 the tasks are split
    into contiguous chunks over spawned worker processes. BLAS runs single-threaded everywhere,
    so the values are identical whatever the number of workers."""
    fixed = dict(fixed)
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)  # inherited by spawned workers before numpy loads
    directory = tempfile.mkdtemp(prefix="engine_mount_sweep_")
    try:
        if workers <= 1 or len(tasks) <= 1:
            with captured_fmu_messages():
                instance = FMUInstance(fmu, fixed, instance_name="sweep", unzip_directory=directory)
                try:
                    return _evaluate_tasks(instance, fixed, tasks)
                finally:
                    instance.close()
        fmpy.extract(str(fmu), directory)  # once, shared read-only by the workers
        chunks = [list(c) for c in np.array_split(np.arange(len(tasks)), min(workers, len(tasks))) if len(c)]
        with ProcessPoolExecutor(len(chunks), mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_start, initargs=(str(fmu), fixed, directory)) as pool:
            parts = list(pool.map(_worker_evaluate, [[tasks[i] for i in chunk] for chunk in chunks]))
        return [result for part in parts for result in part]
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        shutil.rmtree(directory, ignore_errors=True)


def run_sweep(fmu: str | Path, fixed: Mapping[str, Any], omega: Sequence[float],
              designs: Mapping[str, Sequence[float]], workers: int = 1) -> SweepResult:
    """The three steady-state peaks of each labelled design (8-vector) at each speed [rad/s].

    ``fixed`` holds FMU parameters for every evaluation; it must not set the sweep's own
    settings (SWEEP_SETTINGS). Raises SweepError at the first failed evaluation."""
    clash = sorted(set(fixed) & set(SWEEP_SETTINGS))
    if clash:
        raise ValueError(f"fixed parameters {clash} are set by the sweep itself (one steady-state cycle per speed)")
    omega = np.asarray(omega, dtype=float)
    checked = {label: check_design(design, label) for label, design in designs.items()}
    tasks = [(label, design, float(w)) for label, design in checked.items() for w in omega]
    results = evaluate_cycles(fmu, fixed, tasks, workers)
    sweep = SweepResult(omega, designs=checked)
    for (label, _, w), (values, message) in zip(tasks, results):
        if message is not None:
            raise SweepError(w, label, message)
    for index, label in enumerate(checked):
        block = results[index * len(omega):(index + 1) * len(omega)]
        sweep.peaks[label] = np.array([values for values, _ in block], dtype=float).reshape(len(omega), 3)
    return sweep


# -- outputs -----------------------------------------------------------------------------------------
def sweep_csv(sweep: SweepResult) -> str:
    """The CSV text: a header of csv_columns(labels), one row per speed, floats in shortest
    round-trip form (exact)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    labels = list(sweep.peaks)
    writer.writerow(csv_columns(labels))
    for k, (w, rpm) in enumerate(zip(sweep.omega, sweep.rpm)):
        writer.writerow([repr(float(w)), repr(float(rpm))]
                        + [repr(float(v)) for label in labels for v in sweep.peaks[label][k]])
    return buffer.getvalue()


def read_sweep_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Column name -> values of a sweep.csv."""
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    header, body = rows[0], rows[1:]
    return {name: np.array([float(row[i]) for row in body]) for i, name in enumerate(header)}


def natural_frequencies(fixed: Mapping[str, Any]) -> np.ndarray:
    """Undamped natural frequencies [rad/s] of the mount system, from the in-process model
    (``fmu_src.model.model_for(values).system.undamped_modes()``), ascending."""
    from fmu_src.model import model_for

    values = {k: v for k, v in fixed.items() if k not in SWEEP_SETTINGS}
    return np.asarray(model_for(values).system.undamped_modes()[0], dtype=float)


def resonance_speeds(natural: Sequence[float], orders: Sequence[float] = RESONANCE_ORDERS) -> dict[float, np.ndarray]:
    """Engine speed [rad/s] at which each engine order meets each natural frequency: omega_n / order."""
    return {float(order): np.asarray(natural, dtype=float) / order for order in orders}


DESIGN_STYLES = {"unbalanced": {"color": "tab:red", "lw": 1.6}, "design": {"color": "tab:blue", "lw": 1.6}}
DISPLAY_NAMES = {"unbalanced": "unbalanced (all balancer masses 0)", "design": "design (best of the study)"}


def sweep_figure(sweep: SweepResult, natural: Sequence[float] | None = None,
                 orders: Sequence[float] = RESONANCE_ORDERS, title: str | None = None) -> bytes:
    """PNG: total peak [mm], dynamic peak [mm] and dynamic force peak [N] against rpm, one line
    per design, with vertical lines where an engine order meets an undamped mount mode (the
    in-process model's frequencies ``natural`` [rad/s] divided by each of ``orders``). A panel
    whose values span more than LOG_SCALE_RATIO gets a logarithmic axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("peak_mount_displacement", 1e3, "peak mount displacement [mm]\n(static + dynamic)"),
              ("peak_dynamic_mount_displacement", 1e3, "peak dynamic mount\ndisplacement [mm]"),
              ("peak_dynamic_mount_force", 1.0, "peak dynamic mount\nforce [N]")]
    figure, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    rpm = sweep.rpm
    for axis, (name, scale, ylabel) in zip(axes, panels):
        column = PEAK_OUTPUTS.index(name)
        for label, peaks in sweep.peaks.items():
            style = DESIGN_STYLES.get(label, {})
            axis.plot(rpm, scale * peaks[:, column], label=DISPLAY_NAMES.get(label, label),
                      marker="." if len(rpm) <= 40 else None, **style)
        axis.set_ylabel(ylabel)
        axis.grid(alpha=0.3)
        shown = np.concatenate([peaks[:, column] for peaks in sweep.peaks.values()])
        if shown.min() > 0.0 and shown.max() / shown.min() > LOG_SCALE_RATIO:
            axis.set_yscale("log")  # e.g. resonances at low speed beside the plateau above them
        else:
            axis.set_ylim(bottom=0.0)
    if natural is not None and len(natural):
        styles = {0.5: ":", 1.0: "--", 2.0: "-."}
        low, high = rpm.min(), rpm.max()
        for order, crossing in resonance_speeds(natural, orders).items():
            shown = [w * RPM_PER_RAD_S for w in crossing if low <= w * RPM_PER_RAD_S <= high]
            for n, x in enumerate(shown):
                for axis in axes:
                    axis.axvline(x, color="0.45", lw=0.9, ls=styles.get(order, "-"),
                                 label=(f"undamped mount mode / order {order:g} (in-process model)"
                                        if axis is axes[0] and n == 0 else None))
    axes[0].legend(fontsize=7.5, loc="best")
    axes[-1].set_xlabel("engine speed [rpm]")
    axes[0].set_title(title or "Steady-state peaks against engine speed (one 720° cycle per speed)", fontsize=10)
    buffer = io.BytesIO()
    figure.tight_layout()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


def sweep_metadata(sweep: SweepResult, fmu: str | Path, fixed: Mapping[str, Any], natural: Sequence[float],
                   study: dict | None = None) -> dict:
    """sweep.json: what was swept, with which FMU and parameters, and the mount modes."""
    return {
        "schema": SCHEMA,
        "fmu": str(fmu), "fmu_sha256": hashlib.sha256(Path(fmu).read_bytes()).hexdigest(),
        "omega_rad_s": {"low": float(sweep.omega[0]), "high": float(sweep.omega[-1]), "count": int(len(sweep.omega))},
        "fixed_parameters": dict(fixed),
        "evaluation": "per speed and design: start value of omega = the speed, start_in_steady_state = true, "
                      "one step over one 720 deg cycle (4 pi / omega); the peaks over that cycle's solver grid",
        "designs": {label: design_record(d) for label, d in sweep.designs.items()},
        "study_design": study,
        "columns": csv_columns(list(sweep.peaks)),
        "undamped_natural_frequencies_rad_s": [float(w) for w in natural],
        "resonance_speeds_rad_s": {f"{order:g}": [float(w) for w in speeds_]
                                   for order, speeds_ in resonance_speeds(natural).items()},
    }


def write_sweep(out: str | Path, sweep: SweepResult, metadata: dict, natural: Sequence[float]) -> list[Path]:
    """sweep.png, sweep.json, then sweep.csv (last: its presence marks a complete sweep)."""
    out = Path(out)
    atomic_write_bytes(out / "sweep.png", sweep_figure(sweep, natural))
    atomic_write_text(out / "sweep.json", json.dumps(metadata, indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "sweep.csv", sweep_csv(sweep))
    return [out / "sweep.png", out / "sweep.json", out / "sweep.csv"]


# -- command line ------------------------------------------------------------------------------------
def register(subparsers) -> None:
    """Add the ``sweep`` subcommand to the CLI's subparsers."""
    from .command_line import DEFAULT_FMU, _assignment, _positive_int

    parser = subparsers.add_parser(
        "sweep", help="steady-state peaks (total, dynamic, dynamic force) against engine speed, unbalanced and "
                      "a study's best design")
    parser.add_argument("--omega", required=True, metavar="LOW:HIGH:N",
                        help="N equally spaced speeds from LOW to HIGH rad/s (LOW > 0, HIGH > LOW, N >= 2)")
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="also sweep the best design of this study or run (its results.json); its fixed "
                             "parameters apply too, --set overrides them")
    parser.add_argument("--fmu", type=Path, default=DEFAULT_FMU,
                        help=f"the FMU (default {DEFAULT_FMU}; built with build_fmu.py if missing)")
    parser.add_argument("--set", dest="fixed", action="append", type=_assignment, default=[], metavar="NAME=VALUE",
                        help="set an FMU parameter for every evaluation; repeatable (not omega, "
                             "start_in_steady_state or settle_time, which the sweep sets)")
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="worker processes, each with one FMU instance (default 1; same results)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (sweep.csv, sweep.png, sweep.json)")
    parser.set_defaults(func=main)


def main(args) -> int:
    from .command_line import report_errors

    return report_errors("sweep", _sweep, args, "nothing was written")


def _sweep(args) -> int:
    from .command_line import UsageError, fixed_parameters, resolve_fmu, writable_directory
    from .fmu_runner import FMUError, ModelInterface

    try:
        low, high, count = parse_speed_range(args.omega)
    except ValueError as error:
        raise UsageError(f"--omega {error}") from None
    study = None
    fixed: dict[str, Any] = {}
    if args.design is not None:
        try:
            study = load_best_design(args.design)
        except DesignError as error:
            raise UsageError(f"--design {error}") from None
    out = writable_directory(args.out, refuse="sweep.csv", why="a sweep (sweep.csv); choose another directory")
    fmu = resolve_fmu(args.fmu)
    try:
        interface = ModelInterface.read(fmu)
    except FMUError as error:
        raise UsageError(str(error)) from None
    if study is not None:
        try:
            fixed.update(study.engine_parameters(interface.convert))
        except DesignError as error:
            raise UsageError(f"--design {str(args.design)!r}: {error}") from None
    for name, value in args.fixed:
        if name in SWEEP_SETTINGS:
            raise UsageError(f"--set {name}={value}: the sweep sets {name} itself (each speed of --omega "
                             "in steady state, over one whole cycle)")
    fixed.update(fixed_parameters(interface, args.fixed))
    designs = {"unbalanced": UNBALANCED}
    if study is not None:
        designs["design"] = study.design
    # One evaluation first, so that a parameter the FMU rejects is reported as such.
    check = evaluate_cycles(fmu, fixed, [("unbalanced", UNBALANCED, low)])
    if check[0][1] is not None:
        raise UsageError(f"the FMU rejects these settings: {check[0][1]}")
    try:
        sweep = run_sweep(fmu, fixed, speeds(low, high, count), designs, workers=args.workers)
    except SweepError as error:
        raise UsageError(f"--omega {args.omega}: the FMU rejects omega = {error.omega:g} rad/s: {error.message}") from None
    natural = natural_frequencies(fixed)
    metadata = sweep_metadata(sweep, fmu, fixed, natural, study.record() if study else None)
    write_sweep(out, sweep, metadata, natural)
    dynamic = PEAK_OUTPUTS.index("peak_dynamic_mount_displacement")
    for label, peaks in sweep.peaks.items():
        print(f"{label}: peak dynamic mount displacement {1e3 * peaks[:, dynamic].min():.4f} to "
              f"{1e3 * peaks[:, dynamic].max():.4f} mm over {low:g} to {high:g} rad/s ({count} speeds)")
    print(f"Results in {out}/: sweep.csv, sweep.png, sweep.json")
    return 0
