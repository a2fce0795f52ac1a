"""The steady-state peaks of EngineMount.fmu against engine speed (``engine-mount sweep``).

At each of N equally spaced speeds, one FMU evaluation per design: the start value of ``omega``
is that speed, ``start_in_steady_state`` is true and one step covers one 720 deg cycle
(4 pi / omega), so the peaks are those of the periodic steady state; the (design, speed)
evaluations go through the execution layer (:class:`~optimize.execution.local.LocalEvaluator`).
Designs: the unbalanced engine (all balancer masses 0) and, with ``--design RESULTS_DIR``, the
best design of that study. Outputs (docs/sweep.md): ``sweep.csv`` (layout :func:`csv_columns`),
``sweep.png`` and ``sweep.json`` (settings, designs, natural frequencies), each written
atomically; ``sweep.csv`` is written last, so a directory holding it holds a complete sweep.

The functions here take plain values and neither parse arguments nor print; the command line
is :mod:`optimize.cli.sweep`.
"""
from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .designs import EVALUATION_SETTINGS, REFERENCE_DISPLAY_NAMES, check_design
from .execution.local import EvaluationSettings, LocalEvaluator
from .fmu.description import DesignSpace, ModelInterface, cycle_duration
from .io import atomic_write_bytes, atomic_write_json, atomic_write_text, file_sha256

SCHEMA = "engine-mount-aca/sweep/1"
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
# Evaluation settings a sweep fixes itself: the speed, the steady start, and the peak window
# (the whole cycle), so --set must not change them.
SWEEP_SETTINGS = EVALUATION_SETTINGS  # omega, start_in_steady_state, settle_time
# Engine orders whose crossings with the mount modes may be drawn: the low orders that meet the
# rigid-body modes inside the usual speed range, each drawn only if the phasing has it.
RESONANCE_ORDERS = (0.5, 1.0, 1.5, 2.0)
LOG_SCALE_RATIO = 30.0  # a panel whose values span more than this factor gets a log axis


def csv_columns(labels: Sequence[str], units: Mapping[str, str]) -> list[str]:
    """``omega_rad_s, speed_rpm``, then per design label each peak output of ``units`` (peak
    output -> SI unit, in the FMU's order) with its unit."""
    return ["omega_rad_s", "speed_rpm"] + [f"{label}_{name}_{unit}"
                                          for label in labels for name, unit in units.items()]


class SweepError(RuntimeError):
    """An evaluation of the sweep failed: the design's ``label`` and the FMU's ``message``."""

    def __init__(self, label: str, message: str):
        super().__init__(f"design {label!r}: {message}")
        self.label, self.message = label, message


def speeds(low: float, high: float, count: int) -> np.ndarray:
    """``count`` equally spaced speeds from ``low`` to ``high`` inclusive [rad/s]."""
    return np.linspace(float(low), float(high), int(count))


