"""Regenerate every figure of docs/model.md and the README figure, and print the numbers the
documentation quotes.

    .venv/bin/python docs/make_figures.py                 # figures + numbers
    .venv/bin/python docs/make_figures.py --tables        # also the Markdown parameter table
    .venv/bin/python docs/make_figures.py --rk4           # also the RK4 error study (about 1 min)
    .venv/bin/python docs/make_figures.py --rebuild-fmu   # rebuild dist/EngineMount.fmu first
    .venv/bin/python docs/make_figures.py --objectives    # only the objectives table and the speed figure
    .venv/bin/python docs/make_figures.py --inline-four   # only docs/inline_four.md's tables and order figure

Figures (docs/figures/):

- ``pressure.png``            built-in gauge-pressure cycle, fired and motored (docs/model.md, "Gas pressure")
- ``balancer.png``            mount-deflection orbits, unbalanced and optimally balanced, for the
                              paper formulation and the real in-line four (section 5 of docs/model.md)
- ``mount_displacement.png``  README figure: the three mounts' deflections over one cycle, from
                              ``fmpy simulate dist/EngineMount.fmu`` (the FMU is built if missing)
- ``robust_speed.png``        dynamic mount displacement against speed: unbalanced, the 159 rad/s
                              optimum and the robust optimum over 100, 159, 250 rad/s
                              (docs/optimization.md, "Single-speed optimum against robust optimum")
- ``inline_four_orders.png``  engine orders of the real in-line four's dynamic mount displacement,
                              unbalanced against the optimal second-order shafts (docs/inline_four.md)

Everything is computed with the project's own code (fmu_src.*, the FMU through fmpy); nothing
is typed in by hand.
"""
from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize, minimize_scalar  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"
FMU = ROOT / "dist" / "EngineMount.fmu"
sys.path.insert(0, str(ROOT))

from fmu_src import parameters as P  # noqa: E402
from fmu_src.model import CYCLE_ANGLE, model_for  # noqa: E402
from fmu_src.simulation import Simulation, cycle_duration, peak_mount_displacement, simulate  # noqa: E402

DPI = 110
OMEGA = P.OMEGA_START
INLINE_FOUR = {**{f"crank_phase_{i}": p for i, p in enumerate(P.INLINE_FOUR_CRANK_PHASES, 1)},
               **{f"firing_angle_{i}": a for i, a in enumerate(P.INLINE_FOUR_FIRING_ANGLES, 1)}}
GAS_OFF = {"gas_pressure_scale": 0.0}
README_DESIGN = {"balancer_mass_1": 0.5, "balancer_lead_angle_1": 170.0}
COORDINATES = ("x", "y", "z", "rx", "ry", "rz")


def design_values(masses, angles) -> dict[str, float]:
    return {**{f"balancer_mass_{j}": float(m) for j, m in enumerate(masses, 1)},
            **{f"balancer_lead_angle_{j}": float(a) for j, a in enumerate(angles, 1)}}


# -- cycle basis and the balancer optimum ------------------------------------------------------
def cycle_deflections(values) -> np.ndarray:
    """Steady-state mount deflections (3 mounts, 3 axes, n + 1 grid points) over one cycle, from
    :func:`fmu_src.simulation.simulate` sampled at every internal grid point."""
    h = Simulation(values).step
    n = int(round(cycle_duration(OMEGA) / h))
    run = simulate(values, h * np.arange(1, n + 1))
    return np.stack([[run[f"mount_{i}_displacement_{a}"] for a in "xyz"] for i in (1, 2, 3)])


def cycle_basis(values):
    """The five-column basis of the steady cycle: (z_bal, basis (5, 3, 3, n + 1)).

    The deflection for a design with coefficients c = (1, a0, b0, a1, b1) (fmu_src.forces) is
    c @ basis. Recovered from five runs through the public simulate(): no balancers, and disc 1
    and disc 2 each at 1 kg and 0 or 90 deg (the response is affine in c).
    """
    z = [values.get(f"balancer_{j}_z", P.DEFAULTS[f"balancer_{j}_z"]) for j in (1, 2)]
    engine = cycle_deflections(values)

    def response(disc, angle):
        return (
            cycle_deflections({**values, f"balancer_mass_{disc}": 1.0, f"balancer_lead_angle_{disc}": angle}) - engine
        )

    # response(disc j, 0 deg) = B_a0 + z_j B_a1; response(disc j, 90 deg) = B_b0 + z_j B_b1
    real_1, real_2, imag_1, imag_2 = response(1, 0.0), response(2, 0.0), response(1, 90.0), response(2, 90.0)
    scale = 1.0 / (z[0] - z[1])
    basis = np.stack([engine,
                      (z[0] * real_2 - z[1] * real_1) * scale, (z[0] * imag_2 - z[1] * imag_1) * scale,
                      (real_1 - real_2) * scale, (imag_1 - imag_2) * scale])
    return np.array([values.get(f"balancer_{j}_z", P.DEFAULTS[f"balancer_{j}_z"]) for j in range(1, 5)]), basis


