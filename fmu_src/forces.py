"""Forces on the block: reciprocating and rotating inertia (eq. 5-6), piston slap (eq. 7-8),
balancer discs (eq. 10, with the lead-angle convention of docs/model.md) and the second-order
(Lanchester) balancer shafts (docs/inline_four.md).

Every force acts at an axial station ``z`` on the crank axis and has no z component, so its
generalised force is ``T(0, 0, z)^T f = (fx, fy, 0, -z fy, z fx, 0)``. With
``side_force_model = 1`` the gas and piston forces reach the block as a free couple about the
crank axis instead (generalised component 5) and eq. 7-8's side forces are left out.

The balancers enter only through four real numbers (see :func:`balancer_coefficients`) and the
two shafts through four more (:func:`lanchester_coefficients`), so the forcing is returned as
nine columns: the engine's own forces, the balancer forces per unit of each disc coefficient and
the shaft forces per unit of each shaft coefficient. The response to a design is the same
combination of the column responses (the model is linear), which is what makes one design
evaluation cheap.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .pressure import BuiltinPressureCycle, PressureTrace

CRANK_COLUMNS = 5  # engine forcing + four balancer-disc coefficients (the paper's design)
N_COLUMNS = CRANK_COLUMNS + 4  # + two coefficients per second-order balancer shaft
LANCHESTER_SENSE = (1.0, -1.0)  # shaft 1 turns with the crank, shaft 2 against it
CYCLE_ANGLE_RAD = 4.0 * math.pi  # one four-stroke cycle of the crank


def _balancer_terms(masses, lead_angles_deg, stations) -> list[float]:
    """``[1, a0, b0, a1, b1]`` as floats, in real arithmetic: the same doubles as summing the
    phasors ``m e^{i Δ}`` (cmath.exp of an imaginary number is exactly cos + i sin, and a real
    factor times a complex differs only in the sign of a zero part, which the sums starting at
    +0.0 absorb), at a fraction of the cost of complex numbers on the hot path."""
    a0 = b0 = a1 = b1 = 0.0
    for mass, angle, station in zip(masses, lead_angles_deg, stations):
        radians = math.radians(angle)
        x, y = mass * math.cos(radians), mass * math.sin(radians)
        a0 += x
        b0 += y
        a1 += x * station
        b1 += y * station
    return [1.0, a0, b0, a1, b1]


def balancer_coefficients(masses, lead_angles_deg, stations) -> np.ndarray:
    """``(1, a0, b0, a1, b1)``: ``a0 + i b0 = sum m_j e^{i Δ_j}`` [kg], ``a1 + i b1 = sum m_j z_j e^{i Δ_j}`` [kg m]."""
    return np.array(_balancer_terms(masses, lead_angles_deg, np.asarray(stations, dtype=float).tolist()))


def lanchester_coefficients(unbalances, phases_deg) -> tuple[float, float, float, float]:
    """``(c1, d1, c2, d2)``: ``c_j + i d_j = U_j e^{i psi_j}`` [kg m] of the two shafts."""
    out = []
    for unbalance, phase in zip(unbalances, phases_deg):
        if unbalance == 0.0:  # no shaft (the default): no trigonometry on the hot path
            out += [0.0, 0.0]
        else:
            angle = math.radians(phase)
            out += [unbalance * math.cos(angle), unbalance * math.sin(angle)]
    return tuple(out)


def design_coefficients(masses, lead_angles_deg, stations, unbalances, phases_deg) -> np.ndarray:
    """The nine coefficients ``(1, a0, b0, a1, b1, c1, d1, c2, d2)`` a design enters the forcing by."""
    return np.array(_balancer_terms(masses, lead_angles_deg, np.asarray(stations, dtype=float).tolist())
                    + list(lanchester_coefficients(unbalances, phases_deg)))


def _generalised(fx: np.ndarray, fy: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Per-cylinder in-plane forces (cyl, T) at stations z (cyl,) -> generalised force (6, T)."""
    out = np.zeros((6, fx.shape[-1]))
    out[0] = fx.sum(axis=0)
    out[1] = fy.sum(axis=0)
    out[3] = -(z @ fy)
    out[4] = z @ fx
    return out


MEAN_FORCE_POINTS = 7200  # crank-angle samples of one 720 deg cycle (0.1 deg) for cycle means


