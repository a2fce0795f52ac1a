"""Statistics of a comparison and of a study's crossover x mutation grid: summaries, the ACA
against the best baseline, Kruskal-Wallis / Friedman / Mann-Whitney / Wilcoxon tests."""
from __future__ import annotations

import numpy as np

from ..aca import PAPER_CHOICE
from ..fmu.description import LITERAL_OBJECTIVE

SIGNIFICANCE_SCHEMA = "engine-mount-aca/significance/1"


class SignificanceError(ValueError):
    """A study the tests cannot say anything about (the message says why)."""


def significance_samples(results: dict) -> dict[tuple[float, float], tuple[np.ndarray, list]]:
    """(crossover, mutation) -> (final best objective values of its runs in run order, their
    seeds), checked: the study is complete, the records have the expected types, there are at
    least two combinations and at least two runs in each (with fewer, a rank test has no
    variance to work with and its p-value is undefined)."""
    if not isinstance(results, dict) or results.get("status") != "complete":
        raise SignificanceError("the study is not complete (continue it with --resume)")
    try:
        grid = [(float(pc), float(pm)) for pc, pm in results["settings"]["grid"]]
        objective = study_objective(results)
        by_combo = {}
        for pc, pm in grid:
            members = sorted((r for r in results["runs"] if (r["crossover"], r["mutation"]) == (pc, pm)),
                             key=lambda r: r["run"])
            values = np.array([float(r["best"][objective]) for r in members], dtype=float)
            by_combo[(pc, pm)] = (values, [r["seed"] for r in members])
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise SignificanceError(f"results.json is not the results of a study of this tool ({error!r})") from None
    if len(by_combo) < 2:
        raise SignificanceError(f"the tests compare crossover x mutation combinations: the study has "
                                f"{len(by_combo)}; run a study over at least two")
    fewest = min(values.size for values, _ in by_combo.values())
    if fewest < 2:
        raise SignificanceError(f"the tests need at least 2 runs per combination; the study has {fewest} "
                                "(run it with --runs 2 or more; 5 or more for tests with any power)")
    if not all(np.isfinite(values).all() for values, _ in by_combo.values()):
        raise SignificanceError("a run's best value is not a finite number")
    return by_combo


def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if np.isfinite(value) else None


def summarise(runs: list[dict], d_star: float) -> list[dict]:
    out = []
    for name in dict.fromkeys(r["optimizer"] for r in runs):
        for budget in sorted({r["budget"] for r in runs if r["optimizer"] == name}):
            members = [r for r in runs if r["optimizer"] == name and r["budget"] == budget]
            values = np.array([r["best_value"] for r in members], dtype=float)
            q25, median, q75 = np.percentile(values, [25, 50, 75])
            gap = lambda v: 100.0 * (v - d_star) / d_star  # noqa: E731
            out.append({"optimizer": name, "budget": budget, "runs": len(members),
                        "median": float(median), "q25": float(q25), "q75": float(q75),
                        "min": float(values.min()), "max": float(values.max()),
                        "median_gap_percent": gap(median), "q25_gap_percent": gap(q25), "q75_gap_percent": gap(q75),
                        "median_evaluations": float(np.median([r["evaluations"] for r in members]))})
    return out


def aca_against_best_baseline(runs: list[dict], summary: list[dict]) -> list[dict]:
    """Per budget: the baseline with the lowest median best value, and a two-sided Mann-Whitney U
    test of the ACA's best values against it (seeds are independent between optimisers)."""
    from scipy import stats

    out = []
    for budget in sorted({s["budget"] for s in summary}):
        rows = {s["optimizer"]: s for s in summary if s["budget"] == budget}
        baselines = [n for n in rows if n != "aca"]
        if "aca" not in rows or not baselines:
            continue
        best = min(baselines, key=lambda n: (rows[n]["median"], rows[n]["q75"]))
        a = [r["best_value"] for r in runs if r["optimizer"] == "aca" and r["budget"] == budget]
        b = [r["best_value"] for r in runs if r["optimizer"] == best and r["budget"] == budget]
        test = stats.mannwhitneyu(a, b, alternative="two-sided")
        out.append({"budget": budget, "best_baseline": best,
                    "aca_median_gap_percent": rows["aca"]["median_gap_percent"],
                    "baseline_median_gap_percent": rows[best]["median_gap_percent"],
                    "mann_whitney_u": float(test.statistic), "mann_whitney_p": float(test.pvalue),
                    "probability_aca_lower": float(1.0 - test.statistic / (len(a) * len(b))),
                    "aca_rank_by_median": 1 + sorted(rows, key=lambda n: rows[n]["median"]).index("aca")})
    return out


