"""The six-degree-of-freedom rigid block on three rubber mounts (paper eq. 1-4 and 9).

Generalised coordinates ``q = (x, y, z, rx, ry, rz)``: translations of the block's centre of mass
and small rotations about the engine-fixed axes. A point ``p`` of the block moves by
``u = T(p) q`` (eq. 9's ``x + z θy - y θz`` and its two siblings).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


def point_transform(p) -> np.ndarray:
    """``T(p)`` (3 x 6): displacement of the block point ``p`` per unit generalised coordinate."""
    px, py, pz = (float(v) for v in p)
    return np.array([
        [1.0, 0.0, 0.0, 0.0, pz, -py],
        [0.0, 1.0, 0.0, -pz, 0.0, px],
        [0.0, 0.0, 1.0, py, -px, 0.0],
    ])


COORDINATES = ("x", "y", "z", "rx", "ry", "rz")  # the order of q, and of a mode's dominant_dof - 1


def loss_factor_damping(stiffness, loss_factor: float, reference_frequency: float) -> np.ndarray:
    """Viscous damping ``c = eta k / (2 pi f_ref)``: the damping whose loss factor ``c omega / k``
    is ``eta`` at ``f_ref`` [Hz]. A viscous element's loss factor grows in proportion to frequency,
    so this is rubber's (nearly constant) loss factor only near ``f_ref`` (docs/model.md)."""
    return np.asarray(stiffness, dtype=float) * (loss_factor / (2.0 * np.pi * reference_frequency))


@dataclass(frozen=True)
class Modes:
    """The undamped rigid-body modes from ``M`` and ``K``, by ascending frequency."""

    frequency: np.ndarray        # (6,) [Hz]
    shapes: np.ndarray           # (6 coordinates, 6 modes), mass-normalised
    energy: np.ndarray           # (6 coordinates, 6 modes): kinetic-energy share, each column sums to 1
    energy_fraction: np.ndarray  # (6,) largest share in each mode
    dominant: np.ndarray         # (6,) coordinate of that share, 1..6 in the order of COORDINATES

    @classmethod
    def of(cls, mass_matrix: np.ndarray, natural: np.ndarray, shapes: np.ndarray) -> Modes:
        """From the natural frequencies [rad/s] and mass-normalised shapes (MountSystem.undamped_modes)."""
        frequency = natural / (2.0 * np.pi)
        # phi_k,i (M phi)_k,i / phi_i^T M phi_i: the kinetic-energy distribution (a diagonal M makes
        # every share >= 0); mass-normalised shapes make the denominator 1, divided anyway for rounding
        energy = shapes * (mass_matrix @ shapes)
        energy = energy / energy.sum(axis=0)
        dominant = np.argmax(energy, axis=0)
        return cls(frequency, shapes, energy, energy[dominant, np.arange(6)], dominant + 1)


_TRANSFORMS: dict[tuple, np.ndarray] = {}


