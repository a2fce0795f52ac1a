"""``engine-mount compare`` and ``engine-mount significance``."""
from __future__ import annotations

import sys
from pathlib import Path

from .. import compare, workflow
from ..fmu.design_groups import GROUPS
from ..fmu.design_groups import design_space as groups_design_space
from ..html_report import write_comparison_report
from ..io import atomic_write_bytes, atomic_write_json, atomic_write_text, read_json
from ..study import StudyError
from .common import (
    UsageError,
    add_design_space_option,
    add_fmu_option,
    add_objective_options,
    add_out_options,
    add_progress_option,
    add_set_option,
    add_workers_option,
    design_space_groups,
    fixed_parameters,
    non_negative_int,
    objective_of,
    output_directory,
    positive_int,
    read_interface,
    report_errors,
    resolve_fmu,
    significance_level,
)


def register(parser, command: str) -> None:
    if command == "significance":
        parser.add_argument(
            "--study", type=Path, required=True, help="directory of a complete study (its results.json)"
        )
        add_out_options(parser, "significance.json, significance.md")
        parser.add_argument("--alpha", type=significance_level, default=0.05,
                            help="significance level, in (0, 1) (default 0.05)")
        parser.set_defaults(func=lambda args: report_errors("significance", run_significance, args))
        return
    add_fmu_option(parser)
    add_out_options(parser, "comparison.json, comparison.md, comparison.png")
    add_objective_options(parser)
    parser.add_argument("--budgets", type=positive_int, nargs="+", default=list(compare.DEFAULT_BUDGETS),
                        help="evaluation budgets (default 200 500 1000 5000)")
    parser.add_argument("--seeds", type=positive_int, default=compare.DEFAULT_SEEDS,
                        help=f"seeds per optimiser and budget (default {compare.DEFAULT_SEEDS})")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="first seed >= 0; seeds are SEED .. SEED+SEEDS-1 (default 0)")
    parser.add_argument("--optimizers", nargs="+", choices=compare.OPTIMIZERS, default=list(compare.OPTIMIZERS),
                        help="which optimisers (default all)")
    add_workers_option(parser)
    add_set_option(parser, " (--set omega=W: the single start speed)")
    add_design_space_option(parser)
    parser.add_argument("--vary", action="append", default=[], metavar="NAME=LOW:HIGH",
                        help="also vary this Real parameter over [LOW, HIGH] (or set the range of one a group "
                             "holds); repeatable; compared against the best value found (no certificate)")
    parser.add_argument("--constraint", action="append", default=[], metavar="EXPR",
                        help="not supported by compare (use run or study)")
    parser.add_argument("--reference-starts", type=positive_int, default=50,
                        help="independent local solves for D* (default 50)")
    add_progress_option(parser)
    parser.set_defaults(func=lambda args: report_errors("compare", run_compare, args))


def run_compare(args) -> int:
    if args.constraint:
        raise UsageError(f"--constraint {args.constraint[0]!r}: compare runs unconstrained problems only (the "
                         "baselines have no feasibility rules); use run or study for constraints")
    fmu = resolve_fmu(args.fmu)
    groups = design_space_groups(args.design_space) or ()
    design = None
    if args.vary or any(g in GROUPS for g in groups):  # a space of this tool's: no certified optimum
        interface = read_interface(fmu)
        try:
            design = groups_design_space(interface, groups, args.vary)
        except ValueError as error:
            raise UsageError(str(error)) from None
    else:
        interface = read_interface(fmu, args.design_space)
    fixed = fixed_parameters(interface, args.fixed, preset=args.preset)
    objective = objective_of(interface, args.objective)
    try:
        speeds, horizons = workflow.speeds_for(args.omega, None, fixed, interface)
    except StudyError as error:
        raise UsageError(str(error)) from None
    budgets = sorted(set(args.budgets))
    seeds = list(range(args.seed, args.seed + args.seeds))
    optimizers = [n for n in compare.OPTIMIZERS if n in args.optimizers]
    with output_directory(args.out, args.overwrite, "comparison.json") as out:
        bar = None
        if not args.no_progress:
            from tqdm import tqdm

            bar = tqdm(total=len(optimizers) * len(budgets) * len(seeds), unit="run", dynamic_ncols=True,
                       file=sys.stderr)

        def progress(name):
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(name)

        try:
            results = compare.comparison(fmu, interface, fixed, objective, speeds, horizons, budgets, seeds,
                                         optimizers, args.workers, args.reference_starts, progress,
                                         announce=lambda text: print(text, file=sys.stderr), design=design)
        except compare.ComparisonError as error:
            raise UsageError(str(error)) from None
        finally:
            if bar is not None:
                bar.close()
        atomic_write_bytes(out / "comparison.png", compare.figure(results))
        atomic_write_text(out / "comparison.md", compare.markdown(results))
        atomic_write_json(out / "comparison.json", results)
        write_comparison_report(out, results, compare.markdown(results))
    print(compare.markdown(results))
    if not results["reference"].get("certified", True):
        print("engine-mount compare: no certified optimum exists for this design space: every gap is relative to "
              "the best value any optimiser found (D* above), not to a proven optimum", file=sys.stderr)
    if results["below_reference"]:
        print(f"engine-mount compare: {len(results['below_reference'])} run(s) below D*: see comparison.json",
              file=sys.stderr)
    print(f"Results in {out}/: comparison.json, comparison.md, comparison.png, report.html "
          f"({results['wall_time_s']:.0f} s)")
    return 0


def run_significance(args) -> int:
    from ..reduced import reduced_problem, solve_reference

    try:
        results = read_json(args.study / "results.json")
    except (OSError, ValueError) as error:
        raise UsageError(f"--study {str(args.study)!r}: cannot read results.json: {error}") from None
    try:  # checked before D* is solved for: a study the tests cannot use is refused at once
        compare.significance_samples(results)
    except compare.SignificanceError as error:
        raise UsageError(f"--study {str(args.study)!r}: {error}") from None
    settings = results["settings"]
    try:
        str(settings["units"][compare.study_objective(results)]), int(settings["iterations"])  # the report shows them
        fixed = dict(settings.get("fixed_parameters") or {})
        problem = reduced_problem({k: v for k, v in fixed.items() if k != "omega"}, settings.get("horizons_s"),
                                  objective=compare.study_objective(results),
                                  speeds=settings.get("speeds_rad_s") or None)
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise UsageError(f"--study {str(args.study)!r}: its settings do not describe a study of this tool "
                         f"({error})") from None
    d_star = solve_reference(problem, starts=20, grid=False).value
    record = compare.significance(results, args.alpha, d_star)
    record["study"] = str(args.study)
    with output_directory(args.out, args.overwrite, "significance.json") as out:
        atomic_write_text(out / "significance.md", compare.significance_markdown(record))
        atomic_write_json(out / "significance.json", record)
    print(compare.significance_markdown(record))
    return 0
