"""The peak of a design over its stored cycle (fmu_src.peak, fmu_src/native/peak.c): the pruned
maximum of the compiled kernel against every point computed, by the kernel itself, by the numpy
fallback (the same doubles, operation for operation) and by einsum; the bound's blocks; NaN and
infinities; the kernel built where a compiler is."""
from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from fmu_src import parameters as P
from fmu_src import peak as K
from fmu_src.simulation import PEAK_OUTPUTS, Simulation, cycle_duration

INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}}
SHAFTS = {"lanchester_unbalance_1": 0.004, "lanchester_phase_1": 30.0,
          "lanchester_unbalance_2": 0.003, "lanchester_phase_2": 250.0}
needs_kernel = pytest.mark.skipif(not K.COMPILED, reason="fmu_src._peak is not built here (no C compiler)")


def designs(n, seed, shafts=False):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        design = {**{f"balancer_mass_{j}": float(m) for j, m in enumerate(rng.uniform(0, 1, 4), 1)},
                  **{f"balancer_lead_angle_{j}": float(a) for j, a in enumerate(rng.uniform(0, 360, 4), 1)}}
        if shafts:
            design.update({f"lanchester_unbalance_{j}": float(u) for j, u in enumerate(rng.uniform(0, 0.01, 2), 1)})
            design.update({f"lanchester_phase_{j}": float(a) for j, a in enumerate(rng.uniform(0, 360, 2), 1)})
        out.append(design)
    return out


def cycle_of(values):
    """(orbit, coefficients) of one steady cycle of these values."""
    simulation = Simulation(values)
    simulation.advance(cycle_duration())
    (window,) = simulation._windows
    assert window.cycle
    return window.source, window.coefficients


def every_point(basis, coefficients):
    """The canonical formula written out independently: u = c0 B0 + c1 B1 + ... in order, then
    (ux² + uy²) + uz² per mount and point, on the axis-major (columns, 3, 3 m) basis."""
    u = coefficients[0] * basis[0]
    for k in range(1, coefficients.size):
        u = u + coefficients[k] * basis[k]
    rows = u.reshape(3, -1)
    return math.sqrt(float(((rows[0] * rows[0] + rows[1] * rows[1]) + rows[2] * rows[2]).max()))


@needs_kernel
@pytest.mark.parametrize("phasing", [{}, INLINE_FOUR], ids=["paper", "inline-four"])
@pytest.mark.parametrize("side_force_model", [P.SIDE_FORCE_PRINTED, P.SIDE_FORCE_COUPLE])
@pytest.mark.parametrize("shafts", [False, True], ids=["crank", "shafts"])
def test_the_pruned_peak_equals_the_maximum_over_every_point_exactly(phasing, side_force_model, shafts):
    """40 random designs per case (320 in all, with and without shafts), every peak output: the
    kernel's pruned maximum is the same double as every point computed by the same formula in
    numpy, by the numpy fallback and by the kernel over the unpruned window; and einsum's
    maximum (another summation order) to rounding."""
    fixed = {**phasing, "side_force_model": side_force_model}
    cases = designs(40, seed=10 + side_force_model + 2 * bool(phasing) + 4 * shafts, shafts=shafts)
    for design in cases:
        orbit, coefficients = cycle_of({**fixed, **design})
        for quantity in range(len(PEAK_OUTPUTS)):
            axis_major = orbit.axis_major_basis(quantity)[:coefficients.size]
            pruned = orbit.peak_table(quantity).peak(coefficients)
            full = every_point(axis_major, coefficients)
            window = orbit.basis(quantity)[:coefficients.size]
            assert pruned == full
            assert pruned == K.NumpyCyclePeak(axis_major, orbit.steps + 1).peak(coefficients)
            assert pruned == K.window_peak(window, coefficients) == K.numpy_window_peak(window, coefficients)
            reference = np.sqrt((np.einsum("j,jiap->iap", coefficients, window) ** 2).sum(axis=1)).max()
            assert pruned == pytest.approx(reference, rel=1e-13)


@needs_kernel
def test_the_bound_skips_most_blocks_for_a_balancer_design():
    """What the pruning buys on the default objective: the median design computes a few per cent
    of the blocks point by point (the figure docs/performance.md gives)."""
    quantity = PEAK_OUTPUTS.index("peak_dynamic_mount_displacement")
    computed = []
    for design in designs(100, seed=3):
        orbit, coefficients = cycle_of(design)
        done, blocks = orbit.peak_table(quantity).blocks_computed(coefficients)
        computed.append(done / blocks)
    assert blocks == 3 * math.ceil(orbit.steps / K.BLOCK)
    assert np.median(computed) < 0.1


