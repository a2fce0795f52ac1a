"""The paper's study: independent ACA runs over a crossover x mutation grid.

Each run's generation — ask, evaluation of its candidates on the FMU, tell — happens wherever
the run is sent: in this process, in a worker process (each worker keeps a fixed set of the runs
for the whole study and advances them task after task, about CHECKPOINT_INTERVAL_S of
generations per task) or on a Dask cluster (all runs together, generation by generation). A run
depends only on its seed and the FMU, so where it advanced never changes the results.

The study writes ``checkpoint.json`` (the optimisers' complete states) and ``results.json``
atomically when every unfinished run has done one more generation and at least
CHECKPOINT_INTERVAL_S has passed since the last write (and always at the end), so a killed study
loses about that much work (twice that with worker processes, whose tasks last about as long)
and ``--resume`` continues it to the same final results as an uninterrupted study.
"""
from __future__ import annotations

import json
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import interrupts
from .aca import ACAOptions, AntColonyOptimizer
from .checkpoint import CHECKPOINT_SCHEMA, CheckpointError, config_digest, read_checkpoint
from .execution.backend import Backend
from .execution.generation import Advanced, run_summary, split_evenly
from .fmu.description import DEFAULT_OBJECTIVE, DesignSpace
from .io import atomic_write_text, dumps

PAPER_CROSSOVER = (0.6, 0.7, 0.8)
PAPER_MUTATION = (0.03, 0.04, 0.05)
RESULTS_SCHEMA = "engine-mount-aca/study-results/3"  # 3: design space, units, certified optimum, orders
# The least time between two checkpoints of a running study [s]. A checkpoint is two files
# written and fsynced (tens of milliseconds under load); at one per generation they were a large
# share of a study of quick generations. A quarter of a second loses little work to a crash and
# still checkpoints a short study several times; any completed round resumes to the same results.
CHECKPOINT_INTERVAL_S = 0.25
_clock = time.monotonic  # the checkpoint cadence's clock (a test replaces it)


class StudyError(RuntimeError):
    """A study that cannot start or continue (bad resume directory, mismatched settings)."""


@dataclass(frozen=True)
class StudyConfig:
    """What determines a study's results (and nothing that does not, like the worker count)."""

    fmu_sha256: str
    design: DesignSpace            # the design variables, as the FMU's model description declares them
    horizon: float                 # simulated time per evaluation [s] (at each speed unless horizons)
    iterations: int
    runs: int
    seed: int
    grid: tuple[tuple[float, float], ...]
    fixed: dict = field(default_factory=dict)
    aca: dict = field(default_factory=dict)  # ACAOptions fields other than crossover, mutation, iterations
    objective: str = DEFAULT_OBJECTIVE       # the peak output minimised, worst case over the speeds
    speeds: tuple[float, ...] = ()           # start values of omega [rad/s]; () = the start speed of fixed / the FMU
    horizons: tuple[float, ...] = ()         # simulated time at each speed [s]; () = horizon at each
    units: dict = field(default_factory=dict)  # SI unit of each peak output, from the model description
    constraints: tuple[str, ...] = ()        # --constraint expressions on FMU outputs (optimize.aca.constraints)
    preset: str = ""                         # the --preset whose values fixed starts from ("" = none)
    design_space_groups: tuple[str, ...] = ()  # --design-space (() = the FMU's default)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["design"] = self.design.to_dict()
        data["grid"] = [list(pair) for pair in self.grid]
        data["speeds"], data["horizons"] = list(self.speeds), list(self.horizons)
        data["constraints"] = list(self.constraints)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> StudyConfig:
        data = dict(data)
        data["design"] = DesignSpace.from_dict(data["design"])
        data["grid"] = tuple((float(a), float(b)) for a, b in data["grid"])
        data["speeds"] = tuple(float(w) for w in data.get("speeds", ()))
        data["horizons"] = tuple(float(h) for h in data.get("horizons", ()))
        data["constraints"] = tuple(data.get("constraints", ()))
        data["design_space_groups"] = tuple(data.get("design_space_groups", ()))
        return cls(**data)

    @property
    def horizons_s(self) -> list[float]:
        """The simulated time of each evaluation [s], one per speed (one entry without speeds)."""
        return list(self.horizons) if self.horizons else [self.horizon] * max(1, len(self.speeds))

    def options(self, crossover: float, mutation: float) -> ACAOptions:
        return ACAOptions(crossover=crossover, mutation=mutation, iterations=self.iterations, **self.aca)


