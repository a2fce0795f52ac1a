"""Study outputs beside results.json: Table 2 (Markdown and CSV), convergence figures, summary.

Everything here reads the results dictionary only (its settings carry the FMU's units), so the
outputs can be made again from a results.json.
"""
from __future__ import annotations

import cmath
import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path

from .aca.constraints import INFEASIBLE
from .execution import aside
from .io import atomic_write_bytes, atomic_write_text

# short column labels of the FMU's peak outputs (others are shown by name)
PEAK_LABELS = {"peak_mount_displacement": "D", "peak_dynamic_mount_displacement": "D_dyn",
               "peak_dynamic_mount_force": "F_dyn"}
PEAK_MEANINGS = {"peak_mount_displacement": "peak mount displacement |u| (the paper's objective; mostly static sag)",
                 "peak_dynamic_mount_displacement": "peak dynamic mount displacement |u - u_static| (vibration)",
                 "peak_dynamic_mount_force": "peak dynamic force a mount transmits to the chassis"}
DISPLAY = {"m": (1e3, "mm", 4), "N": (1.0, "N", 2)}  # SI unit -> (factor, shown unit, decimals)


def scaled(unit: str, value: float) -> tuple[float, str, int]:
    """(value in the shown unit, that unit, decimals) of a value given in the SI ``unit``."""
    factor, shown, decimals = DISPLAY.get(unit, (1.0, unit, 6))
    return value * factor, shown, decimals


def quantity(name: str, value: float, units: Mapping[str, str]) -> str:
    """'0.6581 mm', '38.68 N': output ``name`` (SI unit in ``units``) as shown; an infeasible
    design's ranked value (optimize.aca.constraints) as its constraint violation."""
    if value >= INFEASIBLE:
        return f"infeasible (constraint violation {value / INFEASIBLE - 1.0:.4g})"
    number, unit, decimals = scaled(units.get(name, ""), value)
    return f"{number:.{decimals}f} {unit}".rstrip()


def shown_unit(name: str, units: Mapping[str, str]) -> str:
    return scaled(units.get(name, ""), 0.0)[1]


def label(name: str, units: Mapping[str, str]) -> str:
    return f"{PEAK_LABELS.get(name, name)} [{shown_unit(name, units)}]"


def units_of(results: dict) -> dict[str, str]:
    return results["settings"]["units"]


def peak_names(results: dict) -> list[str]:
    """The peak outputs recorded for the unbalanced engine (the FMU's order), or the objective alone."""
    return list(results["unbalanced"].get("peak_outputs") or [results["settings"]["objective"]])


def reference_of(results: dict) -> tuple[str, str]:
    """(short, long) name of the design the study measures against: the unbalanced engine for a
    balancer design space (crank discs, shafts), else the design space's start design (every design
    variable at the FMU's default, e.g. Table 1's mount rates)."""
    from .designs import BALANCER_PREFIXES

    names = ((results.get("settings") or {}).get("design_space") or {}).get("names") or ["balancer_"]
    if all(name.startswith(BALANCER_PREFIXES) for name in names):
        return "the unbalanced engine", "Unbalanced engine (all balancer masses 0)"
    return "the start design", "Start design (the design variables at the FMU's defaults)"


def resultant(best: dict) -> tuple[float, float]:
    """|sum m_j e^{i Delta_j}| [kg] and its angle [deg in [0, 360)] of a design record."""
    total = sum(m * cmath.exp(1j * math.radians(a)) for m, a in zip(best["balancer_mass"], best["balancer_lead_angle"]))
    return abs(total), math.degrees(cmath.phase(total)) % 360.0


def best_runs(results: dict) -> list[dict]:
    best = results["best_combination"]
    return [r for r in results["runs"]
            if r["crossover"] == best["crossover"] and r["mutation"] == best["mutation"]]


def chosen_run(results: dict) -> dict:
    """The run with the lowest objective in the best combination (first on ties)."""
    objective = results["settings"]["objective"]
    return min(best_runs(results), key=lambda r: r["best"][objective])


def settings_text(results: dict) -> str:
    """'objective NAME, worst case over 955, 1518, 2387 rpm (100, 159, 250 rad/s); --set overrides: a=1, b=2'
    (or 'none')."""
    settings = results["settings"]
    fixed = settings["fixed_parameters"]
    overrides = ", ".join(f"{k}={v}" for k, v in fixed.items()) if fixed else "none"
    kind = "worst case over" if len(settings["speeds_rad_s"]) > 1 else "at"
    speeds = speeds_text(settings["speeds_rad_s"])
    engine = f"preset {settings['preset']}; " if settings.get("preset") else ""
    space = (f"; design space {','.join(settings['design_space_groups'])}"
             if settings.get("design_space_groups") else "")
    return f"{engine}objective {settings['objective']}, {kind} {speeds}; --set overrides: {overrides}{space}"