def _mount_transforms(positions: tuple) -> np.ndarray:
    """(3 mounts, 3 axes, 6) T(p_i) of the nine position coordinates, read-only and kept: designs
    that vary the mount rates share the layout."""
    found = _TRANSFORMS.get(positions)
    if found is None:
        found = np.stack([point_transform(positions[3 * i:3 * i + 3]) for i in range(len(positions) // 3)])
        found.setflags(write=False)
        if len(_TRANSFORMS) >= 16:
            _TRANSFORMS.clear()
        _TRANSFORMS[positions] = found
    return found


@dataclass(frozen=True)
class MountSystem:
    """Mass, stiffness and damping of the block on its mounts, and the mount kinematics."""

    mass_matrix: np.ndarray        # (6, 6) diag(M, M, M, Jxx, Jyy, Jzz)
    stiffness_matrix: np.ndarray   # (6, 6) sum_i T_i^T diag(k_i) T_i
    damping_matrix: np.ndarray     # (6, 6) sum_i T_i^T diag(c_i) T_i
    mount_transforms: np.ndarray   # (3 mounts, 3 axes, 6)
    mount_stiffness: np.ndarray    # (3 mounts, 3 axes)
    mount_damping: np.ndarray      # (3 mounts, 3 axes)

    @classmethod
    def build(cls, engine_mass, inertia, positions, stiffness, damping) -> MountSystem:
        stiffness = np.asarray(stiffness, dtype=float)
        damping = np.asarray(damping, dtype=float)
        transforms = _mount_transforms(tuple(np.asarray(positions, dtype=float).ravel().tolist()))
        k_matrix = np.einsum("iap,ia,iaq->pq", transforms, stiffness, transforms)
        c_matrix = np.einsum("iap,ia,iaq->pq", transforms, damping, transforms)
        mass = np.diag([engine_mass] * 3 + list(inertia)).astype(float)
        return cls(mass, k_matrix, c_matrix, transforms, stiffness, damping)

    @cached_property
    def mass_diagonal(self) -> np.ndarray:
        diagonal = np.diag(self.mass_matrix).copy()
        diagonal.setflags(write=False)
        return diagonal

    def state_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """First-order form ``y' = A y + B F`` with ``y = (q, q')`` and ``F`` the generalised force."""
        inverse_mass = np.diag(1.0 / self.mass_diagonal)
        a = np.zeros((12, 12))
        a[:6, 6:] = np.eye(6)
        a[6:, :6] = -inverse_mass @ self.stiffness_matrix
        a[6:, 6:] = -inverse_mass @ self.damping_matrix
        b = np.zeros((12, 6))
        b[6:, :] = inverse_mass
        return a, b

    def undamped_modes(self) -> tuple[np.ndarray, np.ndarray]:
        """Natural frequencies [rad/s], ascending, and mass-normalised mode shapes (columns)."""
        eigenvalues, shapes = self.squared_frequencies_and_shapes
        return np.sqrt(np.clip(eigenvalues, 0.0, None)), shapes

    @cached_property
    def squared_frequencies_and_shapes(self) -> tuple[np.ndarray, np.ndarray]:
        """Squared natural frequencies [rad^2/s^2] and mass-normalised mode shapes (columns), read-only."""
        eigenvalues, vectors = self._eigen
        shapes = vectors / np.sqrt(self.mass_diagonal)[:, None]
        for array in (eigenvalues, shapes):
            array.setflags(write=False)
        return eigenvalues, shapes

    @cached_property
    def _eigen(self) -> tuple[np.ndarray, np.ndarray]:
        """The one eigen-decomposition of M^-1/2 K M^-1/2 that the modes, the condition check and
        (for proportional damping) the solver share."""
        return np.linalg.eigh(self._mass_weighted_stiffness())

    def _mass_weighted_stiffness(self) -> np.ndarray:
        """M^-1/2 K M^-1/2: the mass matrix is diagonal, so K v = w^2 M v is this ordinary symmetric
        eigenproblem (numpy's, not scipy.linalg's generalised one, whose import costs 0.3 s)."""
        scale = 1.0 / np.sqrt(self.mass_diagonal)
        return scale[:, None] * self.stiffness_matrix * scale[None, :]

    def modes(self) -> Modes:
        """Frequencies [Hz], kinetic-energy distribution and dominant coordinates of the undamped modes."""
        return Modes.of(self.mass_matrix, *self.undamped_modes())

    def damped_modes(self) -> tuple[np.ndarray, np.ndarray]:
        """Damped natural frequencies [rad/s] and damping ratios of the six modes, by frequency.

        For underdamped modes (rubber mounts); an overdamped mode has no damped frequency and is
        reported as an error rather than mislabelled."""
        a, _ = self.state_matrices()
        eigenvalues = np.linalg.eigvals(a)
        upper = eigenvalues[eigenvalues.imag > 0.0]
        if upper.size != 6:
            raise ValueError(f"{6 - upper.size} mode(s) are overdamped; damped frequencies are undefined")
        order = np.argsort(np.abs(upper))
        upper = upper[order][:6]
        natural = np.abs(upper)
        return upper.imag, -upper.real / natural

    def stiffness_condition(self) -> float:
        """Ratio of the largest to the smallest eigenvalue of ``K`` against ``M`` (inf when singular).

        Mass-weighted, so that translations [m] and rotations [rad] are compared fairly: it is the
        squared ratio of the highest to the lowest natural frequency.
        """
        eigenvalues = self._eigen[0]
        if not eigenvalues[0] > 0.0:
            return float("inf")
        return float(eigenvalues[-1] / eigenvalues[0])

    def mount_output_matrix(self) -> np.ndarray:
        """(9, 6): mount deflections (mount-major, then x, y, z) from q."""
        return self.mount_transforms.reshape(9, 6)
