"""Order tracking over rpm (``engine-mount campbell``), --rpm beside --omega, and report.html
rendered in a real headless browser."""
from __future__ import annotations

import contextlib
import io
import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest
from harmonic_reference import HarmonicResponse

from fmu_src import parameters as P
from fmu_src.parameters import DESIGN_PARAMETERS as DESIGN_NAMES
from optimize import campbell
from optimize.cli import main
from optimize.sweep import read_sweep_csv

INLINE_FOUR = {"crank_phase_2": 180.0, "crank_phase_3": 180.0, "firing_angle_1": 0.0, "firing_angle_2": 540.0,
               "firing_angle_3": 180.0, "firing_angle_4": 360.0, "side_force_model": 1}
BALANCED = (0.45, 0.3, 0.8, 0.1, 171.0, 95.0, 200.0, 310.0)
UNBALANCED = (0.0, 0.0, 0.0, 0.0, 180.0, 180.0, 180.0, 180.0)
RAD_S_PER_RPM = math.pi / 30.0


def quiet_main(argv) -> tuple[int, str]:
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(argv)
    return status, printed.getvalue()


# -- which orders a phasing has (in-process, quick) --------------------------------------------------
def test_present_orders_follow_the_crank_phasing():
    """Paper formulation: every cylinder in phase, the forcing repeats every revolution: integer
    orders only. In-line four 0/180/180/0 firing 1-3-4-2: first-order forces and moments cancel
    (sum of cos(theta + phi_i), and of z_i cos(theta + phi_i) with mirror-symmetric stations, is 0)
    and the firing every 180 deg gives even orders only; balancer mass brings order 1 back."""
    assert campbell.present_orders({}, 159.0) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    assert campbell.present_orders(INLINE_FOUR, 159.0) == (2.0, 4.0, 6.0, 8.0)
    assert campbell.present_orders(INLINE_FOUR, 159.0, {"design": BALANCED}) == (1.0, 2.0, 4.0, 6.0, 8.0)
    spectrum = campbell.forcing_orders(INLINE_FOUR, 159.0)
    assert spectrum[1] <= 1e-12 * spectrum.max()  # order 1 cancels to rounding, not merely below the threshold


def test_crossings_are_sixty_f_over_k():
    found = campbell.crossings((1.0, 2.0), (3.0, 50.0), 100.0, 1000.0)
    # order 1 meets 3 Hz at 180 rpm; 50 Hz (3000 rpm) and order 2 (90, 1500 rpm) fall outside
    assert [(c["order"], c["mode"], c["speed_rpm"]) for c in found] == [(1.0, 1, 180.0)]
    assert all(c["speed_rpm"] == 60.0 * c["frequency_hz"] / c["order"] for c in found)


