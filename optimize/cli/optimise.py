"""``engine-mount run`` and ``engine-mount study``: ACA runs over a crossover x mutation grid."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from .. import report, workflow
from ..aca import PAPER_CHOICE
from ..io import file_sha256
from ..study import PAPER_CROSSOVER, PAPER_MUTATION, Study, StudyError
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
    probability,
    read_interface,
    refuse_with_resume,
    report_errors,
    resolve_fmu,
    resume_directory,
    scheduler_address,
)

# evaluations of the pattern-search polish after a run's iterations (docs/optimization.md, "Polish"):
# `run` finds a design, so it polishes; `study` reproduces the paper's comparison of the ACA's settings
DEFAULT_POLISH = {"run": 1600, "study": 0}


def register(parser, command: str) -> None:
    add_fmu_option(parser)
    add_objective_options(parser)
    parser.add_argument("--iterations", type=positive_int, default=50, help="ACA iterations per run (default 50)")
    parser.add_argument("--polish", type=non_negative_int, default=DEFAULT_POLISH[command], metavar="N",
                        help="then at most N evaluations of a pattern search from each run's best design "
                             f"(default {DEFAULT_POLISH[command]}; 0 = the paper's ACA alone)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="base seed >= 0; run r uses seed + r - 1 (default 0)")
    add_workers_option(parser)
    add_out_options(parser, "results.json, table2.md/csv, figures",
                    resume="continue the study saved in DIR with the settings of its checkpoint (--fmu, --workers, "
                           "--scheduler and --no-progress may be given; a setting only with the study's value)")
    add_set_option(parser, " (--set omega=W: the single start speed)")
    add_design_space_option(parser)
    parser.add_argument("--horizon", type=float, default=None,
                        help="simulated time per evaluation [s] (default one 720 deg cycle at each speed)")
    parser.add_argument("--scheduler", type=scheduler_address, default=None, metavar="tcp://HOST:PORT",
                        help="evaluate on the Dask cluster of this scheduler instead of local workers "
                             "(needs the [dask] extra)")
    parser.add_argument("--vary", action="append", default=[], metavar="NAME=LOW:HIGH",
                        help="also vary this Real parameter over [LOW, HIGH] (or set the range of one a group "
                             "holds); repeatable")
    parser.add_argument("--constraint", action="append", default=[], metavar="EXPR",
                        help="OUTPUT>=NUMBER or OUTPUT<=NUMBER on any Real output of the FMU, e.g. "
                             "mode_1_frequency>=6; repeatable; handled by Deb's feasibility rules")
    add_progress_option(parser)
    if command == "run":
        parser.add_argument("--crossover", type=probability, default=PAPER_CHOICE[0],
                            help=f"crossover probability Pc (default {PAPER_CHOICE[0]:g})")
        parser.add_argument("--mutation", type=probability, default=PAPER_CHOICE[1],
                            help=f"mutation probability Pm (default {PAPER_CHOICE[1]:g})")
        parser.add_argument("--runs", type=positive_int, default=1, help="independent runs (default 1)")
    else:
        parser.add_argument("--crossover", type=probability, nargs="+", default=list(PAPER_CROSSOVER),
                            help="crossover probabilities (default 0.6 0.7 0.8)")
        parser.add_argument("--mutation", type=probability, nargs="+", default=list(PAPER_MUTATION),
                            help="mutation probabilities (default 0.03 0.04 0.05)")
        parser.add_argument("--runs", type=positive_int, default=5, help="runs per combination (default 5)")
    parser.set_defaults(func=main)


def main(args) -> int:
    return report_errors(args.command, optimise, args, resumable=args.resume or args.out)


class Progress:
    """A progress bar of iterations (the initial colony is iteration 0), with the evaluations
    made so far and the best value."""

    def __init__(self, iterations: int, done: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            # no monitor thread: the bar is updated every round anyway, and a second thread would
            # keep the figures and the certified optimum from being computed in forked children
            # beside this process (report._draw_aside)
            tqdm.monitor_interval = 0
            self.bar = tqdm(total=iterations, initial=max(0, done), unit="iteration", dynamic_ncols=True,
                            file=sys.stderr)

    def __call__(self, study: Study, evaluations: int) -> None:
        if self.bar is not None:
            self.bar.n = min(self.bar.total, max(0, study.completed_round() - 1))
            best = report.quantity(study.config.objective, study.best_value(), study.config.units)
            polishing = " (polishing)" if study.polishing else ""
            self.bar.set_postfix_str(f"best {best}, {study.evaluations()} evaluations{polishing}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# -- settings ------------------------------------------------------------------------------------
def new_config(args, interface, sha256: str):
    """The settings of a new study from the options."""
    grid = ([(args.crossover, args.mutation)] if args.command == "run"
            else [(c, m) for c in args.crossover for m in args.mutation])
    return workflow.study_config(
        interface, sha256, fixed=fixed_parameters(interface, args.fixed, preset=args.preset),
        objective=objective_of(interface, args.objective), omega=args.omega, horizon=args.horizon,
        iterations=args.iterations, runs=args.runs, seed=args.seed, grid=grid, polish=args.polish,
        preset=args.preset or "", design_space=design_space_groups(args.design_space) or ("crank",),
        vary=args.vary, constraints=args.constraint)


# what may accompany --resume whatever its value: where and how to evaluate, not what (the results
# do not depend on them); a setting of the study may be repeated, with the study's value
RESUME_OPTIONS = ("resume", "fmu", "workers", "scheduler", "no_progress")


def resume_conflicts(args, config, interface, sha256: str) -> dict[str, str]:
    """dest -> what the study has, for each option given with --resume whose value differs from
    the study's (an option with no counterpart in the study, such as --overwrite, always differs)."""
    given = getattr(args, "given", {}) or {}
    if not set(given) - set(RESUME_OPTIONS):
        return {}
    try:
        asked = new_config(args, interface, sha256)
    except UsageError as error:
        return {dest: f"not a valid setting: {error}" for dest in given if dest not in RESUME_OPTIONS}
    study = {
        "iterations": (asked.iterations, config.iterations),
        "runs": (asked.runs, config.runs),
        "seed": (asked.seed, config.seed),
        "objective": (asked.objective, config.objective),
        "crossover": (sorted({c for c, _ in asked.grid}), sorted({c for c, _ in config.grid})),
        "mutation": (sorted({m for _, m in asked.grid}), sorted({m for _, m in config.grid})),
        "polish": (asked.aca.get("polish_evaluations", 0), config.aca.get("polish_evaluations", 0)),
        "omega": (list(asked.speeds), list(config.speeds)),
        "horizon": (sorted(set(asked.horizons)), sorted(set(config.horizons))),
        "fixed": (asked.fixed, {k: config.fixed.get(k) for k in asked.fixed}),
        "preset": (asked.preset, config.preset),
        "design_space": (list(asked.design_space_groups), list(config.design_space_groups)),
    }
    conflicts = {}
    for dest in given:
        if dest in RESUME_OPTIONS:
            continue
        if dest not in study:
            conflicts[dest] = "no such setting"
        elif study[dest][0] != study[dest][1]:
            conflicts[dest] = f"the study's: {study[dest][1]}"
    return conflicts