def parse_speed_range(text: str, unit: str = "rad/s") -> tuple[float, float, int]:
    """``LOW:HIGH:N`` -> (low, high, n) in ``unit``; ValueError with a one-line reason naming the rule broken."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"{text!r} is not LOW:HIGH:N (speeds in {unit}, N the number of speeds)")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{text!r}: LOW and HIGH must be numbers ({unit})") from None
    try:
        count = int(parts[2])
    except ValueError:
        raise ValueError(f"{text!r}: N must be an integer >= 2") from None
    if not (math.isfinite(low) and low > 0.0):
        raise ValueError(f"{text!r}: LOW must be a finite speed > 0 {unit} (omega = 0 is a stopped engine, "
                         "which has no steady cycle)")
    if not (math.isfinite(high) and high > low):
        raise ValueError(f"{text!r}: HIGH must be a finite speed > LOW = {low:g} {unit}")
    if count < 2:
        raise ValueError(f"{text!r}: N must be an integer >= 2, got {count}")
    return low, high, count


@dataclass
class SweepResult:
    omega: np.ndarray                                   # (n,) rad/s
    peaks: dict[str, np.ndarray] = field(default_factory=dict)   # label -> (n, outputs) in the order of units
    designs: dict[str, np.ndarray] = field(default_factory=dict)  # label -> design vector
    units: dict[str, str] = field(default_factory=dict)           # peak output -> SI unit, the FMU's order
    space: DesignSpace | None = None                              # of the design vectors; None: the FMU's default

    @property
    def outputs(self) -> tuple[str, ...]:
        """The peak outputs swept (the FMU's, ModelInterface.peak_outputs), in column order."""
        return tuple(self.units)

    @property
    def rpm(self) -> np.ndarray:
        return self.omega * RPM_PER_RAD_S


# -- evaluation ------------------------------------------------------------------------------------
def run_sweep(fmu: str | Path, fixed: Mapping[str, Any], omega: Sequence[float],
              designs: Mapping[str, Sequence[float]], workers: int = 1, space: DesignSpace | None = None
              ) -> SweepResult:
    """The three steady-state peaks of each labelled design at each speed [rad/s].

    ``fixed`` holds FMU parameters for every evaluation; it must not set the sweep's own
    settings (SWEEP_SETTINGS). The designs are vectors of ``space`` (None: the FMU's default
    design space). Raises SweepError for the first design the FMU rejects."""
    clash = sorted(set(fixed) & set(SWEEP_SETTINGS))
    if clash:
        raise ValueError(f"fixed parameters {clash} are set by the sweep itself (one steady-state cycle per speed)")
    interface = ModelInterface.read(fmu)
    omega = np.asarray(omega, dtype=float)
    checked = {label: check_design(design, space or interface.design, label) for label, design in designs.items()}
    settings = EvaluationSettings(str(fmu), cycle_duration(omega[0]), {**fixed, "start_in_steady_state": True},
                                  speeds=tuple(float(w) for w in omega),
                                  horizons=tuple(cycle_duration(w) for w in omega),
                                  design=space if space is not None and space.names != interface.design.names
                                  else None)
    with LocalEvaluator(settings, workers=workers) as evaluator:
        described = evaluator.describe(np.array(list(checked.values())))
    # the columns are the FMU's own peak outputs, read from its model description
    sweep = SweepResult(omega, designs=checked, space=space,
                        units={n: interface.variables[n].unit for n in interface.peak_outputs()})
    for label, (peaks, message) in zip(checked, described, strict=True):
        if message is not None:
            raise SweepError(label, message)
        sweep.peaks[label] = np.array([peaks[name] for name in sweep.outputs], dtype=float).T
    return sweep


# -- outputs -----------------------------------------------------------------------------------------
def sweep_csv(sweep: SweepResult) -> str:
    """The CSV text: a header of csv_columns(labels), one row per speed, floats in shortest
    round-trip form (exact)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    labels = list(sweep.peaks)
    writer.writerow(csv_columns(labels, sweep.units))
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


def resonance_orders(sweep: SweepResult, fixed: Mapping[str, Any], names: Sequence[str]) -> tuple[float, ...]:
    """The orders of RESONANCE_ORDERS present in the chosen phasing (optimize.campbell.present_orders,
    at the middle speed of the sweep, with the sweep's designs; ``names``: their design variables)."""
    from .campbell import present_orders

    present = present_orders(fixed, float(sweep.omega[len(sweep.omega) // 2]), sweep.designs, names)
    return tuple(order for order in RESONANCE_ORDERS if order in present)


def resonance_speeds(natural: Sequence[float], orders: Sequence[float] = RESONANCE_ORDERS) -> dict[float, np.ndarray]:
    """Engine speed [rad/s] at which each engine order meets each natural frequency: omega_n / order."""
    return {float(order): np.asarray(natural, dtype=float) / order for order in orders}


DESIGN_STYLES = {"unbalanced": {"color": "tab:red", "lw": 1.6}, "start": {"color": "tab:red", "lw": 1.6},
                 "design": {"color": "tab:blue", "lw": 1.6}}
DISPLAY_NAMES = {**REFERENCE_DISPLAY_NAMES, "design": "best found (the study's design)"}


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
        column = sweep.outputs.index(name)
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
        styles = {0.5: ":", 1.0: "--", 1.5: (0, (1, 1)), 2.0: "-."}
        low, high = rpm.min(), rpm.max()
        for order, crossing in resonance_speeds(natural, orders).items():
            shown = [w * RPM_PER_RAD_S for w in crossing if low <= w * RPM_PER_RAD_S <= high]
            for n, x in enumerate(shown):
                for axis in axes:
                    axis.axvline(x, color="0.45", lw=0.9, ls=styles.get(order, "-"),
                                 label=(f"order {order:g} meets an undamped mount mode (in-process model)"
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
                   study: dict | None = None, preset: str | None = None) -> dict:
    """sweep.json: what was swept, with which FMU and parameters, the mount modes and the orders
    present in the phasing whose crossings with them are drawn."""
    space = sweep.space or ModelInterface.read(fmu).design
    orders = resonance_orders(sweep, fixed, space.names)
    return {
        "schema": SCHEMA,
        "fmu": str(fmu), "fmu_sha256": file_sha256(fmu), "preset": preset,
        "omega_rad_s": {"low": float(sweep.omega[0]), "high": float(sweep.omega[-1]), "count": int(len(sweep.omega))},
        "fixed_parameters": dict(fixed),
        "evaluation": "per speed and design: start value of omega = the speed, start_in_steady_state = true, "
                      "one step over one 720 deg cycle (4 pi / omega); the peaks over that cycle's solver grid",
        "designs": {label: space.record(d) for label, d in sweep.designs.items()},
        "study_design": study,
        "columns": csv_columns(list(sweep.peaks), sweep.units),
        "undamped_natural_frequencies_rad_s": [float(w) for w in natural],
        "resonance_orders": list(orders),
        "resonance_speeds_rad_s": {f"{order:g}": [float(w) for w in speeds_]
                                   for order, speeds_ in resonance_speeds(natural, orders).items()},
    }


def write_sweep(out: str | Path, sweep: SweepResult, metadata: dict, natural: Sequence[float]) -> list[Path]:
    """sweep.png, sweep.json, sweep.csv (its presence marks a complete sweep), then report.html."""
    out = Path(out)
    atomic_write_bytes(out / "sweep.png", sweep_figure(sweep, natural, metadata.get("resonance_orders",
                                                                                   RESONANCE_ORDERS)))
    atomic_write_json(out / "sweep.json", metadata)
    atomic_write_text(out / "sweep.csv", sweep_csv(sweep))
    from .html_report import write_sweep_report

    return [out / "sweep.png", out / "sweep.json", out / "sweep.csv", write_sweep_report(out, metadata)]
