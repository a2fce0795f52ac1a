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
from fmu_src.forces import balancer_coefficients
from fmu_src.model import model_for
from fmu_src.simulation import PEAK_OUTPUTS, cycle_duration, peak_outputs, response_basis

from .fmu.description import DEFAULT_OBJECTIVE
from .io import jsonable

__all__ = ["ReducedProblem", "Reference", "reduced_problem", "solve_reference", "design_values",
           "LOCAL_AGREEMENT_RTOL", "SELF_CHECK_RTOL"]

def design_values(design) -> dict[str, float]:
    """A design vector (the physics' design parameters in their table order) as parameter values."""
    return dict(zip(P.DESIGN_PARAMETERS, (float(v) for v in design), strict=True))


LOCAL_AGREEMENT_RTOL = 1e-9   # the local solves' optimal values must agree to this (relative)
SELF_CHECK_RTOL = 1e-10       # reduced model vs the full simulation on random designs
DUAL_GAP_RTOL = 1e-7          # certified bound: (D(w) - dual lower bound) / D(w) must be below this


@dataclass
class ReducedProblem:
    """``D(s) = max_p ||g_p + H_p s||`` with ``s = (a0, b0, a1, b1)``, and its w-space form."""

    offset: np.ndarray        # (P, 3) engine-only quantity g_p [unit of the objective: m or N]
    matrix: np.ndarray        # (P, 3, 4) quantity per unit coefficient H_p
    stations: np.ndarray      # (4,) balancer stations z_j [m]
    speeds: tuple[float, ...]   # [rad/s]
    horizons: tuple[float, ...]  # simulated time at each speed [s]
    point_speed: np.ndarray   # (P,) index into speeds of each point
    objective: str = DEFAULT_OBJECTIVE
    values: dict = field(default_factory=dict)  # the model parameters (omega excluded)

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

    def peak_per_speed(self, s) -> np.ndarray:
        """(S,) the objective at each speed for one s (4,)."""
        s = np.asarray(s, dtype=float)
        r = self.offset + self.matrix @ s
        norms = np.sqrt(np.einsum("pa,pa->p", r, r))
        out = np.full(len(self.speeds), -np.inf)
        np.maximum.at(out, self.point_speed, norms)
        return out

    def simulate(self, design) -> float:
        """The objective of a design through the full in-process simulation (independent of the
        reduced form): the largest over the speeds of the peak output."""
        values = {**self.values, **design_values(design)}
        return max(peak_outputs(values, omega=w, horizon=h)[self.objective]
                   for w, h in zip(self.speeds, self.horizons))

    @property
    def to_s(self) -> np.ndarray:
        """(4, 8) map from w = (x1..x4, y1..y4) (w_j = x_j + i y_j) to s = (a0, b0, a1, b1)."""
        t = np.zeros((4, 8))
        t[0, :4] = 1.0
        t[1, 4:] = 1.0
        t[2, :4] = self.stations
        t[3, 4:] = self.stations
        return t

    def peak(self, s) -> np.ndarray | float:
        """D for one s (4,) or many (N, 4), vectorised in chunks."""
        s = np.asarray(s, dtype=float)
        single = s.ndim == 1
        s = np.atleast_2d(s)
        flat_g = self.offset.reshape(-1)            # (3P,)
        flat_h = self.matrix.reshape(-1, 4)         # (3P, 4)
        out = np.empty(len(s))
        chunk = max(1, 2_000_000 // flat_g.size)
        for start in range(0, len(s), chunk):
            r = flat_g[:, None] + flat_h @ s[start:start + chunk].T   # (3P, k)
            r = r.reshape(-1, 3, r.shape[-1])
            out[start:start + chunk] = np.sqrt(np.einsum("pak,pak->pk", r, r).max(axis=0))
        return float(out[0]) if single else out

    def s_of_design(self, design) -> np.ndarray:
        design = np.asarray(design, dtype=float)
        return balancer_coefficients(design[:4], design[4:], self.stations)[1:]

    def peak_of_design(self, design) -> float:
        return self.peak(self.s_of_design(design))

    def w_of_design(self, design) -> np.ndarray:
        design = np.asarray(design, dtype=float)
        angle = np.radians(design[4:])
        return np.concatenate([design[:4] * np.cos(angle), design[:4] * np.sin(angle)])

    @staticmethod
    def design_of_w(w) -> np.ndarray:
        """(m, Delta) of Cartesian balancer coordinates; masses clipped into [0, 1]."""
        w = np.asarray(w, dtype=float)
        x, y = w[:4], w[4:]
        masses = np.minimum(np.hypot(x, y), 1.0)
        angles = np.mod(np.degrees(np.arctan2(y, x)), 360.0)
        angles = np.where(angles >= 360.0, 0.0, angles)
        return np.concatenate([masses, angles])

    def min_norm_w(self, s) -> np.ndarray:
        """The least-squares w (real 8-vector) with the coefficients s."""
        m = np.vstack([np.ones(4), self.stations])
        pinv = m.T @ np.linalg.inv(m @ m.T)          # (4, 2)
        x = pinv @ np.array([s[0], s[2]])
        y = pinv @ np.array([s[1], s[3]])
        return np.concatenate([x, y])


def reduced_problem(fixed: Mapping[str, Any] | None = None, horizon: float | Sequence[float] | None = None,
                    check_designs: int = 8, seed: int = 12345, objective: str = DEFAULT_OBJECTIVE,
                    speeds: Sequence[float] | None = None) -> ReducedProblem:
    """The reduced model of ``objective`` for the FMU's settings ``fixed`` (``--set`` values;
    ``omega`` = the start speed), worst case over ``speeds`` [rad/s] (default: the start speed).

    At each speed the grid points are those the FMU's peak covers for one ``fmi2DoStep`` over
    ``horizon`` (one value for every speed, or one per speed; default one 720 deg cycle at each
    speed) from t = 0; the result is checked against
    the full simulation on ``check_designs`` random designs (``ValueError`` if any differs by more
    than SELF_CHECK_RTOL).
    """
    if objective not in PEAK_OUTPUTS:
        raise ValueError(f"{objective!r} is not a peak output; allowed: {', '.join(PEAK_OUTPUTS)}")
    fixed = dict(fixed or {})
    start_speed = float(fixed.pop("omega", P.OMEGA_START))
    if speeds is not None and len(speeds) == 0:
        raise ValueError("speeds: at least one speed is needed")
    speeds = tuple(float(w) for w in (speeds if speeds is not None else [start_speed]))
    if not all(math.isfinite(w) and w > 0.0 for w in speeds):
        raise ValueError(f"speeds {list(speeds)}: every speed must be finite and > 0 rad/s (a steady-state cycle)")
    values = fixed
    if horizon is None:
        horizons = tuple(cycle_duration(w) for w in speeds)
    elif np.ndim(horizon) == 0:
        horizons = (float(horizon),) * len(speeds)
    else:
        horizons = tuple(float(h) for h in horizon)
        if len(horizons) != len(speeds):
            raise ValueError(f"{len(horizons)} horizons for {len(speeds)} speeds")
    bases = [response_basis(values, objective, omega=w, horizon=h) for w, h in zip(speeds, horizons)]
    # (5, mount, axis, point) -> (point, mount) rows of (axis, column), speed after speed
    u = np.concatenate([b.transpose(3, 1, 2, 0).reshape(-1, 3, 5) for b in bases])
    point_speed = np.concatenate([np.full(3 * b.shape[-1], k) for k, b in enumerate(bases)])
    problem = ReducedProblem(offset=np.ascontiguousarray(u[:, :, 0]), matrix=np.ascontiguousarray(u[:, :, 1:]),
                             stations=np.array(model_for(values).balancer_z, dtype=float), speeds=speeds,
                             horizons=horizons, point_speed=point_speed, objective=objective, values=values)
    rng = np.random.default_rng(seed)
    for _ in range(check_designs):
        design = np.concatenate([rng.random(4), 360.0 * rng.random(4)])
        full = problem.simulate(design)
        reduced = problem.peak_of_design(design)
        if not abs(full - reduced) <= SELF_CHECK_RTOL * full:
            raise ValueError(f"reduced model disagrees with the simulation: {reduced!r} vs {full!r} "
                             f"for design {design.tolist()}")
    return problem


# -- local solves ----------------------------------------------------------------------------------
@dataclass
class LocalSolve:
    start: np.ndarray     # the starting w
    w: np.ndarray         # the (feasible) solution
    value: float          # D at w [m]
    multipliers: np.ndarray | None
    status: int
    iterations: int


def _epigraph_solve(problem: ReducedProblem, w0: np.ndarray, scale: float, block: int = 64) -> LocalSolve:
    """SLSQP on min tau s.t. ||g_p + G_p w||^2 <= tau, |w_j|^2 <= 1 (deflections scaled by 1/scale).

    Solved by constraint generation: SLSQP on the ``block`` largest peaks at the start, then the
    largest violated peaks are added until the solution satisfies every peak constraint. The
    last subproblem is a relaxation of the full one whose solution is feasible for the full
    one, so it is the full problem's solution (no approximation).
    """
    to_s = problem.to_s
    g_all = problem.offset / scale                                       # (P, 3)
    gw_all = np.einsum("pak,kw->paw", problem.matrix, to_s) / scale      # (P, 3, 8)
    idx = np.arange(4)

    def squared(w, g, gw):
        r = g + gw @ w
        return np.einsum("pa,pa->p", r, r)

    def discs(x):
        return 1.0 - x[:4] ** 2 - x[4:8] ** 2

    def discs_jac(x):
        jac = np.zeros((4, 9))
        jac[idx, idx] = -2.0 * x[:4]
        jac[idx, 4 + idx] = -2.0 * x[4:8]
        return jac

    objective_grad = np.zeros(9)
    objective_grad[8] = 1.0
    active = np.argsort(squared(w0, g_all, gw_all))[-block:]
    x = np.concatenate([w0, [float(squared(w0, g_all, gw_all).max())]])
    iterations = 0
    for _ in range(100):
        g, gw = g_all[active], gw_all[active]

        def peaks(x, g=g, gw=gw):
            return x[8] - squared(x[:8], g, gw)

        def peaks_jac(x, g=g, gw=gw):
            r = g + gw @ x[:8]
            jac = np.empty((len(g), 9))
            jac[:, :8] = -2.0 * np.einsum("pa,paw->pw", r, gw)
            jac[:, 8] = 1.0
            return jac

        x[8] = max(x[8], float(squared(x[:8], g, gw).max()))
        result = minimize(lambda x: x[8], x, jac=lambda x: objective_grad, method="SLSQP",
                          constraints=[{"type": "ineq", "fun": peaks, "jac": peaks_jac},
                                       {"type": "ineq", "fun": discs, "jac": discs_jac}],
                          options={"maxiter": 1000, "ftol": 1e-15})
        iterations += int(result.nit)
        x = result.x.copy()
        all_squared = squared(x[:8], g_all, gw_all)
        violated = np.setdiff1d(np.flatnonzero(all_squared > x[8] * (1.0 + 1e-13)), active)
        if violated.size == 0:
            break
        worst = violated[np.argsort(all_squared[violated])[-block:]]
        active = np.concatenate([active, worst])
    w = x[:8].copy()
    # SLSQP may end a hair outside a disc: pull back onto it, so the solution is feasible
    modulus = np.hypot(w[:4], w[4:])
    shrink = np.where(modulus > 1.0, 1.0 / np.maximum(modulus, 1e-300), 1.0)
    w[:4] *= shrink
    w[4:] *= shrink
    weights = np.zeros(len(g_all))
    multipliers = getattr(result, "multipliers", None)
    if multipliers is not None and np.size(multipliers) >= active.size:
        weights[active] = np.clip(np.asarray(multipliers)[:active.size], 0.0, None)
    return LocalSolve(w0, w, problem.peak(to_s @ w), weights, int(result.status), iterations)


def dual_lower_bound(problem: ReducedProblem, w: np.ndarray, weights: np.ndarray) -> float:
    """The Lagrangian-dual bound L(lambda, u) <= D* with u_p = r_p(w)/||r_p(w)|| (see module doc).

    Valid for any non-negative ``weights`` (normalised here to sum 1) whatever ``w``: only the
    choice of the directions u_p uses w. Exact up to floating-point rounding.
    """
    weights = np.clip(np.asarray(weights, dtype=float), 0.0, None)
    if not weights.sum() > 0:
        return -math.inf
    lam = weights / weights.sum()
    gw = np.einsum("pak,kw->paw", problem.matrix, problem.to_s)   # (P, 3, 8)
    r = problem.offset + gw @ w
    norm = np.sqrt(np.einsum("pa,pa->p", r, r))
    keep = lam > 0
    u = r[keep] / norm[keep, None]
    y = lam[keep, None] * u                                       # (k, 3), sum ||y_p|| = 1
    linear = float(np.einsum("pa,pa->", y, problem.offset[keep]))
    a = np.einsum("pa,paw->w", y, gw[keep])                       # sum_p G_p^T y_p, (8,)
    return linear - float(np.hypot(a[:4], a[4:]).sum())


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
    """Unit directions d (count, 4) in s-space and their support values h(d) = sum_j |d0 + z_j d1|."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, 4))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    z = problem.stations
    re = d[:, [0]] + z[None, :] * d[:, [2]]       # Re(d0 + z_j d1), d0 = d[0] + i d[1], d1 = d[2] + i d[3]
    im = d[:, [1]] + z[None, :] * d[:, [3]]
    return d, np.hypot(re, im).sum(axis=1)


def feasible_exact(problem: ReducedProblem, s: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """Is there w with |w_j| <= 1 and coefficients s? Returns (feasible, min max_j |w_j|, that w).

    Solves the small convex problem min_v max_j |w0 + N v|_j over the null space N of the map
    w -> s (w0 the least-norm solution), in epigraph form with SLSQP.
    """
    w0 = problem.min_norm_w(s)
    m = np.vstack([np.ones(4), problem.stations])
    null = np.linalg.svd(m)[2][2:].T               # (4, 2) real null space
    if np.hypot(w0[:4], w0[4:]).max() <= 1.0:
        return True, float(np.hypot(w0[:4], w0[4:]).max()), w0

    def w_of(v):
        return np.concatenate([w0[:4] + null @ v[:2], w0[4:] + null @ v[2:4]])

    def cons(x):
        w = w_of(x[:4])
        return x[4] - w[:4] ** 2 - w[4:] ** 2

    x0 = np.concatenate([np.zeros(4), [float((w0[:4] ** 2 + w0[4:] ** 2).max())]])
    result = minimize(lambda x: x[4], x0, method="SLSQP", constraints=[{"type": "ineq", "fun": cons}],
                      options={"maxiter": 500, "ftol": 1e-14})
    w = w_of(result.x[:4])
    worst = float(np.hypot(w[:4], w[4:]).max())
    return worst <= 1.0 + 1e-9, worst, w


def grid_search(problem: ReducedProblem, s_star: np.ndarray, d_star: float, points_per_axis: int = 15,
                local_points: int = 9, local_radii=(1e-1, 1e-2, 1e-3, 1e-4), directions: int = 1024,
                seed: int = 0) -> dict:
    """Derivative-free checks of a candidate optimum ``s_star`` (value ``d_star``) on grids.

    Global: a ``points_per_axis``^4 grid over the box |a0|, |b0| <= 4 kg, |a1|, |b1| <= sum |z_j|
    (which contains the feasible set). Grid points with a separating direction
    (``<d, s> > h(d)`` for a sampled d: a certificate of infeasibility) are dropped; every
    remaining point with D below ``d_star`` is checked with :func:`feasible_exact` (it must be
    infeasible), and the best feasible grid point is reported.

    Local: grids of ``local_points``^4 points over boxes of half-width ``radius`` x the box's
    half-widths around ``s_star``: no grid point may have D below ``d_star``. For a convex D this
    is the discrete form of the shell argument (if D >= D(s*) on a closed surface around s*,
    s* is a global minimiser: a lower point outside would make the segment to it cross the
    surface below D(s*)).
    """
    z = problem.stations
    half = np.array([4.0, 4.0, float(np.abs(z).sum()), float(np.abs(z).sum())])
    d, h = _directions(problem, directions, seed)
    started = time.perf_counter()
    axes = [np.linspace(-w, w, points_per_axis) for w in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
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
    offsets = np.stack(np.meshgrid(*[np.linspace(-1.0, 1.0, local_points)] * 4, indexing="ij"),
                       axis=-1).reshape(-1, 4)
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
    coefficients: np.ndarray      # c* = (1, a0, b0, a1, b1)
    design: np.ndarray            # (m1..m4 [kg], Delta1..Delta4 [deg]) achieving D*
    design_value: float           # D of that design through the full in-process simulation [m]
    lower_bound: float            # certified dual lower bound on D* [m]
    local_values: np.ndarray      # optimal value of each local solve [m]
    local_coefficients: np.ndarray  # (starts, 4) s of each local solve
    grid: dict
    unbalanced: float             # D of the design without balancers (all masses 0)
    seconds: float
    objective: str = DEFAULT_OBJECTIVE
    speeds: tuple[float, ...] = ()
    value_per_speed: np.ndarray | None = None       # the objective of c* at each speed
    unbalanced_per_speed: np.ndarray | None = None  # the objective without balancers at each speed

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
            "coefficients": {"a0_kg": self.coefficients[1], "b0_kg": self.coefficients[2],
                             "a1_kg_m": self.coefficients[3], "b1_kg_m": self.coefficients[4]},
            "design": {"balancer_mass": self.design[:4].tolist(),
                       "balancer_lead_angle": self.design[4:].tolist()},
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


def solve_reference(problem: ReducedProblem, starts: int = 50, seed: int = 0, grid: bool = True,
                    grid_options: Mapping[str, Any] | None = None) -> Reference:
    """D* with its evidence; raises RuntimeError if the pieces of evidence disagree."""
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    unbalanced = problem.peak(np.zeros(4))
    scale = unbalanced
    to_s = problem.to_s
    solves = []
    for _ in range(starts):
        design = np.concatenate([rng.random(4), 360.0 * rng.random(4)])   # a random design
        solves.append(_epigraph_solve(problem, problem.w_of_design(design), scale))
    values = np.array([s.value for s in solves])
    best = solves[int(np.argmin(values))]
    spread = values.max() - values.min()
    if not spread <= LOCAL_AGREEMENT_RTOL * values.min():
        raise RuntimeError(f"the {starts} local solves disagree: D from {values.min()!r} to {values.max()!r} m "
                           f"(a convex problem should give one value)")
    s_star = to_s @ best.w
    d_star = problem.peak(s_star)
    # certified lower bound from the multipliers, polished over the active points
    weights = _multiplier_weights(problem, best)
    lower = dual_lower_bound(problem, best.w, weights)
    if not d_star - lower <= DUAL_GAP_RTOL * d_star:   # multipliers not good enough: optimise them
        r = problem.offset + np.einsum("pak,kw->paw", problem.matrix, to_s) @ best.w
        active = np.sqrt(np.einsum("pa,pa->p", r, r)) >= d_star * (1.0 - 1e-6)
        weights = _polish_dual(problem, best.w, weights, active)
        lower = dual_lower_bound(problem, best.w, weights)
    if not (lower <= d_star * (1.0 + 1e-12) and d_star - lower <= DUAL_GAP_RTOL * d_star):
        raise RuntimeError(f"dual bound {lower!r} does not certify D = {d_star!r} m "
                           f"(gap {(d_star - lower) / d_star:.3g} relative)")
    # a design with every mass in [0, 1]: the least-norm phasors if they fit, else the solver's
    feasible, _, w_design = feasible_exact(problem, s_star)
    if not feasible:
        w_design = best.w
    design = ReducedProblem.design_of_w(w_design)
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
                     problem.peak_per_speed(s_star), problem.peak_per_speed(np.zeros(4)))
