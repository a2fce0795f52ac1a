"""Ctrl-C and SIGTERM at random moments of a short study: how many end cleanly.

    .venv/bin/python bench/interrupts.py [--trials 20] [--fmu PATH] [--seed 1]

For each signal (SIGINT to the process group, as a terminal's Ctrl-C; SIGTERM to the process,
as `kill`) studies are started until ``--trials`` of them were signalled before their last write
(at most ``--trials`` + 10 studies: one that finishes before its signal does not count), half
with 1 worker and half with 2 (in every phase), each in its own session, $TMPDIR and --out. The
moment is random: a quarter of the trials within the first
second (start-up: the imports of numpy, scipy and fmpy), a quarter in the finishing phase
(certified optimum, order analysis, figures: 0 to 4 s after the checkpoint holds the last
generation), the rest anywhere in between (1 s to 80 % of an uninterrupted run's wall time).
A trial is clean when the process exits 130 (SIGINT) or 143 (SIGTERM), writes exactly one
line on stderr and no traceback, and leaves no process (the workers, the resource tracker and the
forked child that draws the order figures, read from /proc), nothing in its $TMPDIR and no
temporary file, lock file or .replaced copy around --out. A study that finished before its signal arrived
is counted apart, as is one whose last write (checkpoint.json marked finished) came before the
signal, which then arrived while the finished command was exiting (signals are ignored there
and the status 0 stands); one that exits 0 having completed after the signal lost it: not clean.

Then every interrupted trial whose --out holds a checkpoint is continued with
``engine-mount study --resume DIR`` (same FMU, same workers, same $TMPDIR) to completion, and its
results.json, table2.md and table2.csv are compared byte for byte with those of the uninterrupted
study of that worker count (run once per worker count, which also gives the wall time the
moments are drawn from). The time from the signal to the exit (the status known and the output
closed, as a caller waits for it) is printed per trial, and its median and maximum per signal.
A trial stopped before any checkpoint exists must leave no --out
("nothing to resume"); one that finished before its signal is compared as it is. The closing
table counts, per signal, worker count and phase: clean exits, resumed to identical bytes,
nothing to resume, and the failures with what differed. Linux only (reads /proc). Runs for
about 10 minutes: not part of the test suite.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the /proc helpers the signal tests use too

from processes import descendants, survivors

ITERATIONS = 10
STUDY = ["--iterations", str(ITERATIONS), "--runs", "1", "--crossover", "0.6", "0.7", "--mutation", "0.05",
         "--no-progress"]
LOCK_NAME = ".engine-mount.lock"
COMPARED = ("results.json", "table2.md", "table2.csv")
PHASES = ("start-up", "middle", "finishing")


def launch(fmu: str, workers: int, base: Path) -> tuple[subprocess.Popen, Path, Path]:
    temporary, out = base / "tmp", base / "parent" / "study"
    temporary.mkdir(parents=True)
    out.parent.mkdir()
    process = subprocess.Popen([sys.executable, "-m", "optimize", "study", "--fmu", fmu, "--out", str(out),
                                "--workers", str(workers), *STUDY], cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(temporary)},
                               start_new_session=True)
    return process, temporary, out


def uninterrupted(fmu: str, workers: int) -> tuple[float, dict[str, bytes]]:
    """The wall time of an uninterrupted study and the bytes of its compared files."""
    with tempfile.TemporaryDirectory(prefix="interrupts_") as base:
        started = time.perf_counter()
        process, _, out = launch(fmu, workers, Path(base))
        _, err = process.communicate(timeout=600)
        if process.returncode != 0:
            raise SystemExit(f"the uninterrupted study failed: {err}")
        return time.perf_counter() - started, {name: (out / name).read_bytes() for name in COMPARED}


def differences(out: Path, reference: dict[str, bytes]) -> list[str]:
    """The compared files of ``out`` that are missing or differ from ``reference``."""
    differ = []
    for name, expected in reference.items():
        try:
            found = (out / name).read_bytes()
        except OSError:
            differ.append(f"{name} missing")
            continue
        if found != expected:
            at = next((i for i, (a, b) in enumerate(zip(found, expected)) if a != b), min(len(found), len(expected)))
            differ.append(f"{name} differs from byte {at} ({len(found)} vs {len(expected)} bytes)")
    return differ


def differences_between(first: dict[str, bytes], second: dict[str, bytes]) -> list[str]:
    return [name for name in first if first[name] != second.get(name)]


def resume(fmu: str, workers: int, out: Path, temporary: Path, reference: dict[str, bytes]) -> tuple[str, str]:
    """Continue the study in ``out`` to completion: ("identical", "") or ("failed", what differed)."""
    process = subprocess.run([sys.executable, "-m", "optimize", "study", "--resume", str(out), "--fmu", fmu,
                              "--workers", str(workers), "--no-progress"], cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(temporary)},
                             start_new_session=True, timeout=600)
    if process.returncode != 0:
        return "failed", f"--resume exit {process.returncode}: {process.stderr.strip()[-300:]!r}"
    differ = differences(out, reference)
    return ("failed", "; ".join(differ)) if differ else ("identical", "")


def last_generation_saved(out: Path) -> bool:
    try:
        return json.loads((out / "checkpoint.json").read_text())["generation"] > ITERATIONS
    except (OSError, ValueError, KeyError):
        return False  # not written yet (writes are atomic: never torn)


def completed_before(out: Path, moment: float) -> bool:
    """Whether the study in ``out`` was marked complete (checkpoint.json's "finished", its very
    last write) before ``moment`` (time.time())."""
    try:
        checkpoint = out / "checkpoint.json"
        return json.loads(checkpoint.read_text()).get("finished") is True and checkpoint.stat().st_mtime < moment
    except (OSError, ValueError, AttributeError):
        return False


def outcome(fmu: str, workers: int, out: Path, temporary: Path, reference: dict[str, bytes],
            finished: bool) -> tuple[str, str]:
    """What the study left after its signal: "identical" (resumed, or finished, to the
    uninterrupted bytes), "nothing to resume" (no checkpoint and no --out) or "failed"."""
    if finished:
        differ = differences(out, reference)
        return ("failed", "; ".join(differ)) if differ else ("identical", "")
    if not (out / "checkpoint.json").is_file():
        if out.exists():
            return "failed", f"--out left without a checkpoint, holding {sorted(p.name for p in out.iterdir())}"
        return "nothing to resume", ""
    return resume(fmu, workers, out, temporary, reference)


def trial(fmu: str, workers: int, signum: int, delay: float, reference: dict[str, bytes],
          finishing: bool = False) -> dict:
    """The signal ``delay`` s after the start, or with ``finishing``, ``delay`` s after the
    checkpoint holds the last generation; then the study is resumed and compared."""
    base = Path(tempfile.mkdtemp(prefix="interrupts_"))
    try:
        process, temporary, out = launch(fmu, workers, base)
        family: set[int] = set()
        started = time.perf_counter()
        while finishing and process.poll() is None and not last_generation_saved(out):
            family |= descendants(process.pid)
            time.sleep(0.02)
        if finishing:
            delay += time.perf_counter() - started
        deadline = started + delay
        while time.perf_counter() < deadline and process.poll() is None:
            family |= descendants(process.pid)
            time.sleep(0.02)
        family |= descendants(process.pid)
        sent = process.poll() is None
        sent_at, sent_clock = time.time(), time.perf_counter()
        if sent:
            if signum == signal.SIGINT:
                os.killpg(process.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
            else:
                os.kill(process.pid, signal.SIGTERM)
        try:
            _, err = process.communicate(timeout=300)
            exit_s = time.perf_counter() - sent_clock  # the caller's wait: the status, and its output closed
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            _, err = process.communicate()
            return {"clean": False, "why": "did not end within 300 s", "delay": delay,
                    "resume": ("failed", "not resumed: the interrupted study did not end")}
        left_processes = survivors(family, 10.0)
        left_files = [p.name for p in temporary.iterdir()]
        if out.exists():
            left_files += [p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name == LOCK_NAME]
        left_files += [p.name for p in out.parent.glob(".*replaced-*")]
        lines = err.strip().splitlines()
        resumed = outcome(fmu, workers, out, temporary, reference, finished=process.returncode == 0)
        if process.returncode == 0 and not sent:
            return {"clean": None, "why": "finished before the signal", "delay": delay, "resume": resumed}
        if process.returncode == 0 and completed_before(out, sent_at):
            # the study's last write came before the signal: it arrived while the finished
            # command was exiting, where signals are ignored and the status 0 stands
            return {"clean": None, "why": "finished before the signal (it arrived during the exit)", "delay": delay,
                    "resume": resumed}
        problems = []
        if process.returncode != 128 + signum:
            problems.append(f"exit {process.returncode}")
        if len(lines) != 1 or "Traceback" in err:
            problems.append(f"{len(lines)} lines on stderr: {err[-300:]!r}")
        if left_processes:
            problems.append(f"processes left: {left_processes}")
        if left_files:
            problems.append(f"files left: {left_files}")
        return {"clean": not problems, "why": "; ".join(problems), "delay": delay, "line": lines[:1],
                "resume": resumed, "exit_s": exit_s}
    finally:
        shutil.rmtree(base, ignore_errors=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20,
                        help="signalled studies per signal (default 20; up to 10 more are started to make up for "
                             "studies that finish before their signal)")
    parser.add_argument("--fmu", default=None, help="the FMU (default: this installation's)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random moments (default 1)")
    args = parser.parse_args()
    if not sys.platform.startswith("linux"):
        raise SystemExit("reads /proc: Linux only")
    # the studies start as from a terminal, Ctrl-C not ignored: a shell's background job (`cmd &`
    # without job control) ignores SIGINT, and an ignored signal stays ignored across exec, so a
    # study would ignore Ctrl-C until its handler is installed (a SIGINT at 0.05 s was lost so)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    fmu = args.fmu
    if fmu is None:
        from optimize.fmu.cache import cached_fmu

        fmu = str(cached_fmu(report=lambda text: print(text, file=sys.stderr)))
    baselines = {w: uninterrupted(fmu, w) for w in (1, 2)}
    durations = {w: d for w, (d, _) in baselines.items()}
    references = {w: files for w, (_, files) in baselines.items()}
    print("uninterrupted study: " + ", ".join(f"{w} worker(s) {d:.1f} s" for w, d in durations.items()))
    if references[1] != references[2]:
        print("note: the uninterrupted studies with 1 and 2 workers differ: "
              + "; ".join(differences_between(references[1], references[2])))
    rng = random.Random(args.seed)
    totals, waits = {}, {}
    cells: dict[tuple[str, int, str], dict] = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        name = signal.Signals(signum).name
        counts = {"clean": 0, "not clean": 0, "finished before the signal": 0}
        exits = []
        k = -1
        while counts["clean"] + counts["not clean"] < args.trials and k + 1 < args.trials + 10:
            k += 1
            # every phase with 1 and with 2 workers: the worker count alternates, and swaps every four trials
            workers = 1 + (k + k // 4) % 2
            total = durations[workers]
            phase = ("start-up", "finishing", "middle", "middle")[k % 4]
            delay = {"start-up": rng.uniform(0.0, 1.0), "finishing": rng.uniform(0.0, 4.0),
                     "middle": rng.uniform(1.0, 0.8 * total)}[phase]
            result = trial(fmu, workers, signum, delay, references[workers], finishing=phase == "finishing")
            key = {True: "clean", False: "not clean", None: "finished before the signal"}[result["clean"]]
            if "exit_s" in result:
                exits.append(result["exit_s"])
            counts[key] += 1
            resumed, what = result["resume"]
            cell = cells.setdefault((name, workers, phase), {"trials": 0, "clean": 0, "finished": 0, "identical": 0,
                                                             "nothing to resume": 0, "finished identical": 0,
                                                             "failed": []})
            cell["trials"] += 1
            cell["clean"] += result["clean"] is True
            cell["finished"] += result["clean"] is None
            if resumed == "failed":
                cell["failed"].append(f"#{k + 1}: {what}")
            elif result["clean"] is None:
                cell["finished identical"] += 1
            elif result["why"].startswith("exit 0"):  # completed though signalled: not a resume
                cell["failed"].append(f"#{k + 1}: signal lost (exit 0, the study completed; its bytes identical)")
            else:
                cell[resumed] += 1
            print(f"{name} #{k + 1:2d} {workers} worker(s) {phase:9s} at {delay:6.2f} s: {key}"
                  + (f" ({result['why']})" if result["why"] and result["clean"] is not True else "")
                  + (f" {result['line'][0]!r}" if result.get("line") and result["clean"] else "")
                  + f"; {resumed}" + (f" ({what})" if what else "")
                  + (f"; exit {result['exit_s']:.2f} s after the signal" if "exit_s" in result else ""), flush=True)
        totals[name] = counts
        waits[name] = exits
    for name, counts in totals.items():
        interrupted = counts["clean"] + counts["not clean"]
        print(f"{name}: {counts['clean']} of {interrupted} interrupted studies ended cleanly (one line, exit "
              f"{130 if name == 'SIGINT' else 143}, no process or temporary file left); "
              f"{counts['finished before the signal']} finished before the signal")
        if waits[name]:
            print(f"{name}: from the signal to the exit (status and output closed), over the interrupted studies: "
                  f"median {statistics.median(waits[name]):.2f} s, max {max(waits[name]):.2f} s")
    print()
    print("| signal | workers | phase | trials | clean exits | finished before the signal "
          "| resumed to identical bytes | nothing to resume | resume or byte failures |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |")
    for (name, workers, phase), cell in sorted(cells.items(), key=lambda item: (
            item[0][0], item[0][1], PHASES.index(item[0][2]))):
        finished = f"{cell['finished']}" + (f" ({cell['finished identical']} identical)" if cell["finished"] else "")
        print(f"| {name} | {workers} | {phase} | {cell['trials']} | {cell['clean']} | {finished} "
              f"| {cell['identical']} | {cell['nothing to resume']} | {'; '.join(cell['failed']) or 'none'} |")
    failures = sum(len(c["failed"]) for c in cells.values())
    return 0 if failures == 0 and all(c["not clean"] == 0 for c in totals.values()) else 1

if __name__ == "__main__":
    sys.exit(main())
