"""The paper's operators (section 3), each a pure function of an explicit
``numpy.random.Generator`` and arrays, and the box/periodic geometry they share."""
from __future__ import annotations

import numpy as np


def wrap_periodic(X: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                  periodic: np.ndarray) -> np.ndarray:
    """Map the periodic columns of X into [lower, upper); other columns unchanged."""
    X = np.array(X, dtype=float, copy=True)
    periodic = np.asarray(periodic, dtype=bool)
    if not np.any(periodic):
        return X
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    # elementwise on whole rows (no boolean column indexing: this runs several times per ask)
    w = lower + np.mod(X - lower, upper - lower)
    # np.mod of a tiny negative number can round to exactly the period.
    w = np.where(w >= upper, lower, w)
    # values already inside are returned bit for bit (no round-off from the shift)
    return np.where(periodic & ~((lower <= X) & (upper > X)), w, X)


def periodic_difference(a: np.ndarray, b: np.ndarray, period: np.ndarray) -> np.ndarray:
    """Signed shortest-arc difference a - b, in [-period/2, period/2)."""
    half = 0.5 * period
    return np.mod(a - b + half, period) - half


def _bound(X: np.ndarray, lower: np.ndarray, upper: np.ndarray,
           periodic: np.ndarray) -> np.ndarray:
    """Clip non-periodic columns to [lower, upper] and wrap periodic ones."""
    X = np.where(periodic, X, np.clip(X, lower, upper))
    return wrap_periodic(X, lower, upper, periodic)


def initial_population(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray,
                       n: int) -> np.ndarray:
    """Section 3.1: n solutions uniform in the box: lower + rng.random((n, d)) * (upper - lower)."""
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    return lower + rng.random((n, lower.size)) * (upper - lower)


def crossover_replace(rng: np.random.Generator, inferior: np.ndarray, superior: np.ndarray,
                      pc: float) -> tuple[np.ndarray, np.ndarray]:
    """Section 3.2 crossover / random walk.

    Draws ``u = rng.random(m)`` then ``perm = rng.permutation(n_superior)``.
    Inferior solution i (in order) is replaced when ``u[i] < pc``; the j-th
    replaced solution receives superior solution ``perm[j]``, which realises
    "a random superior solution, not selected again" (sampling without reuse).

    Returns the new inferior array and ``source`` (index of the superior
    solution copied into each row, -1 where not replaced).
    """
    inferior = np.asarray(inferior, dtype=float)
    superior = np.asarray(superior, dtype=float)
    m = inferior.shape[0]
    u = rng.random(m)
    perm = rng.permutation(superior.shape[0])
    replaced = np.flatnonzero(u < pc)
    if replaced.size > superior.shape[0]:
        raise ValueError("more replacements than superior solutions")
    source = np.full(m, -1, dtype=int)
    source[replaced] = perm[: replaced.size]
    out = inferior.copy()
    out[replaced] = superior[source[replaced]]
    return out, source