def speeds_text(omegas) -> str:
    """'955, 1518, 2387 rpm (100, 159, 250 rad/s)': a person reads rpm, the FMU takes rad/s."""
    if not omegas:
        return "the FMU's start speed"
    return (", ".join(f"{w * 30.0 / math.pi:.0f}" for w in omegas) + " rpm ("
            + ", ".join(f"{w:g}" for w in omegas) + " rad/s)")


def _value(record: dict, name: str, objective: str) -> float | None:
    if name == objective:
        return record[objective]
    peaks = record.get("peak_outputs")
    return None if peaks is None or name not in peaks else peaks[name]["max_over_speeds"]


# The design columns of Table 2 per group of design variables as results.json records them:
# (record key, Markdown header, CSV header, decimals) per value.
_DESIGN_COLUMNS = {
    "balancer_mass": [(f"m{j}", f"m{j}_kg", 3) for j in range(1, 5)],
    "balancer_lead_angle": [(f"Δ{j}", f"delta{j}_deg", 1) for j in range(1, 5)],
    "lanchester_unbalance": [(f"U{j} [g m]", f"U{j}_kg_m", 2) for j in (1, 2)],
    "lanchester_phase": [(f"ψ{j}", f"psi{j}_deg", 1) for j in (1, 2)],
}
_RESULTANT_COLUMNS = [("R [kg]", "resultant_kg", 3), ("∠R [deg]", "resultant_angle_deg", 1)]


def _design_groups(results: dict) -> list[str]:
    return list(dict.fromkeys(name.rsplit("_", 1)[0] for name in results["settings"]["design_space"]["names"]))


def has_table2(results: dict) -> bool:
    """Whether the study designs balancers (the discs, the shafts), which Table 2 shows; another
    design space (the mount rates, --vary) is in results.json."""
    return results["best_combination"] is not None and set(_design_groups(results)) <= set(_DESIGN_COLUMNS)


def design_columns(results: dict) -> list[tuple[str, str, int]]:
    """(Markdown header, CSV header, decimals) of each design column of Table 2: the design
    space's groups in order, then the discs' resultant when the crank balancers are designed."""
    groups = list(dict.fromkeys(name.rsplit("_", 1)[0] for name in results["settings"]["design_space"]["names"]))
    columns = [column for group in groups for column in _DESIGN_COLUMNS[group]]
    return columns + (_RESULTANT_COLUMNS if "balancer_mass" in groups else [])


def _design_cells(results: dict, best: dict) -> list[float]:
    groups = list(dict.fromkeys(name.rsplit("_", 1)[0] for name in results["settings"]["design_space"]["names"]))
    # unbalances are shown in g m (a shaft's is grams at a metre), stored in kg m
    cells = [v * (1e3 if group == "lanchester_unbalance" else 1.0) for group in groups for v in best[group]]
    return cells + (list(resultant(best)) if "balancer_mass" in groups else [])


def table2_rows(results: dict) -> list[list]:
    """Run, the design (crank: m1..m4 [kg], Delta1..4 [deg], |R| [kg], angle of R [deg]; shafts:
    U1, U2 [g m], psi1, psi2 [deg]), then each peak output (worst case over the speeds) in SI units."""
    objective = results["settings"]["objective"]
    names = peak_names(results)
    rows = []
    for r in best_runs(results):
        b = r["best"]
        rows.append([r["run"], *_design_cells(results, b), *(_value(b, n, objective) for n in names)])
    return rows


def _cell(name: str, value: float | None, units: Mapping[str, str]) -> str:
    if value is None:
        return "–"
    number, _, decimals = scaled(units.get(name, ""), value)
    return f"{number:.{decimals}f}"


