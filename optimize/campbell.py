"""Order tracking over engine speed (``engine-mount campbell``): the amplitude of every engine
order present in the chosen crank phasing, per mount and direction, at each of N speeds, with the
rigid-body mode frequencies of the mount system.

At each speed the analysis is :func:`optimize.orders.cycle_samples` (one steady-state 720 deg
cycle on the FMU's own solver grid, communication point at every grid point) on **one** FMU
driver for the whole map: the FMU keeps the periodic orbit of each speed in its model cache and a
design is only a new combination of that cycle's cached columns, so the second design at a speed
costs one cycle of output, not a new orbit. The amplitudes are those of ``engine-mount orders`` by
construction (same samples, same DFT: tested against the command).

Which orders are shown (:func:`present_orders`): those in the engine's own generalised forcing at
the chosen parameters (its DFT over one 720 deg cycle, an order kept if it reaches
:data:`PRESENT_FRACTION` of the largest), plus order 1 if a design carries balancer mass (the
crank-speed balancers force order 1 only). The paper formulation (all cylinders in phase) repeats
every revolution, so it has no half orders; a real in-line four (0/180/180/0) has no order 1 of
its own; a weak cylinder brings the half orders back.

Modes: the FMU's ``mode_k_frequency`` outputs if its model description has them, else the
in-process model's undamped modes (:meth:`fmu_src.mounts.MountSystem.undamped_modes`). Order k
meets mode f [Hz] at rpm = 60 f / k.

Outputs (docs/campbell.md): ``campbell.csv`` (:data:`CSV_COLUMNS`, one row per speed, design,
order, mount and direction), ``campbell_displacement.png`` and ``campbell_force.png`` (order
tracks against rpm, one panel per mount and direction), ``campbell_diagram.png`` (frequency
against rpm: order rays, mode lines, crossings), ``campbell.json`` (settings and modes); each
written atomically, ``campbell.csv`` last.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .designs import EVALUATION_SETTINGS, REFERENCE_DISPLAY_NAMES, check_design
from .fmu.description import DesignSpace, ModelInterface
from .fmu.driver import EvaluationError, FMUDriver
from .io import atomic_write_bytes, atomic_write_json, atomic_write_text, file_sha256
from .orders import AXES, HALF_ORDERS, ORDERS, axis_amplitudes, cycle_samples

SCHEMA = "engine-mount-aca/campbell/1"
RPM_PER_RAD_S = 30.0 / math.pi
CSV_COLUMNS = ("speed_rpm", "omega_rad_s", "design", "order", "mount", "direction",
               "displacement_amplitude_mm", "transmitted_force_amplitude_N")
# An order of the engine's forcing below this fraction of the largest order is rounding (the
# paper formulation's half orders are 1e-16 of order 1 in the forcing).
PRESENT_FRACTION = 1e-6
FORCING_POINTS = 2880  # crank-angle samples of one 720 deg cycle (0.25 deg) for the forcing's DFT


class CampbellError(RuntimeError):
    """An FMU evaluation of the map failed: the design's ``label``, the speed and the FMU's ``message``."""

    def __init__(self, label: str, omega: float, message: str):
        super().__init__(f"design {label!r} at {omega:g} rad/s ({omega * RPM_PER_RAD_S:.0f} rpm): {message}")
        self.label, self.omega, self.message = label, omega, message


@dataclass
class CampbellMap:
    omega: np.ndarray                                  # (speeds,) rad/s
    orders: tuple[float, ...]                          # the orders present, ascending
    displacement: dict[str, np.ndarray] = field(default_factory=dict)  # label -> (speeds, orders, 3 mounts, 3 axes) m
    force: dict[str, np.ndarray] = field(default_factory=dict)         # label -> same, N
    designs: dict[str, np.ndarray] = field(default_factory=dict)       # label -> design vector
    modes_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))  # rigid-body modes, ascending
    modes_source: str = ""
    space: DesignSpace | None = None                   # of the design vectors; None: the FMU's default

    @property
    def rpm(self) -> np.ndarray:
        return self.omega * RPM_PER_RAD_S


def parameter_values(fixed: Mapping[str, Any]) -> dict:
    """The fixed parameters without a study's evaluation settings (the map sets its own)."""
    return {k: v for k, v in fixed.items() if k not in EVALUATION_SETTINGS}