class Run:
    """One ACA run of the study: its identity, what it has done, and its optimiser.

    The optimiser is either held here (``optimizer``) or lives in a worker process that keeps it
    between tasks; then this process holds only its latest state (``state_json``, as the worker
    serialised it) and rebuilds the optimiser from it when asked for (the state is complete: the
    rebuilt optimiser continues bit for bit, as ``--resume`` does)."""

    def __init__(self, crossover: float, mutation: float, run: int, seed: int, optimizer: AntColonyOptimizer | None,
                 failures: list | None = None, state_json: str | None = None, generation: int = 0,
                 best_peaks: dict | None = None):
        self.crossover, self.mutation, self.run, self.seed = crossover, mutation, run, seed
        self._optimizer = optimizer
        self.failures = [] if failures is None else failures
        self.state_json = state_json    # the optimizer's state as JSON, made where the run advanced
        self.generation = generation    # generations (ask, evaluate, tell) this run has done
        self.best_peaks = best_peaks    # every peak output per speed of the final best design (once done)
        self._stopped = False           # the run has stopped (known without the optimiser while it lives elsewhere)
        self._summary: dict | None = None  # run_summary, as the worker that holds the optimiser made it

    @property
    def optimizer(self) -> AntColonyOptimizer:
        if self._optimizer is None:
            self._optimizer = AntColonyOptimizer.from_state_dict(json.loads(self.state_json))
        return self._optimizer

    @property
    def done(self) -> bool:
        return bool(self._optimizer.stop()) if self._optimizer is not None else self._stopped

    def summary(self) -> dict:
        """run_summary of the optimiser: made here if it is held here, else as the worker made it."""
        return run_summary(self._optimizer) if self._optimizer is not None else self._summary

    def state(self) -> str:
        """The optimiser's state as JSON (made here only if it was not made where the run advanced)."""
        if self.state_json is None:
            self.state_json = json.dumps(self._optimizer.state_dict())
        return self.state_json

    def take(self, advanced: Advanced) -> None:
        """What the run's last task did (``advanced.optimizer`` None: the optimiser stayed in the
        worker, and ``state_json`` is its state)."""
        self._optimizer, self.state_json = advanced.optimizer, advanced.state_json
        self._stopped, self._summary = advanced.stopped, advanced.summary
        self.generation += advanced.generations
        if advanced.best_peaks is not None:
            self.best_peaks = advanced.best_peaks


def run_seed(base_seed: int, run_index: int) -> int:
    """Run r uses the same seed in every combination (common random numbers: the combinations
    start from the same initial colonies, so their differences are the operators' own)."""
    return base_seed + run_index


def run_identities(config: dict) -> list[tuple[float, float, int, int]]:
    """(crossover, mutation, run, seed) of every run of the settings ``config`` (StudyConfig.to_dict),
    in the study's order."""
    return [(crossover, mutation, r, run_seed(config["seed"], r - 1)) for crossover, mutation in config["grid"]
            for r in range(1, config["runs"] + 1)]