def table2_markdown(results: dict) -> str:
    best = results["best_combination"]
    objective = results["settings"]["objective"]
    names = peak_names(results)
    speeds = results["settings"]["speeds_rad_s"]
    units = units_of(results)
    design = design_columns(results)
    nd = len(design)
    columns = ["Run", *(c[0] for c in design),
               *(f"**{label(n, units)}**" if n == objective else label(n, units) for n in names)]
    lines = [f"Table 2 — convergence of variables and objective function, best combination "
             f"(crossover {best['crossover']:g}, mutation {best['mutation']:g}).", "",
             f"{settings_text(results)}. "
             + ("m in kg, Δ in degrees; R e^{i∠R} = Σ m_j e^{iΔ_j}, the discs' resultant; "
                if any(c[1] == "m1_kg" for c in design) else "")
             + ("U (the second-order shafts' unbalances) in g m, ψ (their phases) in degrees; "
                if any(c[1] == "U1_kg_m" for c in design) else "")
             + "; ".join(f"{PEAK_LABELS.get(n, n)} = {PEAK_MEANINGS.get(n, n)}" for n in names)
             + (" — each the largest over the speeds" if len(speeds) > 1 else "")
             + ". The objective is in bold.", "",
             "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in table2_rows(results):
        cells = ([str(row[0])] + [f"{v:.{c[2]}f}" for v, c in zip(row[1:1 + nd], design)]
                 + [_cell(n, v, units) for n, v in zip(names, row[1 + nd:])])
        lines.append("| " + " | ".join(cells) + " |")
    unbalanced = results["unbalanced"]
    lines += ["", "Unbalanced engine (all masses 0): " + ", ".join(
        f"{PEAK_LABELS.get(n, n)} = {quantity(n, v, units)}" for n in names
        if (v := _value(unbalanced, n, objective)) is not None) + "."]
    polish = polish_text(results)
    if polish:
        lines += ["", polish + "."]
    reference = results.get("certified_optimum") or {}
    if reference.get("value") is not None:
        lines += ["", f"Certified global optimum of the objective: {PEAK_LABELS.get(objective, objective)}* = "
                      f"{quantity(objective, reference['value'], units)} (optimize.reduced)."]
    if len(speeds) > 1:
        lines += ["", f"{PEAK_LABELS.get(objective, objective)} [{shown_unit(objective, units)}] at each speed:", "",
                  "| Run | " + " | ".join(f"{w:g} rad/s" for w in speeds) + " |", "|" + "---|" * (1 + len(speeds))]
        for r in [*best_runs(results), None]:
            record = unbalanced if r is None else r["best"]
            per_speed = record.get(f"{objective}_per_speed")
            cells = ["–"] * len(speeds) if per_speed is None else [_cell(objective, v, units) for v in per_speed]
            lines.append(f"| {'unbalanced' if r is None else r['run']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table2_csv(results: dict) -> str:
    """Values in mm and N; with several speeds also every peak output at each speed."""
    names = peak_names(results)
    objective = results["settings"]["objective"]
    speeds = results["settings"]["speeds_rad_s"]
    si = units_of(results)
    units = {n: shown_unit(n, si) for n in names}
    per_speed_columns = [(n, k) for n in names for k in range(len(speeds))] if len(speeds) > 1 else []
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    design = design_columns(results)
    nd = len(design)
    writer.writerow(["run", *(c[1] for c in design),
                     *(f"{PEAK_LABELS.get(n, n)}_{units[n]}" for n in names),
                     *(f"{PEAK_LABELS.get(n, n)}_{units[n]}_at_{speeds[k]:g}_rad_s" for n, k in per_speed_columns),
                     "objective", "speeds_rad_s", "set_overrides", "crossover", "mutation"])
    best = results["best_combination"]
    fixed = results["settings"]["fixed_parameters"]
    overrides = ";".join(f"{k}={v}" for k, v in fixed.items())
    for r, row in zip(best_runs(results), table2_rows(results)):
        peaks = r["best"].get("peak_outputs") or {}
        per_speed = [scaled(si[n], peaks[n]["per_speed"][k])[0] if n in peaks else "" for n, k in per_speed_columns]
        # the CSV is in SI units: unbalances back to kg m
        cells = [v / 1e3 if c[1].startswith("U") else v for v, c in zip(row[1:1 + nd], design)]
        writer.writerow([row[0], *cells,
                         *(scaled(si[n], v)[0] if v is not None else "" for n, v in zip(names, row[1 + nd:])),
                         *per_speed, objective, ";".join(f"{w:g}" for w in speeds), overrides,
                         best["crossover"], best["mutation"]])
    return buffer.getvalue()


def combination_label(crossover: float, mutation: float) -> str:
    return f"pc{crossover:g}_pm{mutation:g}"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _means(results: dict) -> list[tuple[str, list[float], float | None]]:
    """(label, mean over its runs of the best-so-far objective per iteration, mean of the runs'
    final best after the polish or None without one) per combination."""
    import numpy as np

    objective = results["settings"]["objective"]
    out = []
    for combo in results["combinations"]:
        members = [r for r in results["runs"] if r["crossover"] == combo["crossover"]
                   and r["mutation"] == combo["mutation"] and r["history"]]
        if members:
            length = min(len(r["history"]) for r in members)
            mean = np.mean([r["history"][:length] for r in members], axis=0)
            polished = (float(np.mean([r["best"][objective] for r in members]))
                        if all(r.get("polish") and r.get("best") for r in members) else None)
            out.append((f"Pc {combo['crossover']:g}, Pm {combo['mutation']:g}", mean, polished))
    return out


def _draw_polish(axis, mean, polished, values, colour) -> None:
    """The polish as one dashed step after the last iteration, to the polished mean."""
    if polished is not None:
        axis.plot([len(mean) - 1, len(mean)], [values(mean[-1]), values(polished)], ls="--", color=colour)
        axis.plot([len(mean)], [values(polished)], marker="v", ls="none", color=colour)


def _polish_ticks(axis, means) -> None:
    if any(p is not None for _, _, p in means):
        length = max(len(m) for _, m, _ in means)
        ticks = [t for t in axis.get_xticks() if 0 <= t <= length - 1 and float(t).is_integer()]
        axis.set_xticks([*ticks, length], [f"{t:g}" for t in ticks] + ["polish"])
        axis.plot([], [], ls="--", marker="v", color="0.4", label="after the polish (pattern search)")


def combination_figure(results: dict, crossover: float, mutation: float):
    """Every run's best-so-far of one combination, with the certified optimum (a Figure)."""
    import numpy as np

    plt = _pyplot()
    objective = results["settings"]["objective"]
    units = units_of(results)
    factor = scaled(units.get(objective, ""), 1.0)[0]
    optimum = (results.get("certified_optimum") or {}).get("value")
    figure, axis = plt.subplots(figsize=(6, 4))
    for r in results["runs"]:
        if r["crossover"] == crossover and r["mutation"] == mutation and r["history"]:
            (line,) = axis.plot(np.arange(len(r["history"])), factor * np.array(r["history"]), label=f"run {r['run']}")
            if r.get("polish"):  # the polish after the last iteration, to the run's final best
                _draw_polish(axis, np.array(r["history"]), r["best"][objective], lambda v: factor * v,
                             line.get_color())
    if optimum is not None:
        axis.axhline(factor * optimum, color="k", ls="--", lw=1, label="certified optimum")
    members = [r for r in results["runs"] if r["crossover"] == crossover and r["mutation"] == mutation and r["history"]]
    _polish_ticks(axis, [("", np.array(r["history"]), 0.0 if r.get("polish") else None) for r in members])
    axis.set(xlabel="iteration", ylabel=f"best {label(objective, units)}",
             title=f"ACA convergence, crossover {crossover:g}, mutation {mutation:g}")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.subplots_adjust(left=0.14, right=0.98, bottom=0.12, top=0.92)  # fixed: see _save
    return figure


def overlay_figure(results: dict):
    """The run means of every combination (a Figure): on the left with the unbalanced engine's
    value and the certified optimum D*; on the right each mean's gap to D* on a log axis (or,
    without D*, a zoom on the last half of the iterations), where the lines that merge on the
    left can be told apart."""
    import numpy as np

    plt = _pyplot()
    objective = results["settings"]["objective"]
    units = units_of(results)
    factor = scaled(units.get(objective, ""), 1.0)[0]
    axis_label = f"best {label(objective, units)}"
    optimum = (results.get("certified_optimum") or {}).get("value")
    means = _means(results)
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8))
    for name, mean, polished in means:
        (line,) = left.plot(np.arange(len(mean)), factor * mean, label=name)
        _draw_polish(left, mean, polished, lambda v: factor * v, line.get_color())
    left.axhline(factor * results["unbalanced"][objective], color="tab:red", ls=":", lw=1.2,
                 label="unbalanced engine")
    if optimum is not None:
        left.axhline(factor * optimum, color="k", ls="--", lw=1.2, label="certified optimum")
    left.set(xlabel="iteration", ylabel=f"mean over runs of {axis_label}", title="all combinations")
    left.set_ylim(bottom=0.0)
    left.grid(alpha=0.3)
    _polish_ticks(left, means)
    left.legend(fontsize=7, ncol=2)
    if optimum is not None and optimum > 0:
        def gap(v):
            return 100.0 * np.maximum(np.asarray(v) / optimum - 1.0, 1e-6)

        for name, mean, polished in means:
            (line,) = right.semilogy(np.arange(len(mean)), gap(mean), label=name)
            _draw_polish(right, mean, polished, gap, line.get_color())
        right.set(xlabel="iteration", ylabel="gap of the mean to the certified optimum [% of it]",
                  title="gap to the certified optimum (log)")
    else:
        start = max(len(m) for _, m, _ in means) // 2 if means else 0
        for name, mean, polished in means:
            (line,) = right.plot(np.arange(start, len(mean)), factor * mean[start:], label=name)
            _draw_polish(right, mean, polished, lambda v: factor * v, line.get_color())
        right.set(xlabel="iteration", ylabel=f"mean over runs of {axis_label}", title="zoom: the last half")
    right.grid(alpha=0.3, which="both")
    _polish_ticks(right, means)
    right.legend(fontsize=7, ncol=2)
    figure.suptitle(f"ACA convergence, {objective}")
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.11, top=0.86, wspace=0.22)  # fixed: see _save
    return figure


