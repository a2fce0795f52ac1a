"""Faults and bad input of the command line and its processes: signals, orphaned workers, one
writer per --out directory, temporary files, strict parsing, the pressure-trace reader
(docs/reliability.md, "Processes, signals and files"). Signal tests run real `engine-mount`
processes in their own session and $TMPDIR, with bounded waits, and read /proc (no psutil)."""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from processes import alive, children, descendants
from test_fmu import Instance

from fmu_src.pressure import MAX_TRACE_BYTES, load_pressure_trace
from optimize import interrupts, io
from optimize.cli import main
from optimize.cli.common import UsageError, output_directory, report_errors, study_design
from optimize.compare import significance
from optimize.fmu.description import ModelInterface

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
QUICK = ["--iterations", "30", "--runs", "2", "--crossover", "0.6", "0.7", "--mutation", "0.05", "--no-progress"]


# -- helpers: processes ---------------------------------------------------------------------------
def wait_until(condition, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step)
    return condition()


def start(fmu_path, tmp_path, *arguments) -> tuple[subprocess.Popen, Path]:
    """`engine-mount ...` in its own session (a Ctrl-C reaches its group only) with its own $TMPDIR."""
    temporary = tmp_path / "tmpdir"
    temporary.mkdir(exist_ok=True)
    environment = {**os.environ, "TMPDIR": str(temporary)}
    process = subprocess.Popen([sys.executable, "-m", "optimize", *arguments], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=environment, start_new_session=True)
    return process, temporary


def leftovers(temporary: Path, out: Path | None = None) -> list[str]:
    found = [p.name for p in temporary.iterdir()]
    if out is not None and out.exists():
        found += [p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name == io.LOCK_NAME]
        found += [p.name for p in out.parent.glob(f".{out.name}.replaced-*")]
    return found


def workers_up(process: subprocess.Popen, count: int) -> bool:
    """``count`` worker processes (spawned Pythons besides the resource tracker) are running."""
    kids = [p for p in children(process.pid) if alive(p)]
    spawned = []
    for kid in kids:
        try:
            command = Path(f"/proc/{kid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in command:
            spawned.append(kid)
    return len(spawned) >= count


# -- 5: workers exit with their parent ------------------------------------------------------------------
@linux_only
def test_workers_and_the_resource_tracker_exit_when_the_parent_is_killed(fmu_path, tmp_path):
    out = tmp_path / "study"
    process, _ = start(fmu_path, tmp_path, "study", "--fmu", str(fmu_path), "--out", str(out), "--workers", "2",
                       *QUICK)
    try:
        assert wait_until(lambda: workers_up(process, 2), 120), "the workers never started"
        family = descendants(process.pid)
        assert len(family) >= 3  # two workers and the resource tracker
        os.kill(process.pid, signal.SIGKILL)
        # the caller reading the output to the end is not kept waiting by orphans holding the pipes
        process.communicate(timeout=20)
        assert wait_until(lambda: not any(alive(p) for p in family), 10), [p for p in family if alive(p)]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


# -- 7: SIGTERM is Ctrl-C; nothing is left behind -------------------------------------------------------
@linux_only
@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_is_one_line_status_143_and_leaves_nothing(fmu_path, tmp_path, workers):
    out = tmp_path / "study"
    process, temporary = start(fmu_path, tmp_path, "study", "--fmu", str(fmu_path), "--out", str(out),
                               "--workers", workers, *QUICK)
    try:
        assert wait_until(lambda: (out / "checkpoint.json").exists() or process.poll() is not None, 120)
        family = descendants(process.pid)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 143, err
    assert err.strip().splitlines() == [f"engine-mount study: terminated; continue with: engine-mount study "
                                        f"--resume {out}"]
    # the resource tracker ends when the last holder of its pipe has gone: a moment after the parent
    assert wait_until(lambda: not any(alive(p) for p in family), 10), [p for p in family if alive(p)]
    assert leftovers(temporary, out) == []


@linux_only
def test_sigterm_while_the_workers_start_ends_the_command_at_once(fmu_path, tmp_path):
    # The workers take 60 s to start (a sitecustomize that only they run): the pool must not wait
    # for them, nor for a running task, once the command is stopped (it took as long as the
    # workers' start-up, ~15 s on a loaded machine). They are terminated and reaped first.
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text("import time\nwith open('/proc/self/cmdline', 'rb') as handle:\n"
                                           "    if b'--multiprocessing-fork' in handle.read():\n"
                                           "        time.sleep(60)\n")
    out = tmp_path / "study"
    temporary = tmp_path / "tmpdir"
    temporary.mkdir()
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    process = subprocess.Popen([sys.executable, "-m", "optimize", "study", "--fmu", str(fmu_path), "--out", str(out),
                                "--workers", "2", *QUICK], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "TMPDIR": str(temporary), "PYTHONPATH": path},
                               start_new_session=True)
    try:
        assert wait_until(lambda: workers_up(process, 2), 120), "the workers never started"
        family = descendants(process.pid)
        process.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        _, err = process.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 143, err
    assert err.strip().splitlines() == ["engine-mount study: terminated; nothing was saved"]
    assert took < 2.0, f"{took:.1f} s from SIGTERM to exit"
    assert wait_until(lambda: not any(alive(p) for p in family), 10), [p for p in family if alive(p)]
    assert leftovers(temporary, out) == []