def nonuniform_mutation(rng: np.random.Generator, X: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray, periodic: np.ndarray, pm: float, T: float,
                        b: float) -> tuple[np.ndarray, np.ndarray]:
    """Section 3.2 non-uniform mutation (Michalewicz), evident meaning of the paper.

    Draws ``u_mut``, ``u_dir``, ``r`` = three ``rng.random((m, d))``. Variable
    (i, j) is mutated when ``u_mut < pm``; it is decreased when
    ``u_dir < 0.5`` and increased otherwise, by
    ``delta = R * (1 - r ** ((1 - T) ** b))`` with R = upper - V (increase),
    V - lower (decrease) or period / 2 (periodic variable, result wrapped).

    Returns the mutated array and the boolean mask of mutated variables.
    """
    X = np.asarray(X, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    periodic = np.asarray(periodic, dtype=bool)
    shape = X.shape
    u_mut = rng.random(shape)
    u_dir = rng.random(shape)
    r = rng.random(shape)
    mutate = u_mut < pm
    decrease = u_dir < 0.5
    half_period = 0.5 * (upper - lower)
    R = np.where(decrease, X - lower, upper - X)
    R = np.where(periodic, half_period, R)
    R = np.maximum(R, 0.0)
    delta = R * (1.0 - r ** ((1.0 - T) ** b))
    step = np.where(decrease, -delta, delta)
    out = np.where(mutate, X + step, X)
    return _bound(out, lower, upper, periodic), mutate


def trail_diffusion(rng: np.random.Generator, superior: np.ndarray, n_children: int,
                    lower: np.ndarray, upper: np.ndarray,
                    periodic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Section 3.2 trail diffusion.

    For each child in turn: ``p = rng.choice(n_superior, 2, replace=False)``
    (parent 1 = p[0], parent 2 = p[1]), then ``alpha = rng.random(d)``. Per variable:
    alpha <= 0.5 -> alpha * P1 + (1 - alpha) * P2 (periodic: along the shorter
    arc, P2 + alpha * shortest(P1 - P2), wrapped); 0.5 < alpha <= 0.75 -> P1;
    alpha > 0.75 -> P2.

    Returns the children (n_children, d) and the parent indices (n_children, 2).
    """
    superior = np.asarray(superior, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    periodic = np.asarray(periodic, dtype=bool)
    n_sup, d = superior.shape
    period = upper - lower
    parents = np.empty((n_children, 2), dtype=int)
    alpha = np.empty((n_children, d))
    for c in range(n_children):  # the draws child by child, as specified; the arithmetic at once
        parents[c] = rng.choice(n_sup, size=2, replace=False)
        alpha[c] = rng.random(d)
    p1, p2 = superior[parents[:, 0]], superior[parents[:, 1]]
    diff = np.where(periodic, periodic_difference(p1, p2, period), p1 - p2)
    blend = p2 + alpha * diff
    children = np.where(alpha <= 0.5, blend, np.where(alpha <= 0.75, p1, p2))
    return _bound(children, lower, upper, periodic), parents


def local_search_moves(rng: np.random.Generator, X: np.ndarray, age: np.ndarray,
                       pheromone: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                       periodic: np.ndarray, k1: float,
                       k2: float) -> tuple[np.ndarray, np.ndarray]:
    """Section 3.3 local search moves of the superior ants.

    ``Pavg = mean(pheromone)``. Draws ``u_gate = rng.random(n)``,
    ``u_sign = rng.random((n, d))``, ``u_step = rng.random((n, d))``. Ant i
    searches when ``u_gate[i] < Pavg``. Its candidate is
    ``X + s * u_step * Ls_i * (upper - lower)`` with ``Ls_i = k1 - age_i * k2``
    and ``s = +1`` where ``u_sign > 0.5``, ``-1`` otherwise; non-periodic
    variables are clipped to the bounds, periodic ones wrapped.

    Returns the boolean mask of searching ants and the candidates for all
    ants (rows of non-searching ants are their unchanged solution).
    """
    X = np.asarray(X, dtype=float)
    age = np.asarray(age, dtype=float)
    pheromone = np.asarray(pheromone, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    periodic = np.asarray(periodic, dtype=bool)
    n, d = X.shape
    p_avg = float(np.mean(pheromone))
    u_gate = rng.random(n)
    u_sign = rng.random((n, d))
    u_step = rng.random((n, d))
    search = u_gate < p_avg
    ls = k1 - age * k2
    step = u_step * ls[:, None] * (upper - lower)
    moved = _bound(X + np.where(u_sign > 0.5, step, -step), lower, upper, periodic)
    cand = np.where(search[:, None], moved, X)
    return search, cand


def relative_improvement(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """(prev - cur) / |prev|: positive when cur is better (smaller).

    Equal values give 0. Where the quotient is undefined (prev = 0, or
    infinite values) the sign of prev - cur is returned (pheromone bounds
    make the magnitude irrelevant beyond 1). NaN ``cur`` gives NaN.
    """
    prev = np.asarray(prev, dtype=float)
    cur = np.asarray(cur, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        diff = prev - cur
        rel = diff / np.abs(prev)
    fallback = np.sign(diff)
    rel = np.where(np.isfinite(rel), rel, fallback)
    rel = np.where(cur == prev, 0.0, rel)
    return np.where(np.isnan(cur), np.nan, rel)


def update_age_pheromone(prev_values: np.ndarray, new_values: np.ndarray, age: np.ndarray,
                         pheromone: np.ndarray, age_min: int, age_max: int,
                         pheromone_min: float,
                         pheromone_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Section 3.3 age and pheromone of ants that searched.

    ``new_values`` are the candidates' values S_i, ``prev_values`` the ants'
    values before the move S_{i-1}. Age: +1 if S_i < S_{i-1}, -1 if
    S_i > S_{i-1}, unchanged if equal; clipped to [age_min, age_max].
    Pheromone: P + (S_{i-1} - S_i) / |S_{i-1}| (see :func:`relative_improvement`),
    clipped to [pheromone_min, pheromone_max]. A NaN value leaves both unchanged.
    """
    prev_values = np.asarray(prev_values, dtype=float)
    new_values = np.asarray(new_values, dtype=float)
    age = np.asarray(age)
    pheromone = np.asarray(pheromone, dtype=float)
    failed = np.isnan(new_values)
    delta_age = np.where(new_values < prev_values, 1, np.where(new_values > prev_values, -1, 0))
    new_age = np.clip(age + delta_age, age_min, age_max).astype(int)
    rel = relative_improvement(prev_values, new_values)
    new_pher = np.clip(pheromone + np.where(failed, 0.0, rel), pheromone_min, pheromone_max)
    new_age = np.where(failed, age, new_age)
    new_pher = np.where(failed, pheromone, new_pher)
    return new_age, new_pher