class Study:
    def __init__(self, config: StudyConfig, out: Path, unbalanced: float, unbalanced_peaks: dict | None = None):
        """``unbalanced``: the objective of the engine without balancers; ``unbalanced_peaks``:
        its every peak output per speed (``{name: [value per speed]}``), if known."""
        self.config = config
        self.out = Path(out)
        self.unbalanced = unbalanced
        self.unbalanced_peaks = unbalanced_peaks
        # what the finishing phase adds once the runs are done: "certified_optimum"
        # (optimize.reduced), "order_analysis" (optimize.orders); part of results.json
        self.annotations: dict = {}
        # the finishing phase is done: annotations, Table 2, the figures and run_info are written.
        # Set only in the last save, so that a study stopped anywhere before it resumes to them.
        self.finished = False
        self.runs: list[Run] = []
        for crossover, mutation in config.grid:
            for r in range(1, config.runs + 1):
                seed = run_seed(config.seed, r - 1)
                space = config.design
                optimizer = AntColonyOptimizer(space.lower, space.upper, space.periodic,
                                               options=config.options(crossover, mutation), seed=seed)
                self.runs.append(Run(crossover, mutation, r, seed, optimizer))

    # -- persistence -------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.json"

    def save(self) -> None:
        """Write checkpoint.json and results.json atomically. The optimisers' states arrive
        already serialised from wherever the runs advanced (in parallel on the workers), so this
        serial step is mostly string assembly. Nothing is saved once a signal has arrived (its
        interrupt may have been dropped on the way: interrupts.check), so a stopped study's
        files are those of before the signal, and --resume continues from there."""
        interrupts.check()
        config = self.config.to_dict()
        head = json.dumps({"schema": CHECKPOINT_SCHEMA, "config": config, "config_sha256": config_digest(config),
                           "finished": self.finished, "generation": self.generation, "unbalanced": self.unbalanced,
                           "unbalanced_peaks": self.unbalanced_peaks, "annotations": self.annotations})
        runs = []
        for r in self.runs:
            identity = json.dumps({"crossover": r.crossover, "mutation": r.mutation, "run": r.run, "seed": r.seed,
                                   "generation": r.generation, "failures": r.failures, "best_peaks": r.best_peaks})
            runs.append(f'{identity[:-1]}, "optimizer": {r.state()}}}')
        atomic_write_text(self.checkpoint_path, f'{head[:-1]}, "runs": [{", ".join(runs)}]}}')
        atomic_write_text(self.out / "results.json", _results_text(self.results()))

    @classmethod
    def load(cls, out: Path) -> Study:
        """The study saved in ``out``; StudyError, one line, for a checkpoint that is missing,
        of another version, of the wrong shape, or whose settings were edited."""
        try:
            checkpoint = read_checkpoint(Path(out), run_identities)
            config = StudyConfig.from_dict(checkpoint["config"])
            optimizers = []
            for index, r in enumerate(checkpoint["runs"]):
                try:
                    optimizers.append(AntColonyOptimizer.from_state_dict(r["optimizer"]))
                except (KeyError, TypeError, ValueError, IndexError) as error:
                    raise CheckpointError(f"--resume {str(out)!r}: checkpoint.json run {index + 1}: the optimiser's "
                                          f"state is not valid ({type(error).__name__}: {error})") from None
        except CheckpointError as error:
            raise StudyError(str(error)) from None
        study = cls.__new__(cls)
        study.config = config
        study.out = Path(out)
        study.unbalanced = checkpoint["unbalanced"]
        study.unbalanced_peaks = checkpoint["unbalanced_peaks"]
        study.annotations = checkpoint["annotations"]
        study.finished = checkpoint["finished"]
        study.runs = [Run(r["crossover"], r["mutation"], r["run"], r["seed"], optimizer, r["failures"],
                          generation=r["generation"], best_peaks=r["best_peaks"])
                      for r, optimizer in zip(checkpoint["runs"], optimizers)]
        return study

    # -- stepping ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Every run has stopped (the finishing phase may still be to do)."""
        return all(r.done for r in self.runs)

    @property
    def complete(self) -> bool:
        """Every run has stopped and the finishing phase is written."""
        return self.done and self.finished

    @property
    def status(self) -> str:
        """"running" (runs to advance), "finishing" (runs done, the certified optimum, order
        analysis, Table 2, figures or run_info still to write) or "complete"."""
        return "complete" if self.complete else "finishing" if self.done else "running"

    def step(self, backend: Backend) -> int:
        """One generation of every unfinished run; returns the number of evaluations.

        ``backend.advance(optimizers)`` runs ask, evaluation and tell of each optimiser once and
        returns one :class:`~.execution.generation.Advanced` per optimiser, in order: where that
        happens (this process, worker processes, a Dask cluster) does not change the results.
        """
        active = self.active_runs()
        return self.apply(active, backend.advance([r.optimizer for r in active]))

    def active_runs(self) -> list[Run]:
        return [r for r in self.runs if not r.done]

    def apply(self, active: list[Run], advanced: list[Advanced]) -> int:
        """Take in one generation of the ``active`` runs (what ``backend.advance`` returned)."""
        evaluations = 0
        for run, generation in zip(active, advanced, strict=True):
            run.take(generation)
            run.failures.extend({"design": self.config.design.record(f["design"]), "message": f["message"]}
                                for f in generation.failures)
            evaluations += generation.evaluations
        return evaluations

    @property
    def generation(self) -> int:
        """Generations of the study so far: those of its longest run."""
        return max((r.generation for r in self.runs), default=0)

    def completed_round(self) -> int:
        """The generation every unfinished run has reached (the study's generation once done)."""
        return min((r.generation for r in self.runs if not r.done), default=self.generation)

    def evaluations(self) -> int:
        """FMU evaluations of every run so far (each speed of a design counts once per design)."""
        return sum(r._optimizer.nfev if r._optimizer is not None else r._summary["nfev"] for r in self.runs)

    def best_value(self) -> float:
        values = [summary["fun"] for summary in (r.summary() for r in self.runs) if summary["initialized"]]
        return min(values) if values else math.nan

    @property
    def polishing(self) -> bool:
        """Some run has done its iterations and polishes its best design."""
        return any(r.summary()["polishing"] for r in self.runs)

    # -- results -------------------------------------------------------------------------------
    def results(self) -> dict:
        objective, speeds = self.config.objective, list(self.config.speeds)
        runs = []
        for r in self.runs:
            summary = r.summary()
            record = {"crossover": r.crossover, "mutation": r.mutation, "run": r.run, "seed": r.seed,
                      "complete": r.done, "best": None, "history": [], "polish": None,
                      "evaluations": summary["nfev"], "failed_evaluations": r.failures,
                      "stop_reasons": summary["stop_reasons"]}
            if summary["initialized"]:
                record["best"] = {**self.config.design.record(summary["x"]), objective: summary["fun"],
                                  **peak_summary(r.best_peaks, objective, speeds)}
                record["history"] = list(summary["history"])  # the ACA's, one value per iteration
                if "polish" in summary:
                    polish = summary["polish"]
                    record["polish"] = {**polish, "history": list(polish["history"])}
            runs.append(record)
        combinations = summarise(runs, self.config.grid, objective)
        best = min(combinations, key=lambda c: (c["mean"], c["median"])) if all(
            c["mean"] is not None for c in combinations) else None
        return {
            "schema": RESULTS_SCHEMA,
            "status": self.status,
            "generation": self.generation,
            "settings": {
                "objective": objective,
                "speeds_rad_s": speeds,
                "horizons_s": self.config.horizons_s,
                "iterations": self.config.iterations,
                "runs": self.config.runs,
                "seed": self.config.seed,
                "grid": [list(p) for p in self.config.grid],
                "fixed_parameters": self.config.fixed,
                "aca_options": self.config.aca,
                "design_space": self.config.design.to_dict(),
                "preset": self.config.preset or None,
                "design_space_groups": list(self.config.design_space_groups) or None,
                "units": self.config.units,
                "fmu_sha256": self.config.fmu_sha256,
            },
            "unbalanced": {objective: self.unbalanced, **peak_summary(self.unbalanced_peaks, objective, speeds)},
            "certified_optimum": self.annotations.get("certified_optimum"),
            "best_combination": None
            if best is None
            else {"crossover": best["crossover"], "mutation": best["mutation"]},
            "combinations": combinations,
            "runs": runs,
            **{k: v for k, v in self.annotations.items() if k != "certified_optimum"},
        }


