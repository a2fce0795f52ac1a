"""Order analysis: the amplitude of each engine order in every mount's dynamic displacement and
transmitted force over the steady-state cycle, for a few labelled designs.

For each design, :func:`order_analysis` simulates one steady-state 720 deg cycle through the FMU
(one driver, reset per design) with a communication point at **every point of the FMU's
internal solver grid** on that cycle (:func:`fmu_src.model.steady_grid_step`; 791 points at the
default 159 rad/s and solver step). Why the grid:

- the samples are the solver's own values, not shortened off-grid RK4 steps;
- the steady cycle on that grid is exactly periodic and the RK4 map is time-invariant on it, so
  a forcing of order k gives a response of order k only: the crank-speed balancers change order 1
  and nothing else, to rounding (tested);
- the highest order the samples resolve is about N/4 (N samples per 720 deg cycle: 197.5 at
  159 rad/s, 74.5 at 420 rad/s, 39.5 at the 785 rad/s the default solver step allows), where the response
  spectrum, gas pulse included, has fallen to below 1e-8 (displacement) and 2e-7 (force) of its
  largest order (above order 40 at 159 rad/s); what folds back onto orders 0.5-8 is smaller still.

Amplitude of order k/2 (k = 1..16, bin k of the N-point DFT over the cycle): per axis the
single-sided amplitude ``2 |X_k| / N``, so that ``a cos(k omega t / 2)`` along one axis has
amplitude ``a``; per mount the 3-vector amplitude ``sqrt(sum over axes of the squared axis
amplitudes)`` (a vector turning on a circle of radius a in a plane has sqrt(2) a; in general it
is sqrt(2) times the rms of that order's vector). Displacement is ``u - u_static`` (outputs
``mount_i_dynamic_displacement_*``), force is ``k u + c u'`` transmitted to the chassis (outputs
``mount_i_force_*``); for orders >= 0.5 the static parts drop out, so the force amplitudes are
those of the dynamic force. The layout of the returned dictionary is :data:`LAYOUT` (and
docs/orders.md).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fmu_src.model import steady_grid_step

from .designs import EVALUATION_SETTINGS, REFERENCE_DISPLAY_NAMES, check_design
from .fmu.description import CYCLE_ANGLE, SPEED_INPUT, DesignSpace, ModelInterface
from .fmu.driver import EvaluationError, FMUDriver

SCHEMA = "engine-mount-aca/order-analysis/1"
HALF_ORDERS = 16                                    # orders 0.5, 1, ..., 8
ORDERS = tuple(k / 2 for k in range(1, HALF_ORDERS + 1))
AXES = "xyz"
DISPLACEMENT_OUTPUTS = tuple(f"mount_{i}_dynamic_displacement_{a}" for i in (1, 2, 3) for a in AXES)
FORCE_OUTPUTS = tuple(f"mount_{i}_force_{a}" for i in (1, 2, 3) for a in AXES)
PAPER_LABEL = "paper_table2_run1"
LAYOUT = """\
{"schema": "engine-mount-aca/order-analysis/1",
 "omega_rad_s": float, "speed_rpm": float, "fixed_parameters": {name: value},
 "samples_per_cycle": int, "sample_step_s": float, "highest_resolved_order": float,
 "orders": [0.5, 1.0, ..., 8.0],
 "designs": {label: {"balancer_mass": [4 floats, kg], "balancer_lead_angle": [4 floats, deg],
                     "mounts": [{"mount": 1 | 2 | 3,
                                 "dynamic_displacement_amplitude_m": [one per order],
                                 "transmitted_force_amplitude_N": [one per order],
                                 "dynamic_displacement_axis_amplitude_m": {"x": [...], "y": [...], "z": [...]},
                                 "transmitted_force_axis_amplitude_N": {"x": [...], "y": [...], "z": [...]}}]}}}"""


class OrderAnalysisError(RuntimeError):
    """An FMU evaluation of the analysis failed: ``label`` and the FMU's ``message``."""

    def __init__(self, label: str, message: str):
        super().__init__(f"design {label!r}: {message}")
        self.label, self.message = label, message