def balancer_optimum(values, starts: int = 12, seed: int = 0) -> dict:
    """Smallest peak over all designs, by SLSQP on the epigraph form of the convex problem.

    Variables w_j = m_j e^{i Δ_j} (8 reals) and the bound s on |u|^2; constraints |w_j| <= 1 and
    s >= |u_i(t_k)|^2 at every mount i and grid point t_k of the steady cycle. The peak is a
    max of norms of affine functions of (a0, b0, a1, b1), hence convex; the set of feasible
    (a0 + i b0, a1 + i b1) = sum_j w_j (1, z_j) is convex too, so every start should find the
    same value (several are run as a check).
    """
    z, basis = cycle_basis(values)
    points = basis.shape[-1]
    flat = basis.reshape(5, -1)
    jac_c = np.zeros((5, 8))
    jac_c[1, :4], jac_c[2, 4:], jac_c[3, :4], jac_c[4, 4:] = 1.0, 1.0, z, z
    d_basis = np.tensordot(jac_c.T, basis, axes=(1, 0))  # (8, 3, 3, points)

    def coefficients(w):
        x, y = w[:4], w[4:8]
        return np.array([1.0, x.sum(), y.sum(), x @ z, y @ z])

    def deflection(w):
        return (coefficients(w) @ flat).reshape(3, 3, points)

    def peak(w):
        u = deflection(w)
        return float(np.sqrt((u * u).sum(axis=1)).max())

    def bound(v):
        u = deflection(v[:8])
        return v[8] - (u * u).sum(axis=1).ravel()

    def bound_jac(v):
        u = deflection(v[:8])
        g = 2.0 * np.einsum("map,kmap->mpk", u, d_basis).reshape(-1, 8)
        return np.hstack([-g, np.ones((g.shape[0], 1))])

    def disc(v):
        return 1.0 - v[:4] ** 2 - v[4:8] ** 2

    def disc_jac(v):
        jac = np.zeros((4, 9))
        jac[np.arange(4), np.arange(4)] = -2.0 * v[:4]
        jac[np.arange(4), 4 + np.arange(4)] = -2.0 * v[4:8]
        return jac

    rng = np.random.default_rng(seed)
    results = []
    for _ in range(starts):
        radius, angle = rng.uniform(0.0, 1.0, 4), rng.uniform(0.0, 2.0 * math.pi, 4)
        w0 = np.concatenate([radius * np.cos(angle), radius * np.sin(angle)])
        v0 = np.append(w0, 1.01 * peak(w0) ** 2)
        found = minimize(lambda v: v[8], v0, jac=lambda v: np.eye(9)[8], method="SLSQP",
                         constraints=[{"type": "ineq", "fun": bound, "jac": bound_jac},
                                      {"type": "ineq", "fun": disc, "jac": disc_jac}],
                         options={"maxiter": 500, "ftol": 1e-16})
        w = found.x[:8]
        scale = np.minimum(1.0, 1.0 / np.maximum(np.hypot(w[:4], w[4:]), 1e-300))
        w = np.concatenate([w[:4] * scale, w[4:] * scale])  # back inside |w| <= 1 after rounding
        results.append((peak(w), w))
    best, w = min(results, key=lambda item: item[0])
    masses, angles = np.hypot(w[:4], w[4:]), np.degrees(np.arctan2(w[4:], w[:4])) % 360.0
    design = design_values(masses, angles)
    c = coefficients(w)
    return {
        "unbalanced": peak_mount_displacement(values),
        "best": peak_mount_displacement({**values, **design}),   # re-evaluated through the model
        "spread": max(r[0] for r in results) - best,
        "design": design,
        "resultant": math.hypot(c[1], c[2]), "resultant_angle": math.degrees(math.atan2(c[2], c[1])) % 360.0,
        "moment": math.hypot(c[3], c[4]), "moment_angle": math.degrees(math.atan2(c[4], c[3])) % 360.0,
    }


def mean_and_dynamic(values):
    """Per-mount cycle mean of the deflection and the largest |u - mean|, from simulate() on the grid."""
    rows = []
    for u in cycle_deflections(values):
        mean = u.mean(axis=1)
        dynamic = u - mean[:, None]
        rows.append((mean, float(np.sqrt((dynamic**2).sum(axis=0)).max()), float(np.sqrt((u**2).sum(axis=0)).max())))
    return rows


# -- figures -------------------------------------------------------------------------------------
def save(fig, name: str) -> Path:
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / name
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size / 1024:.0f} kB)")
    return path


def pressure_peak(cycle):
    found = minimize_scalar(lambda psi: -cycle.gauge(psi), bounds=(0.0, 40.0), method="bounded",
                            options={"xatol": 1e-6})
    return float(found.x), float(-found.fun)