def combination_figures(results: dict, out: Path) -> list[Path]:
    """convergence_<combination>.png: one figure per combination (see combination_figure)."""
    plt = _pyplot()
    written = []
    for combo in results["combinations"]:
        path = out / f"convergence_{combination_label(combo['crossover'], combo['mutation'])}.png"
        figure = combination_figure(results, combo["crossover"], combo["mutation"])
        _save(figure, path)
        plt.close(figure)
        written.append(path)
    return written


def overlay_figures(results: dict, out: Path) -> list[Path]:
    """convergence_overlay.png (see overlay_figure)."""
    plt = _pyplot()
    figure = overlay_figure(results)
    _save(figure, out / "convergence_overlay.png")
    plt.close(figure)
    return [out / "convergence_overlay.png"]


def _save(figure, path: Path) -> None:
    """The figure as a PNG, atomically. Its margins are fixed where it is made: tight_layout
    measures every label's extent first, a third of the drawing time of a figure."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    atomic_write_bytes(path, buffer.getvalue())


NEAR_OPTIMUM = 0.01  # relative gap to the certified optimum above which the summary adds a note


def polish_text(results: dict) -> str | None:
    """What the polish after the ACA did to the chosen run's best design, if there was one."""
    budget = results["settings"]["aca_options"].get("polish_evaluations", 0)
    polish = chosen_run(results).get("polish") if results["best_combination"] else None
    if not budget or not polish:
        return None
    objective, units = results["settings"]["objective"], units_of(results)
    return (f"Each run's best design is polished by a pattern search of at most {budget} evaluations after the "
            f"{results['settings']['iterations']} ACA iterations (docs/optimization.md, \"Polish\"): run "
            f"{chosen_run(results)['run']} went from {quantity(objective, polish['aca_best'], units)} to "
            f"{quantity(objective, chosen_run(results)['best'][objective], units)} in {polish['evaluations']} "
            "evaluations")


