"""The comparison's outputs: Markdown table and figure."""
from __future__ import annotations

import io

import numpy as np

from .. import report
from ..fmu.description import LITERAL_OBJECTIVE
from .optimizers import OPTIMIZERS

LABELS = {"aca": "ACA (paper, Pc 0.6, Pm 0.05)", "differential_evolution": "differential evolution (scipy)",
          "cma_es": "CMA-ES (cma)", "nelder_mead": "multistart Nelder-Mead (scipy)",
          "random_search": "random search"}


def _gap_text(percent: float) -> str:
    return f"{percent:.3g}"


def shown(si_unit: str) -> tuple[float, str, int]:
    """(factor from SI, unit, decimals) the comparison shows the objective in: mm or N."""
    factor, unit, _ = report.scaled(si_unit, 1.0)
    return factor, unit, {"mm": 5, "N": 3}.get(unit, 6)


def _speeds_text(settings: dict) -> str:
    speeds = settings.get("speeds_rad_s") or []
    if len(speeds) > 1:
        return f", worst case over {report.speeds_text(speeds)}"
    return f" at {report.speeds_text(speeds)}" if speeds else ""


def _coefficients_text(coefficients: dict) -> str:
    """'(a0, b0, a1, b1) = (0.1 kg, ...)' of a reference's coefficients (any design-space groups)."""
    names = [name.split("_")[0] for name in coefficients]
    values = [f"{v:.6f} {'kg m' if name.endswith('_kg_m') else 'kg'}" for name, v in coefficients.items()]
    return f"({', '.join(names)}) = ({', '.join(values)})"


