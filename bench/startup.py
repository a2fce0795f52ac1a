"""Start-up of the library and the command line: this tree against a baseline tree, same run.

Each command runs in a fresh interpreter (this venv's python), once per tree in turn, ``--repeats``
times; the medians and their ratio are printed. The baseline is ``git archive`` of ``--baseline``
(default ``main``) unpacked into a temporary directory; both trees are run with the working
directory first on ``sys.path`` (``python -c`` / ``python -m optimize``), so each imports its own
code.

    .venv/bin/python bench/startup.py                 # this tree against main, median of 5
    .venv/bin/python bench/startup.py --baseline HEAD~3 --repeats 7
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

TREE = Path(__file__).resolve().parent.parent
COMMANDS = {
    "import optimize.aca": ["-c", "import optimize.aca"],
    "import optimize.workflow": ["-c", "import optimize.workflow"],
    "engine-mount --help": ["-m", "optimize", "--help"],
    "engine-mount parameters": ["-m", "optimize", "parameters"],
    "engine-mount run --help": ["-m", "optimize", "run", "--help"],
    "engine-mount study --help": ["-m", "optimize", "study", "--help"],
}


def unpack(ref: str, into: Path) -> Path:
    archive = subprocess.run(["git", "-C", str(TREE), "archive", "--format=tar", ref],
                             capture_output=True, check=True).stdout
    path = into / "baseline.tar"
    path.write_bytes(archive)
    with tarfile.open(path) as tar:
        tar.extractall(into / "tree", filter="data")
    return into / "tree"


def wall(args: list[str], cwd: Path) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=cwd, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="main", help="git ref of the baseline tree (default main)")
    parser.add_argument("--repeats", type=int, default=5, help="processes per command and tree (default 5)")
    options = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        baseline = unpack(options.baseline, Path(scratch))
        print(f"baseline {options.baseline}, this tree {TREE}, median of {options.repeats}; "
              f"load average {os.getloadavg()[0]:.1f}")
        print(f"{'command':28s} {'baseline':>10s} {'this tree':>10s} {'ratio':>7s}")
        for name, args in COMMANDS.items():
            times: dict[Path, list[float]] = {baseline: [], TREE: []}
            for _ in range(options.repeats):
                for tree in times:  # alternating, so that a change of load hits both alike
                    times[tree].append(wall(args, tree))
            before, after = statistics.median(times[baseline]), statistics.median(times[TREE])
            print(f"{name:28s} {before:9.3f}s {after:9.3f}s {after / before:6.2f}x")
        print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
