"""Classical fixed-step fourth-order Runge-Kutta for ``y' = A y + B F(t)``, run as a recurrence.

For a linear system whose forcing depends on time alone, one RK4 step of size h is exactly

    y_{n+1} = P y_n + G0 B F(t_n) + Gh B F(t_n + h/2) + G1 B F(t_n + h)

with  P  = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24
      G0 = h/6 (I + hA + (hA)^2/2 + (hA)^3/4)
      Gh = h/6 (4I + 2hA + (hA)^2/2)
      G1 = h/6 I

(expand k1..k4 of the textbook scheme). All four are polynomials in A, so in the eigenbasis of A
they are diagonal and the recurrence splits into one first-order filter per mode,
``z_{n+1} = rho z_n + s_n``, run as a blocked parallel prefix (:func:`first_order_recurrence`: a few
vectorised passes over the whole trajectory, no per-step Python). A real system's
modes come in complex-conjugate pairs; only one of each pair is propagated and the real state is
``Re(V_eff z)`` with the pair's weight 2 folded into ``V_eff``.

If the eigenvector matrix is too ill-conditioned for that to be exact to rounding (repeated
frequencies of a non-normal A), :class:`DenseRK4` runs the same recurrence with the 12 x 12
matrices instead: slower, same answer.
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

# Points per block of the recurrence, at most (_block_length): the rounding of the cumulative sums
# grows with the block, the carries' cost with the number of blocks (64 measured no faster).
SCAN_BLOCK = 32

# Above this condition number of the (scaled) eigenvector matrix, rounding in the modal
# transform could exceed ~1e-10 relative, so the dense recurrence is used instead.
MAX_MODAL_CONDITION = 1.0e6
# Proportional damping's modes are written down from the undamped ones only up to this damping
# ratio; a more heavily damped mode (its pair of eigenvectors near parallel) takes the general path.
MAX_PROPORTIONAL_DAMPING_RATIO = 0.5
# ... and up to this ratio of the highest to the lowest natural frequency (the model's stiffness
# check allows at most 1e6): within both, the condition number the general path would measure is
# at most about 1.2e3 (scaled |λ| in [1e-3, 1e3], each pair's determinant >= 1.7e-3), far below
# MAX_MODAL_CONDITION, so make_solver need not compute it.
MAX_PROPORTIONAL_SPREAD = 1.0e6


def _inclusive_scan(y: np.ndarray, rho: np.ndarray) -> None:
    """In place along the last axis: y_k <- sum_{j <= k} rho^(k - j) y_j (Hillis-Steele doubling;
    ``rho`` broadcasts against y's leading axes). Only powers |rho|^d <= 1 multiply data, so it is
    as stable as the recurrence itself."""
    power, d = rho, 1
    while d < y.shape[-1]:
        y[..., d:] += power * y[..., :-d]
        power, d = power * power, 2 * d


def first_order_recurrence(z0: np.ndarray | None, increments: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """x_0 = z0, x_{k+1} = rho x_k + increments_k along the last axis; returns (..., n + 1).

    ``z0`` (modes, cols), ``increments`` (modes, cols, n), ``rho`` (modes,). With a_0 = z0 and
    a_k = increments_{k-1}, x_k = sum_{i <= k} rho^(k - i) a_i. The trajectory is cut into blocks
    of L points (k = L b + j); within a block this is rho^j times a cumulative sum of rho^-i a_i,
    four passes over the data in all (scale, sum, carry, scale back). The blocks' last values are
    then carried from block to block by a prefix scan of only the blocks (:func:`_inclusive_scan`).
    L is chosen so that |rho|^-L <= 2 (:func:`_block_length`): the rescaled terms grow by at most
    a factor 2 within a block, so the sum loses at most one bit to the recurrence run step by step.
    This is what scipy.signal.lfilter computed here, without importing scipy.signal (0.7 s at
    start-up), and about three times faster than a prefix scan over every point.

    ``z0`` None: the periodic orbit, x_n = x_0. Its start z0 = x_n(rest) / (1 - rho^n), with
    x_n(rest) the response from rest after n steps, enters the blocks' carries as rho^(L b) z0
    (x_k = rho^k z0 + x_k(rest)), so the closure costs no pass over the data."""
    modes, cols, n = increments.shape
    length = _block_length(rho)
    blocks = -(-(n + 1) // length)
    powers = np.empty((modes, length), dtype=complex)  # rho^j, j < L
    powers[:, 0] = 1.0
    powers[:, 1:] = rho[:, None]
    np.cumprod(powers, axis=1, out=powers)
    y = np.zeros((modes, cols, blocks * length), dtype=complex)
    if z0 is not None:
        y[..., 0] = z0
    y[..., 1:n + 1] = increments
    y = y.reshape(modes, cols, blocks, length)
    y *= (1.0 / powers)[:, None, None, :]
    np.cumsum(y, axis=-1, out=y)
    carries = np.zeros((modes, cols, blocks), dtype=complex)  # into each block, scaled by rho^-j
    if blocks > 1:
        ends = y[..., -1] * powers[:, None, None, -1]  # each block's last value from its own points
        _inclusive_scan(ends, (powers[:, -1] * rho)[:, None, None])  # ... and from all before it
        carries[..., 1:] = rho[:, None, None] * ends[..., :-1]
    if z0 is None:
        block, point = divmod(n, length)
        across = np.empty((modes, blocks), dtype=complex)  # rho^(L b)
        across[:, 0] = 1.0
        across[:, 1:] = (powers[:, -1] * rho)[:, None]
        np.cumprod(across, axis=1, out=across)
        at_rest = powers[:, None, point] * (y[:, :, block, point] + carries[:, :, block])
        start = at_rest / (1.0 - across[:, block] * powers[:, point])[:, None]
        carries += across[:, None, :] * start[:, :, None]
    y += carries[..., None]
    y *= powers[:, None, None, :]
    y = y.reshape(modes, cols, blocks * length)
    return y[..., :n + 1] if blocks * length == n + 1 else np.ascontiguousarray(y[..., :n + 1])


def _block_length(rho: np.ndarray) -> int:
    """The largest L <= SCAN_BLOCK (a power of 2) with |rho|^-L <= 2 for every mode (1 if none)."""
    smallest = float(np.abs(rho).min())
    length = SCAN_BLOCK
    while length > 1 and not smallest ** length >= 0.5:
        length //= 2
    return length


def _powers(rho: np.ndarray, n: int) -> np.ndarray:
    """rho^k for k = 0..n (modes, n + 1), as rho^(L b) rho^j (k = L b + j): two short tables of
    exp(k log rho) (complex ** is 20x slower, and a full-length exp 10x) and one product."""
    length = SCAN_BLOCK
    blocks = n // length + 1
    log = np.log(rho)[:, None]
    within = np.exp(log * np.arange(length)[None, :])              # rho^j
    across = np.exp(log * (length * np.arange(blocks))[None, :])   # rho^(L b)
    return (across[:, :, None] * within[:, None, :]).reshape(rho.size, -1)[:, :n + 1]


# rows: the polynomials rho, g0/h, gh/h, g1/h of one RK4 step in x = h λ, by powers x^0..x^4
_STEP_POLYNOMIALS = np.array([[1.0, 1.0, 1.0 / 2.0, 1.0 / 6.0, 1.0 / 24.0],
                              [1.0 / 6.0, 1.0 / 6.0, 1.0 / 12.0, 1.0 / 24.0, 0.0],
                              [4.0 / 6.0, 2.0 / 6.0, 1.0 / 12.0, 0.0, 0.0],
                              [1.0 / 6.0, 0.0, 0.0, 0.0, 0.0]])


def rk4_step_polynomials(x):
    """Scalar factors of one RK4 step for an eigenvalue, ``x = h λ``: (rho, g0/h, gh/h, g1/h),
    each the same shape as x (the four polynomials as one product with the powers of x)."""
    return tuple(_step_table(np.asarray(x)))


def _step_table(x: np.ndarray) -> np.ndarray:
    """(4,) + x.shape: the rows of rk4_step_polynomials."""
    powers = np.empty((5,) + x.shape, dtype=np.result_type(x, float))
    powers[0] = 1.0
    powers[1:] = x
    np.cumprod(powers, axis=0, out=powers)
    return (_STEP_POLYNOMIALS @ powers.reshape(5, -1)).reshape((4,) + x.shape)


def rk4_step_matrices(a: np.ndarray, h: float):
    """P, G0, Gh, G1 of one RK4 step (see module docstring)."""
    ha = h * a
    eye = np.eye(a.shape[0])
    ha2 = ha @ ha
    ha3 = ha2 @ ha
    p = eye + ha + ha2 / 2.0 + ha3 / 6.0 + ha3 @ ha / 24.0
    g0 = h / 6.0 * (eye + ha + ha2 / 2.0 + ha3 / 4.0)
    gh = h / 6.0 * (4.0 * eye + 2.0 * ha + ha2 / 2.0)
    g1 = h / 6.0 * eye
    return p, g0, gh, g1


def _pair_condition(natural: np.ndarray, damped: np.ndarray) -> float:
    """The condition number the general path measures for proportional damping, of its scaled
    eigenvectors (sqrt(M) φ, λ sqrt(M) φ / scale) of unit length. They are orthogonal across modes,
    so the singular values are those of each mode's 2 x 2 block [(1, 1), (λ+, λ-)] / sqrt(1 + |λ|^2)
    (λ scaled: |λ| = w, λ+ - λ- = 2 i w_d; ``natural`` w and ``damped`` w_d scaled): with F its
    squared Frobenius norm and D its |determinant|, s^2 = (F ± sqrt(F^2 - 4 D^2)) / 2."""
    norm = 1.0 + natural * natural  # both columns' squared length
    frobenius = 2.0  # two unit columns
    determinant = 2.0 * damped / norm
    root = np.sqrt(np.maximum(frobenius * frobenius - 4.0 * determinant * determinant, 0.0))
    largest = (frobenius + root) / 2.0
    smallest = determinant * determinant / largest  # the product is D^2: no cancellation
    return float(np.sqrt(largest.max() / smallest.min()))


class ModalRK4:
    """RK4 recurrence in the eigenbasis of A (one first-order recurrence per retained mode)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, state_scale: np.ndarray):
        # Similarity scaling (q by sqrt(mass), q' additionally by a frequency) so that the
        # eigenvector matrix is well conditioned; it does not change the eigenvalues.
        scaled = (a * state_scale[:, None]) / state_scale[None, :]
        eigenvalues, vectors = np.linalg.eig(scaled)
        keep = eigenvalues.imag >= 0.0
        weights = np.where(eigenvalues.imag > 0.0, 2.0, 1.0)[keep]
        inverse = np.linalg.inv(vectors)
        from_state = inverse[keep, :] * state_scale[None, :]
        # Physical state from modal coordinates: y = Re(V_eff z); modal forcing: z' = λ z + B_modal F.
        self._set(eigenvalues[keep], (vectors[:, keep] * weights[None, :]) / state_scale[:, None], from_state,
                  from_state @ b, float(np.linalg.cond(vectors)))

    def _set(self, eigenvalues, to_state, from_state, input_matrix, condition: float | None) -> None:
        """``from_state`` or ``condition`` None: computed when first asked (:meth:`proportional`)."""
        self.eigenvalues, self.to_state, self.input_matrix = eigenvalues, to_state, input_matrix
        if from_state is not None:
            self.from_state = from_state
        if condition is not None:
            self.condition = condition
        self.modes = eigenvalues.size
        self._coefficients: dict[float, tuple] = {}
        self._inputs: dict[float, tuple] = {}

    @cached_property
    def _input_parts(self) -> tuple[np.ndarray, np.ndarray]:
        # real and imaginary parts apart: real matmuls on the real forcing, no complex upcast
        return np.ascontiguousarray(self.input_matrix.real), np.ascontiguousarray(self.input_matrix.imag)

    @cached_property
    def from_state(self) -> np.ndarray:
        """(modes, 12) modal coordinates of a physical state, for proportional damping: row i is
        (λ-_i (Φ^T M)_i, -(Φ^T M)_i) / (λ-_i - λ+_i) (the eigenvector pair's inverse)."""
        natural, shapes, mass_diagonal, damped, _ = self._proportional
        left = shapes.T * mass_diagonal  # Φ^T M: η from q
        gap = 0.5j / damped  # 1 / (λ- - λ+) = 1 / (-2 i w_d)
        from_state = np.empty((natural.size, 2 * shapes.shape[0]), dtype=complex)
        from_state[:, :shapes.shape[0]] = (self.eigenvalues.conjugate() * gap)[:, None] * left
        from_state[:, shapes.shape[0]:] = (-gap)[:, None] * left
        return from_state

    @cached_property
    def condition(self) -> float:
        """The condition number of the scaled eigenvector matrix (proportional damping's, in closed form)."""
        natural, _, _, damped, frequency_scale = self._proportional
        return _pair_condition(natural / frequency_scale, damped / frequency_scale)

    @classmethod
    def proportional(cls, natural: np.ndarray, shapes: np.ndarray, mass_diagonal: np.ndarray, alpha: float,
                     frequency_scale: float) -> ModalRK4 | None:
        """The solver of ``M q'' + alpha K q' + K q = F`` (damping proportional to the stiffness)
        from its undamped modes, without an eigen-decomposition of A; None when a mode is damped
        above MAX_PROPORTIONAL_DAMPING_RATIO (the general path then).

        ``natural`` (6,) [rad/s] and mass-normalised ``shapes`` Φ (columns) solve K Φ = M Φ W^2, so
        the damped system decouples: η_i'' + alpha w_i^2 η_i' + w_i^2 η_i = φ_i^T F, whose pair of
        eigenvalues is λ± = -ζ w ± i w sqrt(1 - ζ^2), ζ = alpha w / 2, with eigenvectors
        (φ, λ± φ) of A. Kept: λ+, weight 2 (the conjugate carries the rest); its modal coordinate
        is z = (λ- η - η') / (λ- - λ+) with η = Φ^T M q, and its forcing φ^T F / (λ+ - λ-)."""
        zeta = (0.5 * alpha) * natural
        lowest, highest = natural.min(), natural.max()
        if not (lowest > 0.0 and highest <= MAX_PROPORTIONAL_SPREAD * lowest
                and zeta.max() <= MAX_PROPORTIONAL_DAMPING_RATIO):
            return None
        damped = natural * np.sqrt(1.0 - zeta * zeta)
        upper = np.empty(natural.shape, dtype=complex)
        upper.real, upper.imag = -zeta * natural, damped
        twice = 2.0 * shapes
        to_state = np.empty((2 * shapes.shape[0], natural.size), dtype=complex)
        to_state[:shapes.shape[0]] = twice
        to_state[shapes.shape[0]:] = twice * upper
        solver = cls.__new__(cls)
        # 1 / (λ+ - λ-) = 1 / (2 i w_d); the inverse transform and the condition when first asked
        solver._set(upper, to_state, None, (-0.5j / damped)[:, None] * shapes.T, None)
        solver._proportional = (natural, shapes, mass_diagonal, damped, frequency_scale)
        return solver

    def coefficients(self, h: float):
        """(rho, g0, gh, g1) per mode for step h (cached: a run uses one or two step sizes)."""
        found = self._coefficients.get(h)
        if found is None:
            table = _step_table(h * self.eigenvalues)  # (4, modes): rho, g0/h, gh/h, g1/h
            table[1:] *= h
            found = tuple(table)
            if len(self._coefficients) > 64:
                self._coefficients.clear()
            self._coefficients[h] = found
        return found

    def to_modal(self, y: np.ndarray) -> np.ndarray:
        return np.tensordot(self.from_state, y, axes=(1, 0))

    def project(self, force: np.ndarray) -> np.ndarray:
        """Generalised force (6, ...), real -> modal forcing (modes, ...)."""
        flat = force.reshape(force.shape[0], -1)
        out = np.empty((self.modes, flat.shape[1]), dtype=complex)
        out.real = self._input_parts[0] @ flat
        out.imag = self._input_parts[1] @ flat
        return out.reshape((self.modes,) + force.shape[1:])

    def propagate(self, z0: np.ndarray, half_step_force: np.ndarray, h: float) -> np.ndarray:
        """n RK4 steps from ``z0`` (modes, cols).

        ``half_step_force`` is the generalised force (6, cols, 2n + 1) at t0, t0 + h/2, ..., t0 + n h.
        Returns the modal trajectory (modes, cols, n + 1), including ``z0``.
        """
        return first_order_recurrence(z0, self._increments(half_step_force, h), self.coefficients(h)[0])

    def _increments(self, half_step_force: np.ndarray, h: float) -> np.ndarray:
        """s_k of z_{k+1} = rho z_k + s_k (modes, cols, n) from the forcing at the half steps:
        s_k = (g0 B F(t_k) + gh B F(t_k + h/2) + g1 B F(t_k + h)), the three products as one real
        product of the stacked forcing (18, cols n) with [g0 B, gh B, g1 B] (modes, 18)."""
        parts = self._step_inputs(h)
        n = (half_step_force.shape[-1] - 1) // 2
        stacked = np.concatenate([half_step_force[..., 0:2 * n:2], half_step_force[..., 1:2 * n:2],
                                  half_step_force[..., 2:2 * n + 1:2]]).reshape(parts.shape[1], -1)
        both = parts @ stacked  # real parts, then imaginary parts: one product
        out = np.empty((self.modes, stacked.shape[1]), dtype=complex)
        out.real = both[:self.modes]
        out.imag = both[self.modes:]
        return out.reshape((self.modes,) + half_step_force.shape[1:-1] + (n,))

    def _step_inputs(self, h: float) -> np.ndarray:
        """[g0 B, gh B, g1 B] (modes, 18) for step h, its real parts above its imaginary ones
        (2 modes, 18; cached)."""
        found = self._inputs.get(h)
        if found is None:
            factors = np.array(self.coefficients(h)[1:]).T  # (modes, 3): g0, gh, g1 (times h)
            matrix = (factors[:, :, None] * self.input_matrix[:, None, :]).reshape(self.modes, -1)
            found = np.concatenate([matrix.real, matrix.imag])
            if len(self._inputs) > 64:
                self._inputs.clear()
            self._inputs[h] = found
        return found

    def periodic(self, half_step_force: np.ndarray, h: float) -> np.ndarray:
        """The periodic orbit (modes, cols, n + 1) of n RK4 steps under this forcing (6, cols, 2n + 1).

        The recurrence closes itself (:func:`first_order_recurrence` with no start): no forced
        response from rest is stored and no second pass adds rho^k z0 to it."""
        return first_order_recurrence(None, self._increments(half_step_force, h), self.coefficients(h)[0])

    def single_step(self, z0: np.ndarray, force3: np.ndarray, h: float) -> np.ndarray:
        """One RK4 step of any size h from z0 (modes, cols); force3 (6, cols, 3) at t0, t0+h/2, t0+h."""
        rho, g0, gh, g1 = rk4_step_polynomials(h * self.eigenvalues)
        w = self.project(force3)
        return (rho[:, None] * z0 + h * (g0[:, None] * w[..., 0] + gh[:, None] * w[..., 1]
                                          + g1[:, None] * w[..., 2]))

    def periodic_orbit(self, forced: np.ndarray, h: float) -> np.ndarray:
        """The periodic orbit of the n-step map from the forced response from rest (modes, cols, n + 1).

        z_k = z_forced(k) + rho^k z0 with z0 = z_forced(n) / (1 - rho^n), mode by mode.
        """
        rho = self.coefficients(h)[0]
        n = forced.shape[-1] - 1
        start = self.periodic_start(forced[..., -1], h, n)
        return forced + _powers(rho, n)[:, None, :] * start[:, :, None]

    def periodic_start(self, forced_end: np.ndarray, h: float, n: int) -> np.ndarray:
        """The start z0 of the periodic orbit of the n-step map, from the forced response from rest
        after n steps: z0 = z_forced(n) / (1 - rho^n), mode by mode."""
        return forced_end / (1.0 - self.coefficients(h)[0] ** n)[:, None]

    def state(self, z: np.ndarray) -> np.ndarray:
        """Physical state (12, ...) from modal coordinates."""
        return np.tensordot(self.to_state, z, axes=(1, 0)).real