def solver_step_of(driver: FMUDriver, fixed: Mapping[str, Any]) -> float:
    """The solver step these fixed parameters give (their value, else the FMU's start value)."""
    return float(fixed.get("solver_step", driver.interface.start_value("solver_step")))


def cycle_samples(driver: FMUDriver, fixed: Mapping[str, Any], omega: float,
                  design: Sequence[float]) -> tuple[np.ndarray, np.ndarray, float]:
    """Dynamic displacement and transmitted force (N, 3 mounts, 3 axes) at the N grid points
    t = 0, h, ..., (N - 1) h of one steady-state cycle at ``omega``, and h [s]."""
    step = steady_grid_step(omega, solver_step_of(driver, fixed))
    n = round(CYCLE_ANGLE / omega / step)
    names = DISPLACEMENT_OUTPUTS + FORCE_OUTPUTS
    values = {**fixed, SPEED_INPUT: omega, "start_in_steady_state": True, **driver.interface.design.values(design)}
    rows = driver.run(step, n - 1, names, values)
    samples = np.array([[row[name] for name in names] for row in rows])
    if not np.isfinite(samples).all():
        raise EvaluationError(f"non-finite outputs over the cycle at omega = {omega:g} rad/s")
    return samples[:, :9].reshape(n, 3, 3), samples[:, 9:].reshape(n, 3, 3), step


def axis_amplitudes(samples: np.ndarray, half_orders: int = HALF_ORDERS) -> np.ndarray:
    """Single-sided amplitude of orders 0.5 .. half_orders/2 of each axis, (orders, ...) from
    samples (N, ...) over one 720 deg cycle: 2 |X_k| / N (bins below the Nyquist bin only)."""
    n = samples.shape[0]
    if half_orders > (n - 1) // 2:
        raise ValueError(f"{n} samples per cycle resolve orders up to {(n - 1) // 4} only")
    spectrum = np.fft.rfft(samples, axis=0)[1:half_orders + 1]
    return 2.0 * np.abs(spectrum) / n


def vector_amplitudes(axis_amplitude: np.ndarray) -> np.ndarray:
    """(orders, mounts) amplitude of the 3-vector: sqrt of the sum of the squared axis amplitudes."""
    return np.sqrt((axis_amplitude ** 2).sum(axis=-1))


def _mount_records(displacement: np.ndarray, force: np.ndarray) -> list[dict]:
    u_axes, f_axes = axis_amplitudes(displacement), axis_amplitudes(force)  # (orders, 3, 3)
    u_vector, f_vector = vector_amplitudes(u_axes), vector_amplitudes(f_axes)
    return [{"mount": i + 1,
             "dynamic_displacement_amplitude_m": u_vector[:, i].tolist(),
             "transmitted_force_amplitude_N": f_vector[:, i].tolist(),
             "dynamic_displacement_axis_amplitude_m": {a: u_axes[:, i, j].tolist() for j, a in enumerate(AXES)},
             "transmitted_force_axis_amplitude_N": {a: f_axes[:, i, j].tolist() for j, a in enumerate(AXES)}}
            for i in range(3)]


