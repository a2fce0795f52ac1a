"""A run-up of EngineMount.fmu through fmpy, beside the steady-state sweep (docs/runup.md).

The engine speed ``omega`` is the FMU's input, driven by fmpy's ``simulate_fmu(input=...)``:

- t = 0: the block at rest on its mounts (``start_in_steady_state = false``), the engine at idle,
  80 rad/s (764 rpm); the static load and the idle forcing come on at once, so the mounts ring
  at their natural frequencies (2.3-6.5 Hz);
- 0-10 s: idle, while that start transient rings down (the slowest mode, roll at 14.7 rad/s with
  0.35 % damping under the default loss-factor damping, decays with 1 / (zeta omega_n) = 20 s;
  after 10 s the envelope is still about 2.8 times the steady state);
- 10-18 s: a linear ramp to rated speed, 420 rad/s (4011 rpm), 42.5 rad/s^2 (406 rpm/s);
- communication step 0.5 ms: 36,000 steps; at rated speed 30 samples per period of order 1 and
  7.5 of order 4, so a sampled peak misses the true one by at most 1 - cos(pi / 30) = 0.5 % for
  the dominant order 1.

Writes docs/figures/runup.png and prints the numbers docs/runup.md quotes:

    .venv/bin/python docs/examples/runup.py          # about 25 s
"""
from __future__ import annotations

import argparse
import io
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPOSITORY))

from optimize.fmu.description import ModelInterface  # noqa: E402
from optimize.io import atomic_write_bytes  # noqa: E402
from optimize.runup import (  # noqa: E402
    DYNAMIC_OUTPUTS,
    RPM_PER_RAD_S,
    cycle_envelope,
    held_speeds,
    mount_norms,
    simulate_runup,
    speed_profile,
)
from optimize.sweep import run_sweep, speeds  # noqa: E402

IDLE, RATED = 80.0, 420.0          # rad/s
IDLE_HOLD, RAMP = 10.0, 8.0        # s
STEP = 5e-4                        # s, communication step
FIXED = {"start_in_steady_state": False}  # the block starts at rest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu", type=Path, default=REPOSITORY / "dist" / "EngineMount.fmu")
    parser.add_argument("--figure", type=Path, default=REPOSITORY / "docs" / "figures" / "runup.png")
    args = parser.parse_args()
    if not args.fmu.is_file():
        subprocess.run([sys.executable, str(REPOSITORY / "build_fmu.py"), "--output", str(args.fmu)], check=True)

    profile = speed_profile([(0.0, IDLE), (IDLE_HOLD, IDLE), (IDLE_HOLD + RAMP, RATED)])
    stop = IDLE_HOLD + RAMP
    started = time.perf_counter()
    result = simulate_runup(args.fmu, profile, STEP, stop, FIXED, outputs=DYNAMIC_OUTPUTS)
    runup_seconds = time.perf_counter() - started
    times = result["time"]
    omega = held_speeds(profile, times)
    norms = mount_norms(result)                      # (T, 3) |u - u_static| per mount [m]
    worst = norms.max(axis=1)
    envelope = cycle_envelope(times, omega, worst)
    per_mount = np.stack([cycle_envelope(times, omega, norms[:, i]) for i in range(3)], axis=1)

    # Part A's steady-state sweep over the same speeds (5 rad/s apart), each in steady state.
    started = time.perf_counter()
    unbalanced = ModelInterface.read(args.fmu).design.unbalanced  # all balancer masses 0
    sweep = run_sweep(args.fmu, {}, speeds(IDLE, RATED, 69), {"unbalanced": unbalanced})
    sweep_seconds = time.perf_counter() - started
    steady = sweep.peaks["unbalanced"][:, 1]
    ramp = times >= IDLE_HOLD
    excess = envelope / np.interp(omega, sweep.omega, steady) - 1.0

    print(f"run-up: {len(times) - 1} communication steps of {STEP * 1e3:g} ms through fmpy in {runup_seconds:.1f} s; "
          f"steady-state sweep of {len(sweep.omega)} speeds in {sweep_seconds:.1f} s")
    for t in (2.0, 5.0, 9.9):
        k = np.searchsorted(times, t)
        print(f"  idle, t = {t:4.1f} s: envelope {1e3 * envelope[k]:.3f} mm = {100 * excess[k]:+.1f} % "
              f"against the steady state ({1e3 * steady[0]:.3f} mm)")
    for rpm in (1000, 1500, 2000, 3000, 3900):
        k = np.flatnonzero(ramp)[np.argmin(np.abs(omega[ramp] * RPM_PER_RAD_S - rpm))]
        print(f"  ramp, {rpm} rpm (t = {times[k]:.2f} s): envelope {1e3 * envelope[k]:.3f} mm, steady state "
              f"{1e3 * np.interp(omega[k], sweep.omega, steady):.3f} mm: {100 * excess[k]:+.1f} %")
    print(
        f"  ramp: envelope - steady state between {100 * excess[ramp].min():+.1f} and {100 * excess[ramp].max():+.1f} %"
    )

    atomic_write_bytes(args.figure, figure(times, omega, worst, envelope, per_mount, ramp, sweep, steady, excess))
    print(f"wrote {args.figure}")


