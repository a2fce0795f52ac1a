"""The rigid-body modes (frequencies, kinetic-energy fractions, dominant coordinates) and the mount
damping's loss factor, against independent references: scipy's generalised eigen-solution of the
spec's M and K, a hand-computed single-axis system, and the undamped model."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg
from physics_reference import matrices

from fmu_src import parameters as P
from fmu_src.model import EngineMountModel
from fmu_src.simulation import Simulation

COORDINATES = ("x", "y", "z", "rx", "ry", "rz")


def reference_modes(values):
    """Frequencies [Hz], largest kinetic-energy share and its coordinate (1..6) from eigh(K, M)."""
    m, k, _ = matrices(P.complete(values))
    eigenvalues, shapes = scipy.linalg.eigh(k, m)
    frequency = np.sqrt(eigenvalues) / (2 * math.pi)
    fractions, dominant = [], []
    for n in range(6):
        phi = shapes[:, n]
        share = phi * (m @ phi) / (phi @ m @ phi)
        fractions.append(share.max())
        dominant.append(int(np.argmax(share)) + 1)
    return frequency, np.array(fractions), dominant


def modal_outputs(simulation):
    out = simulation.outputs()
    return (np.array([out[f"mode_{n}_frequency"] for n in range(1, 7)]),
            np.array([out[f"mode_{n}_energy_fraction"] for n in range(1, 7)]),
            [out[f"mode_{n}_dominant_dof"] for n in range(1, 7)])


CASES = {
    "Table 1": {},
    "stiff rear mount": {"mount_3_kx": 7.0e4, "mount_3_ky": 1.5e5, "mount_3_kz": 7.4e4},
    "soft and offset": {"mount_1_kx": 1.75e4, "mount_2_ky": 4.0e4, "mount_1_y": 0.3, "mount_3_x": 0.05},
}


@pytest.mark.parametrize("case", CASES)
def test_each_coordinates_purest_mode_equals_the_eigen_solution(case):
    m, k, _ = matrices(P.complete(CASES[case]))
    _, shapes = scipy.linalg.eigh(k, m)
    shares = np.array([shapes[:, n] * (m @ shapes[:, n]) / (shapes[:, n] @ m @ shapes[:, n]) for n in range(6)])
    out = Simulation(CASES[case]).outputs()
    got = [out[f"coordinate_{c}_energy_fraction"] for c in COORDINATES]
    np.testing.assert_allclose(got, shares.max(axis=0), rtol=1e-9, atol=0.0)


@pytest.mark.parametrize("case", CASES)
def test_modal_outputs_equal_an_independent_eigen_solution(case):
    frequency, fraction, dominant = modal_outputs(Simulation(CASES[case]))
    ref_frequency, ref_fraction, ref_dominant = reference_modes(CASES[case])
    assert np.all(np.diff(frequency) > 0.0)  # ascending
    np.testing.assert_allclose(frequency, ref_frequency, rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(fraction, ref_fraction, rtol=1e-9, atol=0.0)
    assert dominant == ref_dominant and all(isinstance(d, int) for d in dominant)


def test_the_table_1_modes_are_poorly_decoupled():
    """The issue's numbers for Table 1's rates: modes at 2.3-6.5 Hz, the roll (rz) mode only ~67 % roll."""
    frequency, fraction, dominant = modal_outputs(Simulation({}))
    assert 2.2 < frequency[0] < 2.4 and 6.4 < frequency[-1] < 6.6
    roll = dominant.index(6)
    assert 0.6 < fraction[roll] < 0.7


def test_a_decoupled_system_has_hand_computed_modes():
    """Three mounts at the corners of an equilateral triangle (radius r) in the plane x = 0 through
    the centre of mass, each with rates (kx, ky, kz): by symmetry every coordinate is uncoupled, and
    the frequencies are sqrt(3 k / M) for the translations, sqrt(3 r^2 (ky + kz) / (2 Jxx)) for rx
    and sqrt(3 r^2 kx / (2 J)) for ry and rz, each mode all in its coordinate."""
    rates, radius = {"x": 5.0e4, "y": 6.0e4, "z": 7.0e4}, 0.3
    values = {f"mount_{i}_k{a}": rates[a] for i in (1, 2, 3) for a in "xyz"}
    for i, angle in zip((1, 2, 3), (90.0, 210.0, 330.0)):
        values[f"mount_{i}_x"] = 0.0
        values[f"mount_{i}_y"] = radius * math.cos(math.radians(angle))
        values[f"mount_{i}_z"] = radius * math.sin(math.radians(angle))
    d = P.DEFAULTS
    expected = {
        1: 3 * rates["x"] / d["engine_mass"], 2: 3 * rates["y"] / d["engine_mass"],
        3: 3 * rates["z"] / d["engine_mass"],
        4: 1.5 * radius ** 2 * (rates["y"] + rates["z"]) / d["engine_Jxx"],
        5: 1.5 * radius ** 2 * rates["x"] / d["engine_Jyy"], 6: 1.5 * radius ** 2 * rates["x"] / d["engine_Jzz"],
    }
    frequency, fraction, dominant = modal_outputs(Simulation(values))
    assert sorted(dominant) == [1, 2, 3, 4, 5, 6]
    for n in range(6):
        assert frequency[n] == pytest.approx(math.sqrt(expected[dominant[n]]) / (2 * math.pi), rel=1e-12)
        assert fraction[n] == pytest.approx(1.0, abs=1e-12)


def test_loss_factor_damping_has_the_loss_factor_at_the_reference_frequency():
    """c = eta k / (2 pi f_ref): c omega / k = eta at f_ref, and each mount's damping follows its rate."""
    values = {"mount_1_kx": 7.0e4, "mount_loss_factor": 0.2, "mount_loss_frequency": 40.0}
    model = EngineMountModel(P.complete(values))
    loss = model.mount_damping * (2 * math.pi * 40.0) / model.mount_stiffness
    np.testing.assert_allclose(loss, 0.2, rtol=1e-14)
    assert model.mount_damping[0, 0] == pytest.approx(0.2 * 7.0e4 / (2 * math.pi * 40.0), rel=1e-14)
    # explicit viscous damping adds to it
    extra = EngineMountModel(P.complete({**values, "mount_2_cy": 30.0}))
    assert extra.mount_damping[1, 1] - model.mount_damping[1, 1] == pytest.approx(30.0, rel=1e-12)