def order_analysis(fmu: str | Path, fixed: Mapping[str, Any], omega: float,
                   designs: Mapping[str, Sequence[float]], design_space: tuple[str, ...] | None = None,
                   space: DesignSpace | None = None) -> dict:
    """Order amplitudes of every mount for each labelled design (8-vector [m1..m4 kg, Δ1..Δ4 deg])
    over one steady-state cycle at ``omega`` [rad/s], with the FMU parameters ``fixed`` (a study's
    --set values as results.json records them: an ``omega`` among them must equal ``omega``, and
    ``start_in_steady_state`` and ``settle_time`` are left out, since the analysis is always of the
    whole steady-state cycle). The design vectors are of the design-space groups ``design_space``
    (None: the FMU's default), or of ``space`` if given (any design space: the mount rates, a
    --vary range). Returns the JSON-ready dictionary
    of :data:`LAYOUT`. Raises OrderAnalysisError if the FMU rejects an evaluation."""
    omega = float(omega)
    if not (math.isfinite(omega) and omega > 0.0):
        raise ValueError(f"omega = {omega!r}: a steady cycle needs a finite speed > 0 rad/s")
    fixed = dict(fixed)
    study_omega = fixed.pop("omega", None)
    if study_omega is not None and float(study_omega) != omega:
        raise ValueError(f"the fixed parameters set omega = {study_omega!r} rad/s, the analysis is at {omega!r} rad/s")
    for name in EVALUATION_SETTINGS:  # a study's way of evaluating; the analysis is of the steady cycle
        fixed.pop(name, None)
    result = {"schema": SCHEMA, "omega_rad_s": omega, "speed_rpm": omega * 30.0 / math.pi,
              "fixed_parameters": fixed, "orders": list(ORDERS), "designs": {}}
    interface = ModelInterface.read(fmu, design_space)
    if space is not None:
        interface = dataclasses.replace(interface, design=space)
    with FMUDriver(fmu, instance_name="orders", interface=interface) as driver:
        space = driver.interface.design
        checked = {label: check_design(design, space, label) for label, design in designs.items()}
        h = steady_grid_step(omega, solver_step_of(driver, fixed))
        n = round(CYCLE_ANGLE / omega / h)
        result.update(samples_per_cycle=n, sample_step_s=h, highest_resolved_order=(n - 1) // 2 / 2)
        for label, design in checked.items():
            try:
                displacement, force, _ = cycle_samples(driver, fixed, omega, design)
            except EvaluationError as error:
                raise OrderAnalysisError(label, error.message) from None
            result["designs"][label] = {**space.record(design), "mounts": _mount_records(displacement, force)}
    return result


DESIGN_COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:purple", "tab:orange")
DISPLAY_NAMES = {**REFERENCE_DISPLAY_NAMES, PAPER_LABEL: "paper's Table 2, run 1",
                 "optimum": "best found (the study's best design)"}
AXIS_MARKERS = {"x": "^", "y": "s", "z": "o"}
FLOOR = 1e-5  # bars below this fraction of a panel's largest amplitude are not drawn (log axis)
NORM_TEXT = ("bars: root-sum-square over the directions, sqrt(Ax² + Ay² + Az²) of the single-sided amplitudes "
             "per direction (markers);\nit can exceed the peak |u| of the cycle, since the directions peak at "
             "different times")


def orders_figure(analysis: Mapping[str, Any], title: str | None = None) -> bytes:
    """PNG: amplitude against order, one panel per mount, dynamic displacement [mm] above and
    transmitted force [N] below, the designs side by side (log axis, from FLOOR x the panel
    maximum): a bar per design of the root-sum-square over the directions (the figure says so),
    with a marker per direction x, y, z at that direction's own amplitude."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import LogLocator

    orders = np.asarray(analysis["orders"])
    labels = list(analysis["designs"])
    width = 0.42 / max(len(labels), 1)
    figure, axes = plt.subplots(2, 3, figsize=(13, 7.6), sharex=True)
    rows = [("dynamic_displacement", 1e3, "dynamic displacement amplitude [mm]", "_amplitude_m"),
            ("transmitted_force", 1.0, "transmitted force amplitude [N]", "_amplitude_N")]
    for row, (key, scale, ylabel, suffix) in enumerate(rows):
        for mount in range(3):
            axis = axes[row, mount]
            records = {label: analysis["designs"][label]["mounts"][mount] for label in labels}
            values = {label: scale * np.asarray(r[key + suffix]) for label, r in records.items()}
            top = max(float(v.max()) for v in values.values())
            floor = FLOOR * top if top > 0 else 1.0
            for n, label in enumerate(labels):
                colour = DESIGN_COLOURS[n % len(DESIGN_COLOURS)]
                x = orders + (n - (len(labels) - 1) / 2) * width
                height = np.where(values[label] > floor, values[label] - floor, 0.0)
                axis.bar(x, height, width=width, bottom=floor, color=colour, alpha=0.55)
                for a in AXES:
                    per_axis = scale * np.asarray(records[label][key + "_axis" + suffix][a])
                    shown = per_axis > floor
                    axis.plot(x[shown], per_axis[shown], ls="none", marker=AXIS_MARKERS[a], ms=3.2,
                              mfc="none" if a == "z" else colour, mec="k", mew=0.5)
            axis.set_yscale("log")
            # minor ticks at 2 and 5 of each decade, not 2..9: the eight per decade on six axes
            # of up to seven decades were a third of the figure's drawing time
            axis.yaxis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
            axis.set_ylim(floor, top * 2.0)
            axis.set_xticks(orders)
            axis.set_xticklabels([f"{o:g}" for o in orders], fontsize=7)
            axis.grid(alpha=0.3, axis="y")
            if row == 0:
                axis.set_title(f"mount {mount + 1}", fontsize=10)
            if mount == 0:
                axis.set_ylabel(ylabel)
            if row == 1:
                axis.set_xlabel("engine order")
    handles = [plt.Rectangle((0, 0), 1, 1, color=DESIGN_COLOURS[n % len(DESIGN_COLOURS)], alpha=0.55)
               for n in range(len(labels))]
    names = [DISPLAY_NAMES.get(label, label) + " (root-sum-square)" for label in labels]
    handles += [Line2D([], [], ls="none", marker=AXIS_MARKERS[a], mfc="0.6" if a != "z" else "none", mec="k")
                for a in AXES]
    names += [f"direction {a}" for a in AXES]
    figure.legend(handles, names, loc="lower center", ncol=len(names), fontsize=7.5, frameon=False)
    figure.suptitle((title or f"Engine orders of the steady-state cycle at {analysis['speed_rpm']:.0f} rpm "
                              f"({analysis['omega_rad_s']:g} rad/s)") + "\n" + NORM_TEXT, fontsize=9.5)
    buffer = io.BytesIO()
    # fixed margins, not tight_layout: measuring every tick label's extent on the six log axes
    # took 0.7 of the figure's 1.8 s (docs/performance.md, "The default study")
    figure.subplots_adjust(left=0.06, right=0.99, bottom=0.1, top=0.865, wspace=0.2, hspace=0.08)
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


CSV_COLUMNS = ("speed_rpm", "omega_rad_s", "design", "order", "mount", "direction", "displacement_amplitude_mm",
               "transmitted_force_amplitude_N")


def orders_csv(analysis: Mapping[str, Any]) -> str:
    """One row per design, order, mount and direction (x, y, z, then ``rss``: the root-sum-square
    over the three, the value the figure's bars show); mm and N, floats in shortest round-trip form."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    speed = (repr(float(analysis["speed_rpm"])), repr(float(analysis["omega_rad_s"])))
    for label, record in analysis["designs"].items():
        for k, order in enumerate(analysis["orders"]):
            for m in record["mounts"]:
                cells = [(a, m["dynamic_displacement_axis_amplitude_m"][a][k],
                          m["transmitted_force_axis_amplitude_N"][a][k]) for a in AXES]
                cells.append(("rss", m["dynamic_displacement_amplitude_m"][k], m["transmitted_force_amplitude_N"][k]))
                for direction, u, f in cells:
                    writer.writerow([*speed, label, f"{order:g}", m["mount"], direction, repr(float(1e3 * u)),
                                     repr(float(f))])
    return buffer.getvalue()


def orders_table(analysis: Mapping[str, Any], mount: int = 2) -> str:
    """A text table of one mount's amplitudes: per order and design, displacement [mm] and force [N]."""
    labels = list(analysis["designs"])
    shown = {label: "best_found" if label == "optimum" else label for label in labels}  # not the certified optimum
    width = max(14, *(len(shown[label]) + 7 for label in labels))
    header = f"{'order':>5}" + "".join(f"{shown[label] + ' [mm]':>{width}}{shown[label] + ' [N]':>{width}}"
                                       for label in labels)
    lines = [f"Mount {mount} at {analysis['speed_rpm']:.0f} rpm ({analysis['omega_rad_s']:g} rad/s): amplitude of "
             "each engine order (root-sum-square over x, y, z; orders.csv has each direction)", header]
    for k, order in enumerate(analysis["orders"]):
        cells = ""
        for label in labels:
            record = analysis["designs"][label]["mounts"][mount - 1]
            cells += (f"{1e3 * record['dynamic_displacement_amplitude_m'][k]:>{width}.4e}"
                      f"{record['transmitted_force_amplitude_N'][k]:>{width}.4e}")
        lines.append(f"{order:>5g}" + cells)
    return "\n".join(lines)
