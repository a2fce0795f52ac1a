"""Tests of optimize/aca.py (ACA of the paper's section 3, ask/tell)."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from optimize.aca import (
    ACAOptions,
    AntColonyOptimizer,
    crossover_replace,
    initial_population,
    local_search_moves,
    nonuniform_mutation,
    periodic_difference,
    relative_improvement,
    trail_diffusion,
    update_age_pheromone,
    wrap_periodic,
)


class StubRng:
    """Hands out pre-set draws, checking that they are requested in the documented order."""

    def __init__(self, *draws):
        self.draws = list(draws)  # (method name, value) in the expected order

    def _next(self, method):
        assert self.draws, f"unexpected extra draw {method}"
        name, value = self.draws.pop(0)
        assert name == method, f"expected a {name} draw, got {method}"
        return value

    def random(self, size=None):
        v = np.asarray(self._next("random"), dtype=float)
        assert v.shape == np.empty(size).shape
        return v

    def permutation(self, n):
        v = np.asarray(self._next("permutation"), dtype=int)
        assert sorted(v.tolist()) == list(range(n))
        return v

    def choice(self, n, size=None, replace=True):
        assert replace is False and size == 2
        v = np.asarray(self._next("choice"), dtype=int)
        assert len(set(v.tolist())) == 2 and v.max() < n
        return v

    def done(self):
        return not self.draws


def run(f, lower, upper, periodic=None, seed=0, **kw):
    opt = AntColonyOptimizer(lower, upper, periodic, ACAOptions(**kw), seed=seed)
    while not opt.stop():
        X = opt.ask()
        opt.tell(X, np.array([f(x) for x in X], dtype=float))
    return opt.result()


D = 8
SHIFT = np.linspace(-2.0, 2.5, D)


def sphere(x):
    return float(np.sum((x - SHIFT) ** 2))


def rosenbrock(x):
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))


# ---------------------------------------------------------------- geometry


def test_wrap_periodic_maps_into_range_and_leaves_other_columns():
    lo, up, per = np.array([0.0, 0.0]), np.array([360.0, 1.0]), np.array([True, False])
    X = np.array([[-10.0, 5.0], [370.0, -3.0], [360.0, 0.5], [0.0, 2.0], [-1e-20, 0.0],
                  [123.456, 0.0]])
    W = wrap_periodic(X, lo, up, per)
    np.testing.assert_allclose(W[:, 0], [350.0, 10.0, 0.0, 0.0, 0.0, 123.456], atol=1e-12)
    assert W[4, 0] == 0.0           # a tiny negative angle must not round to 360
    assert W[5, 0] == 123.456       # in-range values are returned bit for bit
    np.testing.assert_array_equal(W[:, 1], X[:, 1])  # non-periodic untouched by wrapping


def test_periodic_difference_is_shortest_arc():
    P = np.array(360.0)
    assert periodic_difference(10.0, 350.0, P) == pytest.approx(20.0)
    assert periodic_difference(350.0, 10.0, P) == pytest.approx(-20.0)
    assert periodic_difference(90.0, 30.0, P) == pytest.approx(60.0)
    assert periodic_difference(0.0, 180.0, P) == pytest.approx(-180.0)


# ----------------------------------------------------------- 3.1 initialisation


def test_initial_population_documented_draw():
    lo, up = np.array([0.0, -2.0, 0.0]), np.array([1.0, 2.0, 360.0])
    X = initial_population(np.random.default_rng(3), lo, up, 20)
    u = np.random.default_rng(3).random((20, 3))
    np.testing.assert_array_equal(X, lo + u * (up - lo))
    assert np.all(lo <= X) and np.all(up >= X)


def test_first_ask_is_the_initial_population_and_tell_sorts():
    lo, up = [0.0] * 3, [1.0] * 3
    opt = AntColonyOptimizer(lo, up, seed=5)
    X = opt.ask()
    np.testing.assert_array_equal(X, np.random.default_rng(5).random((20, 3)))
    vals = X.sum(axis=1)
    opt.tell(X, vals)
    res = opt.result()
    assert res.nit == 0 and res.nfev == 20
    np.testing.assert_array_equal(res.population_values, np.sort(vals))
    np.testing.assert_array_equal(res.population, X[np.argsort(vals)])
    assert res.history == [float(vals.min())]
    np.testing.assert_array_equal(res.x, X[np.argmin(vals)])


# ------------------------------------------------------- 3.2 crossover / walk


def test_crossover_replace_hand_case():
    inferior = np.array([[10.0], [11.0], [12.0], [13.0]])
    superior = np.array([[0.0], [1.0], [2.0], [3.0]])
    rng = StubRng(("random", [0.1, 0.9, 0.5, 0.7]), ("permutation", [3, 0, 2, 1]))
    out, src = crossover_replace(rng, inferior, superior, 0.6)
    # rows 0 and 2 pass u < Pc; they take perm[0] = 3 and perm[1] = 0
    np.testing.assert_array_equal(out, [[3.0], [11.0], [0.0], [13.0]])
    np.testing.assert_array_equal(src, [3, -1, 0, -1])
    assert rng.done()


def test_crossover_replace_pc1_uses_each_superior_once_reproducible():
    inferior = np.full((6, 2), 99.0)
    superior = np.arange(24, dtype=float).reshape(12, 2)
    out, src = crossover_replace(np.random.default_rng(7), inferior, superior, 1.0)
    ref = np.random.default_rng(7)
    ref.random(6)
    perm = ref.permutation(12)
    np.testing.assert_array_equal(src, perm[:6])
    np.testing.assert_array_equal(out, superior[perm[:6]])
    assert len(set(src.tolist())) == 6  # without reuse


def test_crossover_replace_all_superior_used_when_m_equals_n_superior():
    superior = np.arange(5, dtype=float).reshape(5, 1)
    out, src = crossover_replace(np.random.default_rng(1), np.zeros((5, 1)), superior, 1.0)
    assert sorted(src.tolist()) == [0, 1, 2, 3, 4]
    assert sorted(out[:, 0].tolist()) == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_crossover_replace_pc0_replaces_nothing():
    inferior = np.array([[5.0, 6.0], [7.0, 8.0]])
    out, src = crossover_replace(np.random.default_rng(0), inferior, np.zeros((3, 2)), 0.0)
    np.testing.assert_array_equal(out, inferior)
    np.testing.assert_array_equal(src, [-1, -1])


# ------------------------------------------------------------ 3.2 mutation


LO3 = np.array([0.0, 0.0, 0.0])
UP3 = np.array([1.0, 1.0, 360.0])
PER3 = np.array([False, False, True])


def test_nonuniform_mutation_hand_case_with_wrap():
    X = np.array([[0.2, 0.5, 20.0], [0.3, 0.4, 100.0]])
    rng = StubRng(
        ("random", [[0.01, 0.01, 0.01], [0.5, 0.9, 0.01]]),   # u_mut (Pm = 0.05)
        ("random", [[0.3, 0.7, 0.2], [0.1, 0.1, 0.8]]),       # u_dir: < 0.5 subtract
        ("random", [[0.5, 0.25, 0.5], [0.5, 0.5, 0.25]]),     # r
    )
    out, mutated = nonuniform_mutation(rng, X, LO3, UP3, PER3, pm=0.05, T=0.5, b=1.0)
    e = 0.5  # (1 - T) ** b
    expected = np.array([
        [0.2 - 0.2 * (1 - 0.5 ** e),               # subtract, R = V - Vmin = 0.2
         0.5 + 0.5 * (1 - 0.25 ** e),              # add, R = Vmax - V = 0.5 -> 0.75
         20.0 - 180.0 * (1 - 0.5 ** e) + 360.0],   # periodic: R = 180, 20 - 52.7 wraps
        [0.3, 0.4,                                 # not mutated (u_mut >= Pm)
         100.0 + 180.0 * (1 - 0.25 ** e)],         # periodic add: 190
    ])
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert out[0, 1] == pytest.approx(0.75) and out[1, 2] == pytest.approx(190.0)
    assert out[0, 2] == pytest.approx(327.2792206135786)
    np.testing.assert_array_equal(mutated, [[True, True, True], [False, False, True]])
    assert rng.done()


def test_nonuniform_mutation_extremes_reach_bounds_and_vanish_at_T1():
    X = np.array([[0.3, 0.6, 350.0]])
    ones = np.zeros((1, 3))
    # T = 0, r = 0: the step is the whole distance R -> exactly at the bound
    rng = StubRng(("random", ones), ("random", [[0.2, 0.8, 0.8]]), ("random", ones))
    out, _ = nonuniform_mutation(rng, X, LO3, UP3, PER3, pm=1.0, T=0.0, b=5.0)
    np.testing.assert_allclose(out, [[0.0, 1.0, 170.0]], atol=1e-12)  # 350 + 180 wraps to 170
    # T = 1: (1 - T) ** b = 0, r ** 0 = 1 -> no move
    rng = StubRng(("random", ones), ("random", [[0.2, 0.8, 0.8]]), ("random", [[0.3, 0.3, 0.3]]))
    out, _ = nonuniform_mutation(rng, X, LO3, UP3, PER3, pm=1.0, T=1.0, b=5.0)
    np.testing.assert_array_equal(out, X)


def test_nonuniform_mutation_pm_and_documented_draws():
    X = np.random.default_rng(0).random((6, 8))
    lo, up, per = np.zeros(8), np.ones(8), np.zeros(8, dtype=bool)
    out0, m0 = nonuniform_mutation(np.random.default_rng(1), X, lo, up, per, 0.0, 0.3, 5.0)
    np.testing.assert_array_equal(out0, X)
    assert not m0.any()
    out1, m1 = nonuniform_mutation(np.random.default_rng(1), X, lo, up, per, 1.0, 0.3, 5.0)
    assert m1.all()
    ref = np.random.default_rng(1)
    _, u_dir, r = ref.random((6, 8)), ref.random((6, 8)), ref.random((6, 8))
    delta = np.where(u_dir < 0.5, X, 1 - X) * (1 - r ** (0.7 ** 5))
    np.testing.assert_allclose(out1, np.where(u_dir < 0.5, X - delta, X + delta), atol=1e-15)
    assert np.all((out1 >= 0) & (out1 <= 1))


# ------------------------------------------------------- 3.2 trail diffusion


def test_trail_diffusion_three_alpha_rules_and_periodic_arc():
    lo = np.array([0.0] * 5 + [0.0, 0.0])
    up = np.array([10.0] * 5 + [360.0, 360.0])
    per = np.array([False] * 5 + [True, True])
    sup = np.zeros((3, 7))
    sup[2] = [1.0, 1.0, 1.0, 1.0, 1.0, 350.0, 340.0]   # parent 1
    sup[0] = [3.0, 3.0, 3.0, 3.0, 3.0, 10.0, 10.0]     # parent 2
    rng = StubRng(("choice", [2, 0]), ("random", [0.25, 0.5, 0.6, 0.75, 0.8, 0.3, 0.5]))
    child, parents = trail_diffusion(rng, sup, 1, lo, up, per)
    expected = [0.25 * 1 + 0.75 * 3,   # alpha <= 0.5: blend
                0.5 * 1 + 0.5 * 3,     # alpha = 0.5 still blends
                1.0,                   # 0.5 < alpha <= 0.75: parent 1
                1.0,                   # alpha = 0.75: parent 1
                3.0,                   # alpha > 0.75: parent 2
                4.0,                   # 10 + 0.3 * (-20): shorter arc through 0
                355.0]                 # 10 + 0.5 * (-30) = -5 wraps to 355
    np.testing.assert_allclose(child[0], expected, atol=1e-12)
    np.testing.assert_array_equal(parents, [[2, 0]])
    assert rng.done()


def test_trail_diffusion_documented_draws_and_distinct_parents():
    sup = np.random.default_rng(2).random((12, 4))
    lo, up, per = np.zeros(4), np.ones(4), np.zeros(4, dtype=bool)
    child, parents = trail_diffusion(np.random.default_rng(9), sup, 2, lo, up, per)
    ref = np.random.default_rng(9)
    for c in range(2):
        p = ref.choice(12, size=2, replace=False)
        a = ref.random(4)
        assert p[0] != p[1]
        np.testing.assert_array_equal(parents[c], p)
        p1, p2 = sup[p[0]], sup[p[1]]
        exp = np.where(a <= 0.5, a * p1 + (1 - a) * p2, np.where(a <= 0.75, p1, p2))
        np.testing.assert_allclose(child[c], exp, atol=1e-15)
    # with two superior solutions the parents are always the two of them
    _, par = trail_diffusion(np.random.default_rng(0), sup[:2], 50, lo, up, per)
    assert all(sorted(p) == [0, 1] for p in par.tolist())


# ---------------------------------------------------------- 3.3 local search


def test_local_search_moves_hand_case_clip_and_wrap():
    lo, up = np.array([0.0, 0.0, 0.0]), np.array([1.0, 10.0, 360.0])
    per = np.array([False, False, True])
    X = np.array([[0.98, 0.5, 355.0], [0.5, 5.0, 180.0]])
    rng = StubRng(("random", [0.3, 0.7]),                        # gate vs Pavg = 0.5
                  ("random", [[0.7, 0.2, 0.9], [0.9, 0.9, 0.9]]),  # sign: > 0.5 adds
                  ("random", [[0.5, 1.0, 0.25], [1.0, 1.0, 1.0]]))  # fraction of Ls
    search, cand = local_search_moves(rng, X, np.array([2, 0]), np.array([0.2, 0.8]),
                                      lo, up, per, k1=0.1, k2=0.01)
    # ant 0: Ls = 0.1 - 2 * 0.01 = 0.08; steps 0.04, 0.8, 7.2 (scaled by the ranges)
    np.testing.assert_array_equal(search, [True, False])
    np.testing.assert_allclose(cand[0], [1.0, 0.0, 2.2], atol=1e-12)  # clip, clip, wrap
    np.testing.assert_array_equal(cand[1], X[1])                     # quit: unchanged
    assert rng.done()


def test_local_search_gate_pavg_zero_and_one():
    X = np.random.default_rng(0).random((12, 3))
    lo, up, per = np.zeros(3), np.ones(3), np.zeros(3, dtype=bool)
    age = np.zeros(12, dtype=int)
    s0, c0 = local_search_moves(np.random.default_rng(4), X, age, np.zeros(12), lo, up, per,
                                0.1, 0.01)
    assert not s0.any()
    np.testing.assert_array_equal(c0, X)
    s1, c1 = local_search_moves(np.random.default_rng(4), X, age, np.ones(12), lo, up, per,
                                0.1, 0.01)
    assert s1.all()
    ref = np.random.default_rng(4)
    ref.random(12)
    sign, frac = ref.random((12, 3)), ref.random((12, 3))
    step = frac * 0.1
    np.testing.assert_allclose(c1, np.clip(X + np.where(sign > 0.5, step, -step), 0, 1),
                               atol=1e-15)
    assert np.all(np.abs(c1 - X) <= 0.1 + 1e-15)


def test_relative_improvement_cases():
    prev = np.array([10.0, 10.0, -10.0, 0.0, 0.0, 5.0, np.inf, 3.0, 4.0])
    cur = np.array([8.0, 12.0, -12.0, -1.0, 1.0, 5.0, 3.0, np.inf, np.nan])
    rel = relative_improvement(prev, cur)
    np.testing.assert_allclose(rel[:8], [0.2, -0.2, 0.2, 1.0, -1.0, 0.0, 1.0, -1.0])
    assert math.isnan(rel[8])


def test_update_age_pheromone_improvement_worsening_and_bounds():
    prev = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    new = np.array([8.0, 12.0, 10.0, np.nan, 100.0, 5.0, 9.0])
    age = np.array([0, 0, 5, 3, 9, 9, 4])
    pher = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.9, 0.5])
    a, p = update_age_pheromone(prev, new, age, pher, 0, 9, 0.1, 1.0)
    np.testing.assert_array_equal(a, [1, 0, 5, 3, 8, 9, 5])  # +1, -1 clipped at 0, =, NaN, -1, +1 clipped, +1
    np.testing.assert_allclose(p, [0.7, 0.3, 0.5, 0.5, 0.1, 1.0, 0.6])
    a2, _ = update_age_pheromone(prev[:2], new[:2], np.array([0, 0]), pher[:2], -5, 9, 0.1, 1.0)
    np.testing.assert_array_equal(a2, [1, -1])


# -------------------------------------------------------- whole-step checks


def test_first_iteration_batch_follows_documented_draw_order():
    lo, up = np.zeros(3), np.array([1.0, 1.0, 360.0])
    per = np.array([False, False, True])
    o = ACAOptions(iterations=10)
    opt = AntColonyOptimizer(lo, up, per, o, seed=11)
    X0 = opt.ask()
    opt.tell(X0, X0[:, 0] + X0[:, 1] + np.cos(np.radians(X0[:, 2])))
    pop = opt.result().population
    pop_v = opt.result().population_values
    batch = opt.ask()
    ref = np.random.default_rng(11)
    ref.random((20, 3))
    walk, src = crossover_replace(ref, pop[12:18], pop[:12], o.crossover)
    walk, _ = nonuniform_mutation(ref, walk, lo, up, per, o.mutation, 1 / 10, o.mutation_exponent)
    kids, _ = trail_diffusion(ref, pop[:12], 2, lo, up, per)
    search, cand = local_search_moves(ref, pop[:12], np.zeros(12), np.ones(12), lo, up, per,
                                      o.k1, o.k2)
    rows = []
    for i in range(6):  # only rows differing from the solution whose value is known
        origin = pop[:12][src[i]] if src[i] >= 0 else pop[12 + i]
        if not np.array_equal(walk[i], origin):
            rows.append(walk[i])
    rows += [k for k in kids]
    rows += [c for c, s in zip(cand, search) if s]  # initial pheromone 1 -> all search
    assert search.all()
    np.testing.assert_array_equal(batch, np.array(rows))
    assert batch.shape[0] <= 20
    assert np.all(pop_v[:-1] <= pop_v[1:])


def test_local_moves_accepted_only_if_better_and_inferior_always_replaced():
    # crossover 0, mutation 1, no trail diffusion (a child can equal a parent and would
    # then not be evaluated): every inferior solution is modified and evaluated
    o = ACAOptions(iterations=5, age_min=-5, crossover=0.0, mutation=1.0, n_diffusion=0)
    opt = AntColonyOptimizer([0.0] * 4, [1.0] * 4, options=o, seed=2)
    X0 = opt.ask()
    opt.tell(X0, X0.sum(axis=1))
    before = opt.result()
    batch = opt.ask()
    opt.tell(batch, np.full(len(batch), 1e9))  # every candidate is much worse
    after = opt.result()
    # the 12 superior solutions are kept unchanged; evaluated inferior ones took 1e9
    np.testing.assert_array_equal(after.population[:12], before.population[:12])
    np.testing.assert_array_equal(after.population_values[:12], before.population_values[:12])
    assert len(batch) == 20  # 8 inferior + all 12 superior (pheromone 1 at the start)
    np.testing.assert_array_equal(after.population_values[12:], 1e9)
    np.testing.assert_array_equal(after.population[12:], batch[:8])  # stable sort keeps order
    # failed moves: age -1, pheromone at its floor (relative worsening >> 1)
    np.testing.assert_array_equal(opt.age[:12], -1)
    np.testing.assert_array_equal(opt.pheromone[:12], o.pheromone_min)
    assert after.history == [before.fun, before.fun]


def test_empty_batches_are_allowed():
    # no crossover, no mutation, no trail diffusion, pheromone fixed at 0: nothing to evaluate
    o = ACAOptions(iterations=3, crossover=0.0, mutation=0.0, n_diffusion=0,
                   initial_pheromone=0.0, pheromone_min=0.0, pheromone_max=0.0)
    opt = AntColonyOptimizer([0.0], [1.0], options=o, seed=0)
    X = opt.ask()
    opt.tell(X, X[:, 0])
    sizes = []
    while not opt.stop():
        X = opt.ask()
        sizes.append(X.shape)
        opt.tell(X, [])
    assert sizes == [(0, 1)] * 3
    assert opt.result().nfev == 20 and opt.result().nit == 3


# ------------------------------------------------------------- convergence


@pytest.mark.parametrize("seed", range(5))
def test_converges_on_shifted_sphere_8d(seed):
    # measured over seeds 0-19: final/initial best <= 5.4e-5 after 300 iterations
    res = run(sphere, [-5.0] * D, [5.0] * D, seed=seed, iterations=300)
    assert res.fun < 1e-3 * res.history[0]
    assert res.nfev <= 20 + 300 * 20
    assert len(res.history) == 301 and res.nit == 300 and res.success
    assert all(a >= b for a, b in zip(res.history, res.history[1:]))  # best never worsens


@pytest.mark.parametrize("seed", range(5))
def test_reduces_rosenbrock_8d(seed):
    # measured over seeds 0-19 after 200 iterations (~2000 evaluations):
    # final/initial best median 1.0e-2, worst 5.0e-2
    res = run(rosenbrock, [-2.0] * D, [2.0] * D, seed=seed, iterations=200)
    assert res.fun < 0.1 * res.history[0]
    assert res.nfev <= 20 + 200 * 20


ANGLES = np.array([2.0, 358.0, 5.0, 355.0, 1.0, 359.0, 10.0, 350.0])


@pytest.mark.parametrize("seed", range(3))
def test_periodic_angles_with_optimum_at_the_wrap_point(seed):
    asked = []

    def f(x):
        asked.append(x)
        return float(np.sum(1.0 - np.cos(np.radians(x - ANGLES))))

    res = run(f, [0.0] * D, [360.0] * D, [True] * D, seed=seed, iterations=200)
    A = np.array(asked)
    assert np.all((A >= 0.0) & (A < 360.0))  # every candidate is wrapped into [0, 360)
    err = np.abs((res.x - ANGLES + 180.0) % 360.0 - 180.0)
    # measured over seeds 0-19: fun <= 3.3e-3, worst angle error 4.2 degrees
    assert res.fun < 2e-2
    assert np.max(err) < 12.0
    # optimum components on both sides of 0/360 are found (not pinned to an end)
    assert np.all(res.x[ANGLES < 180] < 25.0) and np.all(res.x[ANGLES > 180] > 335.0)


def test_bounds_are_respected_when_optimum_is_outside_the_box():
    asked = []
    target = np.array([2.0, -1.0, 0.5])  # outside [0, 1] for the first two variables

    def f(x):
        asked.append(x)
        return float(np.sum((x - target) ** 2))

    res = run(f, [0.0] * 3, [1.0] * 3, seed=0, iterations=60)
    A = np.array(asked)
    assert np.all((A >= 0.0) & (A <= 1.0))
    np.testing.assert_allclose(res.x, [1.0, 0.0, 0.5], atol=2e-2)


# ---------------------------------------------------- reproducibility, state


def test_same_seed_identical_different_seed_different():
    r1 = run(sphere, [-5.0] * D, [5.0] * D, seed=42, iterations=30)
    r2 = run(sphere, [-5.0] * D, [5.0] * D, seed=42, iterations=30)
    r3 = run(sphere, [-5.0] * D, [5.0] * D, seed=43, iterations=30)
    assert r1.history == r2.history and r1.nfev == r2.nfev
    np.testing.assert_array_equal(r1.x, r2.x)
    assert r1.history != r3.history
    assert not np.array_equal(r1.x, r3.x)


def _trace(opt, f, until):
    asks = []
    while not opt.stop() and opt.nit < until:
        X = opt.ask()
        asks.append(X)
        opt.tell(X, f(X))
    return asks


def _fvec(X):
    v = np.sum((X - SHIFT[: X.shape[1]]) ** 2, axis=1)
    v[np.sum(X, axis=1) > 6.0] = np.nan  # some failures, to have them in the state
    return v


def test_state_dict_round_trip_continues_identically():
    lo, up, per = [-5.0] * D, [5.0] * D, [False] * 6 + [True] * 2
    o = ACAOptions(iterations=30)
    ref = AntColonyOptimizer(lo, up, per, o, seed=3)
    ref_asks = _trace(ref, _fvec, 30)

    a = AntColonyOptimizer(lo, up, per, o, seed=3)
    asks = _trace(a, _fvec, 10)
    state = json.loads(json.dumps(a.state_dict(), allow_nan=False))  # strict JSON
    b = AntColonyOptimizer.from_state_dict(state)
    # a snapshot taken between ask and tell also continues
    X = b.ask()
    asks.append(X)
    mid = json.loads(json.dumps(b.state_dict(), allow_nan=False))
    c = AntColonyOptimizer.from_state_dict(mid)
    c.tell(X, _fvec(X))
    asks += _trace(c, _fvec, 30)

    assert len(asks) == len(ref_asks)
    for x1, x2 in zip(asks, ref_asks):
        np.testing.assert_array_equal(x1, x2)
    r1, r2 = ref.result(), c.result()
    assert r1.history == r2.history and r1.nfev == r2.nfev and r1.n_failed == r2.n_failed
    np.testing.assert_array_equal(r1.x, r2.x)
    assert r1.fun == r2.fun


def test_state_dict_during_initialisation_with_failures():
    def f(X):
        v = X.sum(axis=1)
        v[X[:, 0] > 0.5] = np.nan
        return v

    ref = AntColonyOptimizer([0.0] * 2, [1.0] * 2, seed=8, options=ACAOptions(iterations=4))
    ref_asks = _trace(ref, f, 4)
    a = AntColonyOptimizer([0.0] * 2, [1.0] * 2, seed=8, options=ACAOptions(iterations=4))
    X = a.ask()
    a.tell(X, f(X))                       # about half fail: initialisation not complete
    assert not a.initialized
    b = AntColonyOptimizer.from_state_dict(json.loads(json.dumps(a.state_dict(),
                                                                 allow_nan=False)))
    asks = [X] + _trace(b, f, 4)
    assert len(asks) == len(ref_asks)
    for x1, x2 in zip(asks, ref_asks):
        np.testing.assert_array_equal(x1, x2)
    assert ref.result().history == b.result().history


# --------------------------------------------------------------- failures


def test_nan_values_never_accepted_and_counted():
    n_nan = 0

    def f(X):
        nonlocal n_nan
        v = np.sum((X - SHIFT) ** 2, axis=1)
        bad = np.sin(1e3 * X.sum(axis=1)) > 0.4  # ~37% of evaluations fail
        v[bad] = np.nan
        n_nan += int(bad.sum())
        return v

    opt = AntColonyOptimizer([-5.0] * D, [5.0] * D, options=ACAOptions(iterations=40), seed=0)
    first, n_pending = True, 20
    while not opt.stop():
        X = opt.ask()
        if first:
            assert X.shape[0] == 20
        elif not opt.initialized:
            assert X.shape[0] == n_pending  # only the failed initial solutions are re-drawn
        v = f(X)
        first = False
        n_pending = int(np.isnan(v).sum()) if not opt.initialized else 0
        opt.tell(X, v)
        assert not np.any(np.isnan(opt.values)) or not opt.initialized
    res = opt.result()
    assert n_nan > 0
    assert res.n_failed == n_nan
    assert np.all(np.isfinite(res.population_values))
    assert np.all(np.isfinite(res.history)) and math.isfinite(res.fun)
    assert res.nit == 40 and res.success
    assert res.fun < res.history[0]


def test_nan_in_a_whole_batch_keeps_population():
    # all of 13-20 modified and evaluated (see the test above)
    o = ACAOptions(iterations=3, crossover=0.0, mutation=1.0, n_diffusion=0)
    opt = AntColonyOptimizer([0.0] * 3, [1.0] * 3, options=o, seed=1)
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    before = opt.result()
    ages, pher = opt.age.copy(), opt.pheromone.copy()
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.nan))
    after = opt.result()
    np.testing.assert_array_equal(after.population, before.population)
    np.testing.assert_array_equal(after.population_values, before.population_values)
    np.testing.assert_array_equal(opt.age, ages)
    np.testing.assert_array_equal(opt.pheromone, pher)
    assert len(X) == 20
    assert after.n_failed == len(X) and after.nfev == 20 + len(X)


def test_unmodified_copies_are_not_reevaluated():
    # crossover 1, mutation 0: solutions 13-18 become exact copies of six distinct superior
    # solutions, whose values are known, so only the two trail-diffusion children are asked
    # for (pheromone fixed at 0: no local search)
    o = ACAOptions(iterations=3, crossover=1.0, mutation=0.0, initial_pheromone=0.0,
                   pheromone_min=0.0, pheromone_max=0.0)
    opt = AntColonyOptimizer([0.0] * 8, [1.0] * 8, options=o, seed=4)
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    before = opt.result()
    X = opt.ask()
    assert len(X) == 2
    opt.tell(X, X.sum(axis=1))
    after = opt.result()
    counts = [sum(np.array_equal(r, q) for q in after.population) for r in before.population[:12]]
    assert sorted(counts) == [1] * 6 + [2] * 6  # six superior solutions copied once each
    for x, v in zip(after.population, after.population_values):
        assert v == float(np.sum(x))  # every stored value belongs to its solution
    assert after.nfev == 20 + 2


def test_initialisation_gives_up_after_init_retries():
    opt = AntColonyOptimizer([0.0], [1.0], options=ACAOptions(init_retries=2), seed=0)
    for _ in range(2):
        X = opt.ask()
        opt.tell(X, np.full(len(X), np.nan))
    X = opt.ask()
    with pytest.raises(RuntimeError, match="init_retries"):
        opt.tell(X, np.full(len(X), np.nan))


# ------------------------------------------------------------ interface


def test_ask_tell_protocol_errors():
    opt = AntColonyOptimizer([0.0, 0.0], [1.0, 1.0], options=ACAOptions(iterations=1), seed=0)
    with pytest.raises(RuntimeError, match="without a preceding ask"):
        opt.tell(np.zeros((20, 2)), np.zeros(20))
    with pytest.raises(RuntimeError, match="no result yet"):
        opt.result()
    X = opt.ask()
    with pytest.raises(RuntimeError, match="twice"):
        opt.ask()
    with pytest.raises(ValueError, match="not the array returned"):
        opt.tell(X + 1e-9, np.zeros(20))
    with pytest.raises(ValueError, match="not the array returned"):
        opt.tell(X[:5], np.zeros(5))
    with pytest.raises(ValueError, match="length 20"):
        opt.tell(X, np.zeros(19))
    opt.tell(X, X.sum(axis=1))  # still usable after the rejected calls
    assert opt.stop() == {}  # pycma's convention: the reasons to stop, none yet
    X = opt.ask()
    opt.tell(X, X.sum(axis=1))
    assert opt.stop() == {"iterations": opt.options.iterations}
    with pytest.raises(RuntimeError, match="stopped"):
        opt.ask()
    assert opt.result().message.startswith("maximum number of iterations")


@pytest.mark.parametrize("kwargs, name", [
    (dict(crossover=1.5), "crossover"),
    (dict(crossover=-0.1), "crossover"),
    (dict(mutation=2.0), "mutation"),
    (dict(iterations=0), "iterations"),
    (dict(iterations=2.5), "iterations"),
    (dict(n_superior=1), "n_superior"),
    (dict(n_superior=19), "n_superior"),
    (dict(n_ants=20, n_superior=4), "n_superior"),   # 14 walk solutions > 4 superior
    (dict(n_diffusion=9), "n_diffusion"),
    (dict(n_ants=3), "n_ants"),
    (dict(k1=0.01, k2=0.01), "k1"),
    (dict(k2=-0.1), "k2"),
    (dict(age_max=20), "age_max"),                    # 0.1 - 20 * 0.01 < 0
    (dict(age_min=5, initial_age=0), "initial_age"),
    (dict(age_min=10, age_max=9), "age_min"),
    (dict(pheromone_min=-0.1), "pheromone_min"),
    (dict(pheromone_max=1.5), "pheromone_max"),
    (dict(initial_pheromone=0.05), "initial_pheromone"),
    (dict(mutation_exponent=-1.0), "mutation_exponent"),
    (dict(mutation_exponent=float("nan")), "mutation_exponent"),
    (dict(init_retries=-1), "init_retries"),
])
def test_option_validation_names_the_option(kwargs, name):
    with pytest.raises(ValueError, match=rf"ACAOptions\.{name} = "):
        ACAOptions(**kwargs)


def test_bounds_validation():
    with pytest.raises(ValueError, match=r"lower\[1\] = 2.0 must be < upper\[1\] = 1.0"):
        AntColonyOptimizer([0.0, 2.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="differ in length"):
        AntColonyOptimizer([0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        AntColonyOptimizer([0.0], [np.inf])
    with pytest.raises(ValueError, match="periodic"):
        AntColonyOptimizer([0.0, 0.0], [1.0, 1.0], periodic=[True])
    with pytest.raises(TypeError, match="ACAOptions"):
        AntColonyOptimizer([0.0], [1.0], options={"crossover": 0.6})


def test_defaults_are_the_paper_values():
    o = ACAOptions()
    assert (o.n_ants, o.n_superior, o.n_diffusion, o.n_walk) == (20, 12, 2, 6)
    assert (o.crossover, o.mutation, o.iterations) == (0.6, 0.05, 50)


# ---------------------------------------------------- property: bounds kept

@st.composite
def _box(draw):
    d = draw(st.integers(1, 5))
    lo = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=d, max_size=d)))
    width = np.array(draw(st.lists(st.floats(1e-3, 1e3), min_size=d, max_size=d)))
    per = np.array(draw(st.lists(st.booleans(), min_size=d, max_size=d)))
    seed = draw(st.integers(0, 2**32 - 1))
    return lo, lo + width, per, seed


@settings(max_examples=60, deadline=None)
@given(_box(), st.floats(0.0, 1.0), st.integers(0, 9))
def test_operators_stay_in_the_box(box, T, age):
    lo, up, per, seed = box
    rng = np.random.default_rng(seed)
    pop = initial_population(rng, lo, up, 20)
    assert np.all(pop >= lo) and np.all(pop <= up)
    pop = wrap_periodic(pop, lo, up, per)  # a periodic upper end is the lower end

    def inside(X):
        ok_np = (lo <= X) & (up >= X)
        ok_p = (lo <= X) & (up > X)
        return bool(np.all(np.where(per, ok_p, ok_np)))

    walk, _ = crossover_replace(rng, pop[12:18], pop[:12], 0.6)
    walk, _ = nonuniform_mutation(rng, walk, lo, up, per, 1.0, T, 5.0)
    kids, par = trail_diffusion(rng, pop[:12], 2, lo, up, per)
    _, cand = local_search_moves(rng, pop[:12], np.full(12, age), np.ones(12), lo, up, per,
                                 0.1, 0.01)
    assert inside(walk) and inside(kids) and inside(cand)
    assert np.all(par[:, 0] != par[:, 1])
    # each local step is at most Ls times the range (measured along the circle if periodic)
    diff = np.where(per, np.abs(periodic_difference(cand, pop[:12], up - lo)),
                    np.abs(cand - pop[:12]))
    assert np.all(diff <= (0.1 - age * 0.01) * (up - lo) * (1 + 1e-9) + 1e-9)
