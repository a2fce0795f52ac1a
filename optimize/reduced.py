"""The certified global optimum D* of the balancer problem, through its reduced (convex) form.

Why the problem is convex
-------------------------
With the speed fixed, the model is linear and depends on the design only through the five
coefficients ``c = (1, a0, b0, a1, b1)`` (:func:`fmu_src.forces.balancer_coefficients`):
``a0 + i b0 = S0 = sum_j w_j`` [kg] and ``a1 + i b1 = S1 = sum_j z_j w_j`` [kg m] with the
complex balancer phasors ``w_j = m_j e^{i Delta_j}`` and the balancer stations ``z_j``. The
quantity of every peak output (mount deflection ``u``, dynamic deflection ``u - u_static``,
dynamic force ``k (u - u_static) + c u'``) at every solver grid point of the evaluated cycle is
``U_p c`` (``U_p`` a 3 x 5 real matrix: the model's five-column response basis,
:func:`fmu_src.simulation.response_basis`), so the objective is

    D(c) = max_p || U_p c ||_2        (p = (speed, grid point, mount))

a maximum of norms of affine functions: convex in ``s = (a0, b0, a1, b1)``. Over a set of speeds
(a robust design: the worst speed) the points of every speed are stacked; it is still a maximum
of norms of affine functions of the same ``s``. The designs reachable
with ``m_j in [0, 1]`` are exactly ``|w_j| <= 1`` (any complex ``w_j`` with ``|w_j| <= 1`` is
``m_j e^{i Delta_j}`` with ``m_j = |w_j|``), a product of discs, and ``s`` is a linear image of
``w``: in the Cartesian balancer coordinates ``w`` (eight reals) the problem

    min_w  max_p || g_p + G_p w ||      s.t.  |w_j| <= 1,  j = 1..4

is a convex second-order-cone program. Every local minimum is global, its optimal value ``D*``
is unique, and so is (up to a flat set) the optimal ``c*``; the optimal designs ``(m, Delta)``
are far from unique (any ``w`` with the same ``S0, S1``: a 4-dimensional family when ``c*`` is
interior).

Evidence computed here (:func:`solve_reference`)
-----------------------------------------------
1. Local solves: the epigraph form ``min tau s.t. ||g_p + G_p w||^2 <= tau, |w_j|^2 <= 1``
   with SLSQP from many random designs; their optimal values must agree to a stated tolerance.
2. A Lagrangian-dual lower bound that does not trust the solver: for any weights
   ``lambda_p >= 0``, ``sum lambda_p = 1`` and unit vectors ``u_p``,
   ``L = sum_p lambda_p u_p . g_p - sum_j || (sum_p lambda_p G_p^T u_p)_j ||_2 <= D*``
   (weak duality: ``max_p ||r_p(w)|| >= sum_p lambda_p u_p . r_p(w)`` for every ``w``, and the
   minimum of the right side over ``|w_j| <= 1`` is ``L``, since ``(.)_j``, the pair of components
   of ``w_j``, has the Euclidean norm as support function over the unit disc). ``lambda`` is
   taken from SLSQP's KKT multipliers; ``L`` is then evaluated exactly, so ``D(w_best) - L``
   bounds the distance to the global optimum.
3. Grid checks without derivatives: a dense grid of the reduced space ``s`` (the bounding box of
   the feasible set), each grid point checked for feasibility (is there ``w`` with
   ``|w_j| <= 1`` giving that ``s``?), must hold no feasible point below ``D*``; and grids on
   shrinking boxes around ``s*`` (``s*`` itself left out) must lie above ``D*`` (for a convex
   function, being lowest inside a closed surface means being the global minimum).

The reduced model is built from the same simulation the FMU runs, over the same grid points the
FMU's running peak covers (:func:`fmu_src.simulation.response_basis`), and is checked against
the full simulation (:func:`fmu_src.simulation.peak_outputs`) on random designs when it is built.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from fmu_src import parameters as P
from fmu_src.forces import N_COLUMNS, design_coefficients
from fmu_src.model import model_for
from fmu_src.simulation import PEAK_OUTPUTS, cycle_duration, peak_outputs, response_basis

from .designs import group_names, groups_of
from .fmu.description import DEFAULT_OBJECTIVE
from .io import jsonable

__all__ = ["ReducedProblem", "Reference", "reduced_problem", "solve_reference", "design_values", "group_names",
           "groups_of", "LOCAL_AGREEMENT_RTOL", "SELF_CHECK_RTOL"]

def design_values(design, groups: Sequence[str] = P.DEFAULT_DESIGN_GROUPS) -> dict[str, float]:
    """A design vector (the design parameters of ``groups``, each group in its table order) as
    parameter values."""
    return dict(zip(group_names(groups), (float(v) for v in design), strict=True))


# the local solves' optimal values must agree to this (relative): a check that the problem is as
# convex as it should be, ten times tighter than the certificate itself (DUAL_GAP_RTOL); at a flat
# "no balancer" corner SLSQP's solves end up to ~2e-9 apart (in-line four, crank group, gas off)
LOCAL_AGREEMENT_RTOL = 1e-8
SELF_CHECK_RTOL = 1e-10       # reduced model vs the full simulation on random designs
DUAL_GAP_RTOL = 1e-7          # certified bound: (D(w) - dual lower bound) / D(w) must be below this
ACTIVE_BANDS = (1e-6, 1e-4, 1e-3)  # relative bands below D(w) whose points the dual weights are polished over

# Where each group's coefficients sit among the nine forcing columns (fmu_src.forces), and how
# many complex phasors it has: the crank group's four discs give S0 = sum w_j, S1 = sum z_j w_j
# (columns a0, b0, a1, b1); the shafts' two phasors v_j = U_j e^{i psi_j} are their own
# coefficients (c_j, d_j).
_GROUP_COLUMNS = {P.CRANK_GROUP: (1, 2, 3, 4), P.LANCHESTER_GROUP: (5, 6, 7, 8)}
_GROUP_PHASORS = {P.CRANK_GROUP: 4, P.LANCHESTER_GROUP: 2}


@dataclass
class ReducedProblem:
    """``D(s) = max_p ||g_p + H_p s||`` with ``s`` the groups' coefficients (crank: (a0, b0, a1,
    b1); shafts: (c1, d1, c2, d2)), and its w-space form: ``w`` the groups' K complex phasors as
    2K reals (x_1..x_K, y_1..y_K), each within its disc ``|w_k| <= radius_k``."""

    offset: np.ndarray        # (P, 3) quantity without the groups' forcing g_p [unit of the objective: m or N]
    matrix: np.ndarray        # (P, 3, n_s) quantity per unit coefficient H_p
    stations: np.ndarray      # (4,) balancer stations z_j [m]
    speeds: tuple[float, ...]   # [rad/s]
    horizons: tuple[float, ...]  # simulated time at each speed [s]
    point_speed: np.ndarray   # (P,) index into speeds of each point
    objective: str = DEFAULT_OBJECTIVE
    values: dict = field(default_factory=dict)  # the model parameters (omega excluded)
    groups: tuple[str, ...] = P.DEFAULT_DESIGN_GROUPS

    @property
    def grid_points(self) -> list[int]:
        """Solver grid points in the peak window, per speed."""
        return (np.bincount(self.point_speed, minlength=len(self.speeds)) // 3).tolist()

    @property
    def omega(self) -> float:
        """The speed of a single-speed problem [rad/s]."""
        if len(self.speeds) != 1:
            raise ValueError(f"a problem over {len(self.speeds)} speeds has no single omega")
        return self.speeds[0]

    @property
    def names(self) -> tuple[str, ...]:
        return group_names(self.groups)

    @property
    def radii(self) -> np.ndarray:
        """(K,) the largest modulus of each phasor: the table's upper bound of its magnitude."""
        magnitudes = [name for g in self.names_by_group() for name in g[:len(g) // 2]]
        return np.array([P.SPECS[name].maximum for name in magnitudes], dtype=float)

    def names_by_group(self) -> list[tuple[str, ...]]:
        return [P.DESIGN_GROUPS[g] for g in P.DESIGN_GROUPS if g in self.groups]

    @property
    def complex_map(self) -> np.ndarray:
        """(n_s / 2, K) real A with the complex coefficients C = A w (s = Re C_1, Im C_1, ...)."""
        blocks = []
        for group in (g for g in P.DESIGN_GROUPS if g in self.groups):
            if group == P.CRANK_GROUP:
                blocks.append(np.vstack([np.ones(4), self.stations]))
            else:
                blocks.append(np.eye(_GROUP_PHASORS[group]))
        rows, cols = sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)
        a = np.zeros((rows, cols))
        r = c = 0
        for b in blocks:
            a[r:r + b.shape[0], c:c + b.shape[1]] = b
            r, c = r + b.shape[0], c + b.shape[1]
        return a

    @property
    def phasors(self) -> int:
        return self.complex_map.shape[1]

    def peak_per_speed(self, s) -> np.ndarray:
        """(S,) the objective at each speed for one s (n_s,)."""
        s = np.asarray(s, dtype=float)
        r = self.offset + self.matrix @ s
        norms = np.sqrt(np.einsum("pa,pa->p", r, r))
        out = np.full(len(self.speeds), -np.inf)
        np.maximum.at(out, self.point_speed, norms)
        return out

    def simulate(self, design) -> float:
        """The objective of a design through the full in-process simulation (independent of the
        reduced form): the largest over the speeds of the peak output."""
        values = {**self.values, **design_values(design, self.groups)}
        return max(peak_outputs(values, omega=w, horizon=h)[self.objective]
                   for w, h in zip(self.speeds, self.horizons))

    @property
    def to_s(self) -> np.ndarray:
        """(n_s, 2K) map from w = (x1..xK, y1..yK) (w_k = x_k + i y_k) to s."""
        a = self.complex_map
        k = a.shape[1]
        t = np.zeros((2 * a.shape[0], 2 * k))
        t[0::2, :k] = a
        t[1::2, k:] = a
        return t

    def peak(self, s) -> np.ndarray | float:
        """D for one s (n_s,) or many (N, n_s), vectorised in chunks."""
        s = np.asarray(s, dtype=float)
        single = s.ndim == 1
        s = np.atleast_2d(s)
        flat_g = self.offset.reshape(-1)            # (3P,)
        flat_h = self.matrix.reshape(-1, self.matrix.shape[-1])  # (3P, n_s)
        out = np.empty(len(s))
        chunk = max(1, 2_000_000 // flat_g.size)
        for start in range(0, len(s), chunk):
            r = flat_g[:, None] + flat_h @ s[start:start + chunk].T   # (3P, k)
            r = r.reshape(-1, 3, r.shape[-1])
            out[start:start + chunk] = np.sqrt(np.einsum("pak,pak->pk", r, r).max(axis=0))
        return float(out[0]) if single else out

    def s_of_design(self, design) -> np.ndarray:
        return self.to_s @ self.w_of_design(design)

    def peak_of_design(self, design) -> float:
        return self.peak(self.s_of_design(design))

    def _split(self, design) -> list[tuple[np.ndarray, np.ndarray]]:
        """(magnitudes, angles [deg]) of each group of a design vector."""
        design = np.asarray(design, dtype=float)
        out, at = [], 0
        for names in self.names_by_group():
            half = len(names) // 2
            out.append((design[at:at + half], design[at + half:at + 2 * half]))
            at += 2 * half
        if at != design.size:
            raise ValueError(f"a design of the groups {list(self.groups)} has {at} values, not {design.size}")
        return out

    def w_of_design(self, design) -> np.ndarray:
        parts = self._split(design)
        magnitude = np.concatenate([m for m, _ in parts])
        angle = np.radians(np.concatenate([a for _, a in parts]))
        return np.concatenate([magnitude * np.cos(angle), magnitude * np.sin(angle)])

    def design_of_w(self, w) -> np.ndarray:
        """(magnitudes, angles) per group of Cartesian phasor coordinates; magnitudes clipped to
        their discs."""
        w = np.asarray(w, dtype=float)
        k = self.phasors
        x, y = w[:k], w[k:]
        magnitudes = np.minimum(np.hypot(x, y), self.radii)
        angles = np.mod(np.degrees(np.arctan2(y, x)), 360.0)
        angles = np.where(angles >= 360.0, 0.0, angles)
        out, at = [], 0
        for names in self.names_by_group():
            half = len(names) // 2
            out += [magnitudes[at:at + half], angles[at:at + half]]
            at += half
        return np.concatenate(out)

    def random_design(self, rng) -> np.ndarray:
        """A design drawn uniformly from the box (magnitudes in [0, radius], angles in [0, 360))."""
        out, at = [], 0
        radii = self.radii
        for names in self.names_by_group():
            half = len(names) // 2
            out += [radii[at:at + half] * rng.random(half), 360.0 * rng.random(half)]
            at += half
        return np.concatenate(out)

    def min_norm_w(self, s) -> np.ndarray:
        """The least-squares w (real 2K-vector) with the coefficients s."""
        m = self.complex_map
        pinv = m.T @ np.linalg.inv(m @ m.T)          # (K, n_s / 2)
        s = np.asarray(s, dtype=float)
        return np.concatenate([pinv @ s[0::2], pinv @ s[1::2]])


def reduced_problem(fixed: Mapping[str, Any] | None = None, horizon: float | Sequence[float] | None = None,
                    check_designs: int = 8, seed: int = 12345, objective: str = DEFAULT_OBJECTIVE,
                    speeds: Sequence[float] | None = None,
                    groups: Sequence[str] = P.DEFAULT_DESIGN_GROUPS) -> ReducedProblem:
    """The reduced model of ``objective`` for the FMU's settings ``fixed`` (``--set`` values;
    ``omega`` = the start speed), worst case over ``speeds`` [rad/s] (default: the start speed),
    with the design variables of ``groups`` free (the other design variables keep their values
    in ``fixed``, or their defaults).

    At each speed the grid points are those the FMU's peak covers for one ``fmi2DoStep`` over
    ``horizon`` (one value for every speed, or one per speed; default one 720 deg cycle at each
    speed) from t = 0; the result is checked against
    the full simulation on ``check_designs`` random designs (``ValueError`` if any differs by more
    than SELF_CHECK_RTOL).
    """
    if objective not in PEAK_OUTPUTS:
        raise ValueError(f"{objective!r} is not a peak output; allowed: {', '.join(PEAK_OUTPUTS)}")
    free = set(group_names(groups))
    groups = tuple(g for g in P.DESIGN_GROUPS if g in groups)
    fixed = dict(fixed or {})
    start_speed = float(fixed.pop("omega", P.OMEGA_START))
    if speeds is not None and len(speeds) == 0:
        raise ValueError("speeds: at least one speed is needed")
    speeds = tuple(float(w) for w in (speeds if speeds is not None else [start_speed]))
    if not all(math.isfinite(w) and w > 0.0 for w in speeds):
        raise ValueError(f"speeds {list(speeds)}: every speed must be finite and > 0 rad/s (a steady-state cycle)")
    values = {k: v for k, v in fixed.items() if k not in free}
    if horizon is None:
        horizons = tuple(cycle_duration(w) for w in speeds)
    elif np.ndim(horizon) == 0:
        horizons = (float(horizon),) * len(speeds)
    else:
        horizons = tuple(float(h) for h in horizon)
        if len(horizons) != len(speeds):
            raise ValueError(f"{len(horizons)} horizons for {len(speeds)} speeds")
    bases = [response_basis(values, objective, omega=w, horizon=h) for w, h in zip(speeds, horizons)]
    # (9, mount, axis, point) -> (point, mount) rows of (axis, column), speed after speed
    u = np.concatenate([b.transpose(3, 1, 2, 0).reshape(-1, 3, N_COLUMNS) for b in bases])
    point_speed = np.concatenate([np.full(3 * b.shape[-1], k) for k, b in enumerate(bases)])
    model = model_for(values)
    # the design variables not optimised enter the offset with their fixed coefficients
    held = _held_coefficients(values, model.balancer_z)
    free_columns = [c for g in groups for c in _GROUP_COLUMNS[g]]
    for g in groups:
        held[list(_GROUP_COLUMNS[g])] = 0.0
    problem = ReducedProblem(offset=np.ascontiguousarray(u @ held), matrix=np.ascontiguousarray(u[:, :, free_columns]),
                             stations=np.array(model.balancer_z, dtype=float), speeds=speeds,
                             horizons=horizons, point_speed=point_speed, objective=objective, values=values,
                             groups=groups)
    rng = np.random.default_rng(seed)
    for _ in range(check_designs):
        design = problem.random_design(rng)
        full = problem.simulate(design)
        reduced = problem.peak_of_design(design)
        if not abs(full - reduced) <= SELF_CHECK_RTOL * full:
            raise ValueError(f"reduced model disagrees with the simulation: {reduced!r} vs {full!r} "
                             f"for design {design.tolist()}")
    return problem


def _held_coefficients(values: Mapping[str, Any], stations) -> np.ndarray:
    """The nine forcing coefficients of the design values in ``values`` (defaults elsewhere)."""
    v = {name: values.get(name, P.DEFAULTS[name]) for name in P.DESIGN_PARAMETERS}
    return design_coefficients([v[f"balancer_mass_{j}"] for j in range(1, 5)],
                               [v[f"balancer_lead_angle_{j}"] for j in range(1, 5)], stations,
                               [v[f"lanchester_unbalance_{j}"] for j in (1, 2)],
                               [v[f"lanchester_phase_{j}"] for j in (1, 2)])


# -- local solves ----------------------------------------------------------------------------------
@dataclass
class LocalSolve:
    start: np.ndarray     # the starting w
    w: np.ndarray         # the (feasible) solution
    value: float          # D at w [m]
    multipliers: np.ndarray | None
    status: int
    iterations: int


RESTARTS = 4  # SLSQP runs per local solve at most (see _continued)


def _epigraph_solve(problem: ReducedProblem, w0: np.ndarray, scale: float, block: int = 64) -> LocalSolve:
    """SLSQP on min tau s.t. ||g_p + G_p w||^2 <= tau, |w_k|^2 <= radius_k^2 (deflections scaled
    by 1/scale, phasors by 1/radius, so that every disc is the unit disc).

    Solved by constraint generation: SLSQP on the ``block`` largest peaks at the start, then the
    largest violated peaks are added until the solution satisfies every peak constraint. The
    last subproblem is a relaxation of the full one whose solution is feasible for the full
    one, so it is the full problem's solution (no approximation).
    """
    to_s = problem.to_s
    k = problem.phasors
    radii = np.concatenate([problem.radii, problem.radii])                 # (2K,)
    g_all = problem.offset / scale                                       # (P, 3)
    gw_all = np.einsum("pak,kw->paw", problem.matrix, to_s) * radii / scale  # (P, 3, 2K), unit discs
    idx = np.arange(k)
    n = 2 * k

    def squared(w, g, gw):
        r = g + gw @ w
        return np.einsum("pa,pa->p", r, r)

    def discs(x):
        return 1.0 - x[:k] ** 2 - x[k:n] ** 2

    def discs_jac(x):
        jac = np.zeros((k, n + 1))
        jac[idx, idx] = -2.0 * x[:k]
        jac[idx, k + idx] = -2.0 * x[k:n]
        return jac

    objective_grad = np.zeros(n + 1)
    objective_grad[n] = 1.0
    x0 = w0 / radii
    active = np.argsort(squared(x0, g_all, gw_all))[-block:]
    x = np.concatenate([x0, [float(squared(x0, g_all, gw_all).max())]])
    iterations = 0
    for _ in range(100):
        g, gw = g_all[active], gw_all[active]

        def peaks(x, g=g, gw=gw):
            return x[n] - squared(x[:n], g, gw)

        def peaks_jac(x, g=g, gw=gw):
            r = g + gw @ x[:n]
            jac = np.empty((len(g), n + 1))
            jac[:, :n] = -2.0 * np.einsum("pa,paw->pw", r, gw)
            jac[:, n] = 1.0
            return jac

        x[n] = max(x[n], float(squared(x[:n], g, gw).max()))
        result = minimize(lambda x: x[n], x, jac=lambda x: objective_grad, method="SLSQP",
                          constraints=[{"type": "ineq", "fun": peaks, "jac": peaks_jac},
                                       {"type": "ineq", "fun": discs, "jac": discs_jac}],
                          options={"maxiter": 1000, "ftol": 1e-15})
        iterations += int(result.nit)
        x = result.x.copy()
        all_squared = squared(x[:n], g_all, gw_all)
        violated = np.setdiff1d(np.flatnonzero(all_squared > x[n] * (1.0 + 1e-13)), active)
        if violated.size == 0:
            break
        worst = violated[np.argsort(all_squared[violated])[-block:]]
        active = np.concatenate([active, worst])
    w = x[:n].copy()
    # SLSQP may end a hair outside a disc: pull back onto it, so the solution is feasible
    modulus = np.hypot(w[:k], w[k:])
    shrink = np.where(modulus > 1.0, 1.0 / np.maximum(modulus, 1e-300), 1.0)
    w[:k] *= shrink
    w[k:] *= shrink
    w *= radii
    weights = np.zeros(len(g_all))
    multipliers = getattr(result, "multipliers", None)
    if multipliers is not None and np.size(multipliers) >= active.size:
        weights[active] = np.clip(np.asarray(multipliers)[:active.size], 0.0, None)
    return LocalSolve(w0, w, problem.peak(to_s @ w), weights, int(result.status), iterations)


def _continued(problem: ReducedProblem, solve: LocalSolve, scale: float, target: float) -> LocalSolve:
    """The local solve ``solve`` continued: SLSQP restarted from its own solution while it stays
    above ``target`` (the lowest value of the other solves, up to LOCAL_AGREEMENT_RTOL) and the
    restart lowers it.

    A start far from the optimum (a heavy balancer on an engine whose optimum is no balancer: D
    at the start many times D*) leaves SLSQP's quasi-Newton model scaled for the start, and it
    can stop with "success" well above D*; a fresh run from that point, with a model built
    there, goes on. Only solves that disagree are continued, each from its own point, so each
    local solve still starts from its own random design."""
    start, iterations = solve.start, solve.iterations
    for _ in range(RESTARTS - 1):
        if solve.value <= target * (1.0 + LOCAL_AGREEMENT_RTOL):
            break
        again = _epigraph_solve(problem, solve.w, scale)
        iterations += again.iterations
        if not again.value < solve.value * (1.0 - 1e-12):
            break
        solve = again
    return LocalSolve(start, solve.w, solve.value, solve.multipliers, solve.status, iterations)


def dual_lower_bound(problem: ReducedProblem, w: np.ndarray, weights: np.ndarray) -> float:
    """The Lagrangian-dual bound L(lambda, u) <= D* with u_p = r_p(w)/||r_p(w)|| (see module doc).

    Valid for any non-negative ``weights`` (normalised here to sum 1) whatever ``w``: only the
    choice of the directions u_p uses w. Exact up to floating-point rounding.
    """
    weights = np.clip(np.asarray(weights, dtype=float), 0.0, None)
    if not weights.sum() > 0:
        return -math.inf
    lam = weights / weights.sum()
    gw = np.einsum("pak,kw->paw", problem.matrix, problem.to_s)   # (P, 3, 2K)
    r = problem.offset + gw @ w
    norm = np.sqrt(np.einsum("pa,pa->p", r, r))
    keep = lam > 0
    u = r[keep] / norm[keep, None]
    y = lam[keep, None] * u                                       # (k, 3), sum ||y_p|| = 1
    linear = float(np.einsum("pa,pa->", y, problem.offset[keep]))
    a = np.einsum("pa,paw->w", y, gw[keep])                       # sum_p G_p^T y_p, (2K,)
    k = problem.phasors
    # the support function of the disc of radius R_k is R_k times the Euclidean norm
    return linear - float((problem.radii * np.hypot(a[:k], a[k:])).sum())


def _multiplier_weights(problem: ReducedProblem, solve: LocalSolve) -> np.ndarray:
    """Dual weights lambda_p ~ mu_p ||r_p|| from SLSQP's multipliers of the peak constraints."""
    n_p = len(problem.offset)
    if solve.multipliers is not None and solve.multipliers.size >= n_p:
        mu = np.clip(solve.multipliers[:n_p], 0.0, None)
        if mu.sum() > 0:
            r = problem.offset + np.einsum("pak,kw->paw", problem.matrix, problem.to_s) @ solve.w
            return mu * np.sqrt(np.einsum("pa,pa->p", r, r))
    return np.zeros(n_p)


def _polish_dual(problem: ReducedProblem, w: np.ndarray, weights: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Raise the dual bound over the weights of the active points (any weights stay valid)."""
    support = np.flatnonzero(active)
    if support.size == 0:
        return weights
    start = weights[support] if weights[support].sum() > 0 else np.ones(support.size)
    start = start / start.sum()

    def negative(lam):
        full = np.zeros_like(weights)
        full[support] = np.clip(lam, 0.0, None)
        return -dual_lower_bound(problem, w, full) / problem.peak(problem.to_s @ w)

    result = minimize(negative, start, method="SLSQP", bounds=[(0.0, 1.0)] * support.size,
                      constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1.0}],
                      options={"maxiter": 200, "ftol": 1e-16})
    polished = np.zeros_like(weights)
    polished[support] = np.clip(result.x, 0.0, None)
    if dual_lower_bound(problem, w, polished) > dual_lower_bound(problem, w, weights):
        return polished
    return weights


# -- feasibility in the reduced space ---------------------------------------------------------------
def _directions(problem: ReducedProblem, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions d (count, n_s) in s-space and their support values over the feasible set,
    h(d) = max <d, T w> over the discs = sum_k R_k |(T^T d)_k| (crank: sum_j |d0 + z_j d1|)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, problem.to_s.shape[0]))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = d @ problem.to_s
    k = problem.phasors
    return d, (problem.radii[None, :] * np.hypot(a[:, :k], a[:, k:])).sum(axis=1)


def feasible_exact(problem: ReducedProblem, s: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """Is there w with |w_k| <= radius_k and coefficients s? Returns (feasible, min max_k
    |w_k| / radius_k, that w).

    Solves the small convex problem min_v max_k |w0 + N v|_k / R_k over the null space N of the
    map w -> s (w0 the least-norm solution), in epigraph form with SLSQP.
    """
    w0 = problem.min_norm_w(s)
    k = problem.phasors
    radii = problem.radii
    m = problem.complex_map
    null = np.linalg.svd(m)[2][m.shape[0]:].T      # (K, K - rank) real null space
    if null.shape[1] == 0 or (np.hypot(w0[:k], w0[k:]) / radii).max() <= 1.0:
        worst = float((np.hypot(w0[:k], w0[k:]) / radii).max())
        return worst <= 1.0 + 1e-9, worst, w0
    dim = null.shape[1]

    def w_of(v):
        return np.concatenate([w0[:k] + null @ v[:dim], w0[k:] + null @ v[dim:2 * dim]])

    def cons(x):
        w = w_of(x[:2 * dim])
        return x[2 * dim] - (w[:k] ** 2 + w[k:] ** 2) / radii ** 2

    x0 = np.concatenate([np.zeros(2 * dim), [float(((w0[:k] ** 2 + w0[k:] ** 2) / radii ** 2).max())]])
    result = minimize(lambda x: x[2 * dim], x0, method="SLSQP", constraints=[{"type": "ineq", "fun": cons}],
                      options={"maxiter": 500, "ftol": 1e-14})
    w = w_of(result.x[:2 * dim])
    worst = float((np.hypot(w[:k], w[k:]) / radii).max())
    return worst <= 1.0 + 1e-9, worst, w


GRID_POINTS_LIMIT = 15 ** 4  # the crank group's global grid; more coefficients get fewer points per axis


def _points_per_axis(requested: int, dimensions: int) -> int:
    """Points per axis within GRID_POINTS_LIMIT, odd (so that the box centre is on the grid), >= 3."""
    points = min(requested, int(math.floor(GRID_POINTS_LIMIT ** (1.0 / dimensions) + 1e-9)))
    return max(3, points - (1 - points % 2))


def grid_search(problem: ReducedProblem, s_star: np.ndarray, d_star: float, points_per_axis: int = 15,
                local_points: int = 9, local_radii=(1e-1, 1e-2, 1e-3, 1e-4), directions: int = 1024,
                seed: int = 0) -> dict:
    """Derivative-free checks of a candidate optimum ``s_star`` (value ``d_star``) on grids.

    Global: a grid of ``points_per_axis`` points per axis of s (at most GRID_POINTS_LIMIT
    points: fewer per axis for more coefficients) over the box that contains the feasible set
    (crank: |a0|, |b0| <= 4 kg, |a1|, |b1| <= sum |z_j|; a shaft: |c_j|, |d_j| <= U_max). Grid
    points with a separating direction (``<d, s> > h(d)`` for a sampled d: a certificate of
    infeasibility) are dropped; every remaining point with D below ``d_star`` is checked with
    :func:`feasible_exact` (it must be infeasible), and the best feasible grid point is reported.

    Local: grids of ``local_points`` per axis (within the same limit) over boxes of half-width
    ``radius`` x the box's
    half-widths around ``s_star``: no grid point may have D below ``d_star``. For a convex D this
    is the discrete form of the shell argument (if D >= D(s*) on a closed surface around s*,
    s* is a global minimiser: a lower point outside would make the segment to it cross the
    surface below D(s*)).
    """
    half = np.abs(problem.to_s) @ np.concatenate([problem.radii, problem.radii])
    n_s = half.size
    points_per_axis = _points_per_axis(points_per_axis, n_s)
    local_points = _points_per_axis(local_points, n_s)
    d, h = _directions(problem, directions, seed)
    started = time.perf_counter()
    axes = [np.linspace(-w, w, points_per_axis) for w in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_s)
    separated = (grid @ d.T > h[None, :] * (1.0 + 1e-12)).any(axis=1)
    candidates = grid[~separated]
    values = problem.peak(candidates)
    below = np.flatnonzero(values < d_star)
    below_feasible = [candidates[i].tolist() for i in below if feasible_exact(problem, candidates[i])[0]]
    best_value, best_s, checks = math.inf, None, 0
    for i in np.argsort(values, kind="stable"):
        if values[i] < d_star:
            continue  # shown infeasible above (else it is in below_feasible)
        checks += 1
        if feasible_exact(problem, candidates[i])[0]:
            best_value, best_s = float(values[i]), candidates[i].tolist()
            break
    local = []
    offsets = np.stack(np.meshgrid(*[np.linspace(-1.0, 1.0, local_points)] * n_s, indexing="ij"),
                       axis=-1).reshape(-1, n_s)
    for radius in local_radii:
        around = np.asarray(s_star) + offsets[np.any(offsets != 0.0, axis=1)] * (radius * half)  # s* left out
        around_values = problem.peak(around)
        local.append({"radius_fraction_of_box": radius, "grid_points": int(len(around)),
                      "min_value": float(around_values.min()),
                      "min_minus_D_star": float(around_values.min() - d_star)})
    return {"points_per_axis": points_per_axis, "grid_points": int(len(grid)),
            "certainly_infeasible": int(separated.sum()), "separating_directions": directions,
            "points_below_D_star_not_separated": int(below.size),
            "points_below_D_star_feasible": below_feasible,
            "best_feasible_value": best_value, "best_feasible_s": best_s,
            "best_feasible_excess_relative": (best_value - d_star) / d_star,
            "feasibility_checks_for_best": checks, "local": local,
            "seconds": time.perf_counter() - started}


# -- the reference optimum --------------------------------------------------------------------------
@dataclass
class Reference:
    value: float                  # D* [unit of the objective: m or N]
    coefficients: np.ndarray      # c* = (1, s*): crank (1, a0, b0, a1, b1); with the shafts also (c1, d1, c2, d2)
    design: np.ndarray            # the groups' design values achieving D* (crank: m1..m4 [kg], Delta1..Delta4 [deg])
    design_value: float           # D of that design through the full in-process simulation [m]
    lower_bound: float            # certified dual lower bound on D* [m]
    local_values: np.ndarray      # optimal value of each local solve [m]
    local_coefficients: np.ndarray  # (starts, n_s) s of each local solve
    grid: dict
    unbalanced: float             # D of the design without balancers (all masses 0)
    seconds: float
    objective: str = DEFAULT_OBJECTIVE
    speeds: tuple[float, ...] = ()
    value_per_speed: np.ndarray | None = None       # the objective of c* at each speed
    unbalanced_per_speed: np.ndarray | None = None  # the objective without balancers at each speed
    groups: tuple[str, ...] = P.DEFAULT_DESIGN_GROUPS

    @property
    def certified_gap(self) -> float:
        """Upper bound on (D of the reported design) - (true global optimum) [m]."""
        return self.value - self.lower_bound

    def to_dict(self) -> dict:
        spread = float(self.local_values.max() - self.local_values.min())
        c_spread = np.abs(self.local_coefficients - self.coefficients[1:]).max(axis=0)
        return {
            "objective": self.objective,
            "speeds_rad_s": list(self.speeds),
            "D_star": self.value,
            "D_star_per_speed": None if self.value_per_speed is None else self.value_per_speed.tolist(),
            "unbalanced_per_speed": None if self.unbalanced_per_speed is None else self.unbalanced_per_speed.tolist(),
            "D_star_lower_bound": self.lower_bound,
            "certified_gap": self.certified_gap,
            "certified_gap_relative": self.certified_gap / self.value,
            "design_space": list(self.groups),
            "coefficients": dict(zip(_coefficient_names(self.groups), self.coefficients[1:].tolist())),
            "design": _design_record(self.design, self.groups),
            "design_value_simulation": self.design_value,
            "unbalanced": self.unbalanced,
            "reduction_vs_unbalanced_percent": 100.0 * (1.0 - self.value / self.unbalanced),
            "local_solves": {"starts": int(self.local_values.size),
                             "min": float(self.local_values.min()), "max": float(self.local_values.max()),
                             "spread": spread, "relative_spread": spread / self.value,
                             "agreement_tolerance_relative": LOCAL_AGREEMENT_RTOL,
                             "coefficient_max_abs_deviation": c_spread.tolist()},
            "grid_search": jsonable(self.grid),
            "argument": ("convex: D (the worst over the speeds of the peak output) is a maximum of norms of "
                         "affine functions of the Cartesian balancer coordinates w_j = m_j e^{i Delta_j}, over "
                         "the convex set |w_j| <= 1; every local minimum is global"),
            "seconds": self.seconds,
        }


def _coefficient_names(groups) -> list[str]:
    names = {P.CRANK_GROUP: ["a0_kg", "b0_kg", "a1_kg_m", "b1_kg_m"],
             P.LANCHESTER_GROUP: ["c1_kg_m", "d1_kg_m", "c2_kg_m", "d2_kg_m"]}
    return [name for group in P.DESIGN_GROUPS if group in groups for name in names[group]]


def _design_record(design, groups) -> dict[str, list[float]]:
    """``balancer_mass``: [...], ``balancer_lead_angle``: [...], ... (as results.json records designs)."""
    record: dict[str, list[float]] = {}
    for name, value in zip(group_names(groups), np.asarray(design, dtype=float).tolist(), strict=True):
        record.setdefault(name.rsplit("_", 1)[0], []).append(value)
    return record


def solve_reference(problem: ReducedProblem, starts: int = 50, seed: int = 0, grid: bool = True,
                    grid_options: Mapping[str, Any] | None = None) -> Reference:
    """D* with its evidence; raises RuntimeError if the pieces of evidence disagree."""
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    n_s = problem.to_s.shape[0]
    unbalanced = problem.peak(np.zeros(n_s))
    scale = unbalanced
    to_s = problem.to_s
    solves = []
    for _ in range(starts):
        design = problem.random_design(rng)
        solves.append(_epigraph_solve(problem, problem.w_of_design(design), scale))
    lowest = min(s.value for s in solves)
    solves = [_continued(problem, s, scale, lowest) for s in solves]
    values = np.array([s.value for s in solves])
    best = solves[int(np.argmin(values))]
    spread = values.max() - values.min()
    if not spread <= LOCAL_AGREEMENT_RTOL * values.min():
        raise RuntimeError(f"the {starts} local solves disagree: D from {values.min()!r} to {values.max()!r} m "
                           f"(a convex problem should give one value)")
    s_star = to_s @ best.w
    d_star = problem.peak(s_star)
    # certified lower bound from the multipliers, polished over the active points. Any weights and
    # directions give a valid bound, so every local solve's multipliers are tried and the highest
    # bound kept (at a flat "no balancer" optimum one solve's last multipliers may be poor).
    lower, weights = -math.inf, np.zeros(len(problem.offset))
    for solve in solves:
        solve_weights = _multiplier_weights(problem, solve)
        bound = dual_lower_bound(problem, solve.w, solve_weights)
        if bound > lower:
            lower, weights = bound, solve_weights
    r = problem.offset + np.einsum("pak,kw->paw", problem.matrix, to_s) @ best.w
    norms = np.sqrt(np.einsum("pa,pa->p", r, r))
    # multipliers not good enough: optimise them over the points within a band below D(w), wider
    # if need be (at the "no balancer" optimum of an engine the peak is flat over many points)
    for band in ACTIVE_BANDS:
        if d_star - lower <= DUAL_GAP_RTOL * d_star:
            break
        polished = _polish_dual(problem, best.w, weights, norms >= d_star * (1.0 - band))
        lower = max(lower, dual_lower_bound(problem, best.w, polished))
    if not (lower <= d_star * (1.0 + 1e-12) and d_star - lower <= DUAL_GAP_RTOL * d_star):
        raise RuntimeError(f"dual bound {lower!r} does not certify D = {d_star!r} m "
                           f"(gap {(d_star - lower) / d_star:.3g} relative)")
    # a design with every mass in [0, 1]: the least-norm phasors if they fit, else the solver's
    feasible, _, w_design = feasible_exact(problem, s_star)
    if not feasible:
        w_design = best.w
    design = problem.design_of_w(w_design)
    design_value = problem.simulate(design)
    if not abs(design_value - d_star) <= 1e-9 * d_star:
        raise RuntimeError(f"the optimal design gives {design_value!r} in the simulation, not D* = {d_star!r}")
    grid_result = {}
    if grid:
        grid_result = grid_search(problem, s_star, d_star, **dict(grid_options or {}))
        lowest = min([grid_result["best_feasible_value"]] + [g["min_value"] for g in grid_result["local"]])
        if grid_result["points_below_D_star_feasible"] or not lowest >= d_star * (1.0 - 1e-12):
            raise RuntimeError(f"grid search found a feasible point below D* = {d_star!r} m")
    coefficients = np.concatenate([[1.0], s_star])
    return Reference(d_star, coefficients, design, design_value, lower, values,
                     np.array([to_s @ s.w for s in solves]), grid_result, unbalanced,
                     time.perf_counter() - started, problem.objective, problem.speeds,
                     problem.peak_per_speed(s_star), problem.peak_per_speed(np.zeros(n_s)), problem.groups)


def certified_reference(fixed: Mapping[str, Any], horizons: Sequence[float], objective: str,
                        speeds: Sequence[float] | None, names: Sequence[str], starts: int):
    """The certified optimum of a study's settings (``fixed`` without the speed, the horizon of
    each speed, the objective, the speeds or None, the design variables' names): the Reference
    of solve_reference under one BLAS thread, or the note (a str)
    saying why it cannot be computed."""
    from threadpoolctl import threadpool_limits

    try:
        with threadpool_limits(limits=1, user_api="blas"):
            problem = reduced_problem(dict(fixed), list(horizons), objective=objective, speeds=speeds,
                                      groups=groups_of(names))
            return solve_reference(problem, starts=starts, grid=False)
    except (ValueError, RuntimeError) as error:
        return f"not computed: {error}"
