"""The largest mount norm of a design over a stored basis: a peak output's one formula.

A peak output is ``max |u|`` over grid points and mounts, where the three axes of ``u`` are a
design's coefficients ``c`` contracted with a basis (columns, ..., points). Every point is
computed with one arithmetic, the same in the compiled kernel (fmu_src/native/peak.c, built as
``fmu_src._peak`` where a C compiler is available) and in the numpy code below, so that both give
the same doubles:

    u = c[0] B[0];  u = u + c[k] B[k] for k = 1, 2, ...   (no fused multiply-add)
    s = (u_x u_x + u_y u_y) + u_z u_z;   peak = sqrt(max s)   (NaN if any s is NaN)

Over a whole stored cycle (the optimiser's case, :func:`cycle_table`) the kernel computes a
representative point per block of consecutive points first and skips each block whose bound
(docs/performance.md, "The pruned peak") lies below the largest value found: the result is
the maximum over every point, exactly, from a few per cent of the points.
"""
from __future__ import annotations

import math

import numpy as np

try:
    from . import _peak as _compiled
except ImportError:  # no C compiler where this was installed (or another platform's FMU)
    _compiled = None

COMPILED = _compiled is not None
BLOCK = getattr(_compiled, "BLOCK", None)  # the kernel's steps per block of its bound
AXES = 3


class NumpyCyclePeak:
    """A whole cycle's peak in numpy, every point computed: the kernel's CyclePeak without a
    compiler (the same doubles)."""

    def __init__(self, basis: np.ndarray, points: int, mounts: int = 3):
        if basis.ndim != 2 or basis.shape[1] != AXES * mounts * points:
            raise ValueError("basis must be (columns, 3 * mounts * points)")
        self.basis, self.points, self.mounts = basis, points, mounts

    def peak(self, coefficients: np.ndarray) -> float:
        columns = self.basis.shape[0]  # (column, axis, mount, point) viewed as the windows' layout
        return numpy_window_peak(self.basis.reshape(columns, AXES, self.mounts, self.points).transpose(0, 2, 1, 3),
                                 coefficients)


def numpy_window_peak(basis: np.ndarray, coefficients: np.ndarray) -> float:
    """Every point of a (columns, mounts, 3, m) basis (Trajectory.basis's layout)."""
    if basis.shape[-1] == 0:
        return 0.0
    u = coefficients[0] * basis[0]
    for k in range(1, coefficients.size):
        u += coefficients[k] * basis[k]
    u *= u
    squared = u[:, 0] + u[:, 1]
    squared += u[:, 2]
    return math.sqrt(float(squared.max()))


def cycle_table(basis: np.ndarray, points: int, mounts: int = 3):
    """An object whose ``peak(coefficients)`` is the largest norm over a whole cycle's axis-major
    basis (columns, 3 * mounts * points), kept by the caller for every design at this speed."""
    if _compiled is not None:
        return _compiled.CyclePeak(basis, points, mounts)
    return NumpyCyclePeak(basis, points, mounts)


def window_peak(basis: np.ndarray, coefficients: np.ndarray) -> float:
    """The largest norm over every point of a (columns, mounts, 3, m) basis view."""
    if basis.shape[-1] == 0:
        return 0.0
    if _compiled is not None:
        return _compiled.window_peak(basis, coefficients)
    return numpy_window_peak(basis, coefficients)