def _change(value: float, reference: float, decimals: int = 1) -> str:
    if value >= INFEASIBLE:
        return "n/a: infeasible"
    return f"{100 * (value / reference - 1):+.{decimals}f} %" if reference else "n/a"


# A rise shown as "+0.0 %" is rounding (a static deflection the design barely moves), not a warning.
RAISE_WARNING_FRACTION = 5e-4


def raised_peaks(design: dict, unbalanced: dict, speeds: list[float], units: Mapping[str, str],
                 reference_name: str = "unbalanced engine") -> list[str]:
    """Every peak output the design raises above the reference's (the unbalanced engine, or a
    design space's start design) by at least 0.05 % (+0.1 % as shown), at any speed."""
    raised = []
    for name, peaks in (design.get("peak_outputs") or {}).items():
        reference = unbalanced.get("peak_outputs", {}).get(name)
        if reference is None:
            continue
        for k, (value, base) in enumerate(zip(peaks["per_speed"], reference["per_speed"])):
            if value > base * (1.0 + RAISE_WARNING_FRACTION):
                where = f" at {speeds[k]:g} rad/s" if speeds else ""
                raised.append(f"{name}{where}: {quantity(name, value, units)} against {quantity(name, base, units)} "
                              f"{reference_name.removesuffix(' engine')} ({_change(value, base)})")
    return raised


