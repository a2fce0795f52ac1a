"""``compare --design-space mounts``: the optimisers over the mount rates, at equal budgets, against
the best value found (no certificate exists for this design space).

References: the design space is checked against the FMU's own start values (Table 1 x [0.5, 8]);
each run's best value against a fresh FMU instance given the same mount rates as fixed parameters
(``--set``'s path, not the design-variable path the optimisers used).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from optimize.cli import main
from optimize.fmu.description import ModelInterface, cycle_duration
from optimize.fmu.design_groups import MOUNT_RATES
from optimize.fmu.driver import FMUDriver

OBJECTIVE = "peak_dynamic_mount_displacement"
BUDGET = 24
OPTIMIZERS = ("aca", "differential_evolution", "cma_es")


@pytest.fixture(scope="module")
def mounts_comparison(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare_mounts")
    assert main(["compare", "--fmu", str(fmu_path), "--out", str(out), "--design-space", "mounts",
                 "--budgets", str(BUDGET), "--seeds", "1", "--optimizers", *OPTIMIZERS, "--no-progress"]) == 0
    return out, json.loads((out / "comparison.json").read_text())


def test_the_optimisers_see_the_mount_rates_at_equal_budgets(fmu_path, mounts_comparison):
    out, results = mounts_comparison
    interface = ModelInterface.read(fmu_path)
    table1 = np.array([float(interface.variables[n].start) for n in MOUNT_RATES])
    space = results["settings"]["design_space"]
    assert space["names"] == list(MOUNT_RATES)
    assert np.array_equal(space["lower"], 0.5 * table1) and np.array_equal(space["upper"], 8.0 * table1)
    assert space["unbalanced"] == table1.tolist() and not any(space["periodic"])
    runs = results["runs"]
    assert sorted(r["optimizer"] for r in runs) == sorted(OPTIMIZERS)
    for r in runs:
        assert r["budget"] == BUDGET and r["evaluations"] <= BUDGET
        if r["optimizer"] != "aca":
            assert r["evaluations"] == BUDGET   # baselines spend exactly the budget
        rates = np.array([v for n in ("mount_1", "mount_2", "mount_3") for v in r["best_design"][n]])
        assert rates.size == 9 and np.all(rates >= 0.5 * table1) and np.all(rates <= 8.0 * table1)
        # a fresh instance with these rates as fixed parameters gives the run's best value
        fixed = dict(zip(MOUNT_RATES, rates.tolist()))
        omega = interface.start_speed()
        with FMUDriver(fmu_path, fixed, instance_name="check") as driver:
            value = driver.peak(driver.interface.design.unbalanced, cycle_duration(omega), omega,
                                driver.references([OBJECTIVE]))[0]
        assert value == pytest.approx(r["best_value"], rel=1e-12)
    reference = results["reference"]
    assert reference["certified"] is False
    assert reference["D_star"] == min(r["best_value"] for r in runs)
    assert results["runs"][0]["gap_percent"] >= 0.0
    markdown = (out / "comparison.md").read_text()
    assert "no certified optimum exists for this design space" in markdown
    assert "best value found (not certified)" in markdown


def test_groups_side_by_side_and_vary_reach_the_optimisers(fmu_path, tmp_path):
    """crank,mounts with --vary: the FMU's declared crank group (angles periodic), the nine rates,
    a rate's range replaced and a mount position added, all seen by DE at its exact budget."""
    out = tmp_path / "c"
    assert main(["compare", "--fmu", str(fmu_path), "--out", str(out), "--design-space", "crank,mounts",
                 "--vary", "mount_1_kx=20000:30000", "--vary", "mount_1_x=-0.1:0.05", "--budgets", "12",
                 "--seeds", "1", "--optimizers", "differential_evolution", "--no-progress"]) == 0
    results = json.loads((out / "comparison.json").read_text())
    space = results["settings"]["design_space"]
    crank = ModelInterface.read(fmu_path).design
    assert space["names"] == [*crank.names, *MOUNT_RATES, "mount_1_x"]
    assert space["periodic"] == [*crank.periodic.tolist(), *[False] * 10]
    k = space["names"].index("mount_1_kx")
    assert (space["lower"][k], space["upper"][k], space["unbalanced"][k]) == (20000.0, 30000.0, 30000.0)
    assert (space["lower"][-1], space["upper"][-1]) == (-0.1, 0.05)
    [run] = results["runs"]
    assert run["evaluations"] == 12 and 20000.0 <= run["best_design"]["mount_1"][0] <= 30000.0
    assert -0.1 <= run["best_design"]["mount_1"][3] <= 0.05  # mount_1_x joins mount_1's record


def test_compare_refuses_constraints(fmu_path, tmp_path, capsys):
    assert main(["compare", "--fmu", str(fmu_path), "--out", str(tmp_path / "c"), "--design-space", "mounts",
                 "--constraint", "mode_1_frequency>=6", "--budgets", "10", "--seeds", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--constraint 'mode_1_frequency>=6'" in err and "use run or study" in err
    assert not (tmp_path / "c" / "comparison.json").exists()
