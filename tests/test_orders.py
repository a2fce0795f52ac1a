"""Order analysis: each order's amplitude against the exact periodic solution
(gas off), superposition (balancers move order 1 only), Parseval against the in-process
trajectory, the JSON layout, the figure and the command line."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from harmonic_reference import HarmonicResponse

from fmu_src import parameters as P
from fmu_src.model import model_for
from fmu_src.parameters import DESIGN_PARAMETERS as DESIGN_NAMES
from fmu_src.simulation import simulate
from optimize.cli import main
from optimize.designs import PAPER_TABLE2_RUN1
from optimize.orders import ORDERS, order_analysis, orders_figure

BALANCED = (0.45, 0.3, 0.8, 0.1, 171.0, 95.0, 200.0, 310.0)
UNBALANCED = (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0)  # all balancer masses 0
DESIGNS = {"unbalanced": UNBALANCED, "paper_table2_run1": PAPER_TABLE2_RUN1, "balanced": BALANCED}
QUANTITIES = (("dynamic_displacement", "displacement", "m"), ("transmitted_force", "force", "N"))


def values_of(design, extra) -> dict:
    return {**dict(zip(DESIGN_NAMES, design)), **extra}


@pytest.fixture(scope="module", params=[159.0, 420.0])
def gas_off(fmu_path, request):
    omega = request.param
    return omega, order_analysis(fmu_path, {"gas_pressure_scale": 0.0}, omega, DESIGNS)


@pytest.fixture(scope="module")
def gas_on(fmu_path):
    return order_analysis(fmu_path, {}, 159.0, DESIGNS)


def test_each_order_matches_the_exact_periodic_solution(gas_off):
    """Gas off, the exact response has orders 1-4 only; the frequency-domain solution gives each
    order's complex amplitude per axis, so both the vector and the axis amplitudes are checked."""
    omega, analysis = gas_off
    h = analysis["sample_step_s"]
    worst = 0.0
    for label, design in DESIGNS.items():
        reference = HarmonicResponse(P.complete(values_of(design, {"gas_pressure_scale": 0.0})), omega)
        for mount, record in enumerate(analysis["designs"][label]["mounts"]):
            for key, kind, unit in QUANTITIES:
                vector = np.array(record[f"{key}_amplitude_{unit}"])
                axes = np.array([record[f"{key}_axis_amplitude_{unit}"][a] for a in "xyz"]).T  # (orders, 3)
                for k, order in enumerate(ORDERS):
                    if order == int(order) and order <= 4:
                        x = reference.deflection[int(order)] if kind == "displacement" else reference.force(int(order))
                        expected_axes = 2.0 * np.abs(x[mount])
                        expected = float(np.sqrt((expected_axes ** 2).sum()))
                        # RK4 error of order k's periodic response: measured 1.0-1.2e-3 (k omega h)^4
                        # (7.8e-11 for order 1 at 159 rad/s, 8.2e-7 for order 4 at 420); bound 8x that
                        tolerance = 1e-2 * (order * omega * h) ** 4 + 1e-10
                        worst = max(worst, abs(vector[k] / expected - 1.0) / tolerance)
                        assert vector[k] == pytest.approx(expected, rel=tolerance), (label, mount, key, order)
                        assert np.abs(axes[k] - expected_axes).max() <= tolerance * expected, (label, mount, order)
                    else:  # no forcing at this order: rounding only
                        assert vector[k] <= 1e-12 * vector.max(), (label, mount, key, order, vector[k])
    assert worst > 1e-3  # the RK4 error is resolved against the bound


def test_crank_speed_balancers_change_order_one_only(gas_on):
    unbalanced = gas_on["designs"]["unbalanced"]["mounts"]
    for label in ("paper_table2_run1", "balanced"):
        for mount, record in enumerate(gas_on["designs"][label]["mounts"]):
            for key, _, unit in QUANTITIES:
                reference = np.array(unbalanced[mount][f"{key}_amplitude_{unit}"])
                got = np.array(record[f"{key}_amplitude_{unit}"])
                others = [k for k, order in enumerate(ORDERS) if order != 1.0]
                # exact superposition: the difference is rounding of the largest term
                assert np.abs(got[others] - reference[others]).max() <= 1e-12 * reference.max(), (label, mount, key)
                for a in "xyz":
                    axis_got = np.array(record[f"{key}_axis_amplitude_{unit}"][a])
                    axis_reference = np.array(unbalanced[mount][f"{key}_axis_amplitude_{unit}"][a])
                    assert np.abs(axis_got[others] - axis_reference[others]).max() <= 1e-12 * reference.max()
                order_one = ORDERS.index(1.0)
                assert abs(got[order_one] / reference[order_one] - 1.0) > 0.1  # order 1 does move