@dataclass(frozen=True)
class EngineExcitation:
    rotating_mass: float          # m_rot = m_crank + f m_rod, at the crank radius
    reciprocating_mass: float     # m_rec = m_piston + (1 - f) m_rod
    piston_mass: float
    crank_radius: float
    rod_ratio: float              # lambda = r / l
    cylinder_z: np.ndarray        # (4,)
    crank_phase: np.ndarray       # (4,) rad
    firing_angle_deg: np.ndarray  # (4,)
    piston_area: float            # pi D^2 / 4
    gas_pressure_scale: float
    pressure: BuiltinPressureCycle | PressureTrace
    balancer_radius: float
    side_force_model: int = 0     # 0: eq. 7-8 as printed; 1: reaction couple about the crank axis
    # (4,) each cylinder's pressure multiplier on top of gas_pressure_scale
    cylinder_pressure_scale: np.ndarray = field(default_factory=lambda: np.ones(4))
    # (2, 3) where each second-order shaft's force acts, block frame [m]
    lanchester_position: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))

    @property
    def a2(self) -> float:
        lam = self.rod_ratio
        return lam + lam ** 3 / 4.0 + 15.0 * lam ** 5 / 128.0

    @property
    def a4(self) -> float:
        lam = self.rod_ratio
        return lam ** 3 / 4.0 + 3.0 * lam ** 5 / 16.0

    def gas_pressure(self, theta: np.ndarray) -> np.ndarray:
        """Gauge pressure in each cylinder (4, T) [Pa] at crank angles ``theta`` [rad]."""
        if self.gas_pressure_scale == 0.0:
            return np.zeros((4, theta.size))
        theta_deg = np.degrees(theta)
        # cylinders that fire together share one evaluation of the cycle; each then takes its
        # own scale, so a weak cylinder does not weaken its partner
        unique, inverse = np.unique(self.firing_angle_deg, return_inverse=True)
        per_firing = np.stack([self.pressure.gauge(theta_deg - angle) for angle in unique])
        scale = self.gas_pressure_scale * np.asarray(self.cylinder_pressure_scale, dtype=float)
        return scale[:, None] * per_firing[inverse]

    def _cylinder_trig(self, theta: np.ndarray):
        """cos, sin of each cylinder's crank angle (4, T); cylinders in phase share their
        trigonometry (all four in the paper formulation)."""
        phases, inverse = np.unique(self.crank_phase, return_inverse=True)
        angle = theta[None, :] + phases[:, None]
        return np.cos(angle)[inverse], np.sin(angle)[inverse]

    def _forces(self, theta: np.ndarray, omega_squared: float, pressure: np.ndarray | None) -> np.ndarray:
        """Generalised force (6, T) of the engine at crank angles ``theta`` for the speed squared
        and the cylinder pressures (4, T) [Pa] (None: no gas force). Linear in (omega^2, pressure)."""
        cos1, sin1 = self._cylinder_trig(theta)
        cos2 = 2.0 * cos1 ** 2 - 1.0
        cos4 = 2.0 * cos2 ** 2 - 1.0
        r_omega2 = self.crank_radius * omega_squared
        lam = self.rod_ratio
        # eq. 5-6: the shaking forces of the rotating and reciprocating masses (both models)
        fx = r_omega2 * ((self.rotating_mass + self.reciprocating_mass) * cos1
                         + self.reciprocating_mass * (self.a2 * cos2 - self.a4 * cos4))
        fy = r_omega2 * self.rotating_mass * sin1
        gas = 0.0 if pressure is None else self.piston_area * pressure
        if self.side_force_model == 0:
            # eq. 7-8 as printed: F_i = (pi/4) D^2 p_i - m_piston r w^2 (cos + lam cos 2)
            piston_force = gas - self.piston_mass * r_omega2 * (cos1 + lam * cos2)
            fx = fx + lam * sin1 * piston_force
            fy = fy + lam * cos1 * piston_force
            out = _generalised(fx, fy, self.cylinder_z)
        else:
            # The couple: the piston's axial force (gas + reciprocating inertia, towards the crank)
            # drives the crank through the rod; the block takes minus that torque about z and no
            # net side force. T_i = F_i r sin(theta + beta) / cos(beta), sin(beta) = lam sin(theta),
            # which is F_i times dx/dtheta, the piston's travel per crank angle (virtual work).
            axial = gas - self.reciprocating_mass * r_omega2 * (cos1 + self.a2 * cos2 - self.a4 * cos4)
            lever = self.crank_radius * sin1 * (1.0 + lam * cos1 / np.sqrt(1.0 - (lam * sin1) ** 2))
            out = _generalised(fx, fy, self.cylinder_z)
            out[5] = -(axial * lever).sum(axis=0)
        return out

    def engine_force(self, theta, omega: float) -> np.ndarray:
        """Generalised force (6, T) of inertia, piston slap or couple, and gas at crank angles ``theta``.

        A stopped engine (omega = 0) does not fire: no gas force, whatever the crank angle."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        pressure = self.gas_pressure(theta) if omega != 0.0 and self.gas_pressure_scale != 0.0 else None
        return self._forces(theta, omega * omega, pressure)

    @cached_property
    def mean_force_parts(self) -> tuple[np.ndarray, np.ndarray]:
        """Cycle means (6,) of the generalised engine force: the gas part (independent of a
        nonzero speed) and the part per unit omega^2 (inertia and slap)."""
        theta = CYCLE_ANGLE_RAD * np.arange(MEAN_FORCE_POINTS) / MEAN_FORCE_POINTS
        gas = (np.zeros(6) if self.gas_pressure_scale == 0.0
               else self._forces(theta, 0.0, self.gas_pressure(theta)).mean(axis=1))
        inertia = self._forces(theta, 1.0, None).mean(axis=1)
        for array in (gas, inertia):
            array.setflags(write=False)
        return gas, inertia

    def mean_force(self, omega: float) -> np.ndarray:
        """Cycle mean (6,) of the generalised engine force at constant speed ``omega``.

        The balancer forces have zero mean. The inertia part is a trigonometric polynomial of
        orders below 9 per revolution, whose mean the uniform samples give exactly; the gas part
        is the periodic trapezoid rule on 0.1 deg (docs/model.md, "Vibration objectives")."""
        gas, inertia = self.mean_force_parts
        return (gas if omega != 0.0 else 0.0) + omega * omega * inertia

    def lanchester_force(self, theta, omega: float, coefficients) -> np.ndarray:
        """Generalised force (6, T) of the two shafts with ``(c1, d1, c2, d2)``
        (:func:`lanchester_coefficients`) at crank angles ``theta``: shaft j at its position
        ``(x, y, z)`` puts ``fx = U (2w)^2 cos(2 theta + psi)``, ``fy = s_j U (2w)^2 sin(2 theta + psi)``
        on the block, whose generalised force is ``(fx, fy, 0, -z fy, z fx, x fy - y fx)``."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        c = np.asarray(coefficients, dtype=float)
        out = np.zeros((6, theta.size))
        for j, sense in enumerate(LANCHESTER_SENSE):
            x, y, z = self.lanchester_position[j]
            phasor = complex(c[2 * j], c[2 * j + 1]) * np.exp(2j * theta) * (2.0 * omega) ** 2
            fx, fy = phasor.real, sense * phasor.imag
            out[0] += fx
            out[1] += fy
            out[3] -= z * fy
            out[4] += z * fx
            out[5] += x * fy - y * fx
        return out

    def columns(self, theta, omega: float) -> np.ndarray:
        """Generalised forcing (6, 9, T): engine forces, then the balancer discs' forces per unit
        coefficient (a0, b0, a1, b1), then the shafts' per unit coefficient (c1, d1, c2, d2)."""
        theta = np.atleast_1d(np.asarray(theta, dtype=float))
        out = np.zeros((6, N_COLUMNS, theta.size))
        out[:, 0, :] = self.engine_force(theta, omega)
        scale = self.balancer_radius * omega * omega
        cos1, sin1 = scale * np.cos(theta), scale * np.sin(theta)
        out[0, 1], out[1, 1] = cos1, sin1    # a0
        out[0, 2], out[1, 2] = -sin1, cos1   # b0
        out[3, 3], out[4, 3] = -sin1, cos1   # a1
        out[3, 4], out[4, 4] = -cos1, -sin1  # b1
        # shaft j, coefficient c_j: fx = S cos 2theta, fy = s_j S sin 2theta; d_j: fx = -S sin 2theta,
        # fy = s_j S cos 2theta (S = (2 omega)^2), at the shaft's position
        scale2 = 4.0 * omega * omega
        cos2, sin2 = scale2 * np.cos(2.0 * theta), scale2 * np.sin(2.0 * theta)
        for j, sense in enumerate(LANCHESTER_SENSE):
            x, y, z = self.lanchester_position[j]
            for column, (fx, fy) in enumerate(((cos2, sense * sin2), (-sin2, sense * cos2)),
                                              CRANK_COLUMNS + 2 * j):
                out[0, column], out[1, column] = fx, fy
                out[3, column], out[4, column] = -z * fy, z * fx
                out[5, column] = x * fy - y * fx
        return out