def figure_pressure() -> None:
    fired = model_for({}).excitation.pressure
    motored = model_for({"combustion_pressure_ratio": 1.0}).excitation.pressure
    angle, peak = pressure_peak(fired)
    print(f"built-in cycle: peak {peak / 1e6:.4f} MPa gauge at {angle:.3f} deg after firing TDC; "
          f"motored peak {motored.gauge(0.0) / 1e6:.4f} MPa at TDC")
    psi = np.linspace(0.0, 720.0, 7201)
    centred = np.linspace(-90.0, 150.0, 2401)
    fig, (full, zoom) = plt.subplots(1, 2, figsize=(9.0, 3.4), gridspec_kw={"width_ratios": [1.4, 1.0]})
    for ax, x, shown in ((full, psi, psi), (zoom, centred, centred % 720.0)):
        ax.plot(x, fired.gauge(shown) / 1e6, label="fired (defaults)", color="C3")
        ax.plot(x, motored.gauge(shown) / 1e6, label="motored (combustion_pressure_ratio = 1)", color="C0", ls="--")
        ax.grid(alpha=0.3)
    full.set(xlim=(0, 720), xticks=range(0, 721, 90), xlabel="cycle angle ψ after firing TDC [deg]",
             ylabel="gauge pressure [MPa]", title="one four-stroke cycle")
    for edge, _label in ((180, "BDC"), (360, "TDC"), (540, "BDC")):
        full.axvline(edge, color="0.6", lw=0.8)
    zoom.axvline(fired.exhaust_valve_opening, color="0.6", lw=0.8)
    zoom.text(fired.exhaust_valve_opening + 2, 5.5, "exhaust valve\nopens", fontsize=8)
    zoom.plot([angle], [peak / 1e6], "k.")
    zoom.annotate(f"{peak / 1e6:.3f} MPa at {angle:.2f}°", (angle, peak / 1e6), (35, 6.6), fontsize=8,
                  arrowprops={"arrowstyle": "-", "color": "0.4"})
    zoom.set(xlim=(-90, 150), xlabel="ψ [deg] (negative: compression)", title="around firing TDC")
    full.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    save(fig, "pressure.png")


def figure_balancer(optima: dict) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 4.2))
    for ax, (label, values) in zip(axes, (("paper formulation (all cylinders in phase)", {}),
                                          ("real in-line four (0/180/180/0, firing 1-3-4-2)", INLINE_FOUR))):
        optimum = optima[label]
        peaks = {}
        for name, design in (("no balancers", {}), ("optimal balancers", optimum["design"])):
            u = cycle_deflections({**values, **design}) * 1e3
            norms = np.sqrt((u ** 2).sum(axis=1))
            worst = int(np.unravel_index(norms.argmax(), norms.shape)[0])
            peaks[name] = norms.max()
            style = "-" if name == "no balancers" else "--"
            for i in range(3):
                line, = ax.plot(u[i, 0], u[i, 1], style, color=f"C{i}", lw=1.0 if i != worst else 1.6,
                                label=f"mount {i + 1}" if name == "no balancers" else None)
                ax.plot(u[i, 0].mean(), u[i, 1].mean(), "+", color=f"C{i}", ms=8)
            circle = plt.Circle((0, 0), norms.max(), fill=False, ls=style, color="0.5", lw=0.8)
            ax.add_patch(circle)
        ax.plot([0], [0], "k.")
        ax.set(
            aspect="equal",
            xlabel="deflection x [mm]",
            ylabel="deflection y [mm]",
            title=f"{label}\npeak {peaks['no balancers']:.2f} mm (solid) → "
            f"{peaks['optimal balancers']:.2f} mm (dashed)",
        )
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save(fig, "balancer.png")


def run_fmu(csv_path: Path) -> None:
    command = [sys.executable, "-m", "fmpy", "simulate", str(FMU),
               "--start-values", "balancer_mass_1", "0.5", "balancer_lead_angle_1", "170",
               "--output-file", str(csv_path)]
    subprocess.run(command, check=True, cwd=ROOT)


