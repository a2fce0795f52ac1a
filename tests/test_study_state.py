"""A study's state on disk: the finishing phase is part of it, and a checkpoint is checked before
it is continued.

- A study stopped anywhere in its finishing phase (the certified optimum, the order analysis,
  Table 2 and the figures, run_info) is not "complete": --resume does what is missing, and only
  that, and ends with the bytes of an uninterrupted study.
- A checkpoint of the wrong shape, or whose settings were edited, is refused in one line naming
  what is wrong, and nothing in the directory changes."""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from optimize import report, workflow
from optimize.cli import main

SHORT = ["--iterations", "2", "--runs", "1", "--crossover", "0.6", "--mutation", "0.05", "--no-progress"]
OUTPUTS = ("results.json", "table2.csv", "table2.md")


def digest(directory: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def reference(fmu_path, tmp_path_factory) -> Path:
    """An uninterrupted study."""
    out = tmp_path_factory.mktemp("reference")
    assert main(["study", "--fmu", str(fmu_path), "--out", str(out), *SHORT]) == 0
    return out


def interrupt(*_args, **_kwargs):
    raise KeyboardInterrupt


# where a Ctrl-C can land in the finishing phase, and what --resume must then redo
STOPS = {
    "order analysis": (workflow, "order_analyses"),
    "Table 2": (report, "write_outputs"),
    "figures": (workflow.orders, "orders_figure"),
    "run_info": (workflow, "atomic_write_json"),
}


@pytest.mark.parametrize("stop", list(STOPS))
def test_a_study_stopped_in_its_finishing_phase_resumes_to_the_uninterrupted_bytes(
        fmu_path, reference, tmp_path, monkeypatch, capsys, stop):
    out = tmp_path / "study"
    module, name = STOPS[stop]
    with monkeypatch.context() as patch:
        patch.setattr(module, name, interrupt)
        code = main(["study", "--fmu", str(fmu_path), "--out", str(out), *SHORT])
    assert code == 130
    assert capsys.readouterr().err.endswith(f"interrupted; continue with: engine-mount study --resume {out}\n")
    checkpoint = json.loads((out / "checkpoint.json").read_text())
    results = json.loads((out / "results.json").read_text())
    assert checkpoint["finished"] is False and results["status"] == "finishing"
    assert results["certified_optimum"] == json.loads((reference / "results.json").read_text())["certified_optimum"]

    # what was done is not done again: the certified optimum is in the checkpoint already
    monkeypatch.setattr(workflow, "certified_optimum", interrupt)
    if stop != "order analysis":
        monkeypatch.setattr(workflow, "order_analyses", interrupt)
    assert main(["study", "--fmu", str(fmu_path), "--resume", str(out), "--no-progress"]) == 0
    for name in OUTPUTS:
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name
    assert sorted(p.name for p in out.glob("*.png")) == sorted(p.name for p in reference.glob("*.png"))
    assert json.loads((out / "run_info.json").read_text())["command"]
    assert json.loads((out / "checkpoint.json").read_text())["finished"] is True
    capsys.readouterr()
    assert main(["study", "--fmu", str(fmu_path), "--resume", str(out), "--no-progress"]) == 0
    assert "is complete; nothing to continue" in capsys.readouterr().err


def set_in(path: tuple, value):
    def change(data):
        for key in path[:-1]:
            data = data[key]
        data[path[-1]] = value
    return change


# (the edit, a fragment of the one-line refusal)
EDITS = {
    "fixed bore = -1": (set_in(("config", "fixed"), {"bore": -1.0}), "settings were changed after the study started"),
    "another seed": (set_in(("config", "seed"), 7), "settings were changed after the study started"),
    "negative horizon": (set_in(("config", "horizon"), -1.0), "'horizon' = -1.0: must be a finite time > 0 s"),
    "no runs": (set_in(("runs",), []), "0 runs, but the settings give 1 (1 combinations x 1 runs)"),
    "zero iterations": (set_in(("config", "iterations"), 0), "'iterations' = 0: must be an integer >= 1"),
    "a run's seed": (set_in(("runs", 0, "seed"), 9), "(crossover, mutation, run, seed) = (0.6, 0.05, 1, 9), but "
                                                     "the settings give (0.6, 0.05, 1, 0)"),
    "a list": (None, "checkpoint.json holds [], not a study's checkpoint"),
    "settings of the wrong type": (set_in(("config",), "fast"), "'config' must be an object, not \"fast\""),
    "grid out of range": (set_in(("config", "grid"), [[1.5, 0.05]]), "'grid' = [[1.5, 0.05]]: must be"),
    "generation as text": (set_in(("generation",), "3"), "'generation' must be an integer, not \"3\""),
    "phase missing": (lambda c: c.pop("finished"), "'finished' is missing"),
    "optimiser state": (set_in(("runs", 0, "optimizer"), {"version": 2}),
                        "run 1: the optimiser's state is not valid (KeyError"),
}


@pytest.mark.parametrize("case", list(EDITS))
def test_a_checkpoint_of_the_wrong_shape_or_with_edited_settings_is_refused_in_one_line(
        fmu_path, reference, tmp_path, capsys, case):
    out = tmp_path / "study"
    shutil.copytree(reference, out)
    change, fragment = EDITS[case]
    checkpoint = json.loads((out / "checkpoint.json").read_text())
    if change is None:
        checkpoint = []
    else:
        change(checkpoint)
    (out / "checkpoint.json").write_text(json.dumps(checkpoint))
    before = digest(out)
    code = main(["study", "--fmu", str(fmu_path), "--resume", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith(f"engine-mount study: error: --resume {str(out)!r}: ") and err.count("\n") == 1, err
    assert fragment in err and "Traceback" not in err
    assert digest(out) == before


def test_results_json_text_is_optimize_io_dumps_with_or_without_numpy_values():
    """results.json skips io.dumps' conversion walk when there is nothing to convert; the text
    is the same either way (numpy floats are floats to json; other numpy values take the walk)."""
    import numpy as np

    from optimize.io import dumps
    from optimize.study import _results_text

    plain = {"runs": [{"best": {"x": [0.1, 2.5e-7]}, "history": [1.0, 0.5], "stop_reasons": {"iterations": 3},
                       "complete": True, "polish": None}], "grid": [(0.6, 0.03)], "value": 1 / 3}
    with_numpy = {**plain, "value": np.float64(1 / 3), "count": np.int64(7), "flag": np.bool_(True),
                  "array": np.array([0.25, 1e-300])}
    for results in (plain, with_numpy):
        assert _results_text(results) == dumps(results) + "\n"
    with pytest.raises(ValueError):
        _results_text({"value": float("nan")})