@linux_only
@pytest.mark.parametrize("delay", [0.15, 0.3])
def test_ctrl_c_during_start_up_is_one_line_and_status_130(fmu_path, tmp_path, delay):
    """Past the interpreter's own start-up (its first ~0.05 s, which no Python code can cover:
    docs/reliability.md), during the imports and the set-up, a Ctrl-C is one line and status 130;
    by then a fast machine may already have saved the first checkpoint, and then the line says so."""
    out = tmp_path / "study"
    process, temporary = start(fmu_path, tmp_path, "study", "--fmu", str(fmu_path), "--out", str(out), *QUICK)
    try:
        time.sleep(delay)
        os.killpg(process.pid, signal.SIGINT)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 130, err
    if (out / "checkpoint.json").exists():
        assert err.strip().splitlines() == [f"engine-mount study: interrupted; continue with: engine-mount study "
                                            f"--resume {out}"]
        assert leftovers(temporary) == []
    else:
        assert err.strip().splitlines() == ["engine-mount study: interrupted; nothing was saved"]
        assert not out.exists() and leftovers(temporary) == []


def test_an_interrupted_overwrite_puts_the_earlier_results_back_and_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text("earlier")
    def interrupted_command():
        with output_directory(out, True, "results.json"):
            (out / "partial.png").write_text("half a figure")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        interrupted_command()
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]
    assert (out / "results.json").read_text() == "earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no .out.replaced-PID copy


def test_the_debris_of_a_killed_command_is_swept(tmp_path):
    """What kill -9 leaves: a .replaced-PID copy of the earlier results with only a lock file in
    --out, and a zero-byte .tmp file; the next command on that directory restores and removes."""
    out = tmp_path / "out"
    earlier = tmp_path / ".out.replaced-999999"
    earlier.mkdir()
    (earlier / "results.json").write_text("earlier")
    out.mkdir()
    (out / io.LOCK_NAME).write_text("999999\n")
    (out / ".checkpoint.json.k2x9.tmp").write_text("")
    with pytest.raises(UsageError, match="already holds results.json"), output_directory(out, False, "x"):
        pass
    assert (out / "results.json").read_text() == "earlier" and not earlier.exists()
    with output_directory(out, True, "x"):
        (out / "results.json").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]


def _holder(code: str) -> tuple[subprocess.Popen, list[str]]:
    """A helper process running ``code`` (with optimize.io imported), then printing 'ready' and
    waiting; returns it and the lines ``code`` printed."""
    process = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom optimize import io\n" + code
                                + "\nprint('ready', flush=True)\ntime.sleep(60)"], stdout=subprocess.PIPE, text=True,
                               cwd=Path(__file__).resolve().parents[1])
    printed = []
    for line in process.stdout:
        if line.strip() == "ready":
            return process, printed
        printed.append(line.strip())
    raise AssertionError(f"the helper process ended: {printed}")


def test_stale_fmu_extractions_are_swept_and_live_ones_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr("tempfile.tempdir", None)
    live, (live_directory,) = _holder("print(io.extraction_directory())")
    dead, (dead_directory,) = _holder("print(io.extraction_directory())")
    dead.kill()
    dead.wait()
    live_directory, dead_directory = Path(live_directory), Path(dead_directory)
    assert live_directory.parent == tmp_path and dead_directory.parent == tmp_path
    for directory in (live_directory, dead_directory):  # older than the grace period of a new one
        os.utime(directory / ".owner", (time.time() - 60, time.time() - 60))
    try:
        assert io.remove_stale_extractions() == [dead_directory]
        assert live_directory.is_dir() and not dead_directory.exists()
    finally:
        live.kill()
        live.wait()
    assert io.remove_stale_extractions() == [live_directory]