def summary(results: dict, wall_time: float | None = None, command_time: float | None = None) -> str:
    """The study's summary as printed. ``wall_time`` [s]: from the command's start to results.json
    (run_info.json's wall_time_s); ``command_time`` [s]: to the end, the figures and report.html
    included (what a user timing the command sees)."""
    settings = results["settings"]
    objective = settings["objective"]
    names = peak_names(results)
    unbalanced = results["unbalanced"]
    units = units_of(results)
    d0 = unbalanced[objective]
    unit = shown_unit(objective, units)
    factor = scaled(units.get(objective, ""), 1.0)[0]
    reference_short, reference_long = reference_of(results)
    lines = [f"Optimised: {settings_text(results)}",
             f"{reference_long}: " + ", ".join(
                 f"{n} {quantity(n, v, units)}" for n in names if (v := _value(unbalanced, n, objective)) is not None),
             "", f"crossover  mutation  best [{unit}]  mean [{unit}]  std [{unit}]  evaluations"]
    for c in results["combinations"]:
        if c["mean"] is None:
            continue
        if c["best"] >= INFEASIBLE:  # the best run violates a constraint: no objective to show
            lines.append(f"{c['crossover']:9g}  {c['mutation']:8g}  {'infeasible':>9}  {'':9}  {'':8}"
                         f"  {c['evaluations']:11d}")
            continue
        lines.append(f"{c['crossover']:9g}  {c['mutation']:8g}  {factor * c['best']:9.4f}  {factor * c['mean']:9.4f}"
                     f"  {factor * c['std']:8.4f}  {c['evaluations']:11d}")
    best = results["best_combination"]
    if best is not None:
        combo = next(c for c in results["combinations"]
                     if c["crossover"] == best["crossover"] and c["mutation"] == best["mutation"])
        lines += [
            "",
            f"Best combination: crossover {best['crossover']:g}, mutation {best['mutation']:g}: "
            f"mean {objective} = {quantity(objective, combo['mean'], units)} ({_change(combo['mean'], d0)} against "
            f"{reference_short}), best = {quantity(objective, combo['best'], units)}",
        ]
        run = chosen_run(results)
        design = run["best"]
        parts = [f"{n} {quantity(n, v, units)} ({_change(v, u)})" for n in names
                 if (v := _value(design, n, objective)) is not None and (u := _value(unbalanced, n, objective))]
        lines.append(f"Its best design (run {run['run']}), against {reference_short}: " + ", ".join(parts))
        polish = polish_text(results)
        if polish:
            lines.append(polish)
        reference = results.get("certified_optimum") or {}
        if reference.get("value") is not None:
            optimum = reference["value"]
            lines.append(f"Certified global optimum {quantity(objective, optimum, units)}: the best design is "
                         f"{_change(design[objective], optimum, 2)} above it, the combination's mean "
                         f"{_change(combo['mean'], optimum, 2)}")
            if design[objective] > (1 + NEAR_OPTIMUM) * optimum:
                lines.append(f"NOTE: the best design is more than {100 * NEAR_OPTIMUM:g} % above the certified "
                             "optimum; more --runs, more --iterations or a larger --polish may come closer (the "
                             "optimum's own design is in results.json, certified_optimum)")
        elif reference.get("note"):
            lines.append(f"Certified optimum: {reference['note']}")
        for text in raised_peaks(design, unbalanced, settings["speeds_rad_s"], units,
                                 reference_short.removeprefix("the ")):
            lines.append(f"WARNING: this design raises {text}")
    lines += orders_summary(results)
    failed = sum(len(r["failed_evaluations"]) for r in results["runs"])
    if failed:
        lines.append(f"{failed} evaluations failed; their FMU messages are in results.json (failed_evaluations)")
    if wall_time is not None and command_time is not None:
        lines.append(f"Wall time: {command_time:.1f} s ({wall_time:.1f} s to results.json, then the figures and "
                     "report.html)")
    elif wall_time is not None:
        lines.append(f"Wall time: {wall_time:.1f} s")
    return "\n".join(lines)


def orders_summary(results: dict) -> list[str]:
    """Two lines on the order analysis at the first speed: the order the design moves (1 for
    crank balancers, 2 for the second-order shafts) at the mount where it is largest, for each
    design, and how much the designs differ in every other order."""
    analyses = [a for a in results.get("order_analysis") or [] if "designs" in a]
    if not analyses:
        return []
    analysis = analyses[0]
    key = "dynamic_displacement_amplitude_m"
    names = results["settings"]["design_space"]["names"]
    moved = [order for order, prefix in ((1.0, "balancer_"), (2.0, "lanchester_"))
             if any(n.startswith(prefix) for n in names)] or [1.0]
    index = [analysis["orders"].index(order) for order in moved]
    designs = analysis["designs"]
    mount = max(range(3), key=lambda i: designs["unbalanced"]["mounts"][i][key][index[0]])
    amplitudes = {label: record["mounts"][mount][key] for label, record in designs.items()}
    reference = amplitudes["unbalanced"]
    others = [k for k in range(len(analysis["orders"])) if k not in index]
    spread = max(abs(values[k] - reference[k]) for values in amplitudes.values() for k in others)
    shown_label = {"optimum": "best found"}
    figure = "orders.png" if len(analyses) == 1 else f"orders_{analysis['omega_rad_s']:g}_rad_s.png"
    shown = " and ".join(f"{order:g}" for order in moved)
    moving = {(1.0,): "crank-speed balancers move order 1 only", (2.0,): "second-order shafts move order 2 only",
              (1.0, 2.0): "the crank balancers move order 1, the shafts order 2"}[tuple(moved)]
    per_order = "; ".join(
        ("" if len(moved) == 1 else f"order {order:g}: ")
        + ", ".join(f"{shown_label.get(label, label)} {1e3 * values[k]:.4f} mm"
                    + (" (root-sum-square over x, y, z)" if label == "unbalanced" else "")
                    for label, values in amplitudes.items())
        for order, k in zip(moved, index))
    return [f"Engine order {shown} at mount {mount + 1}, {analysis['omega_rad_s'] * 30.0 / math.pi:.0f} rpm "
            f"({analysis['omega_rad_s']:g} rad/s; {figure}): {per_order}; "
            f"every other order differs by at most {1e3 * spread:.2g} mm between the designs ({moving})"]


def _order_outputs(results: dict, out: Path) -> list[tuple[Path, dict]]:
    """(orders.png path, its analysis) of each speed of results.json's order analysis."""
    analyses = [a for a in results.get("order_analysis") or [] if "designs" in a]
    return [(out / ("orders.png" if len(analyses) == 1 else f"orders_{a['omega_rad_s']:g}_rad_s.png"), a)
            for a in analyses]


