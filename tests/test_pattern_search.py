"""The pattern-search polish (optimize/aca/pattern_search.py) and the ACA run that ends with it.

References: analytic minima (an L-infinity distance, whose kinks stall a search along the axes;
a Euclidean distance to a point outside the box, whose minimum is the clipped point; a periodic
distance across the wrap point), and the same run driven without interruption.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from optimize.aca import ACAOptions, AntColonyOptimizer
from optimize.aca.pattern_search import MAX_STEP, PatternSearch, random_orthonormal_basis

D = 8
TARGET = np.linspace(0.2, 0.8, D)


def linf(x):
    return float(np.max(np.abs(x - TARGET)))


def search(f, x0, budget, lower=None, upper=None, periodic=None, seed=0, **kw):
    lower = np.zeros(len(x0)) if lower is None else np.asarray(lower, dtype=float)
    upper = np.ones(len(x0)) if upper is None else np.asarray(upper, dtype=float)
    periodic = np.zeros(len(x0), dtype=bool) if periodic is None else np.asarray(periodic)
    s = PatternSearch(lower, upper, periodic, x0, f(np.asarray(x0, dtype=float)), budget,
                      rng=np.random.default_rng(seed), **kw)
    asked = []
    while not s.stop():
        X = s.ask()
        asked.append(X)
        s.tell(X, np.array([f(x) for x in X]))
    return s, np.vstack(asked)


def test_random_bases_are_orthonormal_and_differ():
    rng = np.random.default_rng(1)
    a, b = random_orthonormal_basis(rng, D), random_orthonormal_basis(rng, D)
    np.testing.assert_allclose(a @ a.T, np.eye(D), atol=1e-14)
    assert not np.allclose(a, b)


def test_reaches_the_kink_where_a_search_along_the_axes_stalls():
    """From a point where every coordinate is equally far from the target, no step along one
    axis lowers max|x - t| (the other coordinates keep it), so a coordinate search stops there
    at once; the rotated polls reach the minimum 0."""
    x0 = TARGET + 0.1 * np.where(np.arange(D) % 2, 1.0, -1.0)
    for j in range(D):
        for sign in (1.0, -1.0):
            step = np.zeros(D)
            step[j] = sign * 0.01
            assert linf(x0 + step) >= linf(x0) - 1e-15
    s, _ = search(linf, x0, budget=20000, min_step=1e-9)
    assert s.stop() == {"polish_step": 1e-9}
    assert s.f < 1e-6 * linf(x0)
    np.testing.assert_allclose(s.x, TARGET, atol=1e-6)


def test_budget_is_never_exceeded_and_the_history_never_rises():
    x0 = np.full(D, 0.9)
    s, asked = search(linf, x0, budget=100)
    assert s.nfev == len(asked) == 100 and s.stop() == {"polish_evaluations": 100}
    assert all(a >= b for a, b in zip(s.history, s.history[1:]))
    assert s.f == s.history[-1] == min(linf(x) for x in asked) < linf(x0)


def test_points_stay_in_the_box_and_the_minimum_outside_it_is_the_clipped_point():
    centre = np.array([1.3, -0.4, 0.5, 0.7])  # two coordinates beyond the box [0, 1]

    def distance(x):
        return float(np.linalg.norm(x - centre))

    s, asked = search(distance, np.full(4, 0.5), budget=4000, min_step=1e-10)
    assert asked.min() >= 0.0 and asked.max() <= 1.0
    np.testing.assert_allclose(s.x, np.clip(centre, 0.0, 1.0), atol=1e-7)
    assert s.f == pytest.approx(np.hypot(0.3, 0.4), abs=1e-7)


def test_periodic_variables_wrap_to_a_minimum_across_the_wrap_point():
    """An angle whose optimum is 359 deg, started at 5 deg: the short way is down through 0."""
    def arc(x):
        return float((((x[0] - 359.0 + 180.0) % 360.0 - 180.0) / 360.0) ** 2 + (x[1] - 0.3) ** 2)

    s, asked = search(arc, [5.0, 0.5], budget=2000, lower=[0.0, 0.0], upper=[360.0, 1.0],
                      periodic=[True, False], min_step=1e-9)
    assert asked[:, 0].min() >= 0.0 and asked[:, 0].max() < 360.0
    assert s.x[0] == pytest.approx(359.0, abs=1e-5) and s.x[1] == pytest.approx(0.3, abs=1e-6)
    assert (asked[:, 0] > 300.0).any()  # it reached 359 deg across the wrap point


def test_failed_evaluations_are_never_taken():
    def fails_near_target(x):
        return np.nan if np.linalg.norm(x - TARGET) < 0.05 else linf(x)

    s, asked = search(fails_near_target, np.full(D, 0.9), budget=3000)
    assert np.isfinite(s.f) and np.linalg.norm(s.x - TARGET) >= 0.05
    values = np.array([fails_near_target(x) for x in asked])
    assert s.f == np.nanmin(values)


def test_state_round_trip_continues_bit_for_bit():
    x0 = np.full(D, 0.9)
    reference, reference_asked = search(linf, x0, budget=300)
    s = PatternSearch(np.zeros(D), np.ones(D), np.zeros(D, bool), x0, linf(x0), 300, rng=np.random.default_rng(0))
    asked = []
    for k in range(40):
        X = s.ask()
        asked.append(X)
        if k % 7 == 3:  # a snapshot between ask and tell continues too
            s = PatternSearch.from_state_dict(json.loads(json.dumps(s.state_dict(), allow_nan=False)))
        s.tell(X, np.array([linf(x) for x in X]))
        if s.stop():
            break
        s = PatternSearch.from_state_dict(json.loads(json.dumps(s.state_dict(), allow_nan=False)))
    while not s.stop():
        X = s.ask()
        asked.append(X)
        s.tell(X, np.array([linf(x) for x in X]))
    np.testing.assert_array_equal(np.vstack(asked), reference_asked)
    assert s.history == reference.history and s.f == reference.f and np.array_equal(s.x, reference.x)


def test_protocol_and_argument_errors():
    s = PatternSearch([0.0], [1.0], [False], [0.5], 0.25, 4, rng=np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="without a preceding ask"):
        s.tell(np.zeros((2, 1)), [0.0, 0.0])
    X = s.ask()
    assert X.shape == (2, 1)
    with pytest.raises(RuntimeError, match="twice"):
        s.ask()
    with pytest.raises(ValueError, match="not the array"):
        s.tell(X + 1.0, [0.0, 0.0])
    s.tell(X, [1.0, 1.0])
    s.tell(s.ask(), [1.0, 1.0])
    assert s.stop() == {"polish_evaluations": 4}
    with pytest.raises(RuntimeError, match="stopped"):
        s.ask()
    with pytest.raises(ValueError, match="min_step"):
        PatternSearch([0.0], [1.0], [False], [0.5], 0.0, 4, step=MAX_STEP * 2)
    with pytest.raises(ValueError, match="budget"):
        PatternSearch([0.0], [1.0], [False], [0.5], 0.0, -1)


# -- the ACA run that ends with the polish --------------------------------------------------------
SHIFT = np.linspace(-2.0, 2.5, D)


def kinked(x):
    return float(np.max(np.abs(x - SHIFT)))


def aca(options, f=kinked, seed=4, stop_after=None):
    opt = AntColonyOptimizer([-5.0] * D, [5.0] * D, [False] * D, options, seed=seed)
    generations = 0
    while not opt.stop() and generations != stop_after:
        X = opt.ask()
        opt.tell(X, np.array([f(x) for x in X]))
        generations += 1
    return opt


@pytest.mark.parametrize("seed", range(3))
def test_the_polish_takes_the_acas_best_to_the_minimum(seed):
    alone = aca(ACAOptions(iterations=50), seed=seed).result()
    polished_run = aca(ACAOptions(iterations=50, polish_evaluations=3000, polish_min_step=1e-9), seed=seed)
    polished = polished_run.result()
    assert polished.history == alone.history  # the ACA part is the paper's ACA, draw for draw
    assert polished_run.stop()["iterations"] == 50 and len(polished_run.stop()) == 2
    assert polished.nfev == alone.nfev + polished.polish_nfev and polished.polish_nfev <= 3000
    assert alone.fun > 1e-2 and polished.fun < 1e-6  # the minimum of max|x - s| is 0
    assert polished.fun == polished.polish_history[-1] <= alone.fun and polished.success
    assert "pattern-search polish" in polished.message


def test_without_a_polish_the_run_is_the_papers_aca():
    a, b = aca(ACAOptions(iterations=20)).result(), aca(ACAOptions(iterations=20, polish_evaluations=0)).result()
    assert a.history == b.history and a.fun == b.fun and "polish_history" not in b


def test_an_aca_run_saved_mid_polish_continues_bit_for_bit():
    options = ACAOptions(iterations=10, polish_evaluations=200)
    reference = aca(options).result()
    opt = aca(options, stop_after=14)  # the initial colony, 10 iterations, 3 polls
    assert opt.polishing and opt.polish.polls == 3
    X = opt.ask()
    state = json.loads(json.dumps(opt.state_dict(), allow_nan=False))
    resumed = AntColonyOptimizer.from_state_dict(state)
    resumed.tell(X, np.array([kinked(x) for x in X]))
    while not resumed.stop():
        Y = resumed.ask()
        resumed.tell(Y, np.array([kinked(x) for x in Y]))
    result = resumed.result()
    assert result.polish_history == reference.polish_history and result.nfev == reference.nfev
    assert result.fun == reference.fun and np.array_equal(result.x, reference.x)


@pytest.mark.parametrize("kwargs, name", [
    (dict(polish_evaluations=-1), "polish_evaluations"),
    (dict(polish_evaluations=2.5), "polish_evaluations"),
    (dict(polish_step=0.0), "polish_step"),
    (dict(polish_step=0.5), "polish_step"),
    (dict(polish_min_step=0.1), "polish_min_step"),
])
def test_polish_options_are_validated(kwargs, name):
    with pytest.raises(ValueError, match=rf"ACAOptions\.{name} = "):
        ACAOptions(**kwargs)


def test_an_optimum_at_the_lower_corner_is_reached():
    """"No balancer" as the optimum: D depends on the discs' resultant and moment only and is
    lowest at zero, so from a nearly cancelling heavy design the polls along random directions
    creep (1e-5 to 4e-4 above the optimum after 300 evaluations, seeds 0-4, measured without the
    corner poll); the poll towards the lower corner (every mass 0) reaches it exactly."""
    stations = np.array([0.18, 0.06, -0.06, -0.18])

    def f(x):
        w = x[:4] * np.exp(1j * np.radians(x[4:]))
        return float(np.sqrt(1.0 + abs(w.sum()) ** 2 + 25.0 * abs((stations * w).sum()) ** 2))

    lower, upper = np.zeros(8), np.r_[np.ones(4), np.full(4, 360.0)]
    periodic = np.r_[[False] * 4, [True] * 4]
    x0 = np.r_[[0.46, 0.51, 0.58, 0.49], [10.0, 185.0, 190.0, 5.0]]
    for seed in range(3):
        search = PatternSearch(lower, upper, periodic, x0, f(x0), 300, rng=np.random.default_rng(seed))
        while not search.stop():
            X = search.ask()
            assert len(X) <= 2 * 8 + 1
            search.tell(X, [f(x) for x in X])
        x, value = search.best
        assert value == 1.0 and np.all(x[:4] == 0.0)
