"""Exact periodic response of the continuous model to the gas-free forcing, harmonic by harmonic.

Built on :mod:`physics_reference` (the spec's matrices and force terms re-coded, not the model's
code): the gas-free forcing of side_force_model 0 is a trigonometric polynomial of orders 0..4 in
the crank angle, so an FFT of one revolution gives its coefficients exactly, and each order k
solves ``(K - (k w)^2 M + i k w C) Q_k = F_k``. Used for the steady-state sweep (dynamic peaks at
the solver's grid times) and for the order analysis (each order's amplitude).
"""
from __future__ import annotations

import math

import numpy as np
from physics_reference import force_without_gas, matrices, mount_damping, transform

SAMPLES_PER_REVOLUTION = 64  # far above twice the highest forcing order (4): the FFT is exact
HIGHEST_FORCING_ORDER = 4


class HarmonicResponse:
    """Mount deflections and transmitted forces of the periodic solution at speed ``omega``.

    ``orders`` are per revolution (1 = crank speed); ``deflection[k]`` is the complex (3 mounts,
    3 axes) coefficient of ``exp(i k theta)`` for orders -4..4, so that a real quantity is the
    sum over orders."""

    def __init__(self, values, omega: float, theta0: float = 0.0):
        self.values, self.omega, self.theta0 = values, float(omega), float(theta0)
        m, k, c = matrices(values)
        n = SAMPLES_PER_REVOLUTION
        theta = theta0 + 2 * math.pi * np.arange(n) / n
        coefficients = np.fft.fft(force_without_gas(values, theta, omega), axis=1) / n
        self.orders = np.arange(-HIGHEST_FORCING_ORDER, HIGHEST_FORCING_ORDER + 1)
        transforms = np.stack([transform([values[f"mount_{i}_{a}"] for a in "xyz"]) for i in (1, 2, 3)])
        self.stiffness = np.array([[values[f"mount_{i}_k{a}"] for a in "xyz"] for i in (1, 2, 3)])
        self.damping = mount_damping(values)
        self.deflection = {}
        for order in self.orders:
            w = order * omega
            q = np.linalg.solve(k - w ** 2 * m + 1j * w * c, coefficients[:, order % n])
            self.deflection[int(order)] = transforms @ q  # (3, 3)

    def force(self, order: int) -> np.ndarray:
        """(3, 3) complex coefficient of the force k u + c u' that the mounts transmit."""
        return (self.stiffness + 1j * order * self.omega * self.damping) * self.deflection[order]

    def dynamic(self, times) -> tuple[np.ndarray, np.ndarray]:
        """Dynamic deflection u - u_static and dynamic force k (u - u_static) + c u', each
        (3 mounts, 3 axes, T), at ``times`` (order 0, the static part, left out)."""
        return self._sum(times, with_static=False)

    def total(self, times) -> np.ndarray:
        """Mount deflection u (3, 3, T), static part included."""
        return self._sum(times, with_static=True)[0]

    def _sum(self, times, with_static: bool) -> tuple[np.ndarray, np.ndarray]:
        phase = self.omega * np.asarray(times, dtype=float)
        u = np.zeros((3, 3, phase.size), dtype=complex)
        f = np.zeros_like(u)
        for order in self.orders:
            if order == 0 and not with_static:
                continue
            rotation = np.exp(1j * order * phase)[None, None, :]
            u += self.deflection[int(order)][..., None] * rotation
            f += self.force(int(order))[..., None] * rotation
        return u.real, f.real

    def order_amplitude(self, order: int, quantity: str = "displacement") -> np.ndarray:
        """(3,) single-sided amplitude sqrt(sum over axes |2 X_k|^2) of each mount for a positive
        integer order (a cos(k theta) along one axis has amplitude a); 0 above order 4."""
        if order > HIGHEST_FORCING_ORDER:
            return np.zeros(3)
        x = self.deflection[order] if quantity == "displacement" else self.force(order)
        return 2.0 * np.sqrt((np.abs(x) ** 2).sum(axis=1))


def peak_norm(quantity: np.ndarray) -> float:
    """Largest Euclidean norm over mounts and times of a (3, 3, T) array."""
    return float(np.sqrt((quantity ** 2).sum(axis=1)).max())