def forcing_orders(fixed: Mapping[str, Any], omega: float) -> np.ndarray:
    """(half orders,) largest amplitude over the six generalised components of the engine's own
    forcing, orders 0.5 .. 8, at ``omega`` (in-process model: inertia, slap or couple, gas)."""
    from fmu_src.model import model_for

    excitation = model_for(parameter_values(fixed)).excitation
    theta = 4.0 * math.pi * np.arange(FORCING_POINTS) / FORCING_POINTS
    force = excitation.engine_force(theta, omega)                     # (6, T)
    spectrum = 2.0 * np.abs(np.fft.rfft(force, axis=1))[:, 1:HALF_ORDERS + 1] / FORCING_POINTS
    return spectrum.max(axis=0)


def present_orders(fixed: Mapping[str, Any], omega: float, designs: Mapping[str, Sequence[float]] = (),
                   names: Sequence[str] = ("balancer_mass_1", "balancer_mass_2", "balancer_mass_3",
                                           "balancer_mass_4")) -> tuple[float, ...]:
    """The orders of ORDERS present in the chosen phasing (module docstring): those of the engine's
    forcing at ``omega`` above PRESENT_FRACTION of its largest, and order 1 if any design puts mass
    on a crank-speed balancer (``names``: the design variables in the designs' order)."""
    amplitude = forcing_orders(fixed, omega)
    present = {order for order, a in zip(ORDERS, amplitude) if a > PRESENT_FRACTION * amplitude.max()}
    masses = [k for k, name in enumerate(names) if name.startswith("balancer_mass_")]
    if any(np.any(np.asarray(d, dtype=float)[masses] != 0.0) for d in dict(designs).values()):
        present.add(1.0)
    return tuple(sorted(present))


def mode_frequencies(fmu: str | Path, fixed: Mapping[str, Any]) -> tuple[np.ndarray, str]:
    """(rigid-body mode frequencies [Hz] ascending, where they come from): the FMU's modal
    outputs if it has them (read after initialisation), else the in-process model's."""
    interface = ModelInterface.read(fmu)
    names = [f"mode_{k}_frequency" for k in range(1, 7)]
    if all(name in interface.variables for name in names):
        with FMUDriver(fmu, instance_name="modes") as driver:
            row = driver.run(1e-3, 0, names, parameter_values(fixed))[0]
        return np.sort(np.array([row[name] for name in names], dtype=float)), "FMU outputs mode_k_frequency"
    from fmu_src.model import model_for

    omega = np.asarray(model_for(parameter_values(fixed)).system.undamped_modes()[0], dtype=float)
    return np.sort(omega) / (2.0 * math.pi), "in-process model (fmu_src.mounts.MountSystem.undamped_modes)"