def _results_text(results: dict) -> str:
    """results.json's text: what optimize.io.dumps gives, without its walk over every value when
    there is nothing to convert (results() builds Python numbers; a numpy value that is not a
    float makes json refuse it, and then the walk converts it). A third less of each save."""
    try:
        return json.dumps(results, indent=1, allow_nan=False) + "\n"
    except TypeError:
        return dumps(results) + "\n"


def peak_summary(peaks: dict | None, objective: str, speeds: list[float]) -> dict:
    """The results.json fields of a design's peak outputs (``{name: [value per speed]}``): the
    objective per speed beside its worst case, the worst speed, and every peak output at the
    worst speed, as its maximum over the speeds and per speed. Empty if not known."""
    if not peaks:
        return {}
    if "error" in peaks:
        return {"peak_outputs_error": peaks["error"]}
    per_speed = peaks[objective]
    worst = int(np.argmax(per_speed))
    return {f"{objective}_per_speed": list(per_speed),
            "worst_speed_rad_s": speeds[worst] if speeds else None,
            "peak_outputs": {name: {"at_worst_speed": values[worst], "max_over_speeds": max(values),
                                    "per_speed": list(values)} for name, values in peaks.items()}}


def summarise(runs: list[dict], grid, objective: str = DEFAULT_OBJECTIVE) -> list[dict]:
    """Per combination: best, mean, median and standard deviation of the runs' best objective values."""
    out = []
    for crossover, mutation in grid:
        members = [r for r in runs if r["crossover"] == crossover and r["mutation"] == mutation]
        values = [r["best"][objective] for r in members if r["best"] is not None]
        complete = len(values) == len(members) and bool(values)
        out.append(
            {
                "crossover": crossover,
                "mutation": mutation,
                "runs": len(members),
                "best": min(values) if complete else None,
                "mean": float(np.mean(values)) if complete else None,
                "median": float(np.median(values)) if complete else None,
                "std": float(np.std(values, ddof=1)) if complete and len(values) > 1 else (0.0 if complete else None),
                "evaluations": int(sum(r["evaluations"] for r in members)),
            }
        )
    return out