def _order_paths(results: dict, out: Path) -> list[Path]:
    return [p for png, _ in _order_outputs(results, out) for p in (png, png.with_suffix(".csv"))]


def order_figures(results: dict, out: Path) -> list[Path]:
    """orders.png and orders.csv (orders_W_rad_s.* per speed with several) of results.json's order analysis."""
    from . import orders

    for png, analysis in _order_outputs(results, out):
        atomic_write_bytes(png, orders.orders_figure(analysis))
        atomic_write_text(png.with_suffix(".csv"), orders.orders_csv(analysis))
    return _order_paths(results, out)


def _aside_figures(results: dict, out: Path) -> None:
    """The second half of the figures: the order figures and the overlay (about as long to
    draw as the nine combination figures, the first half)."""
    order_figures(results, out)
    overlay_figures(results, out)


def warm_figures() -> None:
    """A figure helper's first job (optimize.execution.aside.helper): matplotlib imported and
    its fonts loaded, while the study still runs."""
    plt = _pyplot()
    figure = plt.figure(figsize=(1, 1))
    figure.text(0.5, 0.5, "0.5 mm")
    figure.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(figure)


def _combination_paths(results: dict, out: Path) -> list[Path]:
    return [out / f"convergence_{combination_label(c['crossover'], c['mutation'])}.png"
            for c in results["combinations"]]


def write_outputs(results: dict, out: Path, helpers=None) -> list[Path]:
    """Table 2, the figures and report.html, which embeds them (results.json is written by the
    study itself). The figures are drawn in two halves side by side: the combinations'
    convergence figures, and the order figures with the overlay. ``helpers``: two warm children
    (optimize.execution.aside.helper, their first job warm_figures) that draw one half each;
    without them a child is forked for the second half while this process draws the first.
    Whatever a child cannot draw is drawn here: no output is dropped."""
    out = Path(out)
    written = []
    if has_table2(results):
        atomic_write_text(out / "table2.md", table2_markdown(results))
        atomic_write_text(out / "table2.csv", table2_csv(results))
        written += [out / "table2.md", out / "table2.csv"]
    halves = [(combination_figures, _combination_paths(results, out)),
              (_aside_figures, _order_paths(results, out) + [out / "convergence_overlay.png"])]
    children = list(helpers) if helpers is not None else [None, None]
    if helpers is None:
        _pyplot()  # imported once, before the fork, so the child need not import it again
        children[1] = aside.start(_aside_figures, results, out, returns=True)
    else:  # each helper's warm-up done, then its half sent (a helper that cannot take it is dropped)
        for k, (child, (draw, _)) in enumerate(zip(children, halves)):
            warm = child is not None and child.result()[0]
            if not (warm and child.submit(draw, results, out)):
                children[k] = None
    drawn_here = [helpers is None, False]  # without helpers this process draws the first half itself
    try:
        if helpers is None:
            combination_figures(results, out)
        drawn = [child is not None and child.result()[0] for child in children]
    except BaseException:  # Ctrl-C, SIGTERM, an error: no child may outlive this or leave half a file
        for child, (_, paths) in zip(children, halves):
            if child is not None:
                child.stop(paths)
        raise
    for child, ok, here, (draw, paths) in zip(children, drawn, drawn_here, halves):
        if child is not None:
            child.finish()
            child.join()
        if not ok and not here:
            draw(results, out)  # no child could draw it: drawn here
        written += paths
    written.append(write_study_report(results, out))
    return written


# -- html -------------------------------------------------------------------------------------
KNOWN_RESULT_FIELDS = {"schema", "status", "generation", "settings", "unbalanced", "certified_optimum",
                       "best_combination", "combinations", "runs", "order_analysis", "preset", "modes",
                       "constraints"}