@needs_kernel
def test_a_nan_or_an_infinite_coefficient_gives_what_numpy_gives():
    orbit, coefficients = cycle_of(designs(1, seed=4)[0])
    table = orbit.peak_table(0)
    basis = orbit.axis_major_basis(0)[:coefficients.size]
    fallback = K.NumpyCyclePeak(basis, orbit.steps + 1)
    with np.errstate(invalid="ignore", over="ignore"):
        for bad in (math.nan, math.inf, -math.inf, 1e308):
            c = coefficients.copy()
            c[2] = bad
            got, expected = table.peak(c), fallback.peak(c)
            assert got == expected or (math.isnan(got) and math.isnan(expected)), (bad, got, expected)
        c = coefficients.copy()
        c[1], c[3] = math.inf, -math.inf  # inf - inf somewhere: NaN
        assert math.isnan(table.peak(c)) and math.isnan(fallback.peak(c))


@needs_kernel
def test_the_kernel_refuses_arrays_it_cannot_read():
    orbit, coefficients = cycle_of({})
    table = orbit.peak_table(0)
    with pytest.raises(ValueError, match="float64 vector of 1 to"):
        table.peak(np.zeros(10))  # more coefficients than the basis has columns
    with pytest.raises(ValueError, match="float64 vector"):
        table.peak(coefficients.astype(np.float32))
    with pytest.raises(ValueError, match="3 \\* mounts \\* points"):
        K.cycle_table(np.zeros((5, 10)), points=3)
    with pytest.raises(ValueError, match="mounts, 3, m"):
        K.window_peak(np.zeros((5, 3, 2, 4)), np.ones(5))


def test_a_cycle_of_one_point_and_an_empty_window():
    basis = np.arange(2 * 9, dtype=float).reshape(2, 9)  # two columns, 3 axes x 3 mounts x 1 point
    c = np.array([1.0, -0.5])
    expected = every_point(basis, c)
    assert K.cycle_table(basis, points=1).peak(c) == expected == K.NumpyCyclePeak(basis, 1).peak(c)
    assert K.window_peak(np.zeros((2, 3, 3, 0)), c) == 0.0


def test_the_kernel_is_built_where_a_compiler_is():
    """pip's build of fmu_src._peak is optional (no compiler: numpy, the same doubles); on a
    machine with one, a failed build would silently cost the hot path its kernel."""
    if not any(shutil.which(name) for name in ("cc", "gcc", "clang")):
        pytest.skip("no C compiler here")
    assert K.COMPILED, "fmu_src._peak was not built: see the output of `pip install -e .`"


@needs_kernel
def test_the_fmu_carries_the_kernel_and_gives_the_in_process_doubles(fmu_path):
    """The FMU's own build ships the kernel in its physics package (limited API: one file for
    every CPython from 3.11); a Python host imports it with the FMU's code, and the FMU's peaks
    are the in-process ones, double for double."""
    import sys
    import zipfile

    from optimize.fmu.driver import FMUDriver
    from optimize.reduced import design_values

    with zipfile.ZipFile(fmu_path) as archive:
        kernels = [n for n in archive.namelist() if n.endswith("/_peak.abi3.so")]
    assert len(kernels) == 1 and kernels[0].startswith("resources/engine_mount_physics_")
    package = kernels[0].split("/")[1]
    rng = np.random.default_rng(7)
    rows = np.column_stack([rng.uniform(0, 1, (20, 4)), rng.uniform(0, 360, (20, 4))])
    with FMUDriver(fmu_path) as driver:
        references = driver.references(PEAK_OUTPUTS)
        got = [driver.peak(row, cycle_duration(), None, references) for row in rows]
        assert sys.modules[f"{package}.peak"].COMPILED
    for row, peaks in zip(rows, got):
        simulation = Simulation(design_values(row))
        simulation.advance(cycle_duration())
        assert peaks == simulation.peaks()


@pytest.mark.parametrize("phasing", [{}, INLINE_FOUR], ids=["paper", "inline-four"])
def test_a_cycle_read_in_eight_steps_has_the_peaks_of_one_step_exactly(phasing):
    """The windows of a run that reads its peaks mid-cycle go through the same formula as the
    whole cycle's table: the peaks do not depend on how a run was cut into steps, to the bit."""
    for design in designs(20, seed=8):
        whole = Simulation({**phasing, **design})
        whole.advance(cycle_duration())
        stepped = Simulation({**phasing, **design})
        for k in range(1, 9):
            stepped.advance(cycle_duration() * k / 8)
            stepped.peaks()
        assert stepped.peaks() == whole.peaks()