# -- the command against `engine-mount orders` and the exact periodic solution -----------------------
@pytest.fixture(scope="module")
def campbell_dir(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("campbell")
    status, printed = quiet_main(["campbell", "--fmu", str(fmu_path), "--rpm", "1500:3000:3", "--out", str(out)])
    assert status == 0
    return out, printed


@pytest.mark.slow
def test_order_two_equals_the_orders_command(fmu_path, campbell_dir, tmp_path):
    """The campbell map's order-2 amplitude at one speed equals `engine-mount orders`
    at that speed, per mount and direction, to rounding."""
    out, _ = campbell_dir
    assert quiet_main(["orders", "--fmu", str(fmu_path), "--rpm", "2250", "--out", str(tmp_path / "o")])[0] == 0
    analysis = json.loads((tmp_path / "o" / "orders.json").read_text())
    assert analysis["omega_rad_s"] == pytest.approx(2250 * RAD_S_PER_RPM, rel=1e-15)
    k = analysis["orders"].index(2.0)
    rows = [r for r in campbell.read_campbell_csv(out / "campbell.csv")
            if r["order"] == "2" and r["design"] == "unbalanced" and float(r["speed_rpm"]) == pytest.approx(2250.0)]
    assert len(rows) == 9
    for r in rows:
        record = analysis["designs"]["unbalanced"]["mounts"][int(r["mount"]) - 1]
        expected_u = 1e3 * record["dynamic_displacement_axis_amplitude_m"][r["direction"]][k]
        expected_f = record["transmitted_force_axis_amplitude_N"][r["direction"]][k]
        assert float(r["displacement_amplitude_mm"]) == pytest.approx(expected_u, rel=1e-13, abs=1e-300)
        assert float(r["transmitted_force_amplitude_N"]) == pytest.approx(expected_f, rel=1e-13, abs=1e-300)
        assert float(r["omega_rad_s"]) == pytest.approx(float(r["speed_rpm"]) * RAD_S_PER_RPM, rel=1e-15)


@pytest.mark.slow
def test_map_matches_the_exact_periodic_solution(fmu_path):
    """Gas off, per direction, orders 1 and 2 at two speeds, against the frequency-domain
    solution of the same linear system (tests/harmonic_reference.py)."""
    omega = np.array([120.0, 300.0])
    designs = {"unbalanced": UNBALANCED, "balanced": BALANCED}
    result = campbell.campbell_map(fmu_path, {"gas_pressure_scale": 0.0}, omega, designs)
    assert result.orders == (1.0, 2.0, 3.0, 4.0)  # gas off: inertia orders up to cos 4 theta
    h_solver = 1e-4
    for label, design in designs.items():
        for s, w in enumerate(omega):
            h = (4 * math.pi / w) / math.ceil((4 * math.pi / w) / h_solver * (1 - 1e-12))
            reference = HarmonicResponse(P.complete({**dict(zip(DESIGN_NAMES, design)), "gas_pressure_scale": 0.0}),
                                         float(w))
            for k, order in enumerate(result.orders[:2]):
                tolerance = 1e-2 * (order * w * h) ** 4 + 1e-10  # RK4's error (test_orders.py)
                expected_u = 2.0 * np.abs(reference.deflection[int(order)])  # (3 mounts, 3 axes)
                expected_f = 2.0 * np.abs(reference.force(int(order)))
                got_u, got_f = result.displacement[label][s, k], result.force[label][s, k]
                assert np.abs(got_u - expected_u).max() <= tolerance * expected_u.max(), (label, w, order)
                assert np.abs(got_f - expected_f).max() <= tolerance * expected_f.max(), (label, w, order)


@pytest.mark.slow
def test_campbell_outputs(campbell_dir):
    out, printed = campbell_dir
    for name in (*campbell.FIGURES, "campbell.json", "campbell.csv", "report.html"):
        assert (out / name).is_file(), name
    for name in campbell.FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = campbell.read_campbell_csv(out / "campbell.csv")
    assert tuple(rows[0]) == campbell.CSV_COLUMNS
    assert len(rows) == 3 * 1 * 8 * 3 * 3  # speeds x designs x orders x mounts x directions
    assert sorted({float(r["speed_rpm"]) for r in rows}) == pytest.approx([1500.0, 2250.0, 3000.0])
    metadata = json.loads((out / "campbell.json").read_text())
    assert metadata["orders"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    from fmu_src.model import model_for

    modes = np.sort(model_for({}).system.undamped_modes()[0]) / (2 * math.pi)
    assert metadata["modes_hz"] == pytest.approx(modes, rel=1e-12)
    assert "orders present in this phasing: 1, 2, 3, 4, 5, 6, 7, 8" in printed


@pytest.mark.parametrize("argv, message", [
    ([], "one of the arguments --omega --rpm is required"),
    (["--rpm", "800:4000:3", "--omega", "80:400:3"], "not allowed with argument"),
    (["--rpm", "0:4000:3"], "--rpm '0:4000:3': LOW must be a finite speed > 0 rpm"),
    (["--rpm", "800:4000:1"], "N must be an integer >= 2, got 1"),
    (["--rpm", "800:4000:2", "--set", "omega=100"], "--set omega=100: the order map sets omega itself"),
])
def test_bad_input_is_one_line_and_exit_status_2(fmu_path, tmp_path, capsys, argv, message):
    try:
        status = main(["campbell", "--fmu", str(fmu_path), "--out", str(tmp_path / "c"), *argv])
    except SystemExit as exit_:  # argparse's own errors
        status = exit_.code
    assert status == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_rpm_gives_the_same_speeds_as_omega(fmu_path, tmp_path):
    """--rpm R is --omega R pi/30, on sweep (a range) and run (a list)."""
    assert quiet_main(["sweep", "--fmu", str(fmu_path), "--rpm", "1000:2000:2", "--set", "gas_pressure_scale=0",
                       "--out", str(tmp_path / "s")])[0] == 0
    table = read_sweep_csv(tmp_path / "s" / "sweep.csv")
    assert table["omega_rad_s"] == pytest.approx([1000 * RAD_S_PER_RPM, 2000 * RAD_S_PER_RPM], rel=1e-15)
    assert table["speed_rpm"] == pytest.approx([1000.0, 2000.0], rel=1e-14)
    metadata = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert metadata["resonance_orders"] == [1.0, 2.0]  # the paper formulation has no order 0.5 or 1.5
    report = (tmp_path / "s" / "report.html").read_text()
    assert_self_contained(report)
    assert report.count("<img ") == 1 and "<h2>Rigid-body modes</h2>" in report
    from optimize.cli import build_parser

    args = build_parser("run").parse_args(["run", "--rpm", "1000,2000", "--out", "x"])
    assert args.omega == pytest.approx((1000 * RAD_S_PER_RPM, 2000 * RAD_S_PER_RPM), rel=1e-15)
    with pytest.raises(SystemExit):
        build_parser("run").parse_args(["run", "--rpm", "1000", "--omega", "100", "--out", "x"])


# -- report.html in a real browser -----------------------------------------------------------------
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PROBE = ("<script>window.addEventListener('load', () => { const out = document.createElement('pre'); "
         "out.id = 'probe'; out.textContent = JSON.stringify([...document.images].map(i => "
         "[i.complete, i.naturalWidth, i.naturalHeight])); document.body.appendChild(out); });</script>")


def rendered_images(report, tmp_path) -> list:
    """[complete, naturalWidth, naturalHeight] of every <img> of ``report`` after Chromium loaded it
    (a copy with a small inline script that writes them into the DOM, read back with --dump-dom)."""
    probe = tmp_path / "probe.html"
    probe.write_text(report.read_text().replace("</body>", PROBE + "</body>"))
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000", "--dump-dom",
               probe.as_uri()]
    dom = subprocess.run(command, capture_output=True, text=True, timeout=120, check=True).stdout
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, dom[-2000:]
    return json.loads(found.group(1).replace("&quot;", '"'))


def assert_self_contained(text: str) -> None:
    assert not re.search(r'(src|href)\s*=\s*"(?!data:)', text), "a reference to another file or the network"
    assert "<script" not in text and "http://" not in text and "https://" not in text


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get install -y chromium); "
                                             "report.html is not rendered in a browser here")