def study_sections(results: dict, out: Path) -> list[tuple[str, str | None, str]]:
    """The sections of a study's html (optimize.html_report), from results.json and the
    figures beside it; a section results.json does not hold is kept with a note."""
    from .html_report import engine_section, esc, figures_section, generic, markdown, modes_section, note, table

    settings = results["settings"]
    objective = settings["objective"]
    units = units_of(results)
    preset = results.get("preset") or settings.get("preset")
    sections = [engine_section(settings.get("fixed_parameters") or {}, preset, settings.get("fmu_sha256"))]

    speeds = settings.get("speeds_rad_s") or []
    space = settings.get("design_space")
    body = (f"<p>Objective: <b>{esc(objective)}</b>, {esc(PEAK_MEANINGS.get(objective, objective))}; "
            + (f"worst case over {esc(speeds_text(speeds))}" if len(speeds) > 1 else
               f"at {esc(speeds_text(speeds))}" if speeds else "at the FMU's start speed")
            + f". {settings.get('iterations')} iterations, {settings.get('runs')} runs per combination.</p>")
    if space:
        body += table(["design variable", "lower", "upper", "periodic", reference_of(results)[0].removeprefix("the ")],
                      zip(space["names"], space["lower"], space["upper"], space["periodic"], space["unbalanced"]))
    sections.append(("Objective and design space", body, ""))

    if results.get("best_combination"):
        run = chosen_run(results)
        best, unbalanced = run["best"], results["unbalanced"]
        names = peak_names(results)
        optimum = (results.get("certified_optimum") or {}).get("value")
        reference_short, reference_long = reference_of(results)
        rows = [[reference_long[0].lower() + reference_long[1:],
                 *(_cell(n, _value(unbalanced, n, objective), units) for n in names), "0 %", ""],
                [f"best found (run {run['run']}{', after the polish' if run.get('polish') else ''})",
                 *(_cell(n, _value(best, n, objective), units) for n in names),
                 _change(best[objective], unbalanced[objective]),
                 _change(best[objective], optimum, 2) if optimum else "–"]]
        if optimum is not None:
            rows.append(["certified optimum (optimize.reduced)",
                         *(_cell(n, optimum, units) if n == objective else "–" for n in names),
                         _change(optimum, unbalanced[objective]), "0 %"])
        header = ["design", *(label(n, units) for n in names),
                  f"objective against {reference_short.removeprefix('the ')}", "above the certified optimum"]
        body = table(header, rows, raw=True)
        reference = results.get("certified_optimum") or {}
        if optimum is None and reference.get("note"):
            body += note(f"Certified optimum: {reference['note']}")
        body += f"<pre>{esc(summary(results))}</pre>"
        sections.append(("Result", body, ""))
        if has_table2(results):
            sections.append(("Table 2", markdown(table2_markdown(results)), ""))
        else:
            sections.append(("Table 2", None, "Table 2 is the paper's table of balancer designs; this design "
                             "space's best design is in results.json."))
    else:
        sections.append(("Result", None, "The study has no complete combination yet (status "
                         f"{results.get('status')!r}): no result and no Table 2."))

    convergence = sorted(p.name for p in out.glob("convergence_*.png"))
    convergence.sort(key=lambda n: n != "convergence_overlay.png")
    sections.append(figures_section("Convergence", out, convergence, "No convergence figures in this directory."))
    analyses = [a for a in results.get("order_analysis") or [] if "designs" in a]
    if analyses:
        names = ["orders.png"] if len(analyses) == 1 else [f"orders_{a['omega_rad_s']:g}_rad_s.png" for a in analyses]
        body = figures_section("", out, names, "")[1] or ""
        body += orders_html(analyses[0])
        sections.append(("Engine orders", body, ""))
    else:
        notes = [a.get("note") for a in results.get("order_analysis") or [] if "note" in a]
        sections.append(("Engine orders", None, notes[0] if notes else "No order analysis in results.json."))
    modes = results.get("modes") or settings.get("modes")
    sections.append(modes_section(modes) if modes else (
        "Rigid-body modes", None, "results.json holds no mode table (this FMU version does not record its modal "
        "outputs in the study); engine-mount campbell and sweep list the in-process model's modes."))
    constraints = results.get("constraints")
    sections.append(("Constraints", generic(constraints) if constraints else None,
                     "results.json holds no constraint values (this study is unconstrained)."))
    for key in results:
        if key not in KNOWN_RESULT_FIELDS:
            sections.append((f"results.json: {key}", generic(results[key]), ""))
    return sections


def orders_html(analysis: Mapping) -> str:
    """Per design, order 1 and 2 at each mount and direction [mm], single-sided amplitude per axis."""
    from .html_report import table

    orders = analysis["orders"]
    picks = [k for k, o in enumerate(orders) if o in (1.0, 2.0)]
    rows = []
    for label, record in analysis["designs"].items():
        for m in record["mounts"]:
            axes = m["dynamic_displacement_axis_amplitude_m"]
            rows.append([label, m["mount"], *(f"{1e3 * axes[a][k]:.4g}" for k in picks for a in "xyz")])
    header = ["design", "mount", *(f"order {orders[k]:g} {a} [mm]" for k in picks for a in "xyz")]
    return (f"<p>Dynamic displacement amplitude per direction at {analysis['speed_rpm']:.0f} rpm "
            f"({analysis['omega_rad_s']:g} rad/s), single-sided per axis:</p>" + table(header, rows, raw=True))


def write_study_report(results: dict, out: str | Path) -> Path:
    from .html_report import write

    out = Path(out)
    kind = "Study" if len(results["settings"].get("grid") or []) > 1 else "Run"
    return write(out, f"{kind}: ACA balancer optimisation of EngineMount.fmu ({results.get('status')})",
                 study_sections(results, out))