class DenseRK4:
    """The same recurrence with full matrices; used when the modal basis is ill-conditioned."""

    def __init__(self, a: np.ndarray, b: np.ndarray):
        self.a, self.b = a, b
        self.modes = a.shape[0]
        self.to_state = np.eye(self.modes)
        self.from_state = np.eye(self.modes)
        self.condition = 1.0
        self._matrices: dict[float, tuple] = {}

    def matrices(self, h: float):
        found = self._matrices.get(h)
        if found is None:
            p, g0, gh, g1 = rk4_step_matrices(self.a, h)
            found = (p, g0 @ self.b, gh @ self.b, g1 @ self.b)
            if len(self._matrices) > 64:
                self._matrices.clear()
            self._matrices[h] = found
        return found

    def to_modal(self, y: np.ndarray) -> np.ndarray:
        return np.asarray(y, dtype=float).copy()

    def propagate(self, z0: np.ndarray, half_step_force: np.ndarray, h: float) -> np.ndarray:
        p, b0, bh, b1 = self.matrices(h)
        n = (half_step_force.shape[-1] - 1) // 2
        out = np.empty(z0.shape + (n + 1,))
        out[..., 0] = z0.real
        for step in range(n):
            out[..., step + 1] = (p @ out[..., step] + b0 @ half_step_force[..., 2 * step]
                                  + bh @ half_step_force[..., 2 * step + 1] + b1 @ half_step_force[..., 2 * step + 2])
        return out

    def single_step(self, z0: np.ndarray, force3: np.ndarray, h: float) -> np.ndarray:
        p, g0, gh, g1 = rk4_step_matrices(self.a, h)
        return p @ z0.real + g0 @ self.b @ force3[..., 0] + gh @ self.b @ force3[..., 1] + g1 @ self.b @ force3[..., 2]

    def periodic(self, half_step_force: np.ndarray, h: float) -> np.ndarray:
        zero = np.zeros((self.modes,) + half_step_force.shape[1:-1])
        return self.periodic_orbit(self.propagate(zero, half_step_force, h), h)

    def periodic_orbit(self, forced: np.ndarray, h: float) -> np.ndarray:
        p = self.matrices(h)[0]
        n = forced.shape[-1] - 1
        start = self.periodic_start(forced[..., -1], h, n)
        homogeneous = np.empty_like(forced)
        homogeneous[..., 0] = start
        for k in range(n):
            homogeneous[..., k + 1] = p @ homogeneous[..., k]
        return forced + homogeneous

    def periodic_start(self, forced_end: np.ndarray, h: float, n: int) -> np.ndarray:
        p = self.matrices(h)[0]
        return np.linalg.solve(np.eye(self.modes) - np.linalg.matrix_power(p, n), forced_end)

    def state(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z).real


def make_solver(matrices, state_scale: np.ndarray, proportional: dict | None = None):
    """The modal solver, or the dense one when the modal basis is ill-conditioned. ``matrices()``
    gives (A, B); ``proportional`` (the keywords of :meth:`ModalRK4.proportional`) writes the modes
    down from the undamped ones when the damping is proportional to the stiffness, and A is not
    needed then."""
    modal = ModalRK4.proportional(**proportional) if proportional is not None else None
    if modal is not None:  # well conditioned by construction (MAX_PROPORTIONAL_SPREAD)
        return modal
    a, b = matrices()
    modal = ModalRK4(a, b, state_scale)
    if modal.condition <= MAX_MODAL_CONDITION:
        return modal
    return DenseRK4(a, b)