# -- the command ---------------------------------------------------------------------------------
def optimise(args) -> int:
    started = time.perf_counter()
    fmu = resolve_fmu(args.fmu)
    interface = read_interface(fmu)
    try:
        if args.resume is not None:
            with resume_directory(args.resume) as out:
                study = workflow.resume(fmu, out)
                refuse_with_resume(args, resume_conflicts(args, study.config, interface, file_sha256(fmu)))
                if study.complete:
                    print(f"engine-mount {args.command}: the study in {out} is complete; nothing to continue (its "
                          "results are unchanged)", file=sys.stderr)
                    return 0
                return execute(args, fmu, out, started, study=study, interface=interface)
        config = new_config(args, interface, file_sha256(fmu))
        with output_directory(args.out, args.overwrite, "results.json, table2.md and the figures") as out:
            return execute(args, fmu, out, started, config=config, interface=interface)
    except StudyError as error:
        raise UsageError(str(error)) from None


def execute(args, fmu: Path, out: Path, started: float, **start) -> int:
    """``start``: the new study's ``config`` or the resumed ``study``, and the ``interface``."""
    def progress(study: Study) -> Progress:
        return Progress(study.config.iterations, study.completed_round() - 1, not args.no_progress)

    results, wall = workflow.execute(fmu, out, **start, workers=args.workers, scheduler=args.scheduler,
                                     progress=progress, command=sys.argv, started=started)
    print(report.summary(results, wall, time.perf_counter() - started))
    found = results.get("constraints")
    if found:
        for record in found["at_best"]:
            state = "holds" if record["satisfied"] else f"VIOLATED (violation {record['violation']:.3g})"
            print(f"Constraint {record['constraint']}: {record['value']:.6g} at the best design, {state}")
        if not found["feasible"]:
            print("NO FEASIBLE DESIGN FOUND: every design evaluated violates a constraint; the best design is the "
                  "one with the least violation (its objective value is not a feasible optimum)")
    tables = "table2.md, table2.csv, " if (out / "table2.md").exists() else ""
    figures = ", orders*.png" if any(out.glob("orders*.png")) else ""
    print(f"\nResults in {out}/: report.html (open it in a browser), results.json, {tables}convergence_*.png{figures}")
    return 0