def run_study(study: Study, backend: Backend, progress: Callable[[Study, int], None] | None = None) -> Study:
    """Advance ``study`` to completion on ``backend``, saving it as it goes and at the end.

    Runs are independent, so a backend whose workers keep runs (``resident``) gives each worker
    a fixed set of them for the whole study, and one that streams (``stream_groups``) gets the
    runs in groups, each resubmitted the moment it returns: either way no worker waits for the
    others (unless there are fewer runs than workers: then the runs advance together and the
    backend splits their evaluations instead). Each time every unfinished run
    has done one more generation, ``progress(study, evaluations)`` is told and the study is saved
    if CHECKPOINT_INTERVAL_S has passed since its last save (and always once the runs are done).
    """
    study.out.mkdir(parents=True, exist_ok=True)
    if getattr(backend, "resident", False) and len(study.active_runs()) >= backend.workers:
        _run_resident(study, backend, progress)
    elif backend.stream_groups and len(study.active_runs()) >= backend.workers:
        _run_streaming(study, backend, progress)
    else:
        _run_in_generations(study, backend, progress)
    return study


def _run_in_generations(study: Study, backend: Backend, progress) -> None:
    """All unfinished runs advance together. A backend whose work runs elsewhere (``overlaps``:
    a cluster) is handed the next generation before this one's checkpoint is written."""
    overlaps = backend.overlaps
    pending, active = None, []
    checkpoint = _Cadence()
    while not study.done:
        if pending is None:
            active = study.active_runs()
            advanced = backend.advance([r.optimizer for r in active])
        else:
            advanced = pending.result()
        evaluations = study.apply(active, advanced)
        pending = None
        if overlaps and not study.done:
            active = study.active_runs()
            pending = backend.submit([r.optimizer for r in active])
        checkpoint.round(study)
        if progress is not None:
            progress(study, evaluations)


def _run_streaming(study: Study, backend: Backend, progress) -> None:
    runs = study.runs
    in_flight: dict = {}

    def launch(members: list[int]) -> None:
        members = [i for i in members if not runs[i].done]
        if members:
            in_flight[backend.submit_group([runs[i].optimizer for i in members])] = members

    unfinished = [i for i, r in enumerate(runs) if not r.done]
    for members in split_evenly(unfinished, backend.stream_groups):
        launch(members)
    _collect(study, backend, progress, in_flight, launch)


def _collect(study: Study, backend: Backend, progress, in_flight: dict, launch) -> None:
    """Take each task's result as it completes and ``launch`` its runs again at once (the worker
    computes while this process writes); the study is saved only at a completed round (every
    unfinished run one generation further), as the checkpoint cadence allows."""
    runs = study.runs
    reached, evaluations = study.completed_round(), 0
    checkpoint = _Cadence()
    while in_flight:
        pending = backend.next_completed(in_flight)
        members = in_flight.pop(pending)
        evaluations += study.apply([runs[i] for i in members], pending.result())
        launch(members)
        if not in_flight or study.completed_round() > reached:
            checkpoint.round(study)
            reached = study.completed_round()
            if progress is not None:
                progress(study, evaluations)
            evaluations = 0


def _run_resident(study: Study, backend: Backend, progress) -> None:
    """Each worker owns a fixed set of the runs for the whole study and keeps their optimisers
    between tasks: a task is "advance these runs, round by round, for about
    CHECKPOINT_INTERVAL_S" and brings back only their states as JSON, their failures and counts
    (an optimiser is rebuilt from its state only where the worker does not hold it as it was
    last returned: the first task, or a replaced worker). The set goes back to its worker the
    moment it returns; the study is saved at completed rounds, as when streaming groups."""
    runs = study.runs
    token = uuid.uuid4().hex  # the workers keep runs of this study only
    in_flight: dict = {}

    def launch(members: list[int]) -> None:
        members = [i for i in members if not runs[i].done]
        if members:
            in_flight[backend.submit_resident(token, [(i, runs[i].state()) for i in members],
                                              CHECKPOINT_INTERVAL_S)] = members

    for members in split_evenly([i for i, r in enumerate(runs) if not r.done], backend.resident_groups):
        launch(members)
    _collect(study, backend, progress, in_flight, launch)


class _Cadence:
    """Saves a study at a completed round if CHECKPOINT_INTERVAL_S has passed since the last
    save, and always once its runs are done (the first round is saved too, so a study killed
    early still has a checkpoint to resume)."""

    def __init__(self):
        self.last = -math.inf

    def round(self, study: Study) -> None:
        interrupts.check()  # every round, saved or not: a dropped interrupt stops the study within one
        now = _clock()
        if study.done or now - self.last >= CHECKPOINT_INTERVAL_S:
            study.save()
            self.last = _clock()

