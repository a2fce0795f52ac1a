"""Independent re-statements of the reference formulation (../shared/spec/model.md) for tests.

Written from the spec, not from the model's code: the rigid-body matrices and the force terms
are coded again here so that agreement means something.
"""
from __future__ import annotations

import math

import numpy as np


def transform(p):
    px, py, pz = p
    return np.array([[1, 0, 0, 0, pz, -py], [0, 1, 0, -pz, 0, px], [0, 0, 1, py, -px, 0]], dtype=float)


def mount_damping(v):
    """(3, 3) damping of each mount along x, y, z: its own viscous c plus the rubber's loss factor
    eta turned into the viscous damping with that loss factor at f_ref, eta k / (2 pi f_ref)."""
    k = np.array([[v[f"mount_{i}_k{a}"] for a in "xyz"] for i in (1, 2, 3)], dtype=float)
    c = np.array([[v[f"mount_{i}_c{a}"] for a in "xyz"] for i in (1, 2, 3)], dtype=float)
    return c + v["mount_loss_factor"] * k / (2.0 * np.pi * v["mount_loss_frequency"])


def matrices(v):
    """M, K, C (6 x 6) straight from the spec."""
    m = np.diag([v["engine_mass"]] * 3 + [v["engine_Jxx"], v["engine_Jyy"], v["engine_Jzz"]])
    k = np.zeros((6, 6))
    c = np.zeros((6, 6))
    damping = mount_damping(v)
    for i in (1, 2, 3):
        t = transform([v[f"mount_{i}_{a}"] for a in "xyz"])
        k += t.T @ np.diag([v[f"mount_{i}_k{a}"] for a in "xyz"]) @ t
        c += t.T @ np.diag(damping[i - 1]) @ t
    return m, k, c


def force_without_gas(v, theta, omega):
    """Generalised force (6, T) of inertia, slap or couple (gas off), balancer discs and the
    second-order balancer shafts (force at the shaft's position, moment r x f), per the spec's
    formulas (side_force_model 0: eq. 7-8 as printed; 1: the reaction couple about the crank axis)."""
    theta = np.asarray(theta, dtype=float)
    r, rod = v["crank_radius"], v["rod_length"]
    lam = r / rod
    a2 = lam + lam ** 3 / 4 + 15 * lam ** 5 / 128
    a4 = lam ** 3 / 4 + 3 * lam ** 5 / 16
    f = v["rod_rotating_fraction"]
    m_rec = v["piston_mass"] + (1 - f) * v["rod_mass"]
    m_rot = v["crank_mass"] + f * v["rod_mass"]
    out = np.zeros((6, theta.size))
    for i in (1, 2, 3, 4):
        th = theta + math.radians(v[f"crank_phase_{i}"])
        z = v[f"cylinder_{i}_z"]
        fx = (m_rot + m_rec) * r * omega**2 * np.cos(th) + m_rec * r * omega**2 * (
            a2 * np.cos(2 * th) - a4 * np.cos(4 * th)
        )
        fy = m_rot * r * omega ** 2 * np.sin(th)
        torque = 0 * fx
        if v.get("side_force_model", 0) == 0:
            piston = -v["piston_mass"] * r * omega ** 2 * (np.cos(th) + lam * np.cos(2 * th))
            fx = fx + lam * np.sin(th) * piston
            fy = fy + lam * np.cos(th) * piston
        else:
            axial = -m_rec * r * omega ** 2 * (np.cos(th) + a2 * np.cos(2 * th) - a4 * np.cos(4 * th))
            beta = np.arcsin(lam * np.sin(th))
            torque = axial * r * np.sin(th + beta) / np.cos(beta)  # on the crank; the block takes -torque
        out += np.stack([fx, fy, 0 * fx, -z * fy, z * fx, -torque])
    for j in (1, 2, 3, 4):
        m, lead, z = v[f"balancer_mass_{j}"], math.radians(v[f"balancer_lead_angle_{j}"]), v[f"balancer_{j}_z"]
        fx = m * v["balancer_radius"] * omega ** 2 * np.cos(theta + lead)
        fy = m * v["balancer_radius"] * omega ** 2 * np.sin(theta + lead)
        out += np.stack([fx, fy, 0 * fx, -z * fy, z * fx, 0 * fx])
    for j, sense in ((1, 1.0), (2, -1.0)):  # second-order shafts: 1 with the crank, 2 against it
        unbalance = v.get(f"lanchester_unbalance_{j}", 0.0)
        alpha = 2 * theta + math.radians(v.get(f"lanchester_phase_{j}", 180.0))
        force = unbalance * (2 * omega) ** 2 * np.stack([np.cos(alpha), sense * np.sin(alpha), 0 * alpha])
        position = np.array([v.get(f"lanchester_{j}_{a}", 0.0) for a in "xyz"])
        out += np.concatenate([force, np.cross(position, force, axis=0)])
    return out


def steady_state_frequency_domain(v, omega, times, theta0=0.0, samples_per_revolution=64, max_order=8,
                                  rate=False, leave_out_mean=False):
    """Exact periodic response q(t) (6, T) of the continuous system to the gas-free forcing, or
    its rate q'(t) with ``rate``; ``leave_out_mean`` drops order 0 (the static deflection).

    With side_force_model 0 that forcing is a trigonometric polynomial of orders 0..4 in the crank
    angle, so an FFT of one revolution gives its coefficients exactly. The couple of model 1 is
    not (sin(theta + beta) / cos(beta)), but analytic: its coefficients fall like lambda^order,
    so 256 samples and orders up to 60 leave nothing above rounding. Each harmonic solves
    (K - (k omega)^2 M + i k omega C) Q_k = F_k.
    """
    m, k, c = matrices(v)
    theta_grid = theta0 + 2 * math.pi * np.arange(samples_per_revolution) / samples_per_revolution
    coefficients = np.fft.fft(force_without_gas(v, theta_grid, omega), axis=1) / samples_per_revolution
    orders = np.fft.fftfreq(samples_per_revolution, 1.0 / samples_per_revolution)
    theta = theta0 + omega * np.asarray(times)
    q = np.zeros((6, theta.size), dtype=complex)
    for column, order in enumerate(orders):
        if abs(order) > max_order or (leave_out_mean and order == 0):
            continue
        w = order * omega
        amplitude = np.linalg.solve(k - w ** 2 * m + 1j * w * c, coefficients[:, column])
        if rate:
            amplitude = 1j * w * amplitude
        q += amplitude[:, None] * np.exp(1j * order * (theta - theta0))[None, :]
    return q.real


def mount_forces(v, q, q_rate):
    """(3, 3, T) forces k u + c u' the three mounts transmit to the chassis."""
    u, u_rate = mount_deflections(v, q), mount_deflections(v, q_rate)
    k = np.array([[v[f"mount_{i}_k{a}"] for a in "xyz"] for i in (1, 2, 3)])
    c = mount_damping(v)
    return k[:, :, None] * u + c[:, :, None] * u_rate


def mount_deflections(v, q):
    """(3, 3, T) deflections of the three mounts."""
    return np.stack([transform([v[f"mount_{i}_{a}"] for a in "xyz"]) @ q for i in (1, 2, 3)])


def peak(deflections):
    return float(np.sqrt((deflections ** 2).sum(axis=1)).max())
