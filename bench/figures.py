"""The study's figures drawn one after the other against side by side (report.write_outputs:
orders.png and the convergence overlay in a forked child while this process draws the
combinations' convergence figures), alternating, measured in one run.

    .venv/bin/python bench/figures.py [--results DIR/results.json] [--repeats 3]

Without --results it runs a short study (3 iterations, the paper's grid, 2 runs) on a freshly
built FMU for its results.json. Prints the median of each and the median of the paired ratios,
and checks that both ways write the same files with the same bytes of orders.csv.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from optimize import report
from optimize.execution import aside


def short_study_results() -> dict:
    from optimize.cli import main
    from optimize.fmu.build import build

    directory = Path(tempfile.mkdtemp(prefix="bench_figures_"))
    fmu = build(directory / "EngineMount.fmu", binary="native")
    main(["study", "--fmu", str(fmu), "--out", str(directory / "study"), "--iterations", "3", "--runs", "2",
          "--no-progress"])
    return json.loads((directory / "study" / "results.json").read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results = json.loads(args.results.read_text()) if args.results else short_study_results()
    side_by_side = aside.start  # the bench switches the child off for its baseline
    ways = {"one after the other": lambda *_: None, "side by side": side_by_side}
    times, ratios, written = {name: [] for name in ways}, [], {}
    report.write_outputs(results, Path(tempfile.mkdtemp()))  # matplotlib imported and its font cache warm
    for _ in range(args.repeats):
        pair = []
        for name, way in ways.items():
            aside.start = way
            out = Path(tempfile.mkdtemp(prefix="bench_figures_"))
            started = time.perf_counter()
            report.write_outputs(results, out)
            pair.append(time.perf_counter() - started)
            times[name].append(pair[-1])
            written[name] = sorted(p.name for p in out.iterdir()), (out / "orders.csv").read_bytes()
        ratios.append(pair[0] / pair[1])
    aside.start = side_by_side
    assert written["one after the other"] == written["side by side"]
    print("| figures | median | ratio |\n|---|---|---|")
    for name in ways:
        print(f"| {name} | {statistics.median(times[name]):.2f} s | |")
    print(f"| one after the other / side by side | | {statistics.median(ratios):.2f}x "
          f"(median of {len(ratios)} paired ratios, range {min(ratios):.2f}-{max(ratios):.2f}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
