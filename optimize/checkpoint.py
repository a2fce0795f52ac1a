"""checkpoint.json: its schema, and the checks that make a checkpoint safe to continue.

A checkpoint is trusted only as far as it is checked. Its head (schema, settings, phase) and
every run's identity are checked for shape and type, and the settings for their ranges; the
settings also carry their own digest (``config_sha256``), so a checkpoint whose settings were
edited by hand is refused instead of being continued to a "complete" study that no command
line could have produced. Every refusal is one line naming the field (:class:`CheckpointError`).
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

# 3: the design space in the configuration; 4: the polish; 5: the finishing phase ("finished")
# and the settings' digest
CHECKPOINT_SCHEMA = "engine-mount-aca/checkpoint/5"


class CheckpointError(ValueError):
    """A checkpoint that cannot be continued; the message is one line naming the field."""


def config_digest(config: dict) -> str:
    """The sha256 of the settings' canonical JSON (the settings as StudyConfig.to_dict gives them)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _field(data: Any, key: str, kinds: type | tuple, where: str) -> Any:
    if not isinstance(data, dict) or key not in data:
        raise CheckpointError(f"{where}: {key!r} is missing")
    value = data[key]
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    # bool is an int to Python, never to a checkpoint
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        raise CheckpointError(f"{where}: {key!r} must be {' or '.join(KIND_NAMES[k] for k in kinds)}, "
                              f"not {_short(value)}")
    return value


KIND_NAMES = {int: "an integer", float: "a number", str: "a string", list: "a list", dict: "an object",
              bool: "a boolean", type(None): "null"}


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _numbers(values: Any, key: str, where: str, positive: bool = False) -> list[float]:
    if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in values):
        raise CheckpointError(f"{where}: {key!r} must be a list of numbers, not {_short(values)}")
    if positive and not all(math.isfinite(v) and v > 0 for v in values):
        raise CheckpointError(f"{where}: {key!r} = {_short(values)}: each must be a finite number > 0")
    return values


def check_config(config: Any) -> None:
    """The settings' shape and ranges (what StudyConfig.from_dict reads)."""
    where = "checkpoint.json settings"
    if not isinstance(config, dict):
        raise CheckpointError(f"{where}: must be an object, not {_short(config)}")
    _field(config, "fmu_sha256", str, where)
    design = _field(config, "design", dict, where)
    names = _field(design, "names", list, f"{where}, design")
    for key in ("lower", "upper", "unbalanced"):
        if len(_numbers(_field(design, key, list, f"{where}, design"), key, f"{where}, design")) != len(names):
            raise CheckpointError(f"{where}, design: {key!r} needs {len(names)} values, one per design variable")
    periodic = _field(design, "periodic", list, f"{where}, design")
    if len(periodic) != len(names) or not all(isinstance(p, bool) for p in periodic):
        raise CheckpointError(f"{where}, design: 'periodic' needs {len(names)} booleans")
    horizon = _field(config, "horizon", (int, float), where)
    if not (math.isfinite(horizon) and horizon > 0):
        raise CheckpointError(f"{where}: 'horizon' = {horizon!r}: must be a finite time > 0 s")
    for key in ("iterations", "runs"):
        if _field(config, key, int, where) < 1:
            raise CheckpointError(f"{where}: {key!r} = {config[key]!r}: must be an integer >= 1")
    if _field(config, "seed", int, where) < 0:
        raise CheckpointError(f"{where}: 'seed' = {config['seed']!r}: must be an integer >= 0")
    grid = _field(config, "grid", list, where)
    if not grid or not all(isinstance(p, list) and len(p) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0 for v in p) for p in grid):
        raise CheckpointError(f"{where}: 'grid' = {_short(grid)}: must be a non-empty list of "
                              "[crossover, mutation] probabilities in [0, 1]")
    fixed = _field(config, "fixed", dict, where)
    if not all(isinstance(v, (int, float, str, bool)) for v in fixed.values()):
        raise CheckpointError(f"{where}: 'fixed' values must be numbers, booleans or strings")
    _field(config, "aca", dict, where)
    _field(config, "objective", str, where)
    speeds = _numbers(_field(config, "speeds", list, where), "speeds", where, positive=True)
    horizons = _numbers(_field(config, "horizons", list, where), "horizons", where, positive=True)
    if horizons and len(horizons) != len(speeds):
        raise CheckpointError(f"{where}: {len(horizons)} horizons for {len(speeds)} speeds")
    _field(config, "units", dict, where)