# -- 6: one writer per --out ------------------------------------------------------------------------
def test_out_is_locked_against_a_second_command_and_against_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text("a running study's")
    holder, _ = _holder(f"lock = io.DirectoryLock({str(out)!r}).acquire()")
    try:
        for overwrite in (False, True):
            with pytest.raises(UsageError) as refused, output_directory(out, overwrite, "results.json"):
                pass
            assert str(refused.value) == (f"--out {str(out)!r} is in use by process {holder.pid} (another "
                                          "engine-mount command writing there); wait for it to finish or choose "
                                          "another directory (nothing was changed)")
            assert (out / "results.json").read_text() == "a running study's"
    finally:
        holder.kill()
        holder.wait()
    with output_directory(out, True, "results.json"):  # the lock died with its holder
        (out / "results.json").write_text("mine")
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]


@linux_only
def test_a_second_study_on_a_running_studys_directory_is_refused_naming_it(fmu_path, tmp_path, capsys):
    out = tmp_path / "study"
    process, temporary = start(fmu_path, tmp_path, "study", "--fmu", str(fmu_path), "--out", str(out), *QUICK)
    try:
        assert wait_until(lambda: (out / "checkpoint.json").exists(), 120)
        for extra in ([], ["--overwrite"]):
            code = main(["study", "--fmu", str(fmu_path), "--out", str(out), *QUICK, *extra])
            err = capsys.readouterr().err
            assert code == 2 and f"is in use by process {process.pid}" in err, err
        code = main(["study", "--fmu", str(fmu_path), "--resume", str(out), "--no-progress"])
        assert code == 2 and f"is in use by process {process.pid}" in capsys.readouterr().err
        assert process.poll() is None and (out / "checkpoint.json").exists()
    finally:
        process.send_signal(signal.SIGTERM)
        process.communicate(timeout=60)
    assert process.returncode == 143


# -- 10: no raw tracebacks --------------------------------------------------------------------------------
def cli(capsys, *arguments) -> tuple[int, str]:
    code = main(list(arguments))
    return code, capsys.readouterr().err


@pytest.mark.parametrize("arguments, fragment", [
    (["study", "--seed", "-1"], "argument --seed: -1 must be >= 0"),
    (["run", "--scheduler", "garbage"], "argument --scheduler: 'garbage' is not a scheduler address"),
    (["significance", "--study", "s", "--out", "o", "--alpha", "2"], "argument --alpha: 2 is outside (0, 1)"),
    (["study", "--iteratons", "3"], "--iteratons: did you mean --iterations?"),
])
def test_bad_options_are_one_usage_error(tmp_path, capsys, arguments, fragment):
    with pytest.raises(SystemExit) as exited:
        main([*arguments, *([] if "--out" in arguments else ["--out", str(tmp_path / "o")])])
    err = capsys.readouterr().err
    assert exited.value.code == 2 and fragment in err and "Traceback" not in err, err
    assert err.splitlines()[0].startswith(f"usage: engine-mount {arguments[0]}")  # the command's usage