def figure_mount_displacement() -> None:
    with tempfile.TemporaryDirectory(prefix="engine_mount_docs_") as directory:
        csv_path = Path(directory) / "out.csv"
        run_fmu(csv_path)
        with open(csv_path, newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader)
            data = np.array([[float(cell) for cell in row] for row in reader])
    column = {name: data[:, k] for k, name in enumerate(header)}
    crank = np.degrees(column["crank_angle"])
    peak = column["peak_mount_displacement"][-1]
    print(f"FMU run (fmpy, default experiment, {len(crank)} output points): final "
          f"peak_mount_displacement {peak:.6e} m")
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 6.6), sharex=True)
    for i, ax in enumerate(axes, 1):
        u = np.stack([column[f"mount_{i}_displacement_{a}"] for a in "xyz"]) * 1e3
        for a, axis in enumerate("xyz"):
            ax.plot(crank, u[a], color=f"C{a}", label=f"{axis}")
        ax.plot(crank, np.sqrt((u ** 2).sum(axis=0)), color="k", lw=1.4, label="|u|")
        ax.axhline(peak * 1e3, color="0.5", ls=":", lw=1.0)
        ax.set_ylabel(f"mount {i} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8, loc="upper right")
    fig.suptitle(f"EngineMount.fmu, ω = 159 rad/s, balancer_mass_1 = 0.5 kg at 170°: "
                 f"peak_mount_displacement = {peak * 1e3:.2f} mm (dotted)", fontsize=9)
    axes[-1].set(xlabel="crank angle θ [deg]", xlim=(crank[0], crank[-1]), xticks=range(0, 721, 90))
    fig.tight_layout()
    save(fig, "mount_displacement.png")


# -- numbers ---------------------------------------------------------------------------------------
def print_modes() -> None:
    system = model_for({}).system
    natural, shapes = system.undamped_modes()
    damped, ratio = system.damped_modes()
    print("\n| mode | ω_n [rad/s] | f_n [Hz] | ω_d [rad/s] | ζ [%] | kinetic-energy share m_ii φ_i² |")
    print("| --- | --- | --- | --- | --- | --- |")
    for k in range(6):
        share = system.mass_diagonal * shapes[:, k] ** 2
        share /= share.sum()
        order = np.argsort(-share)[:3]
        text = ", ".join(f"{COORDINATES[c]} {100 * share[c]:.0f} %" for c in order if share[c] >= 0.01)
        print(f"| {k + 1} | {natural[k]:.2f} | {natural[k] / (2 * math.pi):.3f} | {damped[k]:.2f} | "
              f"{100 * ratio[k]:.2f} | {text} |")
    orders = ", ".join(f"{k:g} -> {k * OMEGA:.1f} rad/s = {k * OMEGA / (2 * math.pi):.2f} Hz "
                       f"({k * OMEGA / natural[-1]:.2f} x highest mode)" for k in (0.5, 1, 2))
    print(f"engine orders at {OMEGA} rad/s: {orders}; modal condition number "
          f"{model_for({}).solver.condition:.3g} ({type(model_for({}).solver).__name__})")


def print_forcing_means() -> None:
    theta = np.linspace(0.0, CYCLE_ANGLE, 14400, endpoint=False)
    for label, values in (("gas on", {}), ("gas off", GAS_OFF)):
        model = model_for(values)
        force = model.excitation.engine_force(theta, OMEGA)
        mean = force.mean(axis=1)
        static_q = np.linalg.solve(model.system.stiffness_matrix, mean)
        static_u = (model.system.mount_output_matrix() @ static_q).reshape(3, 3)
        print(f"{label}: cycle-mean generalised force {np.round(mean, 1)} N; static q "
              f"(mm, mrad) {np.round(static_q * 1e3, 2)}; static |u| per mount (mm) "
              f"{np.round(np.linalg.norm(static_u, axis=1) * 1e3, 2)}")


def print_first_order() -> None:
    """Co- and counter-rotating first-order parts of the engine forcing, /ω² (what balancers can act on)."""
    theta = np.linspace(0.0, CYCLE_ANGLE, 14400, endpoint=False)
    for label, values in (("paper, gas on", {}), ("paper, gas off", GAS_OFF),
                          ("in-line four, gas on", INLINE_FOUR), ("in-line four, gas off", {**INLINE_FOUR, **GAS_OFF})):
        force = model_for(values).excitation.engine_force(theta, OMEGA) / OMEGA ** 2
        planar = force[0] + 1j * force[1]        # fx + i fy
        moment = force[3] + 1j * force[4]        # mx + i my
        parts = [abs(np.mean(signal * np.exp(sign * 1j * theta))) for signal in (planar, moment) for sign in (-1, 1)]
        print(f"{label}: first-order force co-rotating {parts[0]:.4g} kg m, counter-rotating {parts[1]:.4g} kg m; "
              f"moment co {parts[2]:.2e} kg m2, counter {parts[3]:.2e} kg m2")


def print_peaks() -> None:
    simulation = Simulation({})
    model = simulation.model
    print(
        f"\nsteady-state grid step {simulation.step:.10g} s ({round(cycle_duration(OMEGA) / simulation.step)} "
        f"steps per cycle of {cycle_duration(OMEGA):.6g} s); max solver_step at 159 rad/s "
        f"{model.max_solver_step(OMEGA):.4g} s; max omega for that grid {model.max_omega(simulation.step):.2f} rad/s; "
        f"m_rot {model.excitation.rotating_mass:.4g} kg, m_rec {model.excitation.reciprocating_mass:.4g} kg, "
        f"A2 {model.excitation.a2:.6f}, A4 {model.excitation.a4:.6f}, piston area {model.excitation.piston_area:.6g} m2"
    )
    print(f"\npeak_mount_displacement({{}}) = {peak_mount_displacement({}):.6e} m")
    print(f"peak_mount_displacement(gas off) = {peak_mount_displacement(GAS_OFF):.6e} m")
    print(f"peak_mount_displacement(README design) = {peak_mount_displacement(README_DESIGN):.6e} m")
    for label, values in (("gas on", {}), ("gas off", GAS_OFF)):
        for i, (mean, dynamic, total) in enumerate(mean_and_dynamic(values), 1):
            print(f"  {label} mount {i}: mean (x, y, z) {np.round(mean * 1e3, 3)} mm, |mean| "
                  f"{np.linalg.norm(mean) * 1e3:.3f} mm, max |u - mean| {dynamic * 1e3:.3f} mm, "
                  f"max |u| {total * 1e3:.3f} mm")


def print_sensitivity() -> None:
    """How the unknowns and the start mode move the unbalanced peak (docs/model.md, eq. 7-8)."""
    # undamped: no loss-factor damping and no extra dashpots (the paper's mounts)
    undamped = {"mount_loss_factor": 0.0, **{f"mount_{i}_c{a}": 0.0 for i in (1, 2, 3) for a in "xyz"}}
    level = {f"mount_{i}_x": 0.0 for i in (1, 2, 3)}
    from_rest = {"start_in_steady_state": False}
    print("\n| case | gas on [mm] | gas off [mm] |")
    print("| --- | --- | --- |")
    for label, extra, horizon in (("defaults (steady state, one cycle)", {}, None),
                                  ("undamped mounts (steady state)", undamped, None),
                                  ("mounts at the height of the centre of mass (mount_i_x = 0)", level, None),
                                  ("from rest, 1 s", from_rest, 1.0),
                                  ("from rest, 1 s, undamped mounts", {**from_rest, **undamped}, 1.0)):
        on = peak_mount_displacement(extra, horizon=horizon)
        off = peak_mount_displacement({**extra, **GAS_OFF}, horizon=horizon)
        print(f"| {label} | {on * 1e3:.3f} | {off * 1e3:.3f} |")


def balancer_study() -> dict:
    cases = {
        "paper formulation (all cylinders in phase)": {},
        "paper formulation, gas off": GAS_OFF,
        "real in-line four (0/180/180/0, firing 1-3-4-2)": INLINE_FOUR,
        "real in-line four, gas off": {**INLINE_FOUR, **GAS_OFF},
    }
    optima = {}
    print("\n| case | unbalanced peak [mm] | best peak [mm] | |Σ m e^{iΔ}| [kg] | angle [deg] | "
          "|Σ m z e^{iΔ}| [kg m] | spread over starts [m] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, values in cases.items():
        optimum = balancer_optimum(values)
        optima[label] = optimum
        print(f"| {label} | {optimum['unbalanced'] * 1e3:.3f} | {optimum['best'] * 1e3:.3f} | "
              f"{optimum['resultant']:.3f} | {optimum['resultant_angle']:.1f} | {optimum['moment']:.4f} | "
              f"{optimum['spread']:.1e} |")
    for label in ("paper formulation (all cylinders in phase)", "paper formulation, gas off"):
        design = optima[label]["design"]
        values = cases[label]
        rows = mean_and_dynamic({**values, **design})
        print(f"  optimum of '{label}': " + "; ".join(
            f"mount {i}: |mean| {np.linalg.norm(m) * 1e3:.2f} mm, max |u - mean| {d * 1e3:.2f} mm"
            for i, (m, d, _) in enumerate(rows, 1)))
    excitation = model_for({}).excitation
    co = 4.0 * (excitation.rotating_mass + excitation.reciprocating_mass / 2.0) * excitation.crank_radius
    counter = 4.0 * excitation.reciprocating_mass / 2.0 * excitation.crank_radius
    print(
        f"paper formulation: co-rotating primary 4 (m_rot + m_rec/2) r = {co:.4f} kg m "
        f"(= {co / excitation.balancer_radius:.3f} kg at r_d, {co / excitation.balancer_radius / 4:.3f} kg per disc); "
        f"counter-rotating 4 (m_rec/2) r = {counter:.4f} kg m"
    )
    naive = design_values([co / excitation.balancer_radius / 4] * 4, [180.0] * 4)
    table2 = design_values([0.48, 0.40, 0.43, 0.42], [179.0, 166.0, 174.0, 172.0])
    for label, design in (
        ("co-rotating primary cancelled (4 x %.3f kg at 180 deg)" % (co / excitation.balancer_radius / 4), naive),
        ("paper's Table 2 run 5", table2),
    ):
        print(f"  {label}: peak {peak_mount_displacement(design) * 1e3:.3f} mm (gas on), "
              f"{peak_mount_displacement({**design, **GAS_OFF}) * 1e3:.3f} mm (gas off)")
    return optima


# -- objectives: certified optima and what each does to the others (docs/model.md, optimization.md) --
PEAK_SHORT = {"peak_mount_displacement": "D", "peak_dynamic_mount_displacement": "D_dyn",
              "peak_dynamic_mount_force": "F_dyn"}


def shown(name: str, value: float) -> str:
    return f"{value:.1f} N" if name.endswith("_force") else f"{1e3 * value:.3f} mm"


def certified_optimum(fixed: dict, objective: str, speeds=None):
    from optimize.reduced import reduced_problem, solve_reference

    return solve_reference(reduced_problem(fixed, objective=objective, speeds=speeds), starts=20, seed=0, grid=False)


def resultant_of(design) -> tuple[float, float]:
    total = complex(np.sum(np.asarray(design[:4]) * np.exp(1j * np.radians(design[4:]))))
    return abs(total), math.degrees(math.atan2(total.imag, total.real)) % 360.0


def print_objective_table() -> None:
    """For side_force_model 0 and 1, gas on and off: every peak output of the unbalanced engine and
    at the certified optimum of each objective (docs/model.md, "The three objectives")."""
    from fmu_src.simulation import PEAK_OUTPUTS, peak_outputs

    print("\n| side-force model, gas | peak output | unbalanced | at the D optimum | at the D_dyn optimum | "
          "at the F_dyn optimum |")
    print("| --- | --- | --- | --- | --- | --- |")
    resultants = []
    for model, model_label in ((0, "0 (eq. 7-8 as printed)"), (1, "1 (reaction couple)")):
        for gas, gas_label in ((1.0, "gas on"), (0.0, "gas off")):
            fixed = {"side_force_model": model, "gas_pressure_scale": gas}
            unbalanced = peak_outputs(fixed)
            optima = {name: certified_optimum(fixed, name) for name in PEAK_OUTPUTS}
            at = {name: peak_outputs({**fixed, **design_values(ref.design[:4], ref.design[4:])})
                  for name, ref in optima.items()}
            for row in PEAK_OUTPUTS:
                cells = []
                for column in PEAK_OUTPUTS:
                    value = at[column][row]
                    text = f"{shown(row, value)} ({100 * (value / unbalanced[row] - 1):+.0f} %)"
                    cells.append(f"**{text}**" if row == column else text)
                print(f"| {model_label}, {gas_label} | {PEAK_SHORT[row]} | {shown(row, unbalanced[row])} | "
                      + " | ".join(cells) + " |")
            for name, ref in optima.items():
                magnitude, angle = resultant_of(ref.design)
                spread = float(np.abs(ref.local_coefficients - ref.coefficients[1:]).max())
                resultants.append((model_label, gas_label, PEAK_SHORT[name], ref, magnitude, angle, spread))
    print("\n| side-force model, gas | optimum of | certified value | dual-bound gap | resultant R [kg] | "
          "angle of R [deg] | moment Σ m z e^{iΔ} [kg m] | c* spread over 20 solves |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for model_label, gas_label, short, ref, magnitude, angle, spread in resultants:
        name = next(n for n, s in PEAK_SHORT.items() if s == short)
        moment = math.hypot(ref.coefficients[3], ref.coefficients[4])
        print(f"| {model_label}, {gas_label} | {short} | {shown(name, ref.value)} | "
              f"{ref.certified_gap / ref.value:.1e} | "
              f"{magnitude:.3f} | {angle:.1f} | {moment:.4f} | {spread:.1e} |")


ROBUST_SPEEDS = (100.0, 159.0, 250.0)


def figure_robust_speed() -> None:
    """Dynamic mount displacement against speed for the unbalanced engine, the certified 159 rad/s
    optimum and the certified robust optimum over ROBUST_SPEEDS, gas on and gas off."""
    from fmu_src.simulation import peak_outputs

    objective = "peak_dynamic_mount_displacement"
    speeds = np.linspace(60.0, 450.0, 80)
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), sharey=False)
    for ax, (label, fixed) in zip(axes, (("gas on (defaults)", {}), ("gas off", GAS_OFF))):
        single = certified_optimum(fixed, objective)
        robust = certified_optimum(fixed, objective, ROBUST_SPEEDS)
        designs = {"no balancers": {}, "optimum at 159 rad/s": design_values(single.design[:4], single.design[4:]),
                   "robust optimum, 100/159/250 rad/s": design_values(robust.design[:4], robust.design[4:])}
        curves = {}
        for (name, design), style in zip(designs.items(), ("-", "--", "-")):
            curves[name] = np.array([peak_outputs({**fixed, **design}, omega=w)[objective] for w in speeds])
            ax.plot(speeds, 1e3 * curves[name], style, label=name, lw=1.4)
        for w in ROBUST_SPEEDS:
            ax.axvline(w, color="0.7", lw=0.8, ls=":")
        ax.set(xlabel="engine speed ω [rad/s]", ylabel="peak dynamic mount displacement [mm]", title=label,
               xlim=(speeds[0], speeds[-1]))
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        at = {name: {w: peak_outputs({**fixed, **d}, omega=w)[objective] for w in (*ROBUST_SPEEDS, 60.0, 450.0)}
              for name, d in designs.items()}
        r_single, r_robust = resultant_of(single.design), resultant_of(robust.design)
        print(f"{label}: 159 rad/s optimum {1e3 * single.value:.4f} mm (R = {r_single[0]:.3f} kg at "
              f"{r_single[1]:.1f} deg); robust optimum worst case {1e3 * robust.value:.4f} mm over "
              f"{ROBUST_SPEEDS} (R = {r_robust[0]:.3f} kg at {r_robust[1]:.1f} deg)")
        for name, values in at.items():
            print(f"  {name}: " + ", ".join(f"{w:g} rad/s {1e3 * v:.4f} mm" for w, v in values.items())
                  + f"; worst over 60-450 rad/s {1e3 * curves[name].max():.4f} mm at "
                  f"{speeds[int(np.argmax(curves[name]))]:.0f} rad/s")
        gives_up = at["robust optimum, 100/159/250 rad/s"][159.0] / single.value - 1.0
        worst_single = max(at["optimum at 159 rad/s"][w] for w in ROBUST_SPEEDS)
        print(f"  the robust design gives up {100 * gives_up:.2f} % at 159 rad/s and lowers the worst case over "
              f"{ROBUST_SPEEDS} from {1e3 * worst_single:.4f} to {1e3 * robust.value:.4f} mm "
              f"({100 * (robust.value / worst_single - 1):+.2f} %)")
    fig.suptitle("EngineMount, steady state: the objective of the balancer designs across the speed range "
                 "(dotted: the robust design's speeds)", fontsize=9)
    fig.tight_layout()
    save(fig, "robust_speed.png")


def print_parameter_table() -> None:
    print("\n| name | default | unit | description |")
    print("| --- | --- | --- | --- |")
    for spec in P.PARAMETERS:
        default = spec.default
        if isinstance(default, bool):
            shown = "true" if default else "false"
        elif isinstance(default, str):
            shown = '""'
        else:
            shown = f"{default:.6g}"
        print(f"| `{spec.name}` | {shown} | {spec.unit or '-'} | {spec.description.replace('|', '/')} |")


def print_rk4_study() -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_physics import _error_at_step  # the test's own measurement

    print("\n| h [s] | error, gas off | error, gas on |")
    print("| --- | --- | --- |")
    for h in (4e-4, 2e-4, 1e-4, 5e-5, 2.5e-5):
        print(f"| {h:g} | {_error_at_step(h, gas_pressure_scale=0.0):.2e} | {_error_at_step(h):.2e} |")


# -- the real in-line four and its second-order shafts (docs/inline_four.md) -----------------------
INLINE_FOUR_ENGINE = {**INLINE_FOUR, "side_force_model": P.SIDE_FORCE_COUPLE}  # the inline-four preset
INLINE_FOUR_SPEEDS = (80.0, 159.0, 300.0)
# The idle operating point (docs/inline_four.md, "Idle"): about 760 rpm, light load, one weak cylinder.
IDLE = {"omega": 80.0, "gas_pressure_scale": 0.4, "cylinder_pressure_scale_3": 0.9}
TABLE_ORDERS = (0.5, 1.0, 2.0)


def steady_cycle(values, omega):
    """Dynamic displacements (N, 3, 3) of the three mounts at the grid points of one steady cycle."""
    from fmu_src.model import steady_grid_step

    h = steady_grid_step(omega, P.complete(values)["solver_step"])
    n = round(CYCLE_ANGLE / omega / h)
    simulation = Simulation(values, omega=omega)
    rows = []
    names = [f"mount_{i}_dynamic_displacement_{a}" for i in (1, 2, 3) for a in "xyz"]
    for k in range(n):
        if k:
            simulation.advance(k * h)
        out = simulation.outputs()
        rows.append([out[name] for name in names])
    return np.array(rows).reshape(n, 3, 3), simulation.peaks()


def inline_four_row(values, omega) -> dict:
    """D_dyn [mm], F_dyn [N] and the order content [mm] at the worst mount (largest D_dyn)."""
    from optimize.orders import ORDERS, axis_amplitudes, vector_amplitudes

    samples, peaks = steady_cycle(values, omega)
    amplitudes = vector_amplitudes(axis_amplitudes(samples))  # (orders, mounts)
    worst = int(np.argmax(np.sqrt((samples ** 2).sum(axis=2)).max(axis=0)))
    return {"D_dyn": 1e3 * peaks[1], "F_dyn": peaks[2], "mount": worst + 1,
            **{order: 1e3 * amplitudes[ORDERS.index(order), worst] for order in TABLE_ORDERS},
            "spectrum": 1e3 * amplitudes[:, worst], "orders": ORDERS}


def inline_four_designs(gas: dict) -> dict:
    """The rows' designs as parameter values: unbalanced, the paper's Table 2 run 1, and the
    certified optima at 159 rad/s of the crank balancers, the shafts and both."""
    from optimize.designs import PAPER_DESIGN_NAMES, PAPER_TABLE2_RUN1
    from optimize.reduced import design_values, reduced_problem, solve_reference

    designs = {"unbalanced": {}, "paper's Table 2 crank balancers": dict(zip(PAPER_DESIGN_NAMES, PAPER_TABLE2_RUN1))}
    for label, groups in (("optimal crank balancers", ("crank",)), ("optimal Lanchester pair", ("lanchester",)),
                          ("both", ("crank", "lanchester"))):
        problem = reduced_problem({**INLINE_FOUR_ENGINE, **gas}, objective="peak_dynamic_mount_displacement",
                                  groups=groups)
        reference = solve_reference(problem, starts=12, seed=0, grid=False)
        designs[label] = design_values(reference.design, groups)
    return designs


def print_inline_four() -> None:
    """docs/inline_four.md's table (item 6 of its issue), the idle case and the order figure."""
    header = ("| design | ω [rad/s] | D_dyn [mm] | F_dyn [N] | worst mount | order 0.5 [mm] | order 1 [mm] "
              "| order 2 [mm] |")
    spectra = {}
    for gas_label, gas in (("gas on", {}), ("gas off", GAS_OFF)):
        designs = inline_four_designs(gas)
        print(f"\n### In-line four, {gas_label} (designs optimal at 159 rad/s)\n")
        for label, design in designs.items():
            if label != "unbalanced":
                print(f"- {label}: " + ", ".join(f"{k} = {v:.4g}" for k, v in design.items()))
        print("\n" + header + "\n|---|---|---|---|---|---|---|---|")
        for label, design in designs.items():
            for omega in INLINE_FOUR_SPEEDS:
                row = inline_four_row({**INLINE_FOUR_ENGINE, **gas, **design}, omega)
                print(f"| {label} | {omega:g} | {row['D_dyn']:.4f} | {row['F_dyn']:.2f} | {row['mount']} "
                      f"| {row[0.5]:.4f} | {row[1.0]:.4f} | {row[2.0]:.4f} |")
                if gas_label == "gas off" and omega == OMEGA and label in ("unbalanced", "optimal Lanchester pair"):
                    spectra[label] = row
        if gas_label == "gas on":
            idle_designs = {k: designs[k] for k in ("unbalanced", "optimal Lanchester pair")}
    print(f"\n### Idle: {IDLE['omega']:g} rad/s, gas_pressure_scale {IDLE['gas_pressure_scale']:g}, "
          "cylinder 3 at 0.9 (shafts optimal at 159 rad/s, gas on)\n")
    print(header + "\n|---|---|---|---|---|---|---|---|")
    for weak, label_suffix in (({}, ", equal cylinders"), ({"cylinder_pressure_scale_3": 0.9}, ", cylinder 3 at 0.9")):
        for label, design in idle_designs.items():
            values = {**INLINE_FOUR_ENGINE, "gas_pressure_scale": IDLE["gas_pressure_scale"], **weak, **design}
            row = inline_four_row(values, IDLE["omega"])
            print(f"| {label}{label_suffix} | {IDLE['omega']:g} | {row['D_dyn']:.4f} | {row['F_dyn']:.2f} "
                  f"| {row['mount']} | {row[0.5]:.4f} | {row[1.0]:.4f} | {row[2.0]:.4f} |")
    fig, axis = plt.subplots(figsize=(7, 3.6))
    width = 0.18
    for k, (label, row) in enumerate(spectra.items()):
        orders = np.array(row["orders"])
        axis.bar(orders + (k - 0.5) * width, row["spectrum"], width=width, label=f"{label} (mount {row['mount']})")
    axis.set_xlabel("engine order (per crank revolution)")
    axis.set_ylabel("dynamic displacement amplitude [mm]")
    axis.set_yscale("log")
    axis.set_ylim(1e-6, None)
    axis.set_title(f"In-line four, gas off, {OMEGA:g} rad/s: orders at the worst mount", fontsize=9)
    axis.legend(fontsize=8)
    fig.tight_layout()
    save(fig, 'inline_four_orders.png')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rebuild-fmu", action="store_true", help="rebuild dist/EngineMount.fmu even if it exists")
    parser.add_argument("--tables", action="store_true", help="also print the Markdown parameter table")
    parser.add_argument("--rk4", action="store_true", help="also print the RK4 error study")
    parser.add_argument("--objectives", action="store_true",
                        help="only the objectives table and the robust-design figure")
    parser.add_argument("--inline-four", action="store_true",
                        help="only the in-line four's tables and order figure (docs/inline_four.md)")
    args = parser.parse_args(argv)
    if args.inline_four:
        print_inline_four()
        return 0
    if args.objectives:
        print_objective_table()
        figure_robust_speed()
        return 0
    if args.rebuild_fmu or not FMU.exists():
        from optimize.fmu import build as build_fmu

        print(f"building {build_fmu.build(FMU)}")
    figure_pressure()
    figure_mount_displacement()
    print_peaks()
    print_forcing_means()
    print_first_order()
    print_sensitivity()
    print_modes()
    optima = balancer_study()
    figure_balancer(optima)
    print_objective_table()
    figure_robust_speed()
    print_inline_four()
    if args.tables:
        print_parameter_table()
    if args.rk4:
        print_rk4_study()
    return 0


if __name__ == "__main__":
    sys.exit(main())