def test_the_default_damping_is_rubber_like_at_the_second_order_of_table_1_speed():
    model = EngineMountModel(P.complete({}))
    omega = 2 * P.OMEGA_START  # second engine order at 159 rad/s
    loss = model.mount_damping * omega / model.mount_stiffness
    assert np.all((loss >= 0.1) & (loss <= 0.25))


def test_zero_damping_reproduces_the_undamped_model_exactly():
    """Loss factor 0 (and no dashpot) gives a zero damping matrix, and the same results as a model
    whose damping is zero by construction: the paper's undamped mounts."""
    undamped = EngineMountModel(P.complete({"mount_loss_factor": 0.0}))
    assert not np.any(undamped.system.damping_matrix)
    a, _ = undamped.system.state_matrices()
    assert not np.any(a[6:, 6:])
    first = Simulation({"mount_loss_factor": 0.0, "balancer_mass_1": 0.4})
    second = Simulation({"mount_loss_factor": 0.0, "mount_loss_frequency": 7.0, "balancer_mass_1": 0.4})
    for simulation in (first, second):
        simulation.advance(4 * math.pi / P.OMEGA_START)
    assert first.outputs() == second.outputs()


@pytest.mark.slow
def test_the_fmu_reports_the_modes_as_real_and_integer_outputs(fmu_path):
    import fmpy

    description = fmpy.read_model_description(str(fmu_path))
    variables = {v.name: v for v in description.modelVariables}
    assert variables["mode_1_dominant_dof"].type == "Integer"
    assert variables["mode_1_frequency"].type == "Real" and variables["mode_1_frequency"].unit == "Hz"
    values = {"mount_2_kx": 4.6e4, "mount_3_kz": 5.0e4}
    result = fmpy.simulate_fmu(str(fmu_path), stop_time=0.01, output_interval=0.01, start_values=values,
                               output=[f"mode_{n}_{q}" for n in range(1, 7)
                                       for q in ("frequency", "energy_fraction", "dominant_dof")])
    frequency, fraction, dominant = reference_modes(values)
    row = result[-1]
    np.testing.assert_allclose([row[f"mode_{n}_frequency"] for n in range(1, 7)], frequency, rtol=1e-9, atol=0)
    np.testing.assert_allclose([row[f"mode_{n}_energy_fraction"] for n in range(1, 7)], fraction, rtol=1e-9, atol=0)
    assert [int(row[f"mode_{n}_dominant_dof"]) for n in range(1, 7)] == dominant