@pytest.mark.parametrize("where", ["out", "tmpdir"])
def test_a_full_disk_is_one_line_and_status_1(fmu_path, tmp_path, capsys, monkeypatch, where):
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if where == "tmpdir":  # the FMU's extraction into $TMPDIR
        monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
        monkeypatch.setattr("tempfile.tempdir", None)
        (tmp_path / "tmp").mkdir()

        def extract(*args, **kwargs):
            raise full

        monkeypatch.setattr("optimize.execution.local.fmpy.extract", extract)
        code, err = cli(capsys, "study", "--fmu", str(fmu_path), "--out", str(tmp_path / "o"), *QUICK)
        assert list((tmp_path / "tmp").iterdir()) == []
    else:  # a results file in --out
        def write(path, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

        monkeypatch.setattr("optimize.cli.compare.atomic_write_text", write)
        study = tmp_path / "study"
        study.mkdir()
        (study / "results.json").write_text(json.dumps(two_by_two()))
        code, err = cli(capsys, "significance", "--study", str(study), "--out", str(tmp_path / "o"))
    assert code == 1 and len(err.strip().splitlines()) == 1 and "No space left on device" in err, err
    assert not (tmp_path / "o").exists()


def test_an_os_error_is_reported_with_its_file():
    def command(args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/somewhere/results.json")

    assert report_errors("study", command, None) == 1


def study_results(values: dict[tuple[float, float], list[float]], objective="peak_dynamic_mount_displacement"):
    runs = [{"crossover": pc, "mutation": pm, "run": r + 1, "seed": r, "best": {objective: v}}
            for (pc, pm), vs in values.items() for r, v in enumerate(vs)]
    return {"status": "complete", "settings": {"grid": [list(k) for k in values], "objective": objective,
                                               "fixed_parameters": {}, "horizons_s": [0.079], "speeds_rad_s": [159.0],
                                               "units": {objective: "m"}, "iterations": 30},
            "runs": runs}


def two_by_two():
    return study_results({(0.6, 0.05): [1.0e-3, 1.1e-3], (0.7, 0.05): [1.2e-3, 1.3e-3]})


@pytest.mark.parametrize("values, fragment", [
    ({(0.6, 0.05): [1e-3, 2e-3, 3e-3]}, "the study has 1; run a study over at least two"),
    ({(0.6, 0.05): [1e-3], (0.7, 0.05): [2e-3]}, "at least 2 runs per combination; the study has 1"),
    ({(0.6, 0.05): [1e-3, 2e-3]}, "the study has 1; run a study over at least two"),
])
def test_significance_refuses_a_study_it_cannot_test(tmp_path, capsys, values, fragment):
    study = tmp_path / "study"
    study.mkdir()
    (study / "results.json").write_text(json.dumps(study_results(values)))
    code, err = cli(capsys, "significance", "--study", str(study), "--out", str(tmp_path / "o"))
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_significance_of_identical_runs_is_valid_json_without_a_test():
    record = significance(study_results({(0.6, 0.05): [1e-3, 1e-3], (0.7, 0.05): [1e-3, 1e-3],
                                         (0.8, 0.05): [1e-3, 1e-3]}))
    assert record["kruskal_wallis"] == {"H": None, "p": 1.0, "significant": False,
                                        "note": "every run has the same value"}
    assert record["friedman"] is None
    io.dumps(record)  # strict JSON: no NaN anywhere


def test_significance_of_two_by_two_matches_scipy():
    from scipy import stats

    record = significance(two_by_two())
    reference = stats.kruskal([1.0e-3, 1.1e-3], [1.2e-3, 1.3e-3])
    assert record["kruskal_wallis"]["H"] == pytest.approx(reference.statistic, rel=1e-12)
    assert record["kruskal_wallis"]["p"] == pytest.approx(reference.pvalue, rel=1e-12)
    # ranks 1, 2 against 3, 4: U = 0, P(best lower) = 1
    assert record["best_vs_others"][0]["probability_best_lower"] == 1.0


@pytest.mark.parametrize("results", [
    {"status": "complete", "best_combination": {"crossover": "high", "mutation": 0.05}, "runs": []},
    {"status": "complete", "best_combination": {"crossover": 0.6, "mutation": 0.05}, "runs": "all of them"},
    {"status": "complete", "best_combination": {"crossover": 0.6, "mutation": 0.05}, "settings": [],
     "runs": [{"crossover": 0.6, "mutation": 0.05, "best": {"peak_mount_displacement": 1.0}}]},
])
def test_a_design_with_wrongly_typed_fields_is_one_line(fmu_path, tmp_path, capsys, results):
    (tmp_path / "results.json").write_text(json.dumps(results))
    code, err = cli(capsys, "sweep", "--omega", "100:200:3", "--fmu", str(fmu_path), "--design", str(tmp_path),
                    "--out", str(tmp_path / "o"))
    assert code == 2 and err.startswith("engine-mount sweep: error: --design ") and "Traceback" not in err, err


def test_an_unfinished_study_as_design_is_named_in_a_warning(fmu_path, tmp_path, capsys):
    interface = ModelInterface.read(fmu_path)
    objective = "peak_dynamic_mount_displacement"
    record = {**interface.design.record(interface.design.unbalanced), objective: 3e-3}
    (tmp_path / "results.json").write_text(json.dumps({
        "status": "running", "settings": {"objective": objective}, "best_combination": {"crossover": 0.6,
                                                                                          "mutation": 0.05},
        "runs": [{"crossover": 0.6, "mutation": 0.05, "run": 1, "best": record}]}))
    study, _, space = study_design(tmp_path, interface, "orders")
    assert study.value == 3e-3 and space.names == interface.design.names  # none recorded: the FMU's
    err = capsys.readouterr().err
    assert err == (f"engine-mount orders: warning: --design {tmp_path} is an unfinished study (status 'running'): "
                   f"using its best design so far; complete it with: engine-mount study --resume {tmp_path}\n")


def test_getreal_of_an_unknown_value_reference_names_it(fmu_path):
    instance = Instance(fmu_path, name="unknown-vr")
    instance.initialise()
    with pytest.raises(Exception, match="fmi2GetReal failed"):
        instance.slave.getReal([99999])
    assert "value reference 99999 is not a variable of EngineMount" in instance.errors()[-1]
    assert "IndexError" not in instance.errors()[-1]


# -- 11: strict parsing --------------------------------------------------------------------------------
@pytest.mark.parametrize("assignment, fragment", [
    ("bore=0_0_7", "bore = '0_0_7': bore is Real, so the value must be a number"),
    ("side_force_model=4294967296", "side_force_model is an FMI Integer, so the value must be in "
                                    "[-2147483648, 2147483647]"),
    ("side_force_model=1.5", "side_force_model is Integer, so the value must be an integer"),
    ("start_in_steady_state=yes", "start_in_steady_state is Boolean, so the value must be true or false"),
    ("start_in_steady_state=1", "start_in_steady_state is Boolean, so the value must be true or false"),
    ("engine_mass=1e-300", "engine_mass = 1e-300 kg is not allowed: a mass and inertias in proportion to the mounts"),
    ("bore=1e308", "bore = 1e+308 m is not allowed: a finite number > 0 m whose piston area"),
])
def test_lax_values_are_refused_and_blamed_on_the_right_parameter(fmu_path, tmp_path, capsys, assignment, fragment):
    code, err = cli(capsys, "run", "--fmu", str(fmu_path), "--out", str(tmp_path / "o"), "--set", assignment,
                    "--iterations", "1", "--no-progress")
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, err
    assert "mount_{1..3}" not in err and "Overflow" not in err
    assert not (tmp_path / "o").exists()


def test_strict_values_still_take_every_plain_spelling(fmu_path):
    interface = ModelInterface.read(fmu_path)
    assert [interface.convert("bore", text) for text in ("0.07", "7e-2", ".07", "+0.07", " 0.07 ")] == [0.07] * 5
    assert interface.convert("side_force_model", "1") == 1 and interface.convert("side_force_model", 0) == 0
    assert interface.convert("start_in_steady_state", "False") is False
    assert interface.convert("start_in_steady_state", True) is True


# -- 12: the pressure-trace reader ---------------------------------------------------------------------------
def test_the_pressure_reader_never_quotes_the_file(tmp_path):
    secret = tmp_path / "passwd"
    secret.write_text("root:x:0:0\nsecret_user:S3cr3tP4ss:1000\n")
    with pytest.raises(ValueError) as refused:
        load_pressure_trace(secret)
    assert "S3cr3tP4ss" not in str(refused.value) and "x:0:0" not in str(refused.value)
    assert str(refused.value).endswith("two numeric columns (crank deg, Pa) on every line; line 2 is not")


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_the_pressure_reader_refuses_devices_fifos_and_huge_files_without_reading_them(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    huge = tmp_path / "huge.csv"
    with open(huge, "wb") as handle:  # sparse: no disk used
        handle.truncate(MAX_TRACE_BYTES + 1)
    messages = {}

    def read(path):
        try:
            load_pressure_trace(path)
        except ValueError as error:
            messages[path] = str(error)

    for path in ("/dev/zero", str(fifo), str(huge), str(tmp_path)):
        reader = threading.Thread(target=read, args=(path,), daemon=True)
        reader.start()
        reader.join(10)
        assert not reader.is_alive(), f"{path} blocked the reader"
    assert "a regular file" in messages["/dev/zero"] and "a regular file" in messages[str(fifo)]
    assert "a regular file" in messages[str(tmp_path)]
    assert f"at most {MAX_TRACE_BYTES} bytes (this one has {MAX_TRACE_BYTES + 1})" in messages[str(huge)]


def test_the_fmu_refuses_dev_zero_as_pressure_trace(fmu_path):
    instance = Instance(fmu_path, name="dev-zero")
    message = instance.refused_initialisation(pressure_trace_file="/dev/zero")
    assert "pressure_trace_file = '/dev/zero' is not allowed: a regular file" in message


# -- 13: usability -------------------------------------------------------------------------------------------
def test_resume_refuses_options_that_would_change_the_study_naming_them(fmu_path, tmp_path, capsys):
    out = tmp_path / "study"
    short = ["--iterations", "2", "--runs", "1", "--crossover", "0.6", "--mutation", "0.05", "--no-progress"]
    assert main(["run", "--fmu", str(fmu_path), "--out", str(out), "--polish", "0", *short]) == 0
    checkpoint = (out / "checkpoint.json").read_bytes()
    capsys.readouterr()
    code, err = cli(capsys, "run", "--fmu", str(fmu_path), "--resume", str(out), "--seed", "3", "--set",
                    "bore=0.08", "--iterations", "2", "--overwrite")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert ("--seed (the study's: 0), --set (the study's: {'bore': None}), --overwrite (no such setting) would "
            "change them") in err, err
    assert "--iterations" not in err  # the study's own value may be repeated
    # the same settings again are no conflict: the complete study says so and is left alone
    code, err = cli(capsys, "run", "--fmu", str(fmu_path), "--resume", str(out), "--polish", "0", *short)
    assert code == 0 and "is complete; nothing to continue" in err, err
    assert (out / "checkpoint.json").read_bytes() == checkpoint


def test_the_usage_line_shows_out_or_resume_as_required(capsys):
    with pytest.raises(SystemExit):
        main(["study", "--help"])
    assert "(--out DIR | --resume DIR)" in " ".join(capsys.readouterr().out.split())
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    usage = " ".join(capsys.readouterr().out.split())
    assert "--out DIR" in usage and "[--out DIR]" not in usage


def test_the_readme_writes_nothing_git_would_track():
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    simulate = next(line for line in readme.splitlines() if "fmpy simulate" in line and "--output-file" in line)
    output = simulate.split("--output-file", 1)[1].split()[0]
    ignored = subprocess.run(["git", "check-ignore", "-q", output], cwd=root)
    assert ignored.returncode == 0, f"{output} is not git-ignored"
    dask = readme[readme.index("## Scaling out with Dask"):]
    assert "dask scheduler --host 127.0.0.1" in dask and "TLS" in dask
    assert dask.index("kill %2") < dask.index("kill %1")  # workers (job 2) before the scheduler (job 1)


# -- signals the interpreter or a library drops ---------------------------------------------------------
# A study (two generations) run by a script that arranges for the signal to arrive where CPython
# drops the KeyboardInterrupt the handler raises, then runs the command as its entry point does.
DROPPED = {
    # fork's callbacks in the parent: an exception raised there is printed and dropped. The
    # study forks its two helpers (the certified optimum, then half of the figures each) before
    # the runs, so nothing is saved yet (a random SIGTERM in the bench once landed in the fork
    # of the figure child)
    "at the first fork": "os.register_at_fork(after_in_parent=lambda: os.kill(os.getpid(), SIGNUM))\n",
    "at the second fork": (
        "forks = []\nos.register_at_fork(after_in_parent=lambda: forks.append(1) or "
        "(len(forks) == 2 and os.kill(os.getpid(), SIGNUM)))\n"),
    # C code that calls Python and clears any error (as matplotlib's renderer and pybind11's
    # module initialisation drop or convert one): PyObject_HasAttr, during the order analysis
    "in C code": (
        "import ctypes\nfrom optimize import workflow\nanalyses = workflow.order_analyses\n"
        "class Probe:\n    def __getattr__(self, name):\n        os.kill(os.getpid(), SIGNUM)\n"
        "        return sum(range(1000))\n"  # Python lines for the handler to run (and raise) in
        "def dropped(*arguments):\n    ctypes.pythonapi.PyObject_HasAttr.restype = ctypes.c_int\n"
        "    ctypes.pythonapi.PyObject_HasAttr(ctypes.py_object(Probe()), ctypes.py_object('x'))\n"
        "    return analyses(*arguments)\nworkflow.order_analyses = dropped\n"),
    # a library that turns the interrupt into another error (pybind11: "ImportError:
    # initialization failed" while scipy.optimize imports its HiGHS module)
    "turned into an ImportError": (
        "from optimize import workflow\nanalyses = workflow.order_analyses\n"
        "def converted(*arguments):\n    try:\n        os.kill(os.getpid(), SIGNUM)\n        sum(range(1000))\n"
        "    except KeyboardInterrupt as error:\n        raise ImportError('initialization failed') from error\n"
        "    return analyses(*arguments)\nworkflow.order_analyses = converted\n"),
}
SHORT_STUDY = ["--iterations", "2", "--runs", "1", "--crossover", "0.6", "--mutation", "0.05", "--no-progress"]


@pytest.fixture(scope="module")
def short_reference(fmu_path, tmp_path_factory) -> Path:
    """The uninterrupted study the interrupted ones must resume to."""
    out = tmp_path_factory.mktemp("short") / "study"
    process = subprocess.run([sys.executable, "-m", "optimize", "study", "--fmu", str(fmu_path), "--out", str(out),
                              *SHORT_STUDY], capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, process.stderr
    return out


@linux_only
@pytest.mark.parametrize("where, signum", [("at the first fork", signal.SIGTERM),
                                           ("at the second fork", signal.SIGTERM), ("in C code", signal.SIGINT),
                                           ("turned into an ImportError", signal.SIGTERM)])
def test_a_signal_whose_interrupt_is_dropped_still_stops_the_study(fmu_path, short_reference, tmp_path, where,
                                                                    signum):
    out = tmp_path / "study"
    code = ("import os, sys\n" + DROPPED[where].replace("SIGNUM", str(int(signum)))
            + f"sys.argv = ['engine-mount', 'study', '--fmu', {str(fmu_path)!r}, '--out', {str(out)!r}, "
            + ", ".join(repr(a) for a in SHORT_STUDY) + "]\nfrom optimize.cli import entry\nentry()\n")
    temporary = tmp_path / "tmpdir"
    temporary.mkdir()
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                             env={**os.environ, "TMPDIR": str(temporary)}, start_new_session=True)
    verb = "terminated" if signum == signal.SIGTERM else "interrupted"
    assert process.returncode == 128 + signum, process.stderr  # was 0: the study completed, the signal lost
    if where.endswith("fork"):  # before the first round: nothing to continue, and nothing left
        assert process.stderr.splitlines() == [f"engine-mount study: {verb}; nothing was saved"]
        assert not (out / "checkpoint.json").exists() and leftovers(temporary, out) == []
        return
    assert process.stderr.splitlines() == [f"engine-mount study: {verb}; continue with: engine-mount study "
                                           f"--resume {out}"]
    assert not json.loads((out / "checkpoint.json").read_text())["finished"]
    assert leftovers(temporary, out) == []
    if where != "turned into an ImportError":
        return  # resumed below once (interrupted in the finishing phase, during the order analysis)
    resumed = subprocess.run([sys.executable, "-m", "optimize", "study", "--resume", str(out), "--fmu",
                              str(fmu_path), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    for name in ("results.json", "table2.md", "table2.csv"):
        assert (out / name).read_bytes() == (short_reference / name).read_bytes(), name


@pytest.fixture
def handlers(monkeypatch):
    """The command's Ctrl-C and SIGTERM handler in this process, for one test."""
    saved = {signum: signal.getsignal(signum) for signum in interrupts.SIGNALS}
    monkeypatch.setattr(interrupts, "_state", {"first": None, "reported": False, "held": 0})
    interrupts.install()
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


@linux_only
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("threads", [1, 2])
def test_a_signal_while_a_child_process_is_made_is_held_and_raised_after(handlers, signum, threads):
    # While a worker is spawned or the figure child forked, the signals are held (they were
    # ignored for that instant: a Ctrl-C then was lost). Alone, this thread blocks them and the
    # kernel keeps one pending; with another thread (a pool's), the kernel delivers it there and
    # the handler, run in the main thread, only records it. It is raised when the section ends.
    helper = threading.Event()
    if threads > 1:
        threading.Thread(target=helper.wait, args=(5,), daemon=True).start()
    steps = []
    try:
        with interrupts.held():
            os.kill(os.getpid(), signum)
            sum(range(100000))
            time.sleep(0.05)
            steps.append("body ran to its end")
    except KeyboardInterrupt as error:
        steps.append(f"raised after: {error.signum}")
    finally:
        helper.set()
    assert steps == ["body ran to its end", f"raised after: {int(signum)}"]
    assert interrupts.pending() == signum  # until the command reports it
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == set()  # the block ended


@linux_only
def test_a_signal_while_a_worker_is_spawned_is_raised_once_the_pool_can_stop_it(handlers, monkeypatch):
    # Raised before the worker is in the pool's table, the interrupt left a process that no
    # shutdown stopped (and that the interpreter's exit then waited for); raised after, the pool
    # terminates it.
    import multiprocessing.context

    from optimize.execution import local

    started = []
    spawn = multiprocessing.context.SpawnProcess.start

    def start(process):
        spawn(process)
        started.append(process)
        os.kill(os.getpid(), signal.SIGTERM)  # the moment the worker exists
        sum(range(100000))

    monkeypatch.setattr(multiprocessing.context.SpawnProcess, "start", start)
    executor = local._WorkerExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    with pytest.raises(KeyboardInterrupt) as raised:
        executor.submit(os.getpid)
    assert raised.value.signum == signal.SIGTERM
    assert [p.pid for p in started] == list(executor._processes)
    pool = local.WorkerPool(1, None)
    pool._executor = executor
    pool.shutdown(wait=False)
    assert not started[0].is_alive() and started[0].exitcode == -signal.SIGTERM



@linux_only
def test_a_half_written_result_does_not_keep_the_interrupted_pool_alive():
    # A worker killed while it wrote its result leaves half a message in the result pipe; the
    # executor's manager thread waits in recv for the rest and the interpreter's exit waits for
    # that thread: a Ctrl-C'd study printed its line and never ended. Here the half message is
    # written by hand (a header announcing 4 KiB, then 10 bytes), the way the kill leaves it.
    import multiprocessing
    import struct

    from optimize.execution import local

    executor = local._WorkerExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    worker_pid = executor.submit(os.getpid).result(timeout=60)
    manager = executor._executor_manager_thread
    os.write(executor._result_queue._writer.fileno(), struct.pack("!i", 4096) + b"x" * 10)
    deadline = time.monotonic() + 10
    while "_recv" not in _stack_of(manager) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "_recv" in _stack_of(manager), "the manager thread is not waiting for the rest"
    pool = local.WorkerPool(1, None)
    pool._executor = executor
    stopping = threading.Thread(target=pool.shutdown, kwargs={"wait": False}, daemon=True)
    stopping.start()
    stopping.join(timeout=30)
    assert not stopping.is_alive(), "shutdown waited for the half message"
    assert not manager.is_alive() and not alive(worker_pid)


def _stack_of(thread) -> list[str]:
    """The names of the functions on ``thread``'s stack, innermost first."""
    names, frame = [], sys._current_frames().get(thread.ident)
    while frame is not None:
        names.append(frame.f_code.co_name)
        frame = frame.f_back
    return names

_ASIDE = ("import os, signal, sys, time\nfrom pathlib import Path\nfrom optimize import interrupts\n"
          "from optimize.execution import aside\n"
          "interrupts.install()\nout = Path(sys.argv[1])\n"
          # the child is in the middle of an atomic write of orders.png when the parent is stopped
          "def draw(out):\n    (out / '.orders.png.abcd1234.tmp').write_bytes(b'half')\n    time.sleep(60)\n"
          "child = aside.start(draw, out)\nassert child is not None\n"
          "while not (out / '.orders.png.abcd1234.tmp').exists():\n    time.sleep(0.01)\n"
          "print(child.pid, flush=True)\n")


@pytest.mark.slow  # a Python subprocess
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the figures' child is forked on Linux")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_forked_figure_child_is_stopped_by_its_interrupted_parent_and_prints_nothing(signum, tmp_path):
    # A Ctrl-C reaches the whole process group, the child too: the child ignores it and the
    # parent, interrupted, ends it and removes the file it was writing; nothing is printed (the
    # command's one line is the parent's), and the parent's status is the signal's.
    code = _ASIDE + ("try:\n    os.killpg(0, SIGNUM) if SIGNUM == signal.SIGINT else os.kill(os.getpid(), SIGNUM)\n"
                     "    time.sleep(30)\nexcept KeyboardInterrupt as error:\n"
                     "    child.stop([out / 'orders.png'])\n    print(child.exitcode)\n"
                     "    sys.exit(interrupts.exit_status(error))\n").replace("SIGNUM", str(int(signum)))
    started = time.monotonic()
    process = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                             timeout=60, start_new_session=True,
                             env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert time.monotonic() - started < 20  # the child's 60 s draw was cut short
    assert process.returncode == 128 + signum, process.stderr
    child, status = process.stdout.split()
    assert status == str(-signal.SIGKILL) and not alive(int(child))
    assert process.stderr == ""
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # a Python subprocess
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
def test_the_forked_figure_child_dies_with_its_parent(tmp_path):
    process = subprocess.Popen([sys.executable, "-c", _ASIDE + "time.sleep(60)\n", str(tmp_path)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                               env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        child = int(process.stdout.readline())
        assert alive(child)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=20)
        assert wait_until(lambda: not alive(child), 10), "the figure child outlived its parent"
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.mark.slow  # a Python subprocess
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the helpers are forked on Linux")
def test_a_helper_left_running_does_not_keep_the_command_from_ending(tmp_path):
    # A path that misses Aside.stop must not hang the exit: multiprocessing terminates its daemon
    # children with SIGTERM, which a helper ignores, and then waits for them.
    code = ("import sys, time\nfrom optimize.execution import aside\nh = aside.helper()\n"
            "h.submit(time.sleep, 60)\nprint(h.pid, flush=True)\n")
    started = time.monotonic()
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                             env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert process.returncode == 0 and process.stderr == "", process.stderr
    assert time.monotonic() - started < 20
    assert not alive(int(process.stdout))
