"""The figures of docs/sweep.md and docs/orders.md, made the way a user makes them.

1. ``engine-mount study`` with the defaults (the paper's study, about 10 s) into a temporary
   directory, or ``--design RESULTS_DIR`` to use an existing study;
2. ``engine-mount sweep --omega 10:420:83 --design <study>``: the steady-state peaks from
   95 rpm to 4011 rpm, 5 rad/s apart, unbalanced and the study's best design;
3. ``engine-mount orders --design <study>``: the order amplitudes at 159 rad/s of the unbalanced
   engine, the paper's Table 2 run 1 and the study's best design.

Copies sweep.png and orders.png to docs/figures/ and prints what the docs quote:

    .venv/bin/python docs/examples/sweep_and_orders.py      # about 20 s
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[2]
ENGINE_MOUNT = [sys.executable, "-m", "optimize"]


def run(*arguments: str) -> None:
    print("$ engine-mount " + " ".join(arguments), flush=True)
    subprocess.run([*ENGINE_MOUNT, *arguments], check=True, cwd=REPOSITORY)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--design", type=Path, default=None, metavar="RESULTS_DIR",
                        help="an existing study (default: run the default study first)")
    parser.add_argument("--figures", type=Path, default=REPOSITORY / "docs" / "figures")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="engine_mount_docs_") as scratch:
        scratch = Path(scratch)
        study = args.design
        if study is None:
            study = scratch / "study"
            run("study", "--out", str(study), "--no-progress")
        run("sweep", "--omega", "10:420:83", "--design", str(study), "--out", str(scratch / "sweep"))
        run("orders", "--design", str(study), "--out", str(scratch / "orders"))
        shutil.copyfile(scratch / "sweep" / "sweep.png", args.figures / "sweep.png")
        shutil.copyfile(scratch / "orders" / "orders.png", args.figures / "orders.png")
        report(scratch / "sweep", scratch / "orders")
    print(f"wrote {args.figures / 'sweep.png'} and {args.figures / 'orders.png'}")


def report(sweep_dir: Path, orders_dir: Path) -> None:
    sys.path.insert(0, str(REPOSITORY))
    from optimize.sweep import read_sweep_csv

    table = read_sweep_csv(sweep_dir / "sweep.csv")
    metadata = json.loads((sweep_dir / "sweep.json").read_text())
    print("\nundamped natural frequencies [rad/s]:",
          ", ".join(f"{w:.2f}" for w in metadata["undamped_natural_frequencies_rad_s"]))
    print("sweep (unbalanced / design):  rpm, total [mm], dynamic [mm], dynamic force [N]")
    for rpm in (95, 764, 1500, 2000, 3000, 4011):
        k = int(np.argmin(np.abs(table["speed_rpm"] - rpm)))
        cells = [f"{table['speed_rpm'][k]:6.0f}"]
        for label in ("unbalanced", "design"):
            cells.append(f"{1e3 * table[f'{label}_peak_mount_displacement_m'][k]:8.3f} "
                         f"{1e3 * table[f'{label}_peak_dynamic_mount_displacement_m'][k]:8.3f} "
                         f"{table[f'{label}_peak_dynamic_mount_force_N'][k]:9.1f}")
        print("  " + "   |".join(cells))
    for label in ("unbalanced", "design"):
        total = table[f"{label}_peak_mount_displacement_m"]
        k = int(np.argmin(total))
        print(f"  {label}: lowest total peak {1e3 * total[k]:.3f} mm at {table['speed_rpm'][k]:.0f} rpm")
    analysis = json.loads((orders_dir / "orders.json").read_text())
    print(f"\norders at {analysis['omega_rad_s']:g} rad/s, {analysis['samples_per_cycle']} samples per cycle")
    for mount in (1, 2, 3):
        print(f"mount {mount}: order, then per design dynamic displacement [mm] and transmitted force [N]")
        for k, order in enumerate(analysis["orders"]):
            cells = []
            for record in analysis["designs"].values():
                m = record["mounts"][mount - 1]
                cells.append(f"{1e3 * m['dynamic_displacement_amplitude_m'][k]:.3e} "
                             f"{m['transmitted_force_amplitude_N'][k]:.3e}")
            print(f"  {order:4g}  " + "  |  ".join(cells))
    design = analysis["study_design"]
    print("study design:", design["balancer_mass"], design["balancer_lead_angle"],
          f"run {design['run']} of crossover {design['crossover']}, mutation {design['mutation']}")


if __name__ == "__main__":
    main()