def markdown(results: dict) -> str:
    ref = results["reference"]
    d_star = ref["D_star"]
    settings = results["settings"]
    objective = settings.get("objective", ref.get("objective"))
    si_unit = settings["unit"]
    factor, unit, decimals = shown(si_unit)
    budgets = settings["budgets"]
    rows = {(s["optimizer"], s["budget"]): s for s in results["summary"]}
    names = [n for n in OPTIMIZERS if any(k[0] == n for k in rows)]
    certified = ref.get("certified", True)
    if certified:
        against = (f"gap to the global optimum D* = {factor * d_star:.{decimals + 1}f} {unit} in % of D* (median "
                   f"[IQR]). Unbalanced engine: {factor * ref['unbalanced']:.{decimals + 1}f} {unit}, so the best "
                   f"possible reduction is {ref['reduction_vs_unbalanced_percent']:.2f} %.")
    else:
        against = (f"gap in % (median [IQR]) to D* = {factor * d_star:.{decimals + 1}f} {unit}, **the best value any "
                   "optimiser found here: no certified optimum exists for this design space, so D* is not proven "
                   "optimal and every gap is relative to the best found**. Start design (each variable at the FMU's "
                   "default, clipped to its range): "
                   f"{factor * ref['unbalanced']:.{decimals + 1}f} {unit}; the best found is "
                   f"{ref['reduction_vs_unbalanced_percent']:.2f} % below it.")
    lines = [
        "# Optimiser comparison on EngineMount.fmu",
        "",
        f"Objective: {objective}{_speeds_text(settings)}; design variables: "
        f"{', '.join(settings['design_space']['names'])}. Best value after a budget of evaluations, over "
        f"{len(settings['seeds'])} seeds per optimiser and budget: median [interquartile range] in {unit}, and the "
        + against,
        "",
        "| optimiser | " + " | ".join(f"{b} evaluations" for b in budgets) + " |",
        "| --- | " + " | ".join("---" for _ in budgets) + " |",
    ]

    def table_rows(cell) -> list[str]:
        """One row per optimiser, ``cell(summary)`` per budget ("–" where it did not run)."""
        return [f"| {LABELS[name]} | " + " | ".join("–" if (s := rows.get((name, b))) is None else cell(s)
                                                    for b in budgets) + " |" for name in names]

    lines += table_rows(lambda s: f"{factor * s['median']:.{decimals}f} [{factor * s['q25']:.{decimals}f}, "
                                  f"{factor * s['q75']:.{decimals}f}]")
    lines += ["", "Gap to D* [% of D*], median [IQR]:", "",
              "| optimiser | " + " | ".join(f"{b}" for b in budgets) + " |",
              "| --- | " + " | ".join("---" for _ in budgets) + " |"]
    lines += table_rows(lambda s: f"{_gap_text(s['median_gap_percent'])} [{_gap_text(s['q25_gap_percent'])}, "
                                  f"{_gap_text(s['q75_gap_percent'])}]")
    if results.get("aca_vs_best_baseline"):
        lines += ["", "ACA against the best baseline (lowest median) at each budget; two-sided Mann-Whitney U "
                  "over the seeds:", "",
                  "| budget | ACA gap [%] | best baseline | its gap [%] | P(ACA lower) | p | ACA rank of "
                  f"{len(names)} |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for c in results["aca_vs_best_baseline"]:
            lines.append(f"| {c['budget']} | {_gap_text(c['aca_median_gap_percent'])} | {LABELS[c['best_baseline']]} | "
                         f"{_gap_text(c['baseline_median_gap_percent'])} | {c['probability_aca_lower']:.2f} | "
                         f"{c['mann_whitney_p']:.3g} | {c['aca_rank_by_median']} |")
    if "aca" in names:
        used = []
        for b in budgets:
            e = [r["evaluations"] for r in results["runs"] if r["optimizer"] == "aca" and r["budget"] == b]
            used.append(f"{b}: {int(np.median(e))} ({min(e)}–{max(e)})")
        lines += ["", "Evaluations the ACA used, median (range); it stops at the budget or when its iterations "
                  "are done: " + ", ".join(used) + ". Every baseline uses its whole budget."]
    if not certified:
        found = ref["found_by"]
        lines += ["", "## Reference: best value found (not certified)", "",
                  f"- D* = {d_star!r} {si_unit}, found by {LABELS[found['optimizer']]} (seed {found['seed']}, "
                  f"budget {found['budget']}); no certificate exists for this design space.",
                  "- Its design: " + ", ".join(f"{group} = {', '.join(f'{v:.6g}' for v in values)}"
                                               for group, values in ref["design"].items()) + "."]
        return _aca_iterations(results, lines, budgets)
    solves = ref["local_solves"]
    lines += [
        "",
        "## Reference optimum D*",
        "",
        f"- D* = {d_star!r} {si_unit}; certified dual lower bound "
        f"{ref['D_star_lower_bound']!r} {si_unit} (gap {ref['certified_gap_relative']:.2g} of D*).",
        f"- {solves['starts']} SLSQP solves from random designs agree within {solves['relative_spread']:.2g} of D* "
        f"(required: {solves['agreement_tolerance_relative']:g}).",
        f"- The optimal design evaluates to {ref['design_value_fmu']!r} {si_unit} on the FMU.",
        "- c* = " + _coefficients_text(ref["coefficients"]) + "; one optimal design: "
        + ", ".join(f"{group} = {', '.join(f'{v:.4g}' for v in values)}" for group, values in ref["design"].items())
        + ".",
    ]
    if results["below_reference"]:
        lines += ["", f"**{len(results['below_reference'])} run(s) reported a value below D*: see comparison.json.**"]
    return _aca_iterations(results, lines, budgets)


def _aca_iterations(results: dict, lines: list[str], budgets) -> str:
    """``lines`` with the ACA's iterations per budget, as one text."""
    iters = results["aca_iterations"]
    lines += ["", "ACA iterations per budget (all pilot runs reach the budget): "
              + ", ".join(f"{b}: {iters[str(b)]['iterations']}" for b in budgets if str(b) in iters) + "."]
    return "\n".join(lines) + "\n"


def objective_words(objective: str) -> str:
    """'peak dynamic mount displacement' for peak_dynamic_mount_displacement: a y label a reader reads."""
    return objective.replace("_", " ")


def figure(results: dict) -> bytes:
    """PNG: every optimiser at every budget of the comparison. Left: the best value after the
    budget (median over the seeds, interquartile range as error bars) with D*; right: its gap to
    D* in % of D* on a log axis. Both panels have a legend; the x axis is the budget."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d_star = results["reference"]["D_star"]
    settings = results["settings"]
    objective = settings["objective"]
    factor, unit, decimals = shown(settings["unit"])
    budgets = sorted(settings["budgets"])
    rows = {(s["optimizer"], s["budget"]): s for s in results["summary"]}
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 5.2))
    markers = "osD^v<>"
    for n, name in enumerate(name for name in OPTIMIZERS if any(k[0] == name for k in rows)):
        shown_budgets = [b for b in budgets if (name, b) in rows]
        cells = [rows[(name, b)] for b in shown_budgets]
        median = factor * np.array([c["median"] for c in cells])
        low, high = factor * np.array([c["q25"] for c in cells]), factor * np.array([c["q75"] for c in cells])
        line = left.errorbar(shown_budgets, median, yerr=[median - low, high - median], marker=markers[n % 7],
                             capsize=3, label=LABELS[name])
        gap = np.array([c["median_gap_percent"] for c in cells])
        gap_low = np.array([c["q25_gap_percent"] for c in cells])
        gap_high = np.array([c["q75_gap_percent"] for c in cells])
        floor = 1e-4  # % of D*: a gap at rounding is drawn on the axis floor
        right.errorbar(shown_budgets, np.maximum(gap, floor),
                       yerr=[np.maximum(gap, floor) - np.maximum(gap_low, floor),
                             np.maximum(gap_high, floor) - np.maximum(gap, floor)],
                       marker=markers[n % 7], capsize=3, color=line[0].get_color(), label=LABELS[name])
    certified = results["reference"].get("certified", True)
    what = "certified optimum" if certified else "best found by any optimiser (not certified)"
    left.axhline(factor * d_star, color="k", ls="--", lw=1, label=f"{what} D* = {factor * d_star:.{decimals}f} {unit}")
    for axis in (left, right):
        axis.set_xscale("log")
        axis.set_xticks(budgets, [str(b) for b in budgets])
        axis.minorticks_off()
        axis.set_xlabel("budget [FMU evaluations per run]")
        axis.grid(True, which="both", alpha=0.3)
    left.set_ylabel(f"best {objective_words(objective)} [{unit}]")
    left.set_title(f"best value after the budget{_speeds_text(settings)}: median over "
                   f"{len(settings['seeds'])} seeds, bars: interquartile range", fontsize=10)
    right.set_yscale("log")
    right.set_ylabel("gap to D* [% of D*]")
    right.set_title(f"gap to the {what} D* (median, IQR; 1e-4 % = at D*)", fontsize=10)
    left.legend(fontsize=8)
    right.legend(fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    return buffer.getvalue()


def significance_markdown(report: dict) -> str:  # noqa: F811 - the significance record, not the module
    d_star = report["D_star"]
    objective = report.get("objective", LITERAL_OBJECTIVE)
    factor, unit, decimals = shown(report["study_settings"]["units"][objective])
    lines = ["# Crossover x mutation: significance over runs", "",
             f"Final best D = {objective}{_speeds_text(report['study_settings'])} of each run "
             f"({report['study_settings']['iterations']} iterations, "
             f"{report['combinations'][0]['runs']} runs per combination, common random numbers)."]
    if d_star is not None:
        lines.append(f"Gap in % of D* = {factor * d_star:.{decimals + 1}f} {unit}.")
    lines += ["", f"| rank | Pc | Pm | median [{unit}] | IQR [{unit}] | mean [{unit}] | gap to D* [%] |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in sorted(report["combinations"], key=lambda c: c["rank_by_median"]):
        gap = f"{c['median_gap_percent']:.3g}" if "median_gap_percent" in c else "–"
        lines.append(f"| {c['rank_by_median']} | {c['crossover']:g} | {c['mutation']:g} | "
                     f"{factor * c['median']:.{decimals}f} | {factor * c['q25']:.{decimals}f} – "
                     f"{factor * c['q75']:.{decimals}f} | {factor * c['mean']:.{decimals}f} | {gap} |")
    kw = report["kruskal_wallis"]
    lines += ["", f"Kruskal-Wallis across the {len(report['combinations'])} combinations: "
              f"H = {_number(kw['H'], '.3f')}, p = {_number(kw['p'], '.3g')}"
              + (f" ({kw['note']})." if kw.get("note") else ".")]
    if report["friedman"] is not None:
        fr = report["friedman"]
        lines.append(f"Friedman (paired by run/seed): chi2 = {_number(fr['chi2'], '.3f')}, "
                     f"p = {_number(fr['p'], '.3g')}.")
    b = report["best_by_median"]
    lines += ["", f"Best by median: Pc {b['crossover']:g}, Pm {b['mutation']:g}; against each other combination "
              "(two-sided; Holm-adjusted over the comparisons):", "",
              "| Pc | Pm | Mann-Whitney U | p | p (Holm) | P(best lower) | Wilcoxon p | p (Holm) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for p in report["best_vs_others"]:
        lines.append(f"| {p['crossover']:g} | {p['mutation']:g} | {p['mann_whitney_u']:.0f} | "
                     f"{_number(p['mann_whitney_p'], '.3g')} | "
                     f"{_number(p.get('mann_whitney_p_holm'), '.3g')} | {p['probability_best_lower']:.2f} | "
                     f"{_number(p.get('wilcoxon_p'), '.3g')} | {_number(p.get('wilcoxon_p_holm'), '.3g')} |")
    return "\n".join(lines) + "\n"


def _number(value, spec: str) -> str:
    """``value`` formatted, or "–" where a test gave no number (None in the JSON)."""
    return "–" if value is None else format(value, spec)
