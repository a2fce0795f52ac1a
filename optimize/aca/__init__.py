"""Ant Colony Algorithm (ACA) for continuous box-constrained minimisation.

The algorithm of section 3 of the paper (derived from Mathur et al. 2000,
"Ant colony approach to continuous function optimization", Ind. Eng. Chem.
Res.), written as a pure optimiser with an ask/tell interface::

    opt = AntColonyOptimizer(lower, upper, periodic=None, options=ACAOptions(), seed=0)
    while not opt.stop():
        X = opt.ask()          # (k, d) candidates to evaluate, k <= n_ants
        opt.tell(X, f(X))      # 1-D values, NaN = failed evaluation
    res = opt.result()

The optimiser never calls the objective. Every random number comes from one
``numpy.random.Generator`` (PCG64 seeded with ``seed``) and is drawn inside
:meth:`AntColonyOptimizer.ask` in a fixed order (see ``docs/optimization.md``):

initialisation ask
    ``rng.random((k, d))`` for the k solutions still to be (re)drawn.
iteration ask, for iteration t = 1..iterations (T = t / iterations)
    1. :func:`crossover_replace` on solutions n_superior+1 .. n_ants-n_diffusion
       (paper: 13-18): ``u = rng.random(m)`` then ``perm = rng.permutation(n_superior)``.
    2. :func:`nonuniform_mutation` on the same solutions:
       ``u_mut = rng.random((m, d))``, ``u_dir = rng.random((m, d))``,
       ``r = rng.random((m, d))``.
    3. :func:`trail_diffusion` for the last n_diffusion solutions (paper: 19-20):
       for each child, ``rng.choice(n_superior, 2, replace=False)`` then
       ``rng.random(d)``.
    4. :func:`local_search_moves` on the superior solutions (paper: 1-12):
       ``u_gate = rng.random(n_superior)``, ``u_sign = rng.random((n_superior, d))``,
       ``u_step = rng.random((n_superior, d))``.

All draws are made whether or not their outcome is used, so the stream
position after an iteration does not depend on the objective values.

first polish ask (only with ``ACAOptions.polish_evaluations > 0``)
    ``rng.integers(2**63)``: the seed of the pattern search's own PCG64, which then draws
    ``standard_normal((d, d))`` for every poll (:mod:`.pattern_search`).

Modules: :mod:`.options` (the frozen, validated :class:`ACAOptions`), :mod:`.operators` (the
paper's operators as pure functions of an explicit rng), :mod:`.optimizer` (the ask/tell
:class:`AntColonyOptimizer`), :mod:`.state` (its versioned strict-JSON state),
:mod:`.pattern_search` (the optional polish after the iterations; not in the paper). The names below
are importable from ``optimize.aca`` itself.
"""
from __future__ import annotations

from .interface import AskTellOptimizer
from .operators import (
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
from .optimizer import AntColonyOptimizer
from .options import PAPER_CHOICE, ACAOptions
from .pattern_search import PatternSearch
from .state import STATE_VERSION

__all__ = [
    "PAPER_CHOICE",
    "AskTellOptimizer",
    "ACAOptions",
    "AntColonyOptimizer",
    "PatternSearch",
    "wrap_periodic",
    "periodic_difference",
    "initial_population",
    "crossover_replace",
    "nonuniform_mutation",
    "trail_diffusion",
    "local_search_moves",
    "relative_improvement",
    "update_age_pheromone",
    "STATE_VERSION",
]