@pytest.mark.parametrize("gas", [0.0, 1.0])
def test_the_orders_hold_the_cycle_mean_square_of_the_in_process_trajectory(fmu_path, gas_on, gas):
    """Parseval: the sum of A^2 / 2 over orders 0.5-8 against the time-domain mean square of the
    in-process model's outputs at the same grid points. Gas off, orders 1-4 carry everything
    (equal to rounding); gas on, orders above 8 hold 3e-8 (displacement) and 1e-5 (force) of it."""
    analysis = gas_on if gas else order_analysis(fmu_path, {"gas_pressure_scale": 0.0}, 159.0, DESIGNS)
    h, n = analysis["sample_step_s"], analysis["samples_per_cycle"]
    assert n == round(4 * math.pi / 159.0 / model_for({}).grid_step(159.0, True))  # the FMU's own grid
    for label, design in DESIGNS.items():
        trajectory = simulate(values_of(design, {"gas_pressure_scale": gas}), h * np.arange(1, n), omega=159.0)
        for key, pattern, unit, bound in (("dynamic_displacement", "mount_{}_dynamic_displacement_{}", "m", 1e-6),
                                          ("transmitted_force", "mount_{}_force_{}", "N", 1e-4)):
            x = np.stack([[trajectory[pattern.format(i, a)] for a in "xyz"] for i in (1, 2, 3)])  # (3, 3, n)
            mean_square = ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=1).mean(axis=1)
            amplitudes = np.array([m[f"{key}_amplitude_{unit}"] for m in analysis["designs"][label]["mounts"]])
            missing = 1.0 - (amplitudes ** 2).sum(axis=1) / 2.0 / mean_square
            if gas == 0.0:
                assert np.abs(missing).max() <= 1e-12, (label, key, missing)
            else:
                assert (missing > 0.0).all() and (missing <= bound).all(), (label, key, missing)


def test_layout_and_figure(gas_on):
    assert gas_on["schema"] == "engine-mount-aca/order-analysis/1"
    assert gas_on["orders"] == [k / 2 for k in range(1, 17)]
    assert gas_on["omega_rad_s"] == 159.0 and gas_on["speed_rpm"] == pytest.approx(159.0 * 30 / math.pi)
    assert gas_on["highest_resolved_order"] >= 100
    json.dumps(gas_on, allow_nan=False)
    for label, design in DESIGNS.items():
        record = gas_on["designs"][label]
        assert record["balancer_mass"] == list(design[:4]) and record["balancer_lead_angle"] == list(design[4:])
        assert [m["mount"] for m in record["mounts"]] == [1, 2, 3]
        for mount in record["mounts"]:
            for key in ("dynamic_displacement_amplitude_m", "transmitted_force_amplitude_N"):
                assert len(mount[key]) == 16
    assert orders_figure(gas_on)[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_analysis_refuses_a_study_speed_other_than_its_own(fmu_path):
    with pytest.raises(ValueError, match="omega = 200.0 rad/s, the analysis is at 159.0"):
        order_analysis(fmu_path, {"omega": 200.0}, 159.0, DESIGNS)


def test_command_line_with_a_study_design(fmu_path, tmp_path, capsys, gas_on):
    study = tmp_path / "study"
    study.mkdir()
    best = {"balancer_mass": list(BALANCED[:4]), "balancer_lead_angle": list(BALANCED[4:]),
            "peak_mount_displacement": 0.015}
    (study / "results.json").write_text(json.dumps({
        "best_combination": {"crossover": 0.6, "mutation": 0.05},
        "settings": {"fixed_parameters": {"omega": 159.0}},
        "runs": [{"crossover": 0.6, "mutation": 0.05, "run": 1, "best": best}]}))
    out = tmp_path / "orders"
    assert main(["orders", "--fmu", str(fmu_path), "--design", str(study), "--out", str(out)]) == 0
    written = json.loads((out / "orders.json").read_text())
    assert list(written["designs"]) == ["unbalanced", "paper_table2_run1", "optimum"]
    assert written["designs"]["optimum"]["mounts"] == gas_on["designs"]["balanced"]["mounts"]
    assert written["study_design"]["run"] == 1
    assert (out / "orders.png").read_bytes()[:4] == b"\x89PNG"
    assert "Mount 2 at 1518 rpm (159 rad/s)" in capsys.readouterr().out
    # the same directory again is refused; nothing is overwritten
    before = (out / "orders.json").read_bytes()
    assert main(["orders", "--fmu", str(fmu_path), "--out", str(out)]) == 2
    assert "already holds orders.json" in capsys.readouterr().err
    assert (out / "orders.json").read_bytes() == before


@pytest.mark.parametrize("options, fragment", [
    (["--omega", "0"], "--omega 0: must be a finite speed > 0 rad/s"),
    (["--omega", "900"], "the FMU rejects these settings at omega = 900 rad/s: "),
    (["--set", "omega=100"], "--set omega=100: the order analysis sets omega itself (use --omega)"),
    (["--set", "crank_mass=0"], "crank_mass = 0 kg is not allowed"),
])
def test_bad_input_is_one_line_and_exit_status_2(fmu_path, tmp_path, capsys, options, fragment):
    assert main(["orders", "--fmu", str(fmu_path), "--out", str(tmp_path), *options]) == 2
    error = capsys.readouterr().err
    assert error.startswith("engine-mount orders: error: ") and fragment in error and error.count("\n") == 1
    assert not (tmp_path / "orders.json").exists()
