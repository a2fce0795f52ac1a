"""Send a signal to a short study after a chosen amount of its CPU time, over a range of times,
and list every run that did not end cleanly (one line, exit 128 + the signal, no process or
temporary file left), with its stderr.

    .venv/bin/python bench/signal_scan.py [--signal TERM] [--workers 1] [--from 0.03] [--to 3.0]
                                          [--step 0.015] [--iterations 2] [--fmu PATH]

Unlike bench/interrupts.py (a signal from another process at a random wall-clock moment), the
signal comes from a POSIX timer the study arms on its own CPU clock before the entry point runs
(timer_create(CLOCK_PROCESS_CPUTIME_ID) through ctypes), so that a step of the scan moves the
signal through the program by about the same amount of work whatever the load of the machine:
this is how the places where an interrupt was dropped were found (docs/reliability.md, round
five). Linux only (reads /proc, timer_create).
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the /proc helpers the signal tests use too

from processes import descendants, survivors

# run in the study's process: arm the timer, then the command as its entry point runs it
ARMED = '''
import ctypes, sys
seconds, signum = float(sys.argv[1]), int(sys.argv[2])
sys.argv = ["engine-mount", *sys.argv[3:]]
class sigevent(ctypes.Structure):
    _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int), ("notify", ctypes.c_int),
                ("pad", ctypes.c_byte * 48)]
class timespec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]
class itimerspec(ctypes.Structure):
    _fields_ = [("interval", timespec), ("value", timespec)]
libc = ctypes.CDLL(None, use_errno=True)
event, timer = sigevent(signo=signum, notify=0), ctypes.c_void_p()  # SIGEV_SIGNAL
if libc.timer_create(2, ctypes.byref(event), ctypes.byref(timer)) != 0:  # CLOCK_PROCESS_CPUTIME_ID
    raise OSError(ctypes.get_errno(), "timer_create")
when = itimerspec(value=timespec(int(seconds), int(seconds % 1 * 1e9)))
if libc.timer_settime(timer, 0, ctypes.byref(when), None) != 0:
    raise OSError(ctypes.get_errno(), "timer_settime")
from optimize.cli import entry
entry()
'''


def run(fmu: str, seconds: float, signum: int, workers: int, iterations: int) -> tuple[bool, str]:
    base = Path(tempfile.mkdtemp(prefix="signal_scan_"))
    try:
        temporary, out = base / "tmp", base / "out"
        temporary.mkdir()
        process = subprocess.Popen([sys.executable, "-c", ARMED, str(seconds), str(signum), "study", "--fmu", fmu,
                                    "--out", str(out), "--workers", str(workers), "--iterations", str(iterations),
                                    "--runs", "1", "--crossover", "0.6", "--mutation", "0.05", "--no-progress"],
                                   cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                   env={**os.environ, "TMPDIR": str(temporary)}, start_new_session=True)
        family: set[int] = set()
        while process.poll() is None:
            family |= descendants(process.pid)
            time.sleep(0.02)
        err = process.stderr.read()
        left = survivors(family, 5.0)
        files = [p.name for p in temporary.iterdir()]
        lines = err.strip().splitlines()
        clean = process.returncode == 128 + signum and len(lines) == 1 and not left and not files
        what = (f"exit {process.returncode}, {len(lines)} lines on stderr"
                + (f", processes left {left}" if left else "") + (f", files left {files}" if files else ""))
        return clean, what + ("" if clean else "\n    " + err[-3000:].replace("\n", "\n    "))
    finally:
        shutil.rmtree(base, ignore_errors=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--signal", default="TERM", choices=["INT", "TERM"])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--from", dest="low", type=float, default=0.03, help="first CPU time [s]")
    parser.add_argument("--to", dest="high", type=float, default=3.0, help="last CPU time [s]")
    parser.add_argument("--step", type=float, default=0.015, help="CPU time step [s]")
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--fmu", default=None, help="the FMU (default: this installation's)")
    args = parser.parse_args()
    if not sys.platform.startswith("linux"):
        raise SystemExit("timer_create and /proc: Linux only")
    fmu = args.fmu
    if fmu is None:
        from optimize.fmu.cache import cached_fmu

        fmu = str(cached_fmu(report=lambda text: print(text, file=sys.stderr)))
    signum = int(getattr(signal, f"SIG{args.signal}"))
    count = int(round((args.high - args.low) / args.step)) + 1
    failures = 0
    for k in range(count):
        seconds = args.low + k * args.step
        clean, what = run(fmu, seconds, signum, args.workers, args.iterations)
        failures += not clean
        print(f"{seconds:6.3f} s of CPU: {'clean' if clean else 'NOT CLEAN'} ({what})", flush=True)
    print(f"{count - failures} of {count} clean (a run that finished before its timer exits 0 and counts as not "
          "clean: read its line)")
    return 0 if failures == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