def check_run(run: Any, index: int, expected: tuple[float, float, int, int]) -> None:
    """One run's identity: the combination, run number and seed the settings give it (in order)."""
    where = f"checkpoint.json run {index + 1}"
    if not isinstance(run, dict):
        raise CheckpointError(f"{where}: must be an object, not {_short(run)}")
    found = (_field(run, "crossover", (int, float), where), _field(run, "mutation", (int, float), where),
             _field(run, "run", int, where), _field(run, "seed", int, where))
    if found != expected:
        raise CheckpointError(f"{where}: (crossover, mutation, run, seed) = {found}, but the settings give "
                              f"{expected}")
    if _field(run, "generation", int, where) < 0:
        raise CheckpointError(f"{where}: 'generation' = {run['generation']!r}: must be >= 0")
    _field(run, "failures", list, where)
    _field(run, "best_peaks", (dict, type(None)), where)
    _field(run, "optimizer", dict, where)


def read_checkpoint(out: Path, identities: Callable[[dict], list[tuple]]) -> dict:
    """checkpoint.json of the study in ``out``, checked (the runs' optimiser states excepted:
    they are checked when rebuilt); ``identities(settings)`` gives the (crossover, mutation, run,
    seed) of every run the settings make, in order. CheckpointError, one line, if it is missing, unreadable, of
    another schema, of the wrong shape, or its settings were edited."""
    where = f"--resume {str(out)!r}"
    path = Path(out) / "checkpoint.json"
    try:
        checkpoint = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"{where}: no checkpoint.json there (was a study started in it?)") from None
    except (OSError, ValueError) as error:
        raise CheckpointError(f"{where}: checkpoint.json is unreadable: {error}") from None
    if not isinstance(checkpoint, dict):
        raise CheckpointError(f"{where}: checkpoint.json holds {_short(checkpoint)}, not a study's checkpoint")
    if checkpoint.get("schema") != CHECKPOINT_SCHEMA:
        raise CheckpointError(f"{where}: checkpoint schema {checkpoint.get('schema')!r} is not "
                              f"{CHECKPOINT_SCHEMA!r} (a study of another version of this tool; start it again)")
    try:
        config = _field(checkpoint, "config", dict, "checkpoint.json")
        check_config(config)
        if _field(checkpoint, "config_sha256", str, "checkpoint.json") != config_digest(config):
            raise CheckpointError("checkpoint.json settings were changed after the study started (their digest "
                                  "config_sha256 no longer matches); start a new study with the settings wanted")
        _field(checkpoint, "finished", bool, "checkpoint.json")
        _field(checkpoint, "generation", int, "checkpoint.json")
        _field(checkpoint, "unbalanced", (int, float), "checkpoint.json")
        _field(checkpoint, "unbalanced_peaks", (dict, type(None)), "checkpoint.json")
        _field(checkpoint, "annotations", dict, "checkpoint.json")
        runs = _field(checkpoint, "runs", list, "checkpoint.json")
        expected = identities(config)
        if len(runs) != len(expected):
            raise CheckpointError(f"checkpoint.json: {len(runs)} runs, but the settings give {len(expected)} "
                                  f"({len(config['grid'])} combinations x {config['runs']} runs)")
        for index, (run, identity) in enumerate(zip(runs, expected)):
            check_run(run, index, identity)
    except CheckpointError as error:
        raise CheckpointError(f"{where}: {error}") from None
    return checkpoint