def figure(times, omega, worst, envelope, per_mount, ramp, sweep, steady, excess) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rpm = omega * RPM_PER_RAD_S
    fig, axes = plt.subplots(3, 1, figsize=(9, 10.5), gridspec_kw={"height_ratios": [1.1, 1.3, 0.8]})
    top = axes[0]
    top.plot(times, 1e3 * worst, color="0.6", lw=0.4, label="worst mount, every sample")
    top.plot(times, 1e3 * envelope, color="k", lw=1.2, label="one-cycle envelope")
    top.set(xlabel="time [s]", ylabel="dynamic mount\ndisplacement [mm]", ylim=(0, None),
            title=f"Run-up through fmpy: at rest at idle, {IDLE_HOLD:g} s idle, {RAMP:g} s ramp to rated speed")
    top.grid(alpha=0.3)
    speed_axis = top.twinx()
    speed_axis.plot(times, rpm, color="tab:orange", lw=1.2, label="engine speed (input omega)")
    speed_axis.set_ylabel("engine speed [rpm]", color="tab:orange")
    lines = top.get_legend_handles_labels()
    more = speed_axis.get_legend_handles_labels()
    top.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8, loc="upper right")

    middle = axes[1]
    for i, colour in enumerate(("tab:blue", "tab:green", "tab:purple")):
        middle.plot(rpm[ramp], 1e3 * per_mount[ramp, i], color=colour, lw=0.8, label=f"run-up envelope, mount {i + 1}")
    middle.plot(rpm[ramp], 1e3 * envelope[ramp], color="k", lw=1.4, label="run-up envelope, worst mount")
    middle.plot(sweep.rpm, 1e3 * steady, "o", color="tab:red", ms=3.5,
                label="steady-state sweep: peak_dynamic_mount_displacement")
    middle.set(xlabel="engine speed [rpm]", ylabel="dynamic mount\ndisplacement [mm]", ylim=(0, None))
    middle.grid(alpha=0.3)
    middle.legend(fontsize=8)

    bottom = axes[2]
    bottom.plot(rpm[ramp], 100 * excess[ramp], color="k", lw=1.0)
    bottom.axhline(0.0, color="tab:red", lw=0.8)
    bottom.set(xlabel="engine speed [rpm]", ylabel="run-up envelope against\nsteady state [%]")
    bottom.grid(alpha=0.3)
    for axis in axes[1:]:
        axis.set_xlim(rpm[ramp].min(), rpm[ramp].max())
    buffer = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    return buffer.getvalue()


if __name__ == "__main__":
    main()
    # Leave without the interpreter's teardown, in which pythonfmu 0.7 can crash after the work
    # is written (docs/fmi-tools.md, "Known pythonfmu issue: a crash at process exit").
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