def test_campbell_report_renders_in_chromium(campbell_dir, tmp_path):
    out, _ = campbell_dir
    text = (out / "report.html").read_text()
    assert_self_contained(text)
    images = rendered_images(out / "report.html", tmp_path)
    assert len(images) == len(campbell.FIGURES)
    from PIL import Image

    for (complete, width, height), name in zip(images, campbell.FIGURES):
        assert complete and (width, height) == Image.open(out / name).size, name
    for heading in ("Engine and preset", "Speeds and orders", "Order tracks and Campbell diagram",
                    "Rigid-body modes", "Largest amplitudes"):
        assert f"<h2>{heading}</h2>" in text


@pytest.fixture(scope="module")
def polished_run(fmu_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    status, _ = quiet_main(["run", "--fmu", str(fmu_path), "--iterations", "2", "--runs", "2", "--polish", "60",
                            "--no-progress", "--out", str(out)])
    assert status == 0
    return out


@pytest.mark.slow
def test_run_report_holds_every_section_and_the_polish(polished_run):
    from optimize import report

    results = json.loads((polished_run / "results.json").read_text())
    text = (polished_run / "report.html").read_text()
    assert_self_contained(text)
    for heading in ("Engine and preset", "Objective and design space", "Result", "Table 2", "Convergence",
                    "Engine orders", "Rigid-body modes", "Constraints"):
        assert f"<h2>{heading}</h2>" in text
    assert "results.json holds no constraint values" in text  # absent sections say so
    objective = results["settings"]["objective"]
    best = report.chosen_run(results)["best"][objective]
    assert f"<td>{1e3 * best:.4f}</td>" in text  # the best found, in mm as Table 2 shows it
    assert f"{1e3 * results['certified_optimum']['value']:.4f}" in text
    # the overlay draws the polish: its end point is the mean of the runs' final best
    ((_, mean, polished),) = report._means(results)
    runs = [r for r in results["runs"] if r["history"]]
    assert polished == pytest.approx(np.mean([r["best"][objective] for r in runs]), rel=1e-15)
    assert polished < mean[-1]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get install -y chromium); "
                                             "report.html is not rendered in a browser here")
def test_run_report_renders_in_chromium(polished_run, tmp_path):
    images = rendered_images(polished_run / "report.html", tmp_path)
    pngs = sorted(polished_run.glob("*.png"))
    assert len(images) == len(pngs) >= 3
    assert all(complete and width > 0 and height > 0 for complete, width, height in images)


def test_report_renders_tables_and_later_fields():
    """The Markdown of table2.md/comparison.md as HTML tables, and fields this version does not
    know (a constraints record, a modal table) as tables rather than dropped."""
    from optimize import html_report

    text = html_report.markdown("# Title\n\n| a | **b** |\n|---|---|\n| 1 | 2 < 3 |\n\n- item\nplain")
    assert "<h2>Title</h2>" in text and "<th>a</th><th><b>b</b></th>" in text
    assert "<td>1</td><td>2 &lt; 3</td>" in text and "<li>item</li>" in text and "<p>plain</p>" in text
    constraints = html_report.generic({"feasible": True, "at_best": [{"constraint": "mode_1_frequency>=6",
                                                                      "value": 6.25}]})
    assert "<td>feasible</td><td>True</td>" in constraints
    assert "<td>mode_1_frequency&gt;=6</td><td>6.25</td>" in constraints
    _, modes, _ = html_report.modes_section({"modes": [{"mode": 1, "frequency": 2.5, "energy": {"x": 0.75}}]})
    assert "<th>energy x</th>" in modes and "<td>0.75</td>" in modes
    _, frequencies, _ = html_report.modes_section([2.5])
    assert "<td>150</td><td>75</td>" in frequencies  # order 1 meets 2.5 Hz at 150 rpm, order 2 at 75 rpm
    page = html_report.page("t", [("present", "<p>x</p>", ""), ("absent", None, "not in this result")])
    assert '<p class="note">not in this result</p>' in page
    assert_self_contained(page)
