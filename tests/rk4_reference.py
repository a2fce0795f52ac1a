"""Slow, obvious reference solutions that verify the physics' fast path. Only the tests and bench/
use them, so they live here and not in the physics package.

``textbook_rk4`` is the per-step classical Runge-Kutta loop of any textbook: four evaluations
of the right-hand side per step, no precomputed matrices, no modal coordinates.
"""
from __future__ import annotations

import numpy as np

from fmu_src.model import EngineMountModel


def model_rhs(model: EngineMountModel, masses, lead_angles_deg, omega: float, theta0: float, t0: float = 0.0):
    """``f(t, y) = A y + B F(t)`` of the model at constant speed, for a given balancer design."""
    a, b = model.system.state_matrices()
    excitation = model.excitation
    masses = np.asarray(masses, dtype=float)
    leads = np.radians(np.asarray(lead_angles_deg, dtype=float))
    stations = model.balancer_z
    disc = excitation.balancer_radius * omega * omega * masses

    def rhs(t, y):
        theta = theta0 + omega * (t - t0)
        force = excitation.engine_force(np.array([theta]), omega)[:, 0]
        # eq. 10 per disc, straight from the formula (not through the five-column basis)
        fx, fy = disc * np.cos(theta + leads), disc * np.sin(theta + leads)
        force = force + np.array([fx.sum(), fy.sum(), 0.0, -(stations @ fy), stations @ fx, 0.0])
        return a @ y + b @ force

    return rhs


def textbook_rk4(rhs, y0, t0: float, h: float, n: int) -> np.ndarray:
    """States (n + 1, dim) of n classical RK4 steps of size h."""
    y = np.array(y0, dtype=float)
    out = np.empty((n + 1, y.size))
    out[0] = y
    t = t0
    for step in range(n):
        k1 = rhs(t, y)
        k2 = rhs(t + h / 2, y + h / 2 * k1)
        k3 = rhs(t + h / 2, y + h / 2 * k2)
        k4 = rhs(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t = t0 + (step + 1) * h
        out[step + 1] = y
    return out


def mount_deflections(model: EngineMountModel, states: np.ndarray) -> np.ndarray:
    """(n, 3, 3) mount deflections from states (n, 12)."""
    return (states[:, :6] @ model.mount_output.T).reshape(-1, 3, 3)


def peak_norm(deflections: np.ndarray) -> float:
    return float(np.sqrt((deflections ** 2).sum(axis=2)).max())
