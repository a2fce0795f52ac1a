"""The rigid-body modes of the block on its mounts: frequencies, kinetic-energy distribution and
dominant coordinate of each, as a table, a JSON record and a figure (``engine-mount modes``).

The modes come from the in-process model (the FMU's own code, as the sweep's mode lines do): the
FMU reports each mode's frequency, largest energy share and dominant coordinate as outputs, and
this adds the whole 6 x 6 energy distribution a mount engineer reads decoupling from.
"""
from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np

from fmu_src.model import EngineMountModel
from fmu_src.mounts import COORDINATES
from fmu_src.parameters import ParameterError

MODE_NAMES = ("mode_{}_frequency", "mode_{}_energy_fraction", "mode_{}_dominant_dof")
MOUNT_RATE_NAMES = tuple(f"mount_{i}_k{a}" for i in (1, 2, 3) for a in "xyz")


class ModesError(ValueError):
    """Parameter values the model refuses; the message names the parameter and the allowed range."""


def assignments(texts) -> dict:
    """``--set NAME=VALUE`` texts converted to each parameter's kind (the model checks the ranges)."""
    from fmu_src import parameters

    values = {}
    for text in texts:
        name, separator, value = text.partition("=")
        name = name.strip()
        if not separator or not name:
            raise ModesError(f"--set {text!r}: give NAME=VALUE")
        spec = parameters.SPECS.get(name)
        if spec is None:
            raise ModesError(f"--set {name}={value}: {name} is not a parameter of the model "
                             "(engine-mount parameters lists them)")
        if spec.kind is bool:
            converted = {"true": True, "1": True, "false": False, "0": False}.get(value.strip().lower(), value)
        elif spec.kind is str:
            converted = value
        else:
            try:
                converted = float(value)
            except ValueError:
                raise ModesError(f"--set {name}={value}: {spec.allowed_text()}") from None
        values[name] = converted
    return values


def study_design(directory):
    """(design space, best design) of the study or run in ``directory``, from its results.json
    (which records its design space: the balancer discs, the mount rates, ...)."""
    from .designs import DesignError, load_study_design

    try:
        return load_study_design(directory)
    except DesignError as error:
        raise ModesError(f"--design {error}") from None


def modal_table(values: Mapping[str, Any]) -> dict[str, Any]:
    """The modes for these parameter values (the rest at their defaults), JSON-ready:
    ``modes`` (one record per mode, ascending frequency) and ``energy`` (coordinate -> the share
    of that coordinate in each mode's kinetic energy)."""
    try:
        modes = EngineMountModel(values).modes
    except ParameterError as error:
        raise ModesError(str(error)) from None
    records = []
    for n in range(6):
        records.append({
            "mode": n + 1,
            "frequency": float(modes.frequency[n]),
            "energy_fraction": float(modes.energy_fraction[n]),
            "dominant_dof": int(modes.dominant[n]),
            "dominant_coordinate": COORDINATES[modes.dominant[n] - 1],
            "energy": {c: float(modes.energy[k, n]) for k, c in enumerate(COORDINATES)},
        })
    return {"coordinates": list(COORDINATES), "modes": records}


def modes_text(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """One Markdown table per labelled modal table: frequency, dominant coordinate, energy shares."""
    lines = []
    for label, table in tables.items():
        if lines:
            lines.append("")
        lines.append(f"{label}:")
        lines.append("| mode | f [Hz] | dominant | share | " + " | ".join(table["coordinates"]) + " |")
        lines.append("| ---: | ---: | :--- | ---: | " + " | ".join("---:" for _ in table["coordinates"]) + " |")
        for record in table["modes"]:
            shares = " | ".join(f"{record['energy'][c]:.3f}" for c in table["coordinates"])
            lines.append(f"| {record['mode']} | {record['frequency']:.3f} | {record['dominant_coordinate']} | "
                         f"{record['energy_fraction']:.3f} | {shares} |")
    return "\n".join(lines)


def modes_figure(tables: Mapping[str, Mapping[str, Any]]) -> bytes:
    """PNG: for each labelled table, the kinetic-energy distribution of every mode as a stacked
    bar at its frequency label, the dominant coordinate named above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    count = len(tables)
    figure, axes = plt.subplots(1, count, figsize=(6.0 * count, 4.2), squeeze=False, sharey=True)
    colours = plt.get_cmap("tab10").colors
    for axis, (label, table) in zip(axes[0], tables.items()):
        coordinates = table["coordinates"]
        positions = np.arange(len(table["modes"]))
        bottom = np.zeros(len(positions))
        for k, coordinate in enumerate(coordinates):
            share = np.array([record["energy"][coordinate] for record in table["modes"]])
            axis.bar(positions, share, bottom=bottom, color=colours[k], label=coordinate, width=0.7)
            bottom += share
        for position, record in zip(positions, table["modes"]):
            axis.text(position, 1.02, f"{record['dominant_coordinate']} {record['energy_fraction']:.2f}",
                      ha="center", fontsize=8)
        axis.set_xticks(positions, [f"{r['mode']}\n{r['frequency']:.2f} Hz" for r in table["modes"]])
        axis.set_ylim(0.0, 1.12)
        axis.set_title(label)
        axis.set_xlabel("mode, natural frequency")
    axes[0][0].set_ylabel("share of the kinetic energy")
    axes[0][-1].legend(title="coordinate", fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    plt.close(figure)
    return buffer.getvalue()