def test_modes_command_writes_the_table_and_figure(tmp_path, capsys):
    from optimize.cli import main

    out = tmp_path / "modes"
    assert main(["modes", "--set", "mount_3_kx=7e4", "--out", str(out)]) == 0
    record = json.loads((out / "modes.json").read_text())
    table = record["tables"]["modes"]
    frequency, fraction, dominant = reference_modes({"mount_3_kx": 7e4})
    np.testing.assert_allclose([m["frequency"] for m in table["modes"]], frequency, rtol=1e-9)
    assert [m["dominant_dof"] for m in table["modes"]] == dominant
    for mode in table["modes"]:
        assert sum(mode["energy"].values()) == pytest.approx(1.0, abs=1e-12)
        assert mode["energy"][COORDINATES[mode["dominant_dof"] - 1]] == mode["energy_fraction"]
    assert (out / "modes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert f"{frequency[0]:.3f}" in printed


def test_modes_command_names_a_bad_parameter(tmp_path, capsys):
    from optimize.cli import main

    assert main(["modes", "--set", "mount_1_kx=-3", "--out", str(tmp_path / "bad")]) == 2
    assert "mount_1_kx" in capsys.readouterr().err


def test_modes_command_takes_a_preset_under_set(tmp_path, monkeypatch):
    """--preset as run takes it: its values reach the model, --set wins over them. A preset that sets
    mount rates (the shipped ones change no mount), against eigh(K, M) of the values it should give."""
    from optimize import presets
    from optimize.cli import main

    stiff = presets.Preset("stiff-rear", "a rear mount twice as stiff", {
        "mount_3_kx": 7.0e4, "mount_3_kz": 7.4e4, "side_force_model": 1})
    shipped = presets.load
    monkeypatch.setattr(presets, "load", lambda name: stiff if name == "stiff-rear" else shipped(name))
    out = tmp_path / "stiff"
    assert main(["modes", "--preset", "stiff-rear", "--set", "mount_3_kz=5e4", "--out", str(out)]) == 0
    record = json.loads((out / "modes.json").read_text())
    expected = {"mount_3_kx": 7.0e4, "mount_3_kz": 5.0e4, "side_force_model": 1}
    assert record["preset"] == "stiff-rear" and record["parameters"] == expected
    frequency, fraction, dominant = reference_modes(expected)
    table = record["tables"]["modes"]["modes"]
    np.testing.assert_allclose([m["frequency"] for m in table], frequency, rtol=1e-9, atol=0)
    np.testing.assert_allclose([m["energy_fraction"] for m in table], fraction, rtol=1e-9, atol=0)
    assert [m["dominant_dof"] for m in table] == dominant
    assert not np.allclose(frequency, reference_modes({})[0], rtol=1e-3)  # the preset's rates did change them

    out = tmp_path / "inline-four"
    assert main(["modes", "--preset", "inline-four", "--out", str(out)]) == 0
    record = json.loads((out / "modes.json").read_text())
    assert record["parameters"] == shipped("inline-four").parameters
    np.testing.assert_allclose([m["frequency"] for m in record["tables"]["modes"]["modes"]],
                               reference_modes(record["parameters"])[0], rtol=1e-9, atol=0)


def test_modes_command_names_an_unknown_preset(tmp_path, capsys):
    from optimize.cli import main

    assert main(["modes", "--preset", "v12", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "--preset v12" in err and "inline-four" in err
