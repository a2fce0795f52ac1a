"""Soak test of the evaluation path: memory over a long run and bit-exact repeatability.

    .venv/bin/python bench/soak.py                       # 100,000 evaluations through fmpy
    .venv/bin/python bench/soak.py --evaluations 20000

Drives a real study (the paper's 3 x 3 grid, 5 runs per combination, as many iterations as it
takes to reach the requested number of evaluations) through the FMU in this process, and
records the resident set size at the start and every 10 % of the way. Then evaluates the same
candidates again, on a fresh FMU instance and on the study's instance, and reports the largest
difference (it must be 0: one evaluation never depends on the ones before it).
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def rss_mib() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--evaluations", type=int, default=100_000)
    args = parser.parse_args(argv)
    os.environ["ENGINE_MOUNT_FMU_QUIET"] = "1"

    from optimize.execution.backend import SerialBackend
    from optimize.execution.local import EvaluationSettings, LocalEvaluator
    from optimize.fmu.build import build
    from optimize.fmu.description import DEFAULT_OBJECTIVE, ModelInterface, cycle_duration
    from optimize.fmu.driver import FMUDriver
    from optimize.io import file_sha256
    from optimize.study import Study, StudyConfig

    fmu = build(HERE.parent / "dist" / "EngineMount.fmu")
    space = ModelInterface.read(fmu).design
    horizon = cycle_duration(159.0)
    grid = tuple((c, m) for c in (0.6, 0.7, 0.8) for m in (0.03, 0.04, 0.05))
    iterations = max(1, round(args.evaluations / (45 * 15)))  # ~15 evaluations per run and iteration
    config = StudyConfig(file_sha256(fmu), space, horizon, iterations, 5, 0, grid)
    samples = []
    asked = []
    with LocalEvaluator(EvaluationSettings(str(fmu), horizon), workers=1) as evaluator:
        evaluator.evaluate(np.zeros((1, 8)))  # the FMU loaded and its caches warm
        start_rss = rss_mib()
        samples.append((0, start_rss))
        evaluated = 0
        started = time.perf_counter()
        def evaluate(batch):
            if len(asked) < 2000:
                asked.extend(batch[: 2000 - len(asked)])
            return evaluator.evaluate(batch)

        backend = SerialBackend(evaluate)
        next_sample = args.evaluations // 10
        seed = 0
        with tempfile.TemporaryDirectory() as directory:
            while evaluated < args.evaluations:  # studies one after the other (new seeds) until the count
                study = Study(StudyConfig(config.fmu_sha256, space, horizon, iterations, 5, seed, grid),
                              Path(directory), 0.0)
                while not study.done and evaluated < args.evaluations:
                    evaluated += study.step(backend)
                    if evaluated >= next_sample:
                        samples.append((evaluated, rss_mib()))
                        next_sample += args.evaluations // 10
                seed += 100
        elapsed = time.perf_counter() - started
        end_rss = rss_mib()
        candidates = np.array(asked)
        again = evaluator.evaluate(candidates).values  # the same instance, after the whole study
    with FMUDriver(fmu) as fresh:
        objective = fresh.references([DEFAULT_OBJECTIVE])
        reference = np.array([fresh.peak(x, horizon, None, objective)[0] for x in candidates])
    with LocalEvaluator(EvaluationSettings(str(fmu), horizon), workers=1) as evaluator:
        batch = evaluator.evaluate(candidates).values
    differences = max(float(np.max(np.abs(again - reference))), float(np.max(np.abs(batch - reference))))

    print(f"evaluations: {evaluated} in {elapsed:.1f} s ({evaluated / elapsed:.0f}/s)")
    print("resident memory [MiB] at evaluation count:")
    for count, rss in samples + [(evaluated, end_rss)]:
        print(f"  {count:>8d}  {rss:8.1f}")
    print(f"memory growth over the run: {end_rss - start_rss:+.1f} MiB ({100 * (end_rss / start_rss - 1):+.1f} %)")
    print(f"repeatability: {len(candidates)} candidates evaluated again (same instance after the study, a "
          f"fresh instance, a fresh evaluator): largest difference {differences!r} m")
    return 0 if differences == 0.0 else 1


if __name__ == "__main__":
    sys.exit(main())