def holm(pvalues: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (same order as given)."""
    order = np.argsort(pvalues)
    m = len(pvalues)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted.tolist()


def study_objective(results: dict) -> str:
    """The objective a study's results.json was optimised for (schema 1 knew only the literal one)."""
    return results["settings"].get("objective", LITERAL_OBJECTIVE)


def significance(results: dict, alpha: float = 0.05, d_star: float | None = None) -> dict:
    """Tests over a study's combinations on the final best objective value D of each run.

    Kruskal-Wallis across all combinations; the best combination (lowest median) against each
    other one with two-sided Mann-Whitney U tests (Holm-adjusted over the comparisons). The
    study uses common random numbers (run r starts from the same colony in every combination),
    so the paired counterparts are given as well: Friedman across combinations (blocks = runs)
    and Wilcoxon signed-rank tests of the best against each other one.
    """
    from scipy import stats

    by_combo = significance_samples(results)
    objective = study_objective(results)
    combos = []
    for (pc, pm), (values, _seeds) in by_combo.items():
        q25, median, q75 = np.percentile(values, [25, 50, 75])
        entry = {"crossover": pc, "mutation": pm, "runs": int(values.size), "median": float(median),
                 "q25": float(q25), "q75": float(q75), "mean": float(values.mean()), "min": float(values.min()),
                 "max": float(values.max())}
        if d_star is not None:
            entry["median_gap_percent"] = 100.0 * (median - d_star) / d_star
        combos.append(entry)
    ranked = sorted(combos, key=lambda c: (c["median"], c["mean"]))
    for rank, c in enumerate(ranked, 1):
        c["rank_by_median"] = rank
    best = ranked[0]
    best_key = (best["crossover"], best["mutation"])
    samples = [by_combo[k][0] for k in by_combo]
    identical = len({float(v) for sample in samples for v in sample}) == 1
    # every run of every combination at the same value: no rank test can tell them apart (scipy refuses)
    kruskal = None if identical else stats.kruskal(*samples)
    seeds_equal = all(by_combo[k][1] == by_combo[best_key][1] for k in by_combo)
    friedman = stats.friedmanchisquare(*samples) if seeds_equal and len(samples) >= 3 and not identical else None
    pairs = []
    for key in by_combo:
        if key == best_key:
            continue
        a, b = by_combo[best_key][0], by_combo[key][0]
        mwu = stats.mannwhitneyu(a, b, alternative="two-sided")
        pair = {"crossover": key[0], "mutation": key[1], "mann_whitney_u": float(mwu.statistic),
                "mann_whitney_p": _finite_or_none(mwu.pvalue),
                # U is the best's count of pairs (best > other) + ties / 2, so this is P(best < other)
                # + P(tie) / 2 for a random run of each
                "probability_best_lower": float(1.0 - mwu.statistic / (a.size * b.size)),
                "median_difference": float(np.median(b) - np.median(a))}
        if seeds_equal:
            differences = b - a
            if np.any(differences != 0):
                wilcoxon = stats.wilcoxon(a, b, alternative="two-sided")
                pair.update(wilcoxon_statistic=_finite_or_none(wilcoxon.statistic),
                            wilcoxon_p=_finite_or_none(wilcoxon.pvalue))
            else:
                pair.update(wilcoxon_statistic=None, wilcoxon_p=1.0)
        pairs.append(pair)
    for key, adjusted in zip(("mann_whitney_p", "wilcoxon_p"), ("mann_whitney_p_holm", "wilcoxon_p_holm")):
        if pairs and all(p.get(key) is not None for p in pairs):
            for p, value in zip(pairs, holm([p[key] for p in pairs])):
                p[adjusted] = value
    paper = next((c for c in combos if (c["crossover"], c["mutation"]) == PAPER_CHOICE), None)
    paper_pair = next((p for p in pairs if (p["crossover"], p["mutation"]) == PAPER_CHOICE), None)
    return {
        "schema": SIGNIFICANCE_SCHEMA,
        "objective": objective,
        "alpha": alpha,
        "study_settings": results["settings"],
        "D_star": d_star,
        "combinations": combos,
        "best_by_median": {"crossover": best["crossover"], "mutation": best["mutation"]},
        "kruskal_wallis": ({"H": None, "p": 1.0, "significant": False, "note": "every run has the same value"}
                           if kruskal is None else
                           {"H": _finite_or_none(kruskal.statistic), "p": _finite_or_none(kruskal.pvalue),
                            "significant": bool(kruskal.pvalue < alpha)}),
        "friedman": None if friedman is None else {"chi2": _finite_or_none(friedman.statistic),
                                                   "p": _finite_or_none(friedman.pvalue),
                                                   "significant": bool(friedman.pvalue < alpha)},
        "best_vs_others": pairs,
        "paper_choice": {"crossover": 0.6, "mutation": 0.05, "in_study": paper is not None,
                         "rank_by_median": None if paper is None else paper["rank_by_median"],
                         "is_best_by_median": paper is not None and best_key == PAPER_CHOICE,
                         "vs_best": paper_pair},
    }