def campbell_map(fmu: str | Path, fixed: Mapping[str, Any], omega: Sequence[float],
                 designs: Mapping[str, Sequence[float]], space: DesignSpace | None = None) -> CampbellMap:
    """Per design, speed, present order, mount and direction: the single-sided amplitude of the
    dynamic displacement [m] and transmitted force [N] (optimize.orders' definition), on one FMU
    driver. ``fixed``: FMU parameters (a study's evaluation settings are dropped); the designs are
    vectors of ``space`` (None: the FMU's default design space), which must leave the mounts, and
    so the modes the diagram is drawn against, alone. Raises CampbellError for the first
    evaluation the FMU rejects."""
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 1 or omega.size == 0 or not np.all(np.isfinite(omega) & (omega > 0.0)):
        raise ValueError("omega: one or more finite speeds > 0 rad/s (a stopped engine has no steady cycle)")
    fixed = parameter_values(fixed)
    interface = ModelInterface.read(fmu)
    if space is not None:
        interface = dataclasses.replace(interface, design=space)
    with FMUDriver(fmu, instance_name="campbell", interface=interface) as driver:
        space = driver.interface.design
        checked = {label: check_design(design, space, label) for label, design in designs.items()}
        present = present_orders(fixed, float(omega[len(omega) // 2]), checked, space.names)
        index = [ORDERS.index(order) for order in present]
        result = CampbellMap(omega, present, designs=checked, space=space)
        for label in checked:
            result.displacement[label] = np.zeros((omega.size, len(present), 3, 3))
            result.force[label] = np.zeros((omega.size, len(present), 3, 3))
        for s, w in enumerate(omega):
            for label, design in checked.items():
                try:
                    displacement, force, _ = cycle_samples(driver, fixed, float(w), design)
                except EvaluationError as error:
                    raise CampbellError(label, float(w), error.message) from None
                result.displacement[label][s] = axis_amplitudes(displacement)[index]
                result.force[label][s] = axis_amplitudes(force)[index]
    result.modes_hz, result.modes_source = mode_frequencies(fmu, fixed)
    return result


def crossings(orders: Sequence[float], modes_hz: Sequence[float], low_rpm: float, high_rpm: float) -> list[dict]:
    """Each (order k, mode f) crossing inside [low_rpm, high_rpm]: rpm = 60 f / k."""
    out = []
    for order in orders:
        for m, f in enumerate(modes_hz):
            rpm = 60.0 * float(f) / order
            if low_rpm <= rpm <= high_rpm:
                out.append({"order": float(order), "mode": m + 1, "frequency_hz": float(f), "speed_rpm": rpm})
    return out


# -- outputs -----------------------------------------------------------------------------------------
def campbell_csv(result: CampbellMap) -> str:
    """Long format, one row per speed, design, order, mount and direction; mm and N, floats in
    shortest round-trip form."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for s, (w, rpm) in enumerate(zip(result.omega, result.rpm)):
        for label in result.displacement:
            u, f = result.displacement[label][s], result.force[label][s]
            for k, order in enumerate(result.orders):
                for mount in range(3):
                    for j, axis in enumerate(AXES):
                        writer.writerow([repr(float(rpm)), repr(float(w)), label, f"{order:g}", mount + 1, axis,
                                         repr(float(1e3 * u[k, mount, j])), repr(float(f[k, mount, j]))])
    return buffer.getvalue()


def read_campbell_csv(path: str | Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


ORDER_CMAP = "viridis"
DESIGN_LINES = ("-", "--", ":", "-.")
DISPLAY_NAMES = {**REFERENCE_DISPLAY_NAMES, "design": "best found (the study's design)"}


def _order_colours(orders: Sequence[float]):
    import matplotlib

    cmap = matplotlib.colormaps[ORDER_CMAP]
    return {order: cmap(0.9 * k / max(len(orders) - 1, 1)) for k, order in enumerate(orders)}


def tracks_figure(result: CampbellMap, quantity: str, title: str | None = None) -> bytes:
    """PNG: order tracks against rpm, one panel per mount (rows) and direction (columns), log
    amplitude; one colour per order, one line style per design; a dot on each track where the
    order crosses a rigid-body mode (rpm = 60 f / k). ``quantity``: "displacement" [mm] or "force" [N]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data, scale, unit = ((result.displacement, 1e3, "mm") if quantity == "displacement"
                         else (result.force, 1.0, "N"))
    rpm = result.rpm
    colours = _order_colours(result.orders)
    cross = crossings(result.orders, result.modes_hz, rpm.min(), rpm.max())
    figure, axes = plt.subplots(3, 3, figsize=(13, 9.5), sharex=True)
    top = max(float(scale * a.max()) for a in data.values())
    floor = 1e-5 * top if top > 0 else 1e-12
    for mount in range(3):
        for j, axis_name in enumerate(AXES):
            axis = axes[mount, j]
            for d, values in enumerate(data.values()):
                for k, order in enumerate(result.orders):
                    track = np.maximum(scale * values[:, k, mount, j], floor)
                    axis.plot(rpm, track, color=colours[order], ls=DESIGN_LINES[d % len(DESIGN_LINES)], lw=1.3,
                              label=f"order {order:g}" if d == 0 else None)
                    for c in (c for c in cross if c["order"] == order):
                        axis.plot([c["speed_rpm"]], [max(np.interp(c["speed_rpm"], rpm, scale * values[:, k, mount, j]),
                                                        floor)], "o", ms=3.5, mfc="none", color=colours[order])
            axis.set_yscale("log")
            axis.set_ylim(floor, 2.0 * top)
            axis.grid(alpha=0.3, which="both")
            if mount == 0:
                axis.set_title(f"direction {axis_name}", fontsize=10)
            if j == 0:
                axis.set_ylabel(f"mount {mount + 1}\n{quantity} amplitude [{unit}]")
            if mount == 2:
                axis.set_xlabel("engine speed [rpm]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    for d, label in enumerate(data):
        handles.append(matplotlib.lines.Line2D([], [], color="0.3", ls=DESIGN_LINES[d % len(DESIGN_LINES)]))
        labels.append(DISPLAY_NAMES.get(label, label))
    handles.append(matplotlib.lines.Line2D([], [], color="0.3", marker="o", mfc="none", ls="none"))
    labels.append("order meets a rigid-body mode (rpm = 60 f / k)")
    figure.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)), fontsize=8, frameon=False)
    what = "dynamic displacement" if quantity == "displacement" else "transmitted force"
    figure.suptitle(title or f"Order tracks: {what} amplitude of each order, per mount and direction (single-sided "
                             "amplitude per axis, steady-state cycle at each speed)", fontsize=11)
    figure.tight_layout(rect=(0, 0.06, 1, 0.97))
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    return buffer.getvalue()


RPM_TICKS = (100, 200, 300, 500, 800, 1000, 1500, 2000, 3000, 4000, 5000, 6000, 8000)


def diagram_figure(result: CampbellMap, label: str | None = None) -> bytes:
    """PNG: the Campbell diagram, frequency [Hz] against rpm on log-log axes (so every order's ray
    f = k rpm / 60 is a straight line of slope 1 and the rays are parallel): a ray per present
    order, a horizontal line per rigid-body mode, a cross where they meet (rpm = 60 f / k), and
    along each ray circles whose size follows the largest displacement amplitude over the mounts
    and directions on a log scale over five decades (of design ``label``, default the first)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    label = label or next(iter(result.displacement))
    rpm = result.rpm
    colours = _order_colours(result.orders)
    largest = result.displacement[label].max(axis=(2, 3))  # (speeds, orders)
    top = largest.max()
    decades = np.clip(np.log10(np.maximum(largest, 1e-300) / top) + 5.0, 0.0, 5.0) if top > 0 else 0.0 * largest
    size = 4.0 + 30.0 * decades
    figure, axis = plt.subplots(figsize=(9, 6.2))
    low_f = 0.5 * min(result.modes_hz.min(), min(result.orders) * rpm.min() / 60.0)
    high_f = 1.5 * max(result.orders) * rpm.max() / 60.0
    for m, f in enumerate(result.modes_hz):
        axis.axhline(f, color="0.55", lw=0.8, ls="--")
        axis.text(rpm.max(), f, f"mode {m + 1}: {f:.2f} Hz ", fontsize=6.5, va="bottom", ha="right", color="0.3")
    for k, order in enumerate(result.orders):
        axis.plot(rpm, order * rpm / 60.0, color=colours[order], lw=1.0, label=f"order {order:g}")
        axis.scatter(rpm, order * rpm / 60.0, s=size[:, k], color=colours[order], alpha=0.5, lw=0)
    for c in crossings(result.orders, result.modes_hz, rpm.min(), rpm.max()):
        axis.plot([c["speed_rpm"]], [c["frequency_hz"]], "kx", ms=6)
    axis.plot([], [], "kx", label="order meets mode: rpm = 60 f / k")
    axis.set_xscale("log")
    axis.set_yscale("log")
    axis.set_xlim(rpm.min(), rpm.max())
    axis.set_ylim(low_f, high_f)
    ticks = [t for t in RPM_TICKS if rpm.min() * (1 - 1e-9) <= t <= rpm.max() * (1 + 1e-9)]
    axis.set_xticks(ticks, [f"{t:g}" for t in ticks])
    axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axis.set_xlabel("engine speed [rpm]")
    axis.set_ylabel("frequency [Hz]")
    axis.set_title(f"Campbell diagram, {DISPLAY_NAMES.get(label, label)}\ncircle size: largest dynamic displacement "
                   "amplitude over mounts and directions (log, 5 decades)", fontsize=9)
    axis.grid(alpha=0.3, which="both")
    axis.legend(fontsize=7, loc="upper left", ncol=2)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    return buffer.getvalue()


def campbell_metadata(result: CampbellMap, fmu: str | Path, fixed: Mapping[str, Any], study: dict | None = None,
                      preset: str | None = None) -> dict:
    space = result.space or ModelInterface.read(fmu).design
    return {
        "schema": SCHEMA, "fmu": str(fmu), "fmu_sha256": file_sha256(fmu), "preset": preset,
        "omega_rad_s": {"low": float(result.omega[0]), "high": float(result.omega[-1]),
                        "count": int(result.omega.size)},
        "speed_rpm": {"low": float(result.rpm[0]), "high": float(result.rpm[-1])},
        "fixed_parameters": dict(fixed),
        "orders": list(result.orders),
        "orders_rule": f"orders of the engine's own forcing above {PRESENT_FRACTION:g} of its largest, and order 1 "
                       "when a design carries balancer mass",
        "designs": {label: space.record(d) for label, d in result.designs.items()},
        "study_design": study,
        "modes_hz": [float(f) for f in result.modes_hz], "modes_source": result.modes_source,
        "crossings": crossings(result.orders, result.modes_hz, float(result.rpm.min()), float(result.rpm.max())),
        "columns": list(CSV_COLUMNS),
    }


FIGURES = ("campbell_displacement.png", "campbell_force.png", "campbell_diagram.png")


def write_campbell(out: str | Path, result: CampbellMap, metadata: dict) -> list[Path]:
    """The figures, campbell.json, campbell.csv (its presence marks a complete map), then report.html."""
    from .html_report import write_campbell_report

    out = Path(out)
    atomic_write_bytes(out / FIGURES[0], tracks_figure(result, "displacement"))
    atomic_write_bytes(out / FIGURES[1], tracks_figure(result, "force"))
    atomic_write_bytes(out / FIGURES[2], diagram_figure(result))
    atomic_write_json(out / "campbell.json", metadata)
    atomic_write_text(out / "campbell.csv", campbell_csv(result))
    report = write_campbell_report(out, metadata, summary(result), FIGURES)
    return [out / name for name in FIGURES] + [out / "campbell.json", out / "campbell.csv", report]


def summary(result: CampbellMap) -> str:
    """Terminal text: the orders shown, the modes and where the orders meet them, and per design
    and order the largest displacement and force amplitude over the map (mount, direction, rpm)."""
    rpm = result.rpm
    lines = [f"Order map over {rpm[0]:.0f} to {rpm[-1]:.0f} rpm ({result.omega[0]:g} to {result.omega[-1]:g} rad/s, "
             f"{rpm.size} speeds); orders present in this phasing: {', '.join(f'{o:g}' for o in result.orders)}",
             "Rigid-body modes [Hz] (" + result.modes_source + "): " + ", ".join(f"{f:.2f}" for f in result.modes_hz)]
    cross = crossings(result.orders, result.modes_hz, rpm.min(), rpm.max())
    if cross:
        lines.append("Crossings in range (rpm = 60 f / k): " + ", ".join(
            f"order {c['order']:g} x mode {c['mode']} at {c['speed_rpm']:.0f} rpm" for c in cross))
    for label in result.displacement:
        lines.append(f"{label}: largest amplitude of each order over the map (single-sided, per direction)")
        for k, order in enumerate(result.orders):
            parts = []
            for data, scale, unit in ((result.displacement[label], 1e3, "mm"), (result.force[label], 1.0, "N")):
                s, mount, j = np.unravel_index(np.argmax(data[:, k]), data[:, k].shape)
                parts.append(f"{scale * data[s, k, mount, j]:.4g} {unit} (mount {mount + 1} {AXES[j]}, "
                             f"{rpm[s]:.0f} rpm)")
            lines.append(f"  order {order:>4g}: " + ", ".join(parts))
    return "\n".join(lines)
