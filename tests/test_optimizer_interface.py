"""The one optimiser interface (optimize.aca.interface): the ACA and its pattern-search polish
are AskTellOptimizers; ``optimize()`` is their one loop, and ``result()`` carries the stop
reasons and a status beside success, as scipy's OptimizeResult does. No FMU needed."""
from __future__ import annotations

import numpy as np
import pytest

from optimize.aca import ACAOptions, AntColonyOptimizer, AskTellOptimizer, PatternSearch
from optimize.aca.interface import DONE, NO_FINITE_VALUE, RUNNING

D = 4
LOWER, UPPER = np.full(D, -5.0), np.full(D, 5.0)
CENTRE = np.array([1.0, -2.0, 0.5, 3.0])


def sphere(X: np.ndarray) -> np.ndarray:
    return np.sum((np.atleast_2d(X) - CENTRE) ** 2, axis=1)


def aca(iterations: int = 15, seed: int = 3, **options) -> AntColonyOptimizer:
    return AntColonyOptimizer(LOWER, UPPER, None, ACAOptions(iterations=iterations, **options), seed=seed)


def test_every_optimiser_has_the_one_interface():
    search = PatternSearch(LOWER, UPPER, [False] * D, np.zeros(D), float(sphere(np.zeros(D))[0]), budget=10)
    for optimizer in (aca(), search):
        assert isinstance(optimizer, AskTellOptimizer)


def test_optimize_is_the_ask_tell_loop_bit_for_bit():
    by_hand = aca()
    while not by_hand.stop():
        X = by_hand.ask()
        by_hand.tell(X, sphere(X))
    looped = aca().optimize(sphere)
    a, b = by_hand.result(), looped.result()
    assert np.array_equal(a.x, b.x) and a.fun == b.fun and a.nfev == b.nfev and a.history == b.history


def test_the_result_carries_the_stop_reasons_and_a_status():
    optimizer = aca(iterations=15)
    optimizer.optimize(sphere, rounds=3)  # the initial colony and two iterations
    running = optimizer.result()
    assert running.stop_reasons == {} and running.status == RUNNING and not running.success
    optimizer.optimize(sphere)
    done = optimizer.result()
    assert done.stop_reasons == {"iterations": 15} == optimizer.stop()
    assert done.status == DONE and done.success and done.nit == 15
    # with a polish the stop reasons name both criteria
    polished = aca(iterations=5, polish_evaluations=40).optimize(sphere).result()
    assert polished.stop_reasons["iterations"] == 5
    assert set(polished.stop_reasons) & {"polish_evaluations", "polish_step"}
    assert polished.status == DONE and polished.fun <= polished.history[-1]


def test_the_pattern_search_converges_to_the_known_minimum_and_says_why_it_stopped():
    x0 = np.zeros(D)
    search = PatternSearch(LOWER, UPPER, [False] * D, x0, float(sphere(x0)[0]), budget=4000, min_step=1e-7,
                           rng=np.random.default_rng(1))
    result = search.optimize(sphere).result()
    assert np.allclose(result.x, CENTRE, atol=1e-5) and result.fun < 1e-9  # the analytic minimum: 0 at CENTRE
    assert result.stop_reasons == {"polish_step": 1e-7} and result.status == DONE and result.success
    assert result.nfev == search.nfev <= 4000


def test_no_finite_value_is_a_status_of_its_own():
    x0 = np.zeros(D)
    search = PatternSearch(LOWER, UPPER, [False] * D, x0, float("nan"), budget=16, rng=np.random.default_rng(2))
    result = search.optimize(lambda X: np.full(len(X), np.nan)).result()
    assert result.stop_reasons == {"polish_evaluations": 16}
    assert result.status == NO_FINITE_VALUE and not result.success


@pytest.mark.parametrize("rounds", [0, 1, 4])
def test_optimize_stops_after_the_rounds_asked_for(rounds):
    seen = []
    aca(iterations=15).optimize(sphere, rounds=rounds, callback=lambda opt: seen.append(opt.nfev))
    assert len(seen) == rounds and seen == sorted(seen)


def test_the_result_behaves_as_scipys_optimize_result():
    """Our OptimizeResult (no scipy import) against scipy's own, field by field and in its errors."""
    import pickle

    from scipy.optimize import OptimizeResult as ScipyResult

    ours = aca(iterations=3).optimize(sphere).result()
    theirs = ScipyResult(ours)
    assert set(dir(ours)) == set(dir(theirs)) == set(ours.keys())
    for name in ("x", "fun", "nfev", "nit", "message", "success", "status", "stop_reasons", "history"):
        assert getattr(ours, name) is getattr(theirs, name) is ours[name]
    for result in (ours, theirs):
        with pytest.raises(AttributeError, match="no_such_field"):
            _ = result.no_such_field
        result.extra = 7
        assert result["extra"] == 7
        del result.extra
        assert "extra" not in result
    copy = pickle.loads(pickle.dumps(ours))
    assert type(copy) is type(ours) and np.array_equal(copy.x, ours.x) and copy.stop_reasons == ours.stop_reasons
    assert repr(ours).splitlines()[0].strip().startswith("message:")


def test_importing_the_optimisers_does_not_import_scipy():
    """scipy.optimize costs about 0.5 s at start-up in every process (docs/performance.md)."""
    import subprocess
    import sys

    code = "import sys, optimize.aca, optimize.workflow; print(sorted(m for m in sys.modules if m.startswith('scipy')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
